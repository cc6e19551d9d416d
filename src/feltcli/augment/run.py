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
its parquet files and metadata) are the two; :data:`FORMATS` lists them, first match wins.

Crash safety comes from :meth:`ReplayBuffer.add_key`: the key is created with ``complete: false``
and ``rows_done`` is committed after every chunk-aligned block, so after Ctrl-C or kill -9 a
``--resume`` run continues at ``rows_done``. Batches always start at multiples of the batch size
(a resumed run recomputes from the batch that holds ``rows_done`` and drops the rows already
written), so a resumed key equals an uninterrupted one bit for bit on the same device/precision.
"""

from __future__ import annotations

import hashlib
import os
import queue
import threading
import time
from collections.abc import Callable, Generator
from dataclasses import asdict, dataclass, field, replace
from functools import partial
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np

from feltcli.base.defaults import AUGMENT_BATCH_SIZE as DEFAULT_BATCH_SIZE
from feltcli.base.defaults import AUGMENT_MODES as MODES
from feltcli.base.defaults import DEFAULT_RGB_KEY, DEFAULT_TACTILE_KEY, LATENT_POOLS
from feltcli.base.distributed import (
    SINGLE_PROCESS,
    DistContext,
    ReportedByRankZero,
    on_rank,
    rank_device,
    run_everywhere,
    run_on_main,
    timeout_seconds,
)
from feltcli.base.errors import CheckpointError, ConfigError, FeltError, InputError, StoreError
from feltcli.base.prefetch import Prefetch
from feltcli.model.inference import PRECISIONS, TactileGenerator, check_precision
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

Mode = Literal["tactile", "latent"]
LatentPool = Literal["none", "mean"]
DEFAULT_LATENT_KEY = "camera0_tactile_latent"
CHECKPOINT_ENV = "FELT_CHECKPOINT"
DEFAULT_RUNS_DIR = Path("runs")
AUGMENT_ATTR = "feltcli_augment"
COPY_ATTR = "feltcli_augment_copy"
OUTPUT_CHUNK_BYTES = 2 << 20
"""Chunks of the written key hold at most ~2 MiB (a power-of-two number of rows): 512 tactile rows,
4 paper-preset latent rows (384 KiB each). Progress is committed once per written chunk."""
MIN_READ_ROWS = 32
"""Frames per read call at least (whole batches): per-call overhead of a zarr read is ~ms, so tiny
batches are read several at a time; images are stored one frame per chunk, so any block is aligned."""


@dataclass(frozen=True)
class AugmentConfig:
    """Settings of one ``felt augment`` run (recorded in the new key's attributes)."""

    mode: Mode = "tactile"
    key: str | None = None  # default: camera0_tactile / camera0_tactile_latent
    rgb_key: str = DEFAULT_RGB_KEY
    latent_pool: LatentPool = "none"
    batch_size: int | None = None  # None: 32, or on --resume the batch size the key was started with
    device: str = "cpu"
    precision: str = "fp32"
    compile: bool = False
    cuda_graphs: bool = False
    resume: bool = False
    overwrite: bool = False
    output: Path | None = None  # write a copy of the store plus the new key here (required for .zarr.zip)
    chunk_rows: int | None = None  # rows per chunk of the new key; None: by size (OUTPUT_CHUNK_BYTES)
    read_workers: int = 2
    queue_blocks: int = 3  # decoded RGB blocks the readers keep ahead of the model
    crop: str = "center"  # camera frames (LeRobot videos): center (sync's), X0,Y0,SIDE, or none

    def validate(self) -> None:
        if self.mode not in MODES:
            raise ConfigError(f"unknown mode {self.mode!r}", hint="use --mode tactile or --mode latent")
        if self.latent_pool not in LATENT_POOLS:
            raise ConfigError(
                f"unknown latent pool {self.latent_pool!r}", hint="use --latent-pool none or mean"
            )
        if self.latent_pool != "none" and self.mode != "latent":
            raise ConfigError("--latent-pool only applies to --mode latent")
        check_precision(self.precision)
        if self.batch_size is not None and self.batch_size < 1:
            raise ConfigError(f"--batch-size must be at least 1 (got {self.batch_size})")
        if self.chunk_rows is not None and self.chunk_rows < 1:
            raise ConfigError(f"--chunk-rows must be at least 1 (got {self.chunk_rows})")
        if self.read_workers < 1 or self.queue_blocks < 1:
            raise ConfigError("read_workers and queue_blocks must be at least 1")
        if self.resume and self.overwrite:
            raise ConfigError("--resume and --overwrite exclude each other")
        if self.crop not in ("center", "centre", "none"):
            from feltcli.lerobot.format import parse_crop

            parse_crop(self.crop)

    @property
    def output_kind(self) -> str:
        """The :meth:`TactileGenerator.infer` output this run writes."""
        if self.mode == "tactile":
            return "pressure"
        return "latent_mean" if self.latent_pool == "mean" else "latent"

    @property
    def output_key(self) -> str:
        if self.key:
            return self.key
        return DEFAULT_TACTILE_KEY if self.mode == "tactile" else DEFAULT_LATENT_KEY


@dataclass(frozen=True)
class AugmentProgress:
    """Reported after each batch (``phase="infer"``) and after each copied episode (``phase="copy"``)."""

    phase: Literal["copy", "infer"]
    done: int  # rows (infer) or episodes (copy) handled so far, resumed rows included
    total: int
    committed: int  # rows durably written to the new key (infer)


@dataclass
class AugmentReport:
    """What a run did; ``to_dict()`` is the ``--json`` report."""

    store: str
    output_store: str
    key: str
    mode: str
    latent_pool: str
    row_shape: tuple[int, ...]
    dtype: str
    chunk_rows: int
    n_rows: int
    checkpoint: str | None
    checkpoint_sha256: str | None
    device: str
    precision: str
    batch_size: int
    copied_episodes: int = 0
    resumed_from_row: int = 0  # rows already written before this run
    rows_computed: int = 0  # rows run through the model in this run (a resumed run may redo part of a batch)
    already_complete: bool = False
    seconds: float = 0.0
    copy_seconds: float = 0.0
    frames_per_s: float = 0.0  # rows computed / inference-phase wall time, I/O included
    model_seconds: float = 0.0  # time inside the model call (preprocessing included)
    read_wait_seconds: float = 0.0  # the model waiting for decoded frames
    write_wait_seconds: float = 0.0  # the model waiting for the writer
    world_size: int = 1  # processes of the run (torchrun); the timings above are this rank's
    format: str = "zarr"  # the output's format: zarr (a replay buffer) or lerobot (a LeRobot dataset)
    rows_written: int = 0  # multi-process (rank 0): rows written by all ranks in this run
    ranks: list[dict[str, Any]] = field(default_factory=list)  # multi-process, rank 0: rows, time per rank
    key_attrs: dict[str, Any] = field(default_factory=dict)

    def to_dict(self) -> dict[str, Any]:
        values = asdict(self)
        values["row_shape"] = list(self.row_shape)
        return values


ProgressCallback = Callable[[AugmentProgress], None]


# ---------------------------------------------------------------------- checkpoint
def resolve_checkpoint(
    checkpoint: str | os.PathLike[str] | None,
    *,
    runs_dir: str | os.PathLike[str] | None = None,
    environ: dict[str, str] | None = None,
) -> Path:
    """The checkpoint to use: ``--checkpoint``, else ``$FELT_CHECKPOINT``, else ``<runs-dir>/latest/best.pt``.

    ``runs/latest`` is kept by ``felt train``, so ``felt augment STORE --mode latent`` works as the
    README writes it right after a training run.
    """
    env = os.environ if environ is None else environ
    if checkpoint is not None:
        path = Path(checkpoint)
        if not path.is_file():
            raise CheckpointError(
                "no such checkpoint file", path=path, hint="pass the best.pt of a felt train run"
            )
        return path
    if env.get(CHECKPOINT_ENV):
        path = Path(env[CHECKPOINT_ENV])
        if not path.is_file():
            raise CheckpointError(f"${CHECKPOINT_ENV} names a file that does not exist", path=path)
        return path
    runs = Path(runs_dir) if runs_dir is not None else DEFAULT_RUNS_DIR
    latest = runs / "latest"
    if latest.exists() or latest.is_symlink():
        from feltcli.model.checkpoint import latest_checkpoint

        return latest_checkpoint(runs)  # a symlink or a text file, as felt train keeps it
    raise CheckpointError(
        f"no checkpoint given and no latest run in {runs}/",
        hint=(
            "train one first (felt train DATA.zarr --out runs/NAME --preset tiny), "
            f"or pass --checkpoint PATH, or set ${CHECKPOINT_ENV}"
        ),
    )


def file_sha256(path: Path) -> str:
    with open(path, "rb") as f:
        return hashlib.file_digest(f, "sha256").hexdigest()


def model_summary(generator: TactileGenerator) -> dict[str, Any]:
    """The checkpoint's model settings worth recording next to the data they produced."""
    summary: dict[str, Any] = {"input_size": generator.input_size, "frame_size": generator.frame_size}
    model = generator.model
    encoder_config = getattr(getattr(model, "encoder", None), "config", None)
    if encoder_config is not None and hasattr(encoder_config, "to_dict"):
        summary["encoder"] = encoder_config.to_dict()
    generator_config = getattr(getattr(model, "generator", None), "config", None)
    if generator_config is not None and hasattr(generator_config, "to_dict"):
        summary["generator"] = generator_config.to_dict()
    for name in ("preset", "kind", "version", "step", "epoch"):
        value = generator.model_config.get(name)
        if isinstance(value, str | int | float | bool):
            summary[name] = value
    return summary


# ---------------------------------------------------------------------- formats
class FrameSource(Protocol):
    """Rows of uint8 RGB frames for the model, in row order of the key being written."""

    path: Path  # the input (messages, the report)
    max_readers: int  # reader threads that help (a video decoder reads forward: one)

    @property
    def n_rows(self) -> int: ...

    @property
    def frame_hw(self) -> tuple[int, int]: ...

    @property
    def synced(self) -> bool:  # frames go to the encoder's preprocessing as they are (no crop/resize)
        ...

    def settings(self) -> dict[str, Any]: ...  # recorded with the key (and checked on --resume)

    def set_frame_size(self, size: int) -> None: ...  # the generator's synced frame size

    def read(self, start: int, stop: int) -> np.ndarray: ...

    def close(self) -> None: ...


class KeyTarget(Protocol):
    """Where the new key goes: the replay buffer it is built in, and what its completion does."""

    path: Path  # where the result is (the report)
    format: str  # its name in the report ("zarr", "lerobot")

    def check(self, config: AugmentConfig) -> None: ...  # refusals before anything is written

    def open(
        self, config: AugmentConfig, progress: ProgressCallback | None
    ) -> tuple[ReplayBuffer | None, int]:
        """The replay buffer holding the key (and the episodes copied into it), or None when the
        output already holds the finished key (its settings: :meth:`recorded`)."""
        ...

    def recorded(self) -> dict[str, Any]: ...

    def finish(self, rb: ReplayBuffer, writer: KeyWriter) -> None: ...  # every row is written

    def close(self, rb: ReplayBuffer | None, key: str) -> dict[str, Any]: ...  # → the key's attributes


FORMATS: tuple[str, ...] = ("feltcli.augment.lerobot_target", "feltcli.augment.zarr_target")
"""Modules with ``recognises(path)`` and ``open_format(path, config)``, tried in order."""


def open_format(path: Path, config: AugmentConfig) -> tuple[AugmentConfig, FrameSource, KeyTarget]:
    """The frame source and key target of ``path``, and the config with the format's key names."""
    import importlib

    for name in FORMATS:
        module = importlib.import_module(name)
        if module.recognises(path):
            return module.open_format(path, config)
    raise InputError("is neither a replay buffer nor a LeRobot dataset", path=path)  # pragma: no cover


# ---------------------------------------------------------------------- key checks
def is_added_key(rb: ReplayBuffer, key: str) -> bool:
    """Kept for scripts of feltcli 0.1: :meth:`ReplayBuffer.is_added_key`."""
    return rb.is_added_key(key)


def check_target_key(
    rb: ReplayBuffer, config: AugmentConfig
) -> Literal["new", "resume", "complete", "replace"]:
    """What to do with the output key; refusals name the key and the flag that changes the decision."""
    key = config.output_key
    if key == config.rgb_key:
        raise ConfigError(f"--key {key!r} is the RGB key; choose another name")
    if key not in rb:
        return "new"
    recorded = not rb.is_added_key(key)
    state = rb.key_state(key)
    if recorded:
        raise StoreError(
            f"already has recorded data under {key!r}; felt augment never modifies existing keys",
            path=rb.path,
            hint=f"write next to it with --key {key}_generated",
        )
    if config.overwrite:
        return "replace"
    if config.resume:
        return "complete" if state.complete else "resume"
    if state.complete:
        raise StoreError(
            f"key {key!r} already exists (written by an earlier felt augment)",
            path=rb.path,
            hint="pass --overwrite to replace it, or --key NAME to write another",
        )
    raise StoreError(
        f"key {key!r} is partly written ({state.rows_done}/{rb.n_steps} rows)",
        path=rb.path,
        hint="pass --resume to continue it or --overwrite to start again",
    )


def _check_resumable(rb: ReplayBuffer, key: str, settings: dict[str, Any]) -> dict[str, Any]:
    """A key is continued only with the checkpoint and settings it was started with."""
    staged = rb.staged_key_attrs(key)  # a key being written, else the finished one
    recorded = (rb.key_attrs(key) if staged is None else staged).get(AUGMENT_ATTR)
    return _check_recorded(recorded, key, settings, rb.path)


def _check_recorded(recorded: Any, key: str, settings: dict[str, Any], path: Path) -> dict[str, Any]:
    if not isinstance(recorded, dict):
        raise StoreError(f"key {key!r} was not written by felt augment; cannot resume it", path=path)
    for name in ("checkpoint_sha256", "mode", "latent_pool", "precision", "rgb_key", "crop"):
        if recorded.get(name) != settings.get(name):
            raise StoreError(
                f"key {key!r} was started with {name}={recorded.get(name)!r}, "
                f"this run has {settings.get(name)!r}",
                path=path,
                hint="resume with the original settings, or pass --overwrite to start again",
            )
    return recorded


def output_chunk_rows(row_shape: tuple[int, ...], dtype: np.dtype) -> int:
    """The largest power-of-two number of rows whose chunk fits in :data:`OUTPUT_CHUNK_BYTES`."""
    row_bytes = int(np.prod(row_shape, dtype=np.int64)) * np.dtype(dtype).itemsize
    rows = max(1, OUTPUT_CHUNK_BYTES // max(1, row_bytes))
    return 1 << (rows.bit_length() - 1)


# ---------------------------------------------------------------------- pipeline stages
class _BlockReader:
    """Decodes RGB blocks ahead of the model in worker threads; yields them in row order.

    At most ``depth`` blocks are in flight or waiting, so memory is bounded by a few blocks.
    """

    def __init__(self, source: FrameSource, ranges: list[tuple[int, int]], workers: int, depth: int):
        self._source, self._ranges = source, ranges
        self._workers, self._depth = workers, depth
        self.wait_seconds = 0.0

    def __iter__(self) -> Generator[tuple[int, np.ndarray], None, None]:
        blocks = Prefetch(
            lambda r: (r[0], self._source.read(*r)),
            self._ranges,
            workers=self._workers,
            depth=self._depth,
            name="felt-augment-read",
        )
        try:
            yield from blocks
        finally:
            self.wait_seconds += blocks.wait_seconds


class _ChunkWriter:
    """Writes model outputs in row order, in whole chunks, on its own thread.

    Rows before the key's ``rows_done`` (recomputed when a resumed run starts mid-batch) are
    dropped; rows are held back until a whole chunk (or the key's last rows) is ready. ``writer``
    is the key's :class:`KeyWriter`, or the :class:`~feltcli.store.key_ranges.RangeWriter` of one row range
    of a multi-process run (rows past its end belong to another range and are dropped too).
    """

    _STOP = object()

    def __init__(self, writer: KeyWriter | RangeWriter, depth: int):
        self._writer = writer
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=depth)
        self._error: BaseException | None = None
        self.wait_seconds = 0.0
        self._thread = threading.Thread(target=self._run, name="felt-augment-write", daemon=True)
        self._thread.start()

    @property
    def rows_committed(self) -> int:
        return self._writer.rows_done

    def submit(self, first_row: int, rows: np.ndarray) -> None:
        self._raise_if_failed()
        started = time.perf_counter()
        while True:
            try:
                self._queue.put((first_row, rows), timeout=0.1)
                break
            except queue.Full:
                self._raise_if_failed()
        self.wait_seconds += time.perf_counter() - started

    def close(self) -> None:
        """Write everything submitted (whole chunks; the tail only at the key's end) and stop."""
        self._queue.put(self._STOP)
        self._thread.join()
        self._raise_if_failed()

    def _raise_if_failed(self) -> None:
        if self._error is not None:
            raise self._error

    def _run(self) -> None:
        writer = self._writer
        parts: list[np.ndarray] = []
        held = 0
        try:
            while True:
                item = self._queue.get()
                if item is self._STOP:
                    return
                if self._error is not None:
                    continue
                first_row, rows = item
                start = writer.rows_done + held
                if first_row + len(rows) <= start or first_row >= writer.n_rows:
                    continue
                if first_row != start:
                    if first_row > start:
                        raise RuntimeError(f"augment writer got rows from {first_row}, expected {start}")
                    rows = rows[start - first_row :]
                rows = rows[: writer.n_rows - start]  # a batch past a range's end: those rows are another's
                parts.append(rows)
                held += len(rows)
                at_end = writer.rows_done + held == writer.n_rows
                ready = held if at_end else held - held % writer.chunk_rows
                if ready:
                    block = np.concatenate(parts) if len(parts) > 1 else parts[0]
                    writer.append(block[:ready])
                    rest = block[ready:]
                    parts, held = ([rest] if len(rest) else []), len(rest)
        except BaseException as exc:  # handed to the main thread
            self._error = exc
            while True:  # keep draining so a blocked submit() wakes up and sees the error
                if self._queue.get() is self._STOP:
                    return


def _read_blocks(start_row: int, stop_row: int, batch_size: int, n_steps: int) -> list[tuple[int, int]]:
    """Read blocks of whole batches (≥ MIN_READ_ROWS rows) covering ``[start_row, stop_row)``.

    Batches always start at multiples of ``batch_size`` from row 0, whatever row a resumed run or a
    rank's range starts or stops at (the batch holding ``stop_row`` is read whole, up to ``n_steps``),
    so every frame goes through the model in the same batch as in one uninterrupted run.
    """
    first = (start_row // batch_size) * batch_size
    end = min(-(-stop_row // batch_size) * batch_size, n_steps)
    block = batch_size * max(1, -(-MIN_READ_ROWS // batch_size))
    return [(lo, min(lo + block, end)) for lo in range(first, end, block)]


def _stored_dtype(config: AugmentConfig) -> np.dtype:
    """fp32 tactile images; float16 latent maps (the issue's storage format); fp32 pooled vectors (tiny)."""
    if config.output_kind == "latent":
        return np.dtype(np.float16)
    return np.dtype(np.float32)


# ---------------------------------------------------------------------- the command
def augment_store(
    store: str | os.PathLike[str],
    config: AugmentConfig = AugmentConfig(),
    *,
    checkpoint: str | os.PathLike[str] | None = None,
    runs_dir: str | os.PathLike[str] | None = None,
    generator: TactileGenerator | None = None,
    progress: ProgressCallback | None = None,
    dist: DistContext = SINGLE_PROCESS,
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
    """
    config.validate()
    started = time.perf_counter()
    if dist.is_distributed:
        _check_multi_writer(config, dist)
        config = replace(config, device=rank_device(config.device, dist))
        inputs = run_everywhere(dist, lambda: _inspect(store, config, checkpoint, runs_dir, generator))
        rank0: dict[str, _Opened] = {}

        def open_on_rank0() -> RangePlan:
            opened = _open_key(inputs, progress, dist.world_size)
            rank0["opened"] = opened
            return _plan_ranges(opened, dist.world_size)

        plan = run_on_main(dist, open_on_rank0)
        return _augment_ranges(inputs, plan, rank0.get("opened"), dist, progress, started)

    inputs = _inspect(store, config, checkpoint, runs_dir, generator)
    opened = _open_key(inputs, progress, 1)
    if opened.uses_ranges:  # a key left by a multi-process run: finish its ranges
        return _augment_ranges(inputs, _plan_ranges(opened, 1), opened, dist, progress, started)
    rb, report, writer = opened.rb, opened.report, opened.writer
    try:
        if writer is not None:
            assert rb is not None
            n_rows = rb.n_steps

            def on_batch(row_end: int, committed: int) -> None:
                if progress:
                    progress(AugmentProgress("infer", row_end, n_rows, committed))

            seconds = _run_pipeline(
                inputs.source, inputs.config, inputs.generator, writer, opened.batch_size, inputs.dtype,
                report, on_batch,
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


@dataclass
class _Inputs:
    """What every rank checks and loads before anything is written."""

    source: FrameSource
    target: KeyTarget
    config: AugmentConfig  # with the generator's device and precision, and the format's key names
    generator: TactileGenerator
    settings: dict[str, Any]
    row_shape: tuple[int, ...]
    dtype: np.dtype


@dataclass
class _Opened:
    """The output store open for writing, the key created or resumed (rank 0 only)."""

    rb: ReplayBuffer | None  # None: the output already holds the finished key
    report: AugmentReport
    batch_size: int
    writer: KeyWriter | None  # None: the key was already complete
    uses_ranges: bool  # written through row ranges with markers (a multi-process run, or resuming one)


def _inspect(
    store: str | os.PathLike[str],
    config: AugmentConfig,
    checkpoint: str | os.PathLike[str] | None,
    runs_dir: str | os.PathLike[str] | None,
    generator: TactileGenerator | None,
) -> _Inputs:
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
    settings = {**_key_settings(config, generator), **source.settings()}
    shapes = generator.output_shapes()
    if config.output_kind not in shapes:
        raise CheckpointError(
            "this checkpoint's generator has no latent feature maps",
            path=generator.checkpoint_path,
            hint="use --mode tactile, or a checkpoint of the full model",
        )
    return _Inputs(
        source, target, config, generator, settings, tuple(shapes[config.output_kind]), _stored_dtype(config)
    )


def _open_key(inputs: _Inputs, progress: ProgressCallback | None, world_size: int) -> _Opened:
    """Open (or copy) the output store and create or resume the key, recording this run."""
    source, target, config, settings = inputs.source, inputs.target, inputs.config, inputs.settings
    row_shape, dtype = inputs.row_shape, inputs.dtype
    copy_started = time.perf_counter()
    rb, copied = target.open(config, progress)
    copy_seconds = time.perf_counter() - copy_started
    key = config.output_key
    if rb is None:
        decision = "complete"
        recorded = _check_recorded(target.recorded(), key, settings, target.path)
    else:
        decision = check_target_key(rb, config)
        recorded = _check_resumable(rb, key, settings) if decision in ("resume", "complete") else {}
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
        return _Opened(rb, report, batch_size, None, uses_ranges=False)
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
    return _Opened(rb, report, batch_size, writer, uses_ranges)


def _check_multi_writer(config: AugmentConfig, dist: DistContext) -> None:
    """Refusals of a multi-process run that every rank makes alike, before any rank does anything."""
    if config.output is not None and Path(config.output).name.endswith(".zip"):
        error = ConfigError(
            f"a .zarr.zip output cannot be written by {dist.world_size} processes "
            "(a zip has one writer: it is written once, when the run ends)",
            path=config.output,
            hint="write a .zarr folder (--output NEW.zarr) and zip it afterwards, or run one process",
        )
        raise error if dist.is_main else ReportedByRankZero(error.problem, path=error.path)


def _key_settings(config: AugmentConfig, generator: TactileGenerator) -> dict[str, Any]:
    """What the new key records about how it was made (and what a resumed run must match)."""
    from feltcli.base.version import __version__

    path = generator.checkpoint_path
    return {
        "checkpoint": None if path is None else str(Path(path).resolve()),
        "checkpoint_sha256": None if path is None else file_sha256(Path(path)),
        "mode": config.mode,
        "latent_pool": config.latent_pool if config.mode == "latent" else None,
        "output": config.output_kind,
        "precision": config.precision,
        "rgb_key": config.rgb_key,
        "feltcli_version": __version__,
        "model": model_summary(generator),
    }


def _run_pipeline(
    source: FrameSource,
    config: AugmentConfig,
    generator: TactileGenerator,
    writer: KeyWriter | RangeWriter,
    batch_size: int,
    dtype: np.dtype,
    report: AugmentReport,
    on_batch: Callable[[int, int], None] | None,
) -> float:
    """Reader threads → model (this thread) → writer thread, for rows ``writer.rows_done:writer.n_rows``.

    Adds the rows computed and the waits to the report; ``on_batch(row_end, rows_committed)`` is
    called after each batch. Returns the wall time.
    """
    blocks = _read_blocks(writer.rows_done, writer.n_rows, batch_size, source.n_rows)
    workers = min(config.read_workers, source.max_readers)
    reader = _BlockReader(source, blocks, workers, config.queue_blocks)
    chunk_writer = _ChunkWriter(writer, depth=2 * config.queue_blocks)
    kind = config.output_kind
    synced = source.synced
    started = time.perf_counter()
    blocks = iter(reader)
    try:
        for block_lo, block in blocks:
            for offset in range(0, len(block), batch_size):
                lo = block_lo + offset
                t0 = time.perf_counter()
                rows = generator.infer(block[offset : offset + batch_size], (kind,), synced=synced)[kind]
                report.model_seconds += time.perf_counter() - t0
                chunk_writer.submit(lo, rows.astype(dtype, copy=False))
                report.rows_computed += len(rows)
                if on_batch:
                    on_batch(lo + len(rows), chunk_writer.rows_committed)
    finally:
        blocks.close()  # cancels the reads not started, waits for those running
        # Finished results are still written on Ctrl-C: whole chunks, or the key's last rows.
        chunk_writer.close()
        report.read_wait_seconds += reader.wait_seconds
        report.write_wait_seconds += chunk_writer.wait_seconds
    return time.perf_counter() - started


# ---------------------------------------------------------------------- row ranges (multi-process)
def _plan_ranges(opened: _Opened, world_size: int) -> RangePlan:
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


def _augment_ranges(
    inputs: _Inputs,
    plan: RangePlan,
    opened: _Opened | None,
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
    inputs: _Inputs,
    plan: RangePlan,
    opened: _Opened | None,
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
            pipeline_seconds += _run_pipeline(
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


__all__ = [
    "DEFAULT_LATENT_KEY",
    "DEFAULT_RGB_KEY",
    "DEFAULT_TACTILE_KEY",
    "PRECISIONS",
    "AugmentConfig",
    "AugmentProgress",
    "AugmentReport",
    "augment_store",
    "output_chunk_rows",
    "resolve_checkpoint",
]
