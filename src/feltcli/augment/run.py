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

This module is the entry point (:func:`augment_store`); the parts are modules of their own:
:mod:`~feltcli.augment.config` (settings, progress, report), :mod:`~feltcli.augment.checkpoint_choice`
(which checkpoint, what the key records), :mod:`~feltcli.augment.formats` (the two interfaces and
the formats), :mod:`~feltcli.augment.key_checks` (new, resume, replace, refusals),
:mod:`~feltcli.augment.pipeline` (readers → model → writer), :mod:`~feltcli.augment.engine` (one
process) and :mod:`~feltcli.augment.ranks` (torchrun). Their public names are importable from here.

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
from feltcli.augment.engine import (
    OUTPUT_CHUNK_BYTES,
    augment_opened,
    inspect_inputs,
    open_key,
    output_chunk_rows,
)
from feltcli.augment.formats import FORMATS, open_format
from feltcli.augment.key_checks import check_target_key, is_added_key
from feltcli.augment.pipeline import MIN_READ_ROWS
from feltcli.augment.protocols import FrameSource, KeyTarget
from feltcli.augment.ranks import augment_across_ranks, augment_ranges, plan_key_ranges
from feltcli.base.defaults import AUGMENT_BATCH_SIZE as DEFAULT_BATCH_SIZE
from feltcli.base.defaults import AUGMENT_MODES as MODES
from feltcli.base.defaults import DEFAULT_RGB_KEY, DEFAULT_TACTILE_KEY, LATENT_POOLS
from feltcli.base.distributed import SINGLE_PROCESS, DistContext
from feltcli.base.errors import ConfigError
from feltcli.base.outputs import check_json_report, check_no_overlap, write_json_report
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
    if dist.is_distributed:
        report = augment_across_ranks(store, config, checkpoint, runs_dir, generator, progress, dist, started)
    else:
        report = _augment_one_process(store, config, checkpoint, runs_dir, generator, progress, dist, started)
    if json_report is not None and dist.is_main:
        write_json_report(json_report, report.to_dict(), command="augment")
    return report


def _augment_one_process(
    store: str | os.PathLike[str],
    config: AugmentConfig,
    checkpoint: str | os.PathLike[str] | None,
    runs_dir: str | os.PathLike[str] | None,
    generator: TactileGenerator | None,
    progress: ProgressCallback | None,
    dist: DistContext,
    started: float,
) -> AugmentReport:
    inputs = inspect_inputs(store, config, checkpoint, runs_dir, generator)
    opened = open_key(inputs, progress, 1)
    if opened.uses_ranges:  # a key left by a multi-process run: finish its ranges
        return augment_ranges(inputs, plan_key_ranges(opened, 1), opened, dist, progress, started)
    return augment_opened(inputs, opened, progress, started)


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
