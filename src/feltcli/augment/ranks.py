"""``felt augment`` on several processes (torchrun): every rank runs the model over its own row ranges
of the key; rank 0 checks everything, creates the key, waits for every rank and finishes it.

What is about the rows of the key (the plan, the markers, the wait, the completion) is
:mod:`feltcli.store.range_run`; this module is the model's part. A single process resuming a key a
multi-process run left continues it the same way, with one share.
"""

from __future__ import annotations

import os
import time
from dataclasses import replace
from functools import partial
from pathlib import Path

from feltcli.augment.config import AugmentConfig, AugmentProgress, AugmentReport, ProgressCallback
from feltcli.augment.engine import Inputs, Opened, inspect_inputs, open_key
from feltcli.augment.pipeline import run_pipeline
from feltcli.base.distributed import (
    DistContext,
    ReportedByRankZero,
    on_rank,
    rank_device,
    run_everywhere,
    run_on_main,
    timeout_seconds,
)
from feltcli.base.errors import ConfigError, FeltError
from feltcli.model.inference import TactileGenerator
from feltcli.store.key_ranges import RangeMarker, RangeWriter, open_key_array
from feltcli.store.range_run import (
    RangePlan,
    RangeProgress,
    finish_ranges,
    plan_ranges,
    rank_totals,
    share_writers,
    wait_for_ranges,
)
from feltcli.store.replay_buffer import ReplayBuffer


def augment_across_ranks(
    store: str | os.PathLike[str],
    config: AugmentConfig,
    checkpoint: str | os.PathLike[str] | None,
    runs_dir: str | os.PathLike[str] | None,
    generator: TactileGenerator | None,
    progress: ProgressCallback | None,
    dist: DistContext,
    started: float,
) -> AugmentReport:
    """This rank's part of a multi-process run; rank 0's report covers the whole run."""
    check_multi_writer(config, dist)
    config = replace(config, device=rank_device(config.device, dist))
    inputs = run_everywhere(dist, partial(inspect_inputs, store, config, checkpoint, runs_dir, generator))
    rank0 = _OpenOnRankZero(inputs, progress, dist.world_size)
    plan = run_on_main(dist, rank0)
    return augment_ranges(inputs, plan, rank0.opened, dist, progress, started)


class _OpenOnRankZero:
    """Rank 0's step before any rank writes: open the key and plan the ranges (kept for rank 0's finish)."""

    def __init__(self, inputs: Inputs, progress: ProgressCallback | None, world_size: int):
        self._inputs, self._progress, self._world_size = inputs, progress, world_size
        self.opened: Opened | None = None

    def __call__(self) -> RangePlan:
        self.opened = open_key(self._inputs, self._progress, self._world_size)
        return plan_key_ranges(self.opened, self._world_size)


def check_multi_writer(config: AugmentConfig, dist: DistContext) -> None:
    """Refusals of a multi-process run that every rank makes alike, before any rank does anything."""
    if config.output is not None and Path(config.output).name.endswith(".zip"):
        error = ConfigError(
            f"a .zarr.zip output cannot be written by {dist.world_size} processes "
            "(a zip has one writer: it is written once, when the run ends)",
            path=config.output,
            hint="write a .zarr folder (--output NEW.zarr) and zip it afterwards, or run one process",
        )
        raise error if dist.is_main else ReportedByRankZero(error.problem, path=error.path)


def plan_key_ranges(opened: Opened, world_size: int) -> RangePlan:
    """Rank 0, before any rank writes: the rows still missing, one share per rank
    (:func:`~feltcli.store.range_run.plan_ranges`); a finished key has nothing to share."""
    rb, report, writer = opened.rb, opened.report, opened.writer
    if writer is None:
        return RangePlan(
            str(rb.path) if rb is not None else report.output_store,
            report.key,
            opened.batch_size,
            report.n_rows,
            [[]] * world_size,
            report.n_rows,
            already_complete=True,
        )
    assert rb is not None
    plan = plan_ranges(rb.path, writer, opened.batch_size, world_size)
    report.resumed_from_row = plan.rows_before
    return plan


def augment_ranges(
    inputs: Inputs,
    plan: RangePlan,
    opened: Opened | None,
    dist: DistContext,
    progress: ProgressCallback | None,
    started: float,
) -> AugmentReport:
    """Every rank writes its share of the plan; rank 0 then waits for all ranges and finishes the key."""
    config = inputs.config
    rb: ReplayBuffer | None = None
    if opened is not None:
        rb, report = opened.rb, opened.report
    else:  # another rank: read the frames from the source, write through the array
        report = AugmentReport(
            store=str(inputs.source.path),
            output_store=plan.output_store,
            key=plan.key,
            mode=config.mode,
            latent_pool=config.latent_pool,
            row_shape=inputs.row_shape,
            dtype=str(inputs.dtype),
            chunk_rows=0,
            n_rows=plan.n_rows,
            checkpoint=inputs.settings["checkpoint"],
            checkpoint_sha256=inputs.settings["checkpoint_sha256"],
            device=config.device,
            precision=config.precision,
            batch_size=plan.batch_size,
            world_size=dist.world_size,
            resumed_from_row=plan.rows_before,
            already_complete=plan.already_complete,
        )
    try:
        if not plan.already_complete:
            _write_ranges(inputs, plan, opened, rb, report, dist, progress)
        report.key_attrs = inputs.target.close(rb, plan.key) if opened is not None else {}
    finally:
        inputs.source.close()
    report.seconds = time.perf_counter() - started
    return report


class _InferProgress:
    """The whole run's rows, as the ``infer`` progress events of rank 0."""

    def __init__(self, progress: ProgressCallback):
        self._progress = progress

    def __call__(self, done: int, total: int) -> None:
        self._progress(AugmentProgress("infer", done, total, done))


def _write_ranges(
    inputs: Inputs,
    plan: RangePlan,
    opened: Opened | None,
    rb: ReplayBuffer | None,
    report: AugmentReport,
    dist: DistContext,
    progress: ProgressCallback | None,
) -> None:
    """This rank's ranges through the model; rank 0 then waits for every rank and finishes the key."""
    config, generator = inputs.config, inputs.generator
    on_rows = None if progress is None else _InferProgress(progress)
    tracker = RangeProgress(plan, on_rows) if dist.is_main else None
    compute_started = time.perf_counter()
    try:
        array = open_key_array(Path(plan.output_store), plan.key)
        report.chunk_rows = int(array.chunks[0])
        pipeline_seconds = 0.0
        for writer in share_writers(array, plan, dist.rank):
            on_batch = None if tracker is None else partial(_follow_writer, tracker, writer)
            pipeline_seconds += run_pipeline(
                inputs.source, config, generator, writer, plan.batch_size, inputs.dtype, report, on_batch
            )
            writer.mark()
        report.frames_per_s = report.rows_computed / pipeline_seconds if pipeline_seconds > 0 else 0.0
    except FeltError as exc:
        raise on_rank(exc, dist) from exc
    if opened is not None and opened.writer is not None:
        assert rb is not None and tracker is not None
        markers = wait_for_ranges(plan, tracker, timeout_seconds())
        finish_ranges(opened.writer, plan)
        inputs.target.finish(rb, opened.writer)
        _report_ranks(report, markers, time.perf_counter() - compute_started)
        if progress:
            progress(AugmentProgress("infer", plan.n_rows, plan.n_rows, plan.n_rows))


def _follow_writer(tracker: RangeProgress, writer: RangeWriter, row_end: int, committed: int) -> None:
    """The pipeline's ``on_batch`` of one range: rank 0's own rows count as soon as they are written."""
    tracker.update(writer)


def _report_ranks(report: AugmentReport, markers: list[RangeMarker], seconds: float) -> None:
    """Rank 0's report of the whole run from the markers: rows and time per rank."""
    totals = rank_totals(markers)
    report.ranks = [
        {
            "rank": t.rank,
            "rows_written": t.rows_written,
            "seconds": round(t.seconds, 3),
            "frames_per_s": t.rows_written / t.seconds if t.seconds > 0 else 0.0,
        }
        for t in totals
    ]
    total = sum(t.rows_written for t in totals)
    report.rows_written = total
    report.frames_per_s = total / seconds if seconds > 0 else 0.0


__all__ = ["augment_across_ranks", "augment_ranges", "check_multi_writer", "plan_key_ranges"]
