"""Phases 3 and 6 of ``felt augment`` (:mod:`feltcli.augment.run`): plan the row ranges, commit.

Rank 0 opens (or copies) the output and creates or resumes the key (:func:`open_key`); then the rows
still missing are this rank's to write in one of two ways, two implementations of :class:`Rows`:

- :class:`KeyRows`: one process writes the key through its own writer, whose ``rows_done`` is
  committed after every chunk;
- :class:`RangeRows`: every rank writes its chunk-aligned row ranges, each with a marker
  (:mod:`feltcli.store.range_run`); rank 0 waits for every rank and marks the key complete. A
  torchrun run writes this way, and so does a single process resuming a key a torchrun run left.

Committing is the same call for both: the key is finished and the output closed (rank 0).
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, replace
from functools import partial
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from feltcli.augment.config import (
    AUGMENT_ATTR,
    AugmentConfig,
    AugmentProgress,
    AugmentReport,
    ProgressCallback,
)
from feltcli.augment.inputs import Inputs
from feltcli.augment.key_checks import check_recorded, check_resumable, check_target_key
from feltcli.augment.pipeline import BatchCallback
from feltcli.augment.protocols import KeyTarget
from feltcli.base.defaults import AUGMENT_BATCH_SIZE as DEFAULT_BATCH_SIZE
from feltcli.base.distributed import (
    DistContext,
    ReportedByRankZero,
    rank_device,
    run_on_main,
    timeout_seconds,
)
from feltcli.base.errors import ConfigError
from feltcli.store.key_ranges import RangeMarker, RangeWriter, open_key_array, ranges_folder, read_markers
from feltcli.store.range_run import (
    RangePlan,
    RangeProgress,
    finish_ranges,
    plan_ranges,
    rank_totals,
    share_writers,
    wait_for_ranges,
)
from feltcli.store.replay_buffer import KeyWriter, ReplayBuffer

OUTPUT_CHUNK_BYTES = 2 << 20
"""Chunks of the written key hold at most ~2 MiB (a power-of-two number of rows): 512 tactile rows,
4 paper-preset latent rows (384 KiB each). Progress is committed once per written chunk."""


def output_chunk_rows(row_shape: tuple[int, ...], dtype: np.dtype) -> int:
    """The largest power-of-two number of rows whose chunk fits in :data:`OUTPUT_CHUNK_BYTES`."""
    row_bytes = int(np.prod(row_shape, dtype=np.int64)) * np.dtype(dtype).itemsize
    rows = max(1, OUTPUT_CHUNK_BYTES // max(1, row_bytes))
    return 1 << (rows.bit_length() - 1)


def rank_config(config: AugmentConfig, dist: DistContext) -> AugmentConfig:
    """This rank's settings: under torchrun, the refusals every rank makes alike and the rank's GPU."""
    if not dist.is_distributed:
        return config
    check_multi_writer(config, dist)
    return replace(config, device=rank_device(config.device, dist))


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


# ---------------------------------------------------------------------- rank 0 opens the key
@dataclass
class Opened:
    """The output store open for writing, the key created or resumed (rank 0 only)."""

    rb: ReplayBuffer | None  # None: the output already holds the finished key
    report: AugmentReport
    batch_size: int
    writer: KeyWriter | None  # None: the key was already complete
    uses_ranges: bool  # written through row ranges with markers (a multi-process run, or resuming one)


def open_key(inputs: Inputs, progress: ProgressCallback | None, world_size: int) -> Opened:
    """Open (or copy) the output store and create or resume the key, recording this run."""
    source, target, config, settings = inputs.source, inputs.target, inputs.config, inputs.settings
    row_shape, dtype = inputs.row_shape, inputs.dtype
    copy_started = time.perf_counter()
    rb, copied = target.open(config, progress)
    copy_seconds = time.perf_counter() - copy_started
    key = config.output_key
    if rb is None:
        decision = "complete"
        recorded = check_recorded(target.recorded(), key, settings, target.path)
    else:
        decision = check_target_key(rb, config)
        recorded = check_resumable(rb, key, settings) if decision in ("resume", "complete") else {}
    batch_size = config.batch_size or int(recorded.get("batch_size") or DEFAULT_BATCH_SIZE)
    report = AugmentReport(
        store=str(source.path),
        output_store=str(target.path),
        key=key,
        mode=config.mode,
        latent_pool=config.latent_pool,
        row_shape=tuple(row_shape),
        dtype=str(dtype),
        chunk_rows=0,
        n_rows=source.n_rows,
        checkpoint=settings["checkpoint"],
        checkpoint_sha256=settings["checkpoint_sha256"],
        device=config.device,
        precision=config.precision,
        batch_size=batch_size,
        copied_episodes=copied,
        copy_seconds=copy_seconds,
        world_size=world_size,
        format=target.format,
    )
    if decision == "complete":
        report.already_complete = True
        report.resumed_from_row = source.n_rows
        report.chunk_rows = 0 if rb is None else rb.chunk_rows(key)
        return Opened(rb, report, batch_size, None, uses_ranges=False)
    assert rb is not None
    uses_ranges = world_size > 1 or (decision == "resume" and bool(read_markers(ranges_folder(rb.path, key))))
    # a resumed key keeps the chunks it was started with (add_key checks a given --chunk-rows)
    chunk_rows = config.chunk_rows or (None if decision == "resume" else output_chunk_rows(row_shape, dtype))
    writer = rb.add_key(
        key,
        row_shape=row_shape,
        dtype=dtype,
        chunk_rows=chunk_rows,
        attrs={AUGMENT_ATTR: {**settings, "batch_size": batch_size, "runs": []}},
        overwrite=decision == "replace",
        resume=decision == "resume",
    )
    # one entry per run that wrote rows: a resumed key says where each run started and how
    run: dict[str, Any] = {"from_row": writer.rows_done, "batch_size": batch_size, "device": config.device}
    if uses_ranges:
        run["world_size"] = world_size
    runs = [*recorded.get("runs", []), run]
    writer.update_attrs(
        {AUGMENT_ATTR: {**settings, "batch_size": recorded.get("batch_size", batch_size), "runs": runs}}
    )
    report.chunk_rows = writer.chunk_rows
    report.resumed_from_row = writer.rows_done
    return Opened(rb, report, batch_size, writer, uses_ranges)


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


class _OpenOnRankZero:
    """Rank 0's step before any rank writes: open the key and, for row ranges, plan them (the
    opened key is kept for rank 0's commit)."""

    def __init__(self, inputs: Inputs, progress: ProgressCallback | None, world_size: int):
        self._inputs, self._progress, self._world_size = inputs, progress, world_size
        self.opened: Opened | None = None

    def __call__(self) -> RangePlan | None:
        self.opened = open_key(self._inputs, self._progress, self._world_size)
        if self._world_size > 1 or self.opened.uses_ranges:
            return plan_key_ranges(self.opened, self._world_size)
        return None  # one process, the key's own writer


# ---------------------------------------------------------------------- the two ways to write the rows
class Rows(Protocol):
    """This rank's rows of the key: the writers to fill, and what completes the key."""

    report: AugmentReport  # this rank's (rank 0's covers the whole run once committed)
    batch_size: int

    def writers(self) -> Iterable[KeyWriter | RangeWriter]: ...

    def on_batch(self, writer: KeyWriter | RangeWriter) -> BatchCallback | None: ...

    def commit(self, target: KeyTarget, compute_seconds: float) -> AugmentReport: ...


def plan_rows(inputs: Inputs, progress: ProgressCallback | None, dist: DistContext) -> Rows:
    """3. Rank 0 opens the output and creates or resumes the key, then plans the rows still missing:
    the key's own writer (one process), or one share of row ranges per rank, sent to every rank."""
    rank0 = _OpenOnRankZero(inputs, progress, dist.world_size)
    plan = run_on_main(dist, rank0)
    if plan is None:
        assert rank0.opened is not None
        return KeyRows(rank0.opened, progress)
    return RangeRows(inputs, plan, rank0.opened, dist, progress)


class KeyRows:
    """One process writes the rows still missing through the key's own writer."""

    def __init__(self, opened: Opened, progress: ProgressCallback | None):
        self._opened, self._progress = opened, progress
        self.report, self.batch_size = opened.report, opened.batch_size

    def writers(self) -> list[KeyWriter]:
        return [] if self._opened.writer is None else [self._opened.writer]

    def on_batch(self, writer: KeyWriter | RangeWriter) -> BatchCallback:
        assert self._opened.rb is not None
        return _BatchProgress(self._progress, self._opened.rb.n_steps)

    def commit(self, target: KeyTarget, compute_seconds: float) -> AugmentReport:
        """6. Every row is written: finish the key and close the output."""
        rb, report, writer = self._opened.rb, self.report, self._opened.writer
        if writer is not None:
            assert rb is not None
            n_rows = rb.n_steps
            report.frames_per_s = report.rows_computed / compute_seconds if compute_seconds > 0 else 0.0
            if self._progress:
                self._progress(AugmentProgress("infer", n_rows, n_rows, writer.rows_done))
            target.finish(rb, writer)
        report.key_attrs = target.close(rb, report.key)
        return report


class _BatchProgress:
    """The pipeline's ``on_batch`` of a single-rank run: ``infer`` progress events over the whole key."""

    def __init__(self, progress: ProgressCallback | None, n_rows: int):
        self._progress, self._n_rows = progress, n_rows

    def __call__(self, row_end: int, committed: int) -> None:
        if self._progress:
            self._progress(AugmentProgress("infer", row_end, self._n_rows, committed))


class RangeRows:
    """Every rank writes its share of the plan's row ranges; rank 0 then waits for all of them and
    completes the key (``opened``: rank 0's key, None on the other ranks)."""

    def __init__(
        self,
        inputs: Inputs,
        plan: RangePlan,
        opened: Opened | None,
        dist: DistContext,
        progress: ProgressCallback | None,
    ):
        self._plan, self._opened, self._dist, self._progress = plan, opened, dist, progress
        self.report = opened.report if opened is not None else _rank_report(inputs, plan, dist)
        self.batch_size = plan.batch_size
        on_rows = None if progress is None else _InferProgress(progress)
        self._tracker = RangeProgress(plan, on_rows) if dist.is_main else None
        self._compute_started = time.perf_counter()

    def writers(self) -> Iterator[RangeWriter]:
        """A writer for each range of this rank's share in turn (none when the key is complete)."""
        if self._plan.already_complete:
            return
        self._compute_started = time.perf_counter()
        array = open_key_array(Path(self._plan.output_store), self._plan.key)
        self.report.chunk_rows = int(array.chunks[0])
        yield from share_writers(array, self._plan, self._dist.rank)

    def on_batch(self, writer: KeyWriter | RangeWriter) -> BatchCallback | None:
        """Rank 0's own rows count as soon as they are written; the other ranks report nothing."""
        if self._tracker is None:
            return None
        assert isinstance(writer, RangeWriter)
        return partial(_follow_writer, self._tracker, writer)

    def commit(self, target: KeyTarget, compute_seconds: float) -> AugmentReport:
        """6. Rank 0 waits until every rank has written its ranges, marks the key complete, finishes
        it and closes the output; the report then covers every rank."""
        plan, opened, report = self._plan, self._opened, self.report
        if not plan.already_complete:
            report.frames_per_s = report.rows_computed / compute_seconds if compute_seconds > 0 else 0.0
            if opened is not None and opened.writer is not None:
                assert opened.rb is not None and self._tracker is not None
                markers = wait_for_ranges(plan, self._tracker, timeout_seconds())
                finish_ranges(opened.writer, plan)
                target.finish(opened.rb, opened.writer)
                _report_ranks(report, markers, time.perf_counter() - self._compute_started)
                if self._progress:
                    self._progress(AugmentProgress("infer", plan.n_rows, plan.n_rows, plan.n_rows))
        report.key_attrs = target.close(opened.rb, plan.key) if opened is not None else {}
        return report


def _rank_report(inputs: Inputs, plan: RangePlan, dist: DistContext) -> AugmentReport:
    """The report of a rank other than 0: it reads the frames from the source, writes through the array."""
    config = inputs.config
    return AugmentReport(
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


class _InferProgress:
    """The whole run's rows, as the ``infer`` progress events of rank 0."""

    def __init__(self, progress: ProgressCallback):
        self._progress = progress

    def __call__(self, done: int, total: int) -> None:
        self._progress(AugmentProgress("infer", done, total, done))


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


__all__ = [
    "OUTPUT_CHUNK_BYTES",
    "KeyRows",
    "Opened",
    "RangeRows",
    "Rows",
    "check_multi_writer",
    "open_key",
    "output_chunk_rows",
    "plan_key_ranges",
    "plan_rows",
    "rank_config",
]
