"""The single-rank engine of ``felt augment``: check and load everything before anything is written,
open the output and create or resume the key, then run the pipeline over the rows still missing.

A multi-process run (:mod:`feltcli.augment.ranks`) uses the same checks and the same key, then
writes it in row ranges.
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from feltcli.augment.checkpoint_choice import key_settings, resolve_checkpoint
from feltcli.augment.config import (
    AUGMENT_ATTR,
    AugmentConfig,
    AugmentProgress,
    AugmentReport,
    ProgressCallback,
)
from feltcli.augment.formats import open_format
from feltcli.augment.key_checks import check_recorded, check_resumable, check_target_key
from feltcli.augment.pipeline import run_pipeline
from feltcli.augment.protocols import FrameSource, KeyTarget
from feltcli.base.defaults import AUGMENT_BATCH_SIZE as DEFAULT_BATCH_SIZE
from feltcli.base.errors import CheckpointError, InputError
from feltcli.model.inference import TactileGenerator
from feltcli.store.key_ranges import ranges_folder, read_markers
from feltcli.store.replay_buffer import KeyWriter, ReplayBuffer

OUTPUT_CHUNK_BYTES = 2 << 20
"""Chunks of the written key hold at most ~2 MiB (a power-of-two number of rows): 512 tactile rows,
4 paper-preset latent rows (384 KiB each). Progress is committed once per written chunk."""


def output_chunk_rows(row_shape: tuple[int, ...], dtype: np.dtype) -> int:
    """The largest power-of-two number of rows whose chunk fits in :data:`OUTPUT_CHUNK_BYTES`."""
    row_bytes = int(np.prod(row_shape, dtype=np.int64)) * np.dtype(dtype).itemsize
    rows = max(1, OUTPUT_CHUNK_BYTES // max(1, row_bytes))
    return 1 << (rows.bit_length() - 1)


def stored_dtype(config: AugmentConfig) -> np.dtype:
    """fp32 tactile images; float16 latent maps (the issue's storage format); fp32 pooled vectors (tiny)."""
    if config.output_kind == "latent":
        return np.dtype(np.float16)
    return np.dtype(np.float32)


@dataclass
class Inputs:
    """What every rank checks and loads before anything is written."""

    source: FrameSource
    target: KeyTarget
    config: AugmentConfig  # with the generator's device and precision, and the format's key names
    generator: TactileGenerator
    settings: dict[str, Any]
    row_shape: tuple[int, ...]
    dtype: np.dtype


@dataclass
class Opened:
    """The output store open for writing, the key created or resumed (rank 0 only)."""

    rb: ReplayBuffer | None  # None: the output already holds the finished key
    report: AugmentReport
    batch_size: int
    writer: KeyWriter | None  # None: the key was already complete
    uses_ranges: bool  # written through row ranges with markers (a multi-process run, or resuming one)


def inspect_inputs(
    store: str | os.PathLike[str],
    config: AugmentConfig,
    checkpoint: str | os.PathLike[str] | None,
    runs_dir: str | os.PathLike[str] | None,
    generator: TactileGenerator | None,
) -> Inputs:
    config, source, target = open_format(Path(store), config)
    target.check(config)  # e.g. recorded data under the key: refused before any copy or model load
    if generator is None:
        generator = TactileGenerator.from_checkpoint(
            resolve_checkpoint(checkpoint, runs_dir=runs_dir),
            device=config.device,
            precision=config.precision,
            compile=config.compile,
            cuda_graphs=config.cuda_graphs,
        )
    config = replace(config, precision=generator.precision, device=str(generator.device))
    source.set_frame_size(generator.frame_size)  # camera frames are prepared at the trained size
    frame_hw = source.frame_hw
    mask = generator.validity_mask
    if mask is not None and frame_hw[0] == frame_hw[1] and tuple(mask.shape) != frame_hw:
        raise InputError(
            f"{config.rgb_key} frames are {frame_hw[1]}×{frame_hw[0]} but the checkpoint's validity mask is "
            f"{mask.shape[1]}×{mask.shape[0]}",
            path=source.path,
            hint="augment stores synced at the size the generator was trained on",
        )
    settings = {**key_settings(config, generator), **source.settings()}
    shapes = generator.output_shapes()
    if config.output_kind not in shapes:
        raise CheckpointError(
            "this checkpoint's generator has no latent feature maps",
            path=generator.checkpoint_path,
            hint="use --mode tactile, or a checkpoint of the full model",
        )
    return Inputs(
        source, target, config, generator, settings, tuple(shapes[config.output_kind]), stored_dtype(config)
    )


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


class _BatchProgress:
    """The pipeline's ``on_batch`` of a single-rank run: ``infer`` progress events over the whole key."""

    def __init__(self, progress: ProgressCallback | None, n_rows: int):
        self._progress, self._n_rows = progress, n_rows

    def __call__(self, row_end: int, committed: int) -> None:
        if self._progress:
            self._progress(AugmentProgress("infer", row_end, self._n_rows, committed))


def augment_opened(
    inputs: Inputs, opened: Opened, progress: ProgressCallback | None, started: float
) -> AugmentReport:
    """One process writes the rows still missing of the key it opened, then finishes and closes it."""
    rb, report, writer = opened.rb, opened.report, opened.writer
    try:
        if writer is not None:
            assert rb is not None
            n_rows = rb.n_steps
            seconds = run_pipeline(
                inputs.source, inputs.config, inputs.generator, writer, opened.batch_size, inputs.dtype,
                report, _BatchProgress(progress, n_rows),
            )  # fmt: skip
            report.frames_per_s = report.rows_computed / seconds if seconds > 0 else 0.0
            if progress:
                progress(AugmentProgress("infer", n_rows, n_rows, writer.rows_done))
            inputs.target.finish(rb, writer)
        report.key_attrs = inputs.target.close(rb, report.key)
    finally:
        inputs.source.close()
    report.seconds = time.perf_counter() - started
    return report
