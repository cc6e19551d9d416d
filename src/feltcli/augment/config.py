"""What one ``felt augment`` run is asked to do (:class:`AugmentConfig`), what it reports as it goes
(:class:`AugmentProgress`) and at the end (:class:`AugmentReport`), and the attribute names it records."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal

from feltcli.base.defaults import AUGMENT_MODES as MODES
from feltcli.base.defaults import DEFAULT_RGB_KEY, DEFAULT_TACTILE_KEY, LATENT_POOLS
from feltcli.base.errors import ConfigError
from feltcli.model.inference import check_precision

Mode = Literal["tactile", "latent"]
LatentPool = Literal["none", "mean"]
DEFAULT_LATENT_KEY = "camera0_tactile_latent"
AUGMENT_ATTR = "feltcli_augment"
COPY_ATTR = "feltcli_augment_copy"


@dataclass(frozen=True)
class AugmentConfig:
    """Settings of one ``felt augment`` run (recorded in the new key's attributes)."""

    mode: Mode = "tactile"
    key: str | None = None  # default: camera0_tactile / camera0_tactile_latent
    rgb_key: str = DEFAULT_RGB_KEY
    latent_pool: LatentPool = "none"
    batch_size: int | None = None  # None: 32, or on --resume the batch size the key was started with
    device: str = "auto"  # a GPU when torch sees one, else the CPU (as felt train)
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
    threads: int | None = None  # torch CPU threads of this process; None: torch's choice
    force: bool = False  # use a checkpoint whose run recorded it is no better than all zeros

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
    warnings: list[str] = field(default_factory=list)  # what the checkpoint's felt train run recorded

    def to_dict(self) -> dict[str, Any]:
        values = asdict(self)
        values["row_shape"] = list(self.row_shape)
        return values


ProgressCallback = Callable[[AugmentProgress], None]
