"""Offline augmentation: write generated tactile images or latent features into a replay buffer.

Paper §"Deploying the Tactile Generator" (offline augmentation): for every step of a vision-only
store, :math:`\\widetilde{I^{tac}_t} = G_\\phi(I^{vis}_t)` is written as a new key, turning vision-only
demonstrations into visuo-tactile ones; or the latent maps :math:`z_t` (latent-feature deployment).

Pipeline (memory bounded by a few batches, whatever the store size)::

    reader threads ──(≤ queue_blocks decoded RGB blocks)──► model (main thread) ──► writer thread
    source.read(block rows)                                   batch by batch,          KeyWriter.append
                                                              inference_mode+autocast  (whole chunks)

The pipeline knows no format. A format is a module with ``recognises(path)`` and ``open_format(path,
config)``, which returns a **frame source** (:class:`FrameSource`: rows of uint8 RGB frames) and a
**key target** (:class:`KeyTarget`: the :class:`ReplayBuffer` the new key is built in, and what
happens when it is complete). :mod:`feltcli.augment.zarr_target` (a replay buffer: frames from its RGB key,
the key added to it or to a copy) and :mod:`feltcli.augment.lerobot_target` (a LeRobot v3.0 dataset: frames
decoded from its videos by timestamp, the rows built in a replay buffer beside it, then written into
its parquet files and metadata) are the two; :data:`~feltcli.augment.formats.FORMATS` lists them,
first match wins.

This module is the entry point (:func:`augment_store`) and states the run's phases in order, each
a function or object of its own module, called once from there, the same for one process and for
torchrun ranks (one process is one rank):

1. **open the target** (:func:`~feltcli.augment.inputs.open_target`): the input's format, its frames
   and where the key goes, with their refusals;
2. **choose the checkpoint** (:func:`~feltcli.augment.inputs.choose_checkpoint`): the generator,
   checked against the frames. Every rank does 1 and 2 and the ranks agree before going on;
3. **plan the row ranges** (:func:`~feltcli.augment.rows.plan_rows`): rank 0 opens (or copies) the
   output and creates or resumes the key; this rank's rows are the key's own writer (one process) or
   its share of chunk-aligned row ranges (:mod:`feltcli.store.range_run`);
4. **stream blocks through the model** (:func:`~feltcli.augment.pipeline.stream_blocks`): reader
   threads decode the frames of one writer's rows, the model runs batch by batch;
5. **write and mark** (:func:`~feltcli.augment.pipeline.write_and_mark`): a writer thread writes whole
   chunks, each committed (the key's ``rows_done``, or the range's marker);
6. **commit** (:meth:`~feltcli.augment.rows.Rows.commit`): rank 0 waits for every rank's ranges,
   marks the key complete, finishes it (:class:`KeyTarget`) and closes the output.

Following the ``store`` argument from :mod:`feltcli.cli.augment`, the route reads top to bottom,
each phase going down and returning to this module only:

- cli/augment → augment/run (:func:`augment_store`) → augment/rows (``rank_config``: torchrun's
  refusals, the rank's device) → base/write_lock (the output's write lock, taken by rank 0 before
  any phase: another felt process writing it is refused);
- (1) augment/inputs → augment/formats → lerobot/input_kind, then the format's module
  (augment/lerobot_target, else augment/zarr_target → store/replay_buffer) → augment/key_checks;
- (2) augment/inputs → augment/checkpoint_choice → model/checkpoint (which checkpoint) →
  model/inference (load it) → augment/checkpoint_choice (what the key records); under torchrun
  base/distributed (``every_rank_agrees``) then compares every rank's outcome of 1 and 2;
- (3) augment/rows → base/distributed (``run_on_main``) → the target's ``open`` (a copy:
  store/replay_buffer) → augment/key_checks → store/replay_buffer (``add_key``) → for row ranges
  store/range_run → store/key_ranges (the markers); this rank's writers: store/key_ranges;
- (4) augment/pipeline → base/prefetch (reader threads, the source's ``read``) → model/inference,
  a generator that (5) pulls batch by batch;
- (5) augment/pipeline (the writer thread) → store/replay_buffer's ``KeyWriter`` or
  store/key_ranges' ``RangeWriter``; after each batch the progress callback of augment/rows;
- (6) augment/rows → store/range_run (rank 0 waits, marks the key complete) → the target's
  ``finish`` and ``close``.

The other parts: :mod:`~feltcli.augment.config` (settings, progress, report),
:mod:`~feltcli.augment.protocols` (the two interfaces a format implements). Their public names are
importable from here.

Crash safety comes from :meth:`ReplayBuffer.add_key`: the key is created with ``complete: false``
and ``rows_done`` is committed after every chunk-aligned block, so after Ctrl-C or kill -9 a
``--resume`` run continues at ``rows_done``. Batches always start at multiples of the batch size
(a resumed run recomputes from the batch that holds ``rows_done`` and drops the rows already
written), so a resumed key equals an uninterrupted one bit for bit on the same device/precision.
"""

from __future__ import annotations

import os
import time

from feltcli.augment.checkpoint_choice import (
    CHECKPOINT_ENV,
    DEFAULT_RUNS_DIR,
    file_sha256,
    model_summary,
    resolve_checkpoint,
)
from feltcli.augment.config import (
    AUGMENT_ATTR,
    COPY_ATTR,
    DEFAULT_LATENT_KEY,
    AugmentConfig,
    AugmentProgress,
    AugmentReport,
    LatentPool,
    Mode,
    ProgressCallback,
)
from feltcli.augment.formats import FORMATS, open_format
from feltcli.augment.inputs import choose_checkpoint, open_target
from feltcli.augment.key_checks import check_target_key, is_added_key
from feltcli.augment.pipeline import MIN_READ_ROWS, stream_blocks, write_and_mark
from feltcli.augment.protocols import FrameSource, KeyTarget
from feltcli.augment.rows import OUTPUT_CHUNK_BYTES, output_chunk_rows, plan_rows, rank_config
from feltcli.base.defaults import AUGMENT_BATCH_SIZE as DEFAULT_BATCH_SIZE
from feltcli.base.defaults import AUGMENT_MODES as MODES
from feltcli.base.defaults import DEFAULT_RGB_KEY, DEFAULT_TACTILE_KEY, LATENT_POOLS
from feltcli.base.distributed import SINGLE_PROCESS, DistContext, every_rank_agrees, named_by_rank
from feltcli.base.errors import ConfigError
from feltcli.base.outputs import check_json_report, check_no_overlap, json_report_lock, write_json_report
from feltcli.base.write_lock import write_lock
from feltcli.model.inference import PRECISIONS, TactileGenerator


def augment_store(
    store: str | os.PathLike[str],
    config: AugmentConfig = AugmentConfig(),
    *,
    checkpoint: str | os.PathLike[str] | None = None,
    runs_dir: str | os.PathLike[str] | None = None,
    generator: TactileGenerator | None = None,
    progress: ProgressCallback | None = None,
    dist: DistContext = SINGLE_PROCESS,
    json_report: str | os.PathLike[str] | None = None,
) -> AugmentReport:
    """Add a generated-tactile or latent key to ``store`` (or to a copy at ``config.output``).

    ``generator`` (an already loaded :class:`TactileGenerator`) replaces checkpoint loading, for
    Python users who keep one model for many stores (its device and precision are then used);
    otherwise the checkpoint is resolved with :func:`resolve_checkpoint`. Every refusal about the
    input, the key or the checkpoint happens before anything is written.

    ``dist`` (from :func:`feltcli.base.distributed.setup` under torchrun) makes this one rank of a
    multi-process run: rank 0 checks everything and creates the key, every rank writes its own
    chunk-aligned row ranges (:mod:`feltcli.store.key_ranges`), rank 0 marks the key complete. Every rank
    returns a report; rank 0's covers the whole run.

    ``json_report``: rank 0 writes the report there as JSON (``felt augment --json``); a path that
    exists is refused before any work unless it is a felt report and the run resumes or overwrites.
    """
    config.validate()
    _check_json_report(json_report, store, config, checkpoint)
    _set_threads(config.threads)
    started = time.perf_counter()
    config = rank_config(config, dist)  # torchrun: the refusals every rank makes alike, the rank's GPU
    # one writer per store and per --json file; rank 0 holds them
    with (
        write_lock(config.output or store, "felt augment", dist),
        json_report_lock(json_report, "felt augment", dist),
    ):
        with every_rank_agrees(dist):  # a refusal on any rank stops every rank, reported once
            target = open_target(store, config)  # 1.
            inputs = choose_checkpoint(target, checkpoint, runs_dir, generator)  # 2.
        rows = plan_rows(inputs, progress, dist)  # 3. rank 0 opens the key; this rank's rows
        compute_seconds = 0.0
        try:
            with named_by_rank(dist):  # a failure only this rank saw says which rank it was
                for writer in rows.writers():  # the key's own writer, or each range of this rank's share
                    batches = stream_blocks(inputs, writer, rows.batch_size, rows.report)  # 4.
                    compute_seconds += write_and_mark(
                        batches, writer, inputs.config.queue_blocks, rows.report, rows.on_batch(writer)
                    )  # 5.
            report = rows.commit(inputs.target, compute_seconds)  # 6.
            report.warnings = inputs.warnings
        finally:
            inputs.source.close()
        report.seconds = time.perf_counter() - started
        if json_report is not None and dist.is_main:
            write_json_report(json_report, report.to_dict(), command="augment")
    return report


def _check_json_report(
    path: str | os.PathLike[str] | None,
    store: str | os.PathLike[str],
    config: AugmentConfig,
    checkpoint: str | os.PathLike[str] | None,
) -> None:
    if path is not None:
        check_no_overlap(path, [store, config.output, checkpoint], what="--json path")
    check_json_report(path, allowed=config.resume or config.overwrite, flag="--resume or --overwrite")


def _set_threads(threads: int | None) -> None:
    """torch's CPU threads for this process (``--threads``); None leaves torch's choice."""
    if threads is None:
        return
    if threads < 1:
        raise ConfigError(f"--threads must be at least 1 (got {threads})")
    import torch

    torch.set_num_threads(threads)


__all__ = [
    "AUGMENT_ATTR",
    "CHECKPOINT_ENV",
    "COPY_ATTR",
    "DEFAULT_BATCH_SIZE",
    "DEFAULT_LATENT_KEY",
    "DEFAULT_RGB_KEY",
    "DEFAULT_RUNS_DIR",
    "DEFAULT_TACTILE_KEY",
    "FORMATS",
    "LATENT_POOLS",
    "MIN_READ_ROWS",
    "MODES",
    "OUTPUT_CHUNK_BYTES",
    "PRECISIONS",
    "AugmentConfig",
    "AugmentProgress",
    "AugmentReport",
    "FrameSource",
    "KeyTarget",
    "LatentPool",
    "Mode",
    "ProgressCallback",
    "augment_store",
    "check_target_key",
    "file_sha256",
    "is_added_key",
    "model_summary",
    "open_format",
    "output_chunk_rows",
    "resolve_checkpoint",
]
