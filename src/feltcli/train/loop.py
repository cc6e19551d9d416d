"""Training the FELT generator: the run folder and the resumable training loop.

What a run depends on (presets, :class:`RunConfig`) is :mod:`feltcli.train.config`; what validation
adds up and reports is :mod:`feltcli.train.validation`. The ``paper`` preset is the supplement's protocol:
validation every 2 epochs on the EMA model (torch ``AveragedModel``), the checkpoint with the lowest
validation tactile-image MAE kept as ``best.pt``.

A run reads at one level in :func:`_run`: split and model (:class:`_Training`), restore, feature
cache and input kind, epochs of steps (:meth:`_Training._step`, one path for one and for several
processes), validate and calibrate, save. The loop's position and what validation found are one
:class:`LoopState`.

A run folder holds ``config.json`` (the full resolved config, including the data split),
``metrics.csv`` (train rows every ``log_every_steps``, validation rows), ``last.pt`` (written after
every validation, every ``checkpoint_every_minutes``, on a stop and at the end), ``best.pt``,
``summary.json`` when training ends, and ``feature_cache/`` with ``--cache-features``.
``<runs>/latest`` points at the newest run (see :mod:`feltcli.model.checkpoint`).

Resume is exact: the batches are a pure function of ``(seed, epoch)`` (:class:`BatchPlan`), and
``last.pt`` carries the model, EMA, optimiser, scheduler, RNG state and the position inside the
epoch, so a run stopped at step N and resumed reaches step 2N with the weights an uninterrupted
run has (on the same device with deterministic kernels).

Several processes (``torchrun --nproc-per-node N -m feltcli train ...``, see ``docs/scaling.md``)
train one run with DistributedDataParallel: ``batch_size`` is the global batch, each rank reads its
contiguous slice of the batches one process would read, the loss is the global batch's
(:func:`global_batch_loss`), validation sums are all-reduced (:class:`ValidationSums`), and rank 0
alone writes the run folder, so the run equals a single-process one up to reduction order.
"""

from __future__ import annotations

import contextlib
import csv
import functools
import json
import math
import os
import signal
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

from feltcli.base.distributed import (
    SINGLE_PROCESS,
    DistContext,
    PeerFailed,
    ReportedByRankZero,
    all_reduce_sum,
    on_rank,
    rank_device,
    run_everywhere,
    run_on_main,
)
from feltcli.base.errors import ConfigError, FeltError
from feltcli.base.outputs import aside_path, check_no_overlap, remove_ours
from feltcli.frames.cleanup import load_validity_mask
from feltcli.model.checkpoint import read_checkpoint, save_checkpoint, update_latest
from feltcli.model.generator import ABLATIONS, FeltModel, build_model
from feltcli.model.losses import (
    LossConfig,
    LossTerms,
    contact_labels,
    dilate_panels,
    felt_loss,
    intensity_weights,
)
from feltcli.train.config import (
    CONFIG_SECTIONS,
    PRECISIONS,
    PRESETS,
    RUNTIME_FIELDS,
    RunConfig,
    TrainConfig,
    apply_overrides,
    autocast_context,
    load_config_file,
    preset_config,
    without_runtime,
)
from feltcli.train.data import (
    BatchPlan,
    DecodedFrames,
    FeatureCachePlan,
    FrameSet,
    TactileBatches,
    build_feature_cache,
    check_global_batch,
    decode_frames,
    decoded_frames_bytes,
    encode_feature_cache_rows,
    encoder_fingerprint,
    feature_cache_path,
    finish_feature_cache,
    make_loader,
    plan_feature_cache,
    split_by_episode,
)
from feltcli.train.validation import (
    LOSS_NAMES,
    READOUTS,
    ModelInput,
    ValidationSums,
    evaluate,
    readout_args,
    readout_name,
    validation_sums,
)

METRIC_COLUMNS = (
    "time_s",
    "epoch",
    "step",
    "phase",
    "lr",
    "frames_per_s",
    *LOSS_NAMES,
    "mae",
    "frame_accuracy",
    "zeros_mae",
    "zeros_frame_accuracy",
    "readout",
)
RUN_FILES = ("config.json", "metrics.csv", "last.pt", "best.pt", "summary.json", "feature_cache")


# ---------------------------------------------------------------------------------- events and results
@dataclass
class TrainEvent:
    """Progress reported to the caller's callback (the CLI draws bars and tables from these)."""

    # "start" | "note" | "cache" | "epoch" | "step" | "validation" | "checkpoint" | "stopped" | "done"
    kind: str
    epoch: int = 0  # 0-based epoch in progress
    epochs: int = 0
    step: int = 0  # optimiser steps done in total
    total_steps: int = 0
    batch: int = 0  # batches done in this epoch
    batches: int = 0  # batches in this epoch
    frames_per_s: float = 0.0
    lr: float = 0.0
    losses: dict[str, float] = field(default_factory=dict)
    metrics: dict[str, float] = field(default_factory=dict)
    message: str = ""


@dataclass
class TrainResult:
    run_dir: Path
    status: str  # "done" or "stopped"
    steps: int
    epochs_done: int
    best_checkpoint: Path | None
    last_checkpoint: Path
    best_val: dict[str, float]
    last_val: dict[str, float]
    config: dict[str, Any]


# ---------------------------------------------------------------------------------- small pieces
def resolve_device(name: str) -> torch.device:
    if name == "auto":
        return torch.device("cuda" if torch.cuda.is_available() else "cpu")
    try:
        device = torch.device(name)
    except (RuntimeError, TypeError):
        raise ConfigError(f"unknown device {name!r}", hint="use auto, cpu or cuda[:N]") from None
    if device.type == "cuda" and not torch.cuda.is_available():
        raise ConfigError("CUDA was asked for but torch sees no GPU", hint="use --device cpu")
    return device


def parameter_groups(model: nn.Module, weight_decay: float) -> list[dict[str, Any]]:
    """Weight decay on Linear/Conv weights only; norms, biases, queries, embeddings and gates get none."""
    decay: list[nn.Parameter] = []
    no_decay: list[nn.Parameter] = []
    for module in model.modules():
        for name, param in module.named_parameters(recurse=False):
            if not param.requires_grad:
                continue
            is_weight = isinstance(module, nn.Linear | nn.Conv2d) and name == "weight"
            (decay if is_weight else no_decay).append(param)
    return [
        {"params": decay, "weight_decay": weight_decay},
        {"params": no_decay, "weight_decay": 0.0},
    ]


def lr_factor(step: int, *, warmup_steps: int, total_steps: int, min_ratio: float) -> float:
    """Linear warm-up over ``warmup_steps`` then cosine decay to ``min_ratio`` at ``total_steps``."""
    if warmup_steps > 0 and step < warmup_steps:
        return (step + 1) / warmup_steps
    progress = min(1.0, (step - warmup_steps) / max(1, total_steps - warmup_steps))
    return min_ratio + (1 - min_ratio) * 0.5 * (1 + math.cos(math.pi * progress))


class _Mean:
    """Frame-weighted running means of named values."""

    def __init__(self) -> None:
        self.sums: dict[str, float] = {}
        self.count = 0

    def add(self, values: Mapping[str, float], n: int) -> None:
        for k, v in values.items():
            self.sums[k] = self.sums.get(k, 0.0) + float(v) * n
        self.count += n

    def means(self) -> dict[str, float]:
        return {k: v / max(1, self.count) for k, v in self.sums.items()}


# ---------------------------------------------------------------------------------- several ranks
class _TrainForward(nn.Module):
    """The training forward as one module call, for one process and, wrapped by :func:`_distributed`,
    for several: DDP synchronises the gradients of what runs through its ``forward``
    (``forward_tokens`` called on the bare model would not be)."""

    def __init__(self, model: FeltModel, inputs: ModelInput):
        super().__init__()
        self.model, self.inputs = model, inputs

    def forward(self, inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.inputs.forward(self.model, inputs)
        return out.contact_logits, out.intensity

    def unused_parameters(self, device: torch.device) -> list[str]:
        """Trainable parameters without a gradient path: found with one frame of zeros (eval mode, so no
        random draws), without touching any ``.grad``."""
        cfg = self.model.encoder.config
        shape = (
            (1, cfg.num_patches, cfg.embed_dim)
            if self.inputs.from_tokens
            else (1, 3, cfg.img_size, cfg.img_size)
        )
        named = [(name, p) for name, p in self.named_parameters() if p.requires_grad]
        was_training = self.model.training
        self.model.eval()
        try:
            logits, intensity = self(torch.zeros(shape, device=device))
            grads = torch.autograd.grad(
                (logits.sum() + intensity.sum()), [p for _, p in named], allow_unused=True
            )
        finally:
            self.model.train(was_training)
        return [name for (name, _), grad in zip(named, grads, strict=True) if grad is None]


def _distributed(forward: _TrainForward, device: torch.device) -> nn.Module:
    """``forward`` in DistributedDataParallel: the model is wrapped once, and stays ``forward.model``."""
    # DDP waits for a gradient of every trainable parameter; those the forward never uses
    # (DINOv2's mask_token) are left out of its reduction.
    forward._ddp_params_and_buffers_to_ignore = forward.unused_parameters(device)
    return torch.nn.parallel.DistributedDataParallel(
        forward,
        device_ids=[device.index] if device.type == "cuda" else None,
        gradient_as_bucket_view=True,  # gradients live in DDP's buckets: no copy, no layout warning
    )


def global_batch_loss(
    terms: LossTerms,
    target: torch.Tensor,
    loss_config: LossConfig,
    dist: DistContext,
    flags: Sequence[float] = (),
) -> tuple[torch.Tensor, dict[str, float], list[float]]:
    """This rank's loss to backpropagate, the global batch's loss terms, and ``flags`` summed over ranks.

    Focal, Dice, logit and shape terms are means over frames (or cells) of equal rank slices, so
    their mean over ranks is the global batch's value. The intensity and background terms are
    ratios of sums over the whole batch (weighted Huber / weight sum, background intensity /
    background cells); each rank's term is rescaled by its share ``R · d_r / D`` of the
    denominator, so that DDP's mean of the ranks' gradients is the gradient of the global loss.
    One all-reduce of a few numbers per step, before ``backward`` (so every rank agrees on a
    non-finite loss and on a stop request).
    """
    world = dist.world_size
    target = target.detach().float()
    labels = contact_labels(target, loss_config.contact_eps)
    weight_sum = intensity_weights(target, labels, loss_config).sum()
    background_cells = (1.0 - dilate_panels(labels)).sum()
    local = (
        torch.stack(
            [
                weight_sum,
                background_cells,
                terms.intensity.detach() * weight_sum,
                terms.bg.detach() * background_cells,
                terms.focal.detach(),
                terms.dice.detach(),
                terms.logit_reg.detach(),
                terms.contact.detach(),
                terms.shape.detach(),
            ]
        )
        .double()
        .cpu()
    )
    summed = all_reduce_sum(dist, torch.cat([local, torch.tensor(list(flags), dtype=torch.float64)]))
    w_all, bg_all, intensity_x_w, bg_x_cells, focal, dice, logit_reg, contact, shape = summed[:9].tolist()
    intensity = intensity_x_w / w_all
    bg = bg_x_cells / bg_all if bg_all > 0 else 0.0
    contact, shape = contact / world, shape / world
    total = contact + intensity + loss_config.bg_weight * bg + loss_config.shape_weight * shape
    logged = {
        "total": total,
        "contact": contact,
        "focal": focal / world,
        "dice": dice / world,
        "logit_reg": logit_reg / world,
        "intensity": intensity,
        "bg": bg,
        "shape": shape,
    }
    intensity_scale = float(weight_sum) * world / w_all
    bg_scale = float(background_cells) * world / bg_all if bg_all > 0 else 0.0
    loss = (
        terms.contact
        + terms.intensity * intensity_scale
        + loss_config.bg_weight * terms.bg * bg_scale
        + loss_config.shape_weight * terms.shape
    )
    return loss, logged, summed[9:].tolist()


@contextlib.contextmanager
def _peer_failures(dist: DistContext, step: Callable[[], int]) -> Any:
    """A collective that fails (another rank died or stopped answering) becomes one clear error."""
    try:
        yield
    except RuntimeError as exc:
        if not dist.is_distributed or not _is_collective_failure(exc):
            raise
        detail = str(exc).strip().splitlines()[0] if str(exc).strip() else type(exc).__name__
        raise PeerFailed(
            f"{dist.describe()}: lost contact with another rank after step {step()} ({detail})",
            hint="torchrun names the rank that failed; --resume continues from last.pt",
        ) from exc


_COLLECTIVE_FAILURES = ("gloo", "nccl", "connection reset", "connection closed", "timed out", "timeout")


def _is_collective_failure(exc: RuntimeError) -> bool:
    """Gloo reports a lost peer as a plain RuntimeError ("[...gloo/transport/tcp/pair.cc] Read error
    ... Connection reset by peer"); torch's own are DistError. Anything else is a bug."""
    text = str(exc).lower()
    return isinstance(exc, torch.distributed.DistError) or any(s in text for s in _COLLECTIVE_FAILURES)


class _StopRequest:
    """Turns the first Ctrl-C into "finish this step, save, stop"; a second one interrupts at once."""

    def __init__(self) -> None:
        self.requested = False
        self._previous: Any = None

    def __enter__(self) -> _StopRequest:
        if threading.current_thread() is threading.main_thread():
            self._previous = signal.signal(signal.SIGINT, self._handle)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        self.requested = True
        signal.signal(signal.SIGINT, self._previous or signal.default_int_handler)

    def __exit__(self, *exc: object) -> None:
        if self._previous is not None:
            signal.signal(signal.SIGINT, self._previous)


class MetricsLog:
    """``metrics.csv``: one row per train log interval and per validation."""

    def __init__(self, path: Path, *, truncate_after_step: int | None = None):
        self.path = path
        rows: list[dict[str, str]] = []
        if truncate_after_step is not None and path.exists():
            with path.open(newline="") as f:
                rows = [
                    r for r in csv.DictReader(f) if r.get("step") and int(r["step"]) <= truncate_after_step
                ]
        with path.open("w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=METRIC_COLUMNS)
            writer.writeheader()
            writer.writerows({k: r.get(k, "") for k in METRIC_COLUMNS} for r in rows)

    def write(self, row: Mapping[str, Any]) -> None:
        with self.path.open("a", newline="") as f:
            csv.DictWriter(f, fieldnames=METRIC_COLUMNS, extrasaction="ignore").writerow(
                {k: _fmt(row.get(k, "")) for k in METRIC_COLUMNS}
            )


def _fmt(value: Any) -> Any:
    return f"{value:.6g}" if isinstance(value, float) else value


# ---------------------------------------------------------------------------------- the run folder
def prepare_run_dir(out_dir: Path, *, resume: bool, overwrite: bool) -> None:
    if resume:
        if not (out_dir / "last.pt").is_file():
            raise ConfigError("nothing to resume: the run folder has no last.pt", path=out_dir)
        return
    if out_dir.exists() and not out_dir.is_dir():
        raise ConfigError("output exists and is not a folder", path=out_dir)
    if out_dir.is_dir() and any(out_dir.iterdir()):
        if not overwrite:
            raise ConfigError(
                "run folder already exists",
                path=out_dir,
                hint="pass --resume to continue it or --overwrite to replace it",
            )
        if not (out_dir / "config.json").is_file():
            raise ConfigError(
                "refusing to overwrite a folder that is not a felt run (it has no config.json)", path=out_dir
            )
        # The old run's files go aside, and are deleted only when the new run is done: an
        # interrupted --overwrite leaves them there (and --resume continues the new run).
        replaced = aside_path(out_dir)
        remove_ours(replaced, _replaced_run_files)
        replaced.mkdir()
        for name in RUN_FILES:
            if (out_dir / name).exists():
                os.rename(out_dir / name, replaced / name)
    out_dir.mkdir(parents=True, exist_ok=True)


def _replaced_run_files(folder: Path) -> bool:
    return folder.is_dir() and {c.name for c in folder.iterdir()} <= set(RUN_FILES)


def finish_run_dir(out_dir: Path) -> None:
    """The run is done: delete the files of the run it replaced (see :func:`prepare_run_dir`)."""
    remove_ours(aside_path(out_dir), _replaced_run_files)


def _same_paths(a: Sequence[str], b: Sequence[str]) -> bool:
    return [str(Path(p).resolve()) for p in a] == [str(Path(p).resolve()) for p in b]


# ---------------------------------------------------------------------------------- training
def train(
    config: RunConfig | None,
    data: Sequence[str | os.PathLike[str]],
    out_dir: str | os.PathLike[str],
    *,
    val_data: Sequence[str | os.PathLike[str]] = (),
    encoder_weights: str | os.PathLike[str] | None = None,
    resume: bool = False,
    overwrite: bool = False,
    on_event: Callable[[TrainEvent], None] | None = None,
    dist: DistContext = SINGLE_PROCESS,
) -> TrainResult:
    """Train (or resume) a generator run in ``out_dir`` on the replay buffers ``data``.

    With ``resume`` the run's own config is used and training continues from ``last.pt``;
    ``config`` may then be None or must equal it except for :data:`RUNTIME_FIELDS` (stopping point,
    workers, device), which it sets. Progress goes to ``on_event``; nothing is printed.

    ``dist`` (from :func:`feltcli.base.distributed.setup` under torchrun) makes this one rank of a
    DistributedDataParallel run: every rank trains on its slice of each global batch
    (``batch_size`` frames in all, split evenly), validates its shard of the validation batches,
    and keeps identical weights, EMA and optimiser; rank 0 alone checks and writes the run folder.
    The result equals a single-process run's up to floating-point reduction order.
    """
    emit = on_event or (lambda event: None)
    out_dir = Path(out_dir)
    check_no_overlap(out_dir, [*data, *val_data, encoder_weights], what="run folder")
    data_paths = [str(Path(p).resolve()) for p in data]
    val_paths = [str(Path(p).resolve()) for p in val_data]

    held: dict[str, Any] = {}

    def resolve_on_main() -> RunConfig:
        resolved, held["state"] = _resolve_run(
            config,
            out_dir,
            data_paths,
            val_paths,
            resume=resume,
            overwrite=overwrite,
            world=dist.world_size,
        )
        return resolved

    config = run_on_main(dist, resolve_on_main)  # checks and run-folder changes: rank 0's alone
    state: dict[str, Any] | None = held.get("state")
    if resume and dist.is_distributed:  # the run folder is on a shared filesystem: every rank reads it
        state = run_everywhere(dist, lambda: state if dist.is_main else _read_state(out_dir, dist))
    tc = config.train

    device = resolve_device(tc.device)
    if dist.is_distributed:
        device = torch.device(rank_device(str(device), dist))
    deterministic_before = torch.are_deterministic_algorithms_enabled()
    if tc.deterministic:
        torch.use_deterministic_algorithms(True)
    try:
        return _run(config, data_paths, val_paths, out_dir, device, state, encoder_weights, emit, dist)
    finally:
        torch.use_deterministic_algorithms(deterministic_before)


def _read_state(out_dir: Path, dist: DistContext) -> dict[str, Any]:
    try:
        return read_checkpoint(out_dir / "last.pt")
    except FeltError as exc:
        raise on_rank(exc, dist) from exc


def _resolve_run(
    config: RunConfig | None,
    out_dir: Path,
    data_paths: list[str],
    val_paths: list[str],
    *,
    resume: bool,
    overwrite: bool,
    world: int,
) -> tuple[RunConfig, dict[str, Any] | None]:
    """The run's config (and ``last.pt`` when resuming), after checking and preparing the run folder."""
    if not resume and world > 1:
        check_global_batch(0, (config or preset_config("tiny")).train.batch_size, world)
    prepare_run_dir(out_dir, resume=resume, overwrite=overwrite)
    state: dict[str, Any] | None = None
    if resume:
        state = read_checkpoint(out_dir / "last.pt")
        saved = state["config"]
        saved_config = RunConfig.from_dict(saved)
        if config is not None and without_runtime(config) != without_runtime(saved_config):
            raise ConfigError(
                "--resume continues a run with its own settings; they differ from the ones given",
                path=out_dir / "config.json",
                hint="drop the preset/config/override options when resuming",
            )
        # Without new settings a resumed run goes on to the end of its schedule.
        runtime = {
            k: getattr(
                (config or replace(saved_config, train=replace(saved_config.train, max_steps=0))).train, k
            )
            for k in RUNTIME_FIELDS
        }
        config = replace(saved_config, train=replace(saved_config.train, **runtime))
        if not _same_paths(saved["data"]["train_stores"], data_paths) or not _same_paths(
            saved["data"]["val_stores"], val_paths
        ):
            raise ConfigError(
                "--resume needs the same data stores the run started with: "
                + ", ".join(saved["data"]["train_stores"])
                + (
                    f" (validation: {', '.join(saved['data']['val_stores'])})"
                    if saved["data"]["val_stores"]
                    else ""
                ),
                path=out_dir,
            )
    if config is None:
        config = preset_config("tiny")
    if resume and world > 1:
        check_global_batch(0, config.train.batch_size, world)
    return config, state


def _run(
    config: RunConfig,
    data_paths: list[str],
    val_paths: list[str],
    out_dir: Path,
    device: torch.device,
    state: dict[str, Any] | None,
    encoder_weights: str | os.PathLike[str] | None,
    emit: Callable[[TrainEvent], None],
    dist: DistContext = SINGLE_PROCESS,
) -> TrainResult:
    """Training in its phases: data and model, restore, (feature cache), epochs of steps, finish."""
    run = _Training(config, data_paths, val_paths, out_dir, device, emit, dist)
    run.build_model(encoder_weights if state is None else None, resumed=state is not None)
    if state is not None:
        run.restore(state)
    run.open_log(resumed=state is not None)
    run.prepare_inputs()
    return run.train_epochs(validate_first=state is None and config.train.val_at_start)


@dataclass
class LoopState:
    """Where the loop stands and what validation found: what ``last.pt`` holds besides module states
    (as Diffusion Policy's workspace collects what it checkpoints), under the keys it always had."""

    calibration: dict[str, Any]  # the readout the model uses: pressure_readout, contact_threshold
    step: int = 0  # optimiser steps done in total
    epoch: int = 0  # 0-based epoch in progress
    batch_in_epoch: int = 0  # batches of that epoch done
    best_mae: float = math.inf
    best_val: dict[str, float] = field(default_factory=dict)
    last_val: dict[str, float] = field(default_factory=dict)

    def state_dict(self) -> dict[str, Any]:
        return {
            "step": self.step,
            "epoch": self.epoch,
            "batch_in_epoch": self.batch_in_epoch,
            "best_val_mae": self.best_mae,
            "best_val": self.best_val,
            "last_val": self.last_val,
            "readout": self.calibration,
        }

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.calibration = dict(state.get("readout") or self.calibration)
        self.step, self.epoch = int(state["step"]), int(state["epoch"])
        self.batch_in_epoch = int(state["batch_in_epoch"])
        self.best_mae = float(state.get("best_val_mae", math.inf))
        self.best_val = dict(state.get("best_val", {}))
        self.last_val = dict(state.get("last_val", {}))


class _LocalLoss:
    """One process: the batch's own loss; a stop request is read once the step is done."""

    def __init__(self, loss_config: LossConfig):
        self.loss_config = loss_config

    def __call__(
        self, terms: LossTerms, target: torch.Tensor, stop: _StopRequest
    ) -> tuple[torch.Tensor, dict[str, float], int]:
        return terms.total, terms.as_floats(), target.shape[0]

    def stop_agreed(self, stop: _StopRequest) -> bool:
        return stop.requested


class _GlobalLoss(_LocalLoss):
    """Several ranks: the global batch's loss (:func:`global_batch_loss`), whose one all-reduce also
    makes the ranks agree on a stop request before ``backward``."""

    def __init__(self, loss_config: LossConfig, dist: DistContext):
        super().__init__(loss_config)
        self.dist, self._agreed = dist, False

    def __call__(
        self, terms: LossTerms, target: torch.Tensor, stop: _StopRequest
    ) -> tuple[torch.Tensor, dict[str, float], int]:
        loss, logged, flags = global_batch_loss(
            terms, target, self.loss_config, self.dist, [float(stop.requested)]
        )
        self._agreed = flags[0] > 0
        return loss, logged, target.shape[0] * self.dist.world_size

    def stop_agreed(self, stop: _StopRequest) -> bool:
        return self._agreed


class _Training:
    """One run (or one rank of it) from its data to its last checkpoint; see :func:`_run` for the order."""

    def __init__(
        self,
        config: RunConfig,
        data_paths: list[str],
        val_paths: list[str],
        out_dir: Path,
        device: torch.device,
        emit: Callable[[TrainEvent], None],
        dist: DistContext,
    ):
        self.config, self.tc, self.out_dir, self.device, self.emit, self.dist = (
            config, config.train, out_dir, device, emit, dist,
        )  # fmt: skip
        self.data_paths, self.val_paths = data_paths, val_paths
        self.train_frames, self.val_frames, self.mask, self.resolved = self._split()
        self.steps_per_epoch = BatchPlan.batches_per_epoch(
            len(self.train_frames), self.tc.batch_size, shuffle=True
        )
        self.total_steps = self.steps_per_epoch * self.tc.epochs
        self.loop = LoopState(
            {
                "pressure_readout": config.generator.pressure_readout,
                "contact_threshold": config.generator.contact_threshold,
            }
        )
        self.log: MetricsLog | None = None
        self.pin = device.type == "cuda"
        self.inputs = ModelInput()
        self.cache_paths: list[Path] | None = None
        self.loss = _GlobalLoss(config.loss, dist) if dist.is_distributed else _LocalLoss(config.loss)

    # ------------------------------------------------------------------ phases
    def _split(self) -> tuple[FrameSet, FrameSet, np.ndarray | None, dict[str, Any]]:
        """The episode split (refusals reported once), and ``config.json`` for a new run."""
        tc = self.tc

        def split() -> tuple[FrameSet, FrameSet, tuple[int, ...], np.ndarray | None]:
            frames = split_by_episode(
                self.data_paths,
                val_stores=self.val_paths,
                val_fraction=tc.val_fraction,
                seed=tc.seed,
                rgb_key=tc.rgb_key,
                tactile_key=tc.tactile_key,
            )
            if self.dist.is_distributed:
                check_global_batch(len(frames[0]), tc.batch_size, self.dist.world_size)
            mask = load_validity_mask(tc.validity_mask, frames[2][:2]) if tc.validity_mask else None
            return (*frames, mask)

        train_frames, val_frames, frame_shape, mask = run_everywhere(self.dist, split)
        resolved = self.config.to_dict()
        resolved["data"] = {
            "train_stores": self.data_paths,
            "val_stores": self.val_paths,
            "frame_size": int(frame_shape[0]),
            "frame_shape": list(frame_shape),
            "train_frames": len(train_frames),
            "val_frames": len(val_frames),
            "split": {"train": train_frames.describe(), "val": val_frames.describe()},
        }
        return train_frames, val_frames, mask, resolved

    def build_model(self, encoder_weights: str | os.PathLike[str] | None, *, resumed: bool) -> None:
        """The model, its EMA, the optimiser and the schedule (seeded: a new run's weights are a function
        of the seed). A resumed run's encoder comes from ``last.pt``, so it reads no weights file."""
        config, tc = self.config, self.tc
        if not resumed and self.dist.is_main:
            (self.out_dir / "config.json").write_text(json.dumps(self.resolved, indent=2) + "\n")
        torch.manual_seed(tc.seed)
        self.model = run_everywhere(  # a missing weights file is reported once
            self.dist,
            lambda: build_model(
                config.encoder,
                config.generator,
                freeze_encoder=tc.freeze_encoder,
                encoder_weights=encoder_weights,
                require_weights=not resumed and config.preset == "paper",
            ).to(self.device),
        )
        self.ema_target: nn.Module = self.model.generator if tc.freeze_encoder else self.model
        self.ema = AveragedModel(
            self.ema_target, multi_avg_fn=get_ema_multi_avg_fn(tc.ema_decay), use_buffers=True
        )
        eval_model = (
            FeltModel(self.model.encoder, self.ema.module, freeze_encoder=True)
            if tc.freeze_encoder
            else self.ema.module
        )
        assert isinstance(eval_model, FeltModel)
        self.eval_model = eval_model
        warmup_steps = round(tc.warmup_epochs * self.steps_per_epoch)
        self.optimizer = torch.optim.AdamW(parameter_groups(self.model, tc.weight_decay), lr=tc.lr)
        self.scheduler = torch.optim.lr_scheduler.LambdaLR(
            self.optimizer,
            lambda s: lr_factor(
                s, warmup_steps=warmup_steps, total_steps=self.total_steps, min_ratio=tc.min_lr_ratio
            ),
        )

    def restore(self, state: Mapping[str, Any]) -> None:
        """Modules, optimiser, schedule, RNG and loop state from ``last.pt``."""
        self.loop.load_state_dict(state)
        self.model.load_state_dict(state["model"])
        self.ema.load_state_dict(state["ema"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.scheduler.load_state_dict(state["scheduler"])
        torch.set_rng_state(state["rng"]["torch"])
        if self.device.type == "cuda" and state["rng"].get("cuda") is not None:
            torch.cuda.set_rng_state_all(state["rng"]["cuda"])

    def open_log(self, *, resumed: bool) -> None:
        """``metrics.csv`` (rank 0 alone writes the run folder), cut back to the restored step."""
        if self.dist.is_main:
            self.log = MetricsLog(
                self.out_dir / "metrics.csv", truncate_after_step=self.loop.step if resumed else None
            )

    def prepare_inputs(self) -> None:
        """The input kind (decided here, once), the training forward (wrapped in DDP once, under
        several ranks) and the datasets."""
        tc = self.tc
        if tc.cache_features:
            self.cache_paths = _build_caches(
                self.model,
                self.train_frames.stores,
                self.out_dir,
                tc,
                self.mask,
                self.device,
                self.emit,
                self.dist,
            )
        self.inputs = ModelInput(from_tokens=self.cache_paths is not None)
        forward = _TrainForward(self.model, self.inputs)
        self.forward: nn.Module = _distributed(forward, self.device) if self.dist.is_distributed else forward
        dataset_args: dict[str, Any] = {
            "img_size": self.config.encoder.img_size,
            "rgb_key": tc.rgb_key,
            "tactile_key": tc.tactile_key,
            "validity_mask": self.mask,
            "feature_caches": self.cache_paths,
        }
        decoded = self._decode_frames(dataset_args) if self.cache_paths is None else None
        self.loader_workers = tc.num_workers
        if decoded is not None and not self.config.augment.enabled:
            self.loader_workers = 0  # a batch is an index into memory: no worker process to feed
        train_decoded, val_decoded = decoded if decoded is not None else (None, None)
        self.train_set = TactileBatches(
            self.train_frames, augment=self.config.augment, decoded=train_decoded, **dataset_args
        )
        self.val_set = TactileBatches(self.val_frames, augment=None, decoded=val_decoded, **dataset_args)

    def _decode_frames(self, dataset_args: dict[str, Any]) -> tuple[DecodedFrames, DecodedFrames] | None:
        """Train and validation frames decoded once into memory, when ``frame_cache_gib`` allows."""
        tc, size = self.tc, self.config.encoder.img_size
        if tc.frame_cache_gib <= 0:
            return None
        n_frames = len(self.train_frames) + len(self.val_frames)
        need = decoded_frames_bytes(n_frames, size)
        if need > tc.frame_cache_gib * 2**30:
            self._event(
                "note",
                message=f"frames are read from the store each epoch: {n_frames} frames at {size} px need "
                f"{_size_text(need)}, more than frame_cache_gib {tc.frame_cache_gib:g}",
            )
            return None

        def report(done: int) -> None:
            self.emit(TrainEvent("cache", batch=done, batches=n_frames, message="frames into memory"))

        n_train = len(self.train_frames)
        train = decode_frames(
            TactileBatches(self.train_frames, **dataset_args), progress=lambda d, _: report(d)
        )
        val = decode_frames(
            TactileBatches(self.val_frames, **dataset_args), progress=lambda d, _: report(n_train + d)
        )
        return train, val

    def train_epochs(self, *, validate_first: bool) -> TrainResult:
        """Epochs of steps, validation and checkpoints on their schedule, until the end or a stop."""
        tc, loop = self.tc, self.loop
        if self.dist.is_main:
            update_latest(self.out_dir)
        message = f"{len(self.train_frames)} train / {len(self.val_frames)} val frames"
        self._event("start", batches=self.steps_per_epoch, message=message)
        self.t_start = time.monotonic()
        if validate_first:
            self.validate()
        self.last_save = time.monotonic()
        status = "done"
        self.model.train()
        self.trainable = [p for p in self.model.parameters() if p.requires_grad]
        with _StopRequest() as stop, _peer_failures(self.dist, lambda: loop.step):
            while loop.epoch < tc.epochs:
                stopped = self._train_epoch(stop)
                if stopped and loop.batch_in_epoch < self.steps_per_epoch:
                    status = "stopped"
                    break
                loop.epoch += 1
                loop.batch_in_epoch = 0
                validated = loop.epoch % tc.val_every_epochs == 0 or loop.epoch == tc.epochs
                if validated:
                    self.validate()
                if validated or stopped or self._save_due() or loop.epoch == tc.epochs:
                    self.save_last()
                if stopped:
                    status = "stopped" if loop.epoch < tc.epochs else "done"
                    break
            if status == "stopped":
                self.save_last()
            interrupted = self.loss.stop_agreed(stop)
        result = self._finish(status)
        if interrupted:
            raise KeyboardInterrupt
        return result

    def _train_epoch(self, stop: _StopRequest) -> bool:
        """The rest of the epoch in progress; True when it stopped early (a stop request or max_steps)."""
        tc, loop = self.tc, self.loop
        plan = BatchPlan(
            len(self.train_frames),
            tc.batch_size,
            shuffle=True,
            seed=tc.seed,
            epoch=loop.epoch,
            start_batch=loop.batch_in_epoch,
            augment=self.config.augment.enabled,
            rank=self.dist.rank,
            world_size=self.dist.world_size,
        )
        loader = make_loader(
            self.train_set,
            plan,
            num_workers=self.loader_workers,
            prefetch_batches=tc.prefetch_batches,
            pin_memory=self.pin,
        )
        self._event("epoch", batch=loop.batch_in_epoch, batches=self.steps_per_epoch)
        window, t_window = _Mean(), time.monotonic()
        for batch in loader:
            losses_now, frames_now = self._step(batch, stop)
            window.add(losses_now, frames_now)
            if loop.batch_in_epoch % tc.log_every_steps == 0 or loop.batch_in_epoch == self.steps_per_epoch:
                self._log_window(window, t_window)
                window, t_window = _Mean(), time.monotonic()
            if self.loss.stop_agreed(stop) or (tc.max_steps and loop.step >= tc.max_steps):
                return True
            if self._save_due():
                self.save_last()
        return False

    def _step(self, batch: Mapping[str, torch.Tensor], stop: _StopRequest) -> tuple[dict[str, float], int]:
        """One optimiser step on a batch (this rank's slice of it); its logged loss terms and frames."""
        target = batch["tactile"].to(self.device, non_blocking=self.pin)
        inputs = self.inputs.tensor(batch, self.device, non_blocking=self.pin)
        with autocast_context(self.device, self.tc.precision):
            logits, intensity = self.forward(inputs)
        terms = felt_loss(logits, intensity, target, self.config.loss)
        loss, losses_now, frames_now = self.loss(terms, target, stop)
        if not math.isfinite(losses_now["total"]):
            error = FeltError(
                f"the training loss became {losses_now['total']} at step {self.loop.step + 1}",
                path=self.out_dir,
                hint="lower --lr (last.pt holds the last good state; --resume continues from it)",
            )
            raise error if self.dist.is_main else ReportedByRankZero(error.problem)
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        if self.tc.grad_clip_norm > 0:
            torch.nn.utils.clip_grad_norm_(self.trainable, self.tc.grad_clip_norm)
        self.optimizer.step()
        self.scheduler.step()
        self.ema.update_parameters(self.ema_target)
        self.loop.step += 1
        self.loop.batch_in_epoch += 1
        return losses_now, frames_now

    def validate(self) -> None:
        """The EMA model on the validation frames; the best readout becomes the model's; ``best.pt``."""
        tc, loop = self.tc, self.loop
        plan = BatchPlan(
            len(self.val_frames),
            tc.batch_size,
            shuffle=False,
            rank=self.dist.rank,
            world_size=self.dist.world_size,
            shard="batches",
        )
        loader = make_loader(
            self.val_set,
            plan,
            num_workers=self.loader_workers,
            prefetch_batches=tc.prefetch_batches,
            pin_memory=self.pin,
        )
        loop.last_val = evaluate(
            self.eval_model,
            loader,
            device=self.device,
            precision=tc.precision,
            loss_config=self.config.loss,
            inputs=self.inputs,
            dist=self.dist,
        )
        if "readout_index" in loop.last_val:  # the readout with the lowest MAE becomes the model's
            readout, threshold = READOUTS[int(loop.last_val.pop("readout_index"))]
            loop.calibration = {"pressure_readout": readout, "contact_threshold": threshold}
            loop.last_val["mae"] = loop.last_val.pop("readout_mae")
            loop.last_val["frame_accuracy"] = loop.last_val.pop("readout_frame_accuracy")
        improved = loop.last_val["mae"] < loop.best_mae  # the same on every rank: the metrics are all-reduced
        self._write_row(
            "val",
            {
                **loop.last_val,
                **{k: loop.last_val.get(k, "") for k in LOSS_NAMES},
                "readout": readout_name(**readout_args(loop.calibration)),
            },
        )
        if improved:
            loop.best_mae = loop.last_val["mae"]
            loop.best_val = {**loop.last_val, "step": float(loop.step), "epoch": float(loop.epoch)}
            if self.dist.is_main:
                save_checkpoint(self.out_dir / "best.pt", self.checkpoint_state())
        metrics = {**loop.last_val, "best_mae": loop.best_mae, "improved": float(improved)}
        self._event("validation", metrics=metrics)

    def checkpoint_state(self) -> dict[str, Any]:
        """What ``last.pt`` and ``best.pt`` hold: config, modules, optimiser, schedule, loop state, RNG."""
        loop_state = self.loop.state_dict()
        return {
            "config": self.resolved,
            "model": self.model.state_dict(),
            "ema": self.ema.state_dict(),
            "ema_scope": "generator" if self.tc.freeze_encoder else "model",
            "optimizer": self.optimizer.state_dict(),
            "scheduler": self.scheduler.state_dict(),
            **{k: loop_state[k] for k in ("step", "epoch", "batch_in_epoch")},
            **{k: loop_state[k] for k in ("best_val_mae", "best_val", "last_val", "readout")},
            "rng": {
                "torch": torch.get_rng_state(),
                "cuda": torch.cuda.get_rng_state_all() if self.device.type == "cuda" else None,
            },
        }

    def save_last(self) -> None:
        if self.dist.is_main:
            save_checkpoint(self.out_dir / "last.pt", self.checkpoint_state())
            self._event("checkpoint", message="last.pt")
        self.last_save = time.monotonic()

    def _finish(self, status: str) -> TrainResult:
        """``summary.json`` and the replaced run's files gone when done; the last event; the result."""
        loop, out_dir = self.loop, self.out_dir
        if status == "done" and self.dist.is_main:
            summary = {
                "status": status,
                "steps": loop.step,
                "epochs": loop.epoch,
                "best_val": loop.best_val,
                "last_val": loop.last_val,
            }
            (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
            finish_run_dir(out_dir)
        self._event("done" if status == "done" else "stopped", metrics=loop.best_val)
        return TrainResult(
            run_dir=out_dir,
            status=status,
            steps=loop.step,
            epochs_done=loop.epoch,
            best_checkpoint=(out_dir / "best.pt") if (out_dir / "best.pt").exists() else None,
            last_checkpoint=out_dir / "last.pt",
            best_val=loop.best_val,
            last_val=loop.last_val,
            config=self.resolved,
        )

    # ------------------------------------------------------------------ reporting
    def _save_due(self) -> bool:
        return time.monotonic() - self.last_save > self.tc.checkpoint_every_minutes * 60

    def _log_window(self, window: _Mean, t_window: float) -> None:
        """A train row and a step event for the steps since the last one."""
        elapsed = max(1e-9, time.monotonic() - t_window)
        losses, fps = window.means(), window.count / elapsed
        lr = self.optimizer.param_groups[0]["lr"]
        self._write_row("train", {"lr": lr, "frames_per_s": fps, **losses})
        self._event(
            "step",
            batch=self.loop.batch_in_epoch,
            batches=self.steps_per_epoch,
            frames_per_s=fps,
            lr=lr,
            losses=losses,
        )

    def _write_row(self, phase: str, values: Mapping[str, Any]) -> None:
        if self.log is not None:
            self.log.write(
                {
                    "time_s": time.monotonic() - self.t_start,
                    "epoch": self.loop.epoch,
                    "step": self.loop.step,
                    "phase": phase,
                    **values,
                }
            )

    def _event(self, kind: str, **values: Any) -> None:
        """A :class:`TrainEvent` with the loop's position filled in."""
        loop = self.loop
        self.emit(
            TrainEvent(
                kind,
                epoch=loop.epoch,
                epochs=self.tc.epochs,
                step=loop.step,
                total_steps=self.total_steps,
                **values,
            )
        )


def _size_text(n_bytes: int) -> str:
    return f"{n_bytes / 2**30:.1f} GiB" if n_bytes >= 2**30 else f"{n_bytes / 2**20:.0f} MiB"


def _build_caches(
    model: FeltModel,
    stores: Sequence[Path],
    out_dir: Path,
    tc: TrainConfig,
    mask: np.ndarray | None,
    device: torch.device,
    emit: Callable[[TrainEvent], None],
    dist: DistContext = SINGLE_PROCESS,
) -> list[Path]:
    if dist.is_distributed:
        return _build_caches_on_ranks(model, stores, out_dir, tc, mask, device, emit, dist)
    fingerprint = encoder_fingerprint(model.encoder)
    paths = []
    for i, store in enumerate(stores):
        path = feature_cache_path(out_dir / "feature_cache", i, store)

        def report(done: int, total: int, _name: str = Path(store).name) -> None:
            emit(TrainEvent("cache", batch=done, batches=total, message=_name))

        build_feature_cache(
            store,
            path,
            model.encoder,
            rgb_key=tc.rgb_key,
            validity_mask=mask,
            batch_size=tc.batch_size,
            device=device,
            autocast_dtype=torch.bfloat16 if tc.precision == "bf16" else None,
            fingerprint=fingerprint,
            progress=report,
        )
        paths.append(path)
    return paths


def _build_caches_on_ranks(
    model: FeltModel,
    stores: Sequence[Path],
    out_dir: Path,
    tc: TrainConfig,
    mask: np.ndarray | None,
    device: torch.device,
    emit: Callable[[TrainEvent], None],
    dist: DistContext,
) -> list[Path]:
    """Every rank encodes its own chunk-aligned rows of each cache; rank 0 creates and finishes them.

    The cache is the one a single process builds (same chunks), so a run may resume with another
    number of processes. Progress events report rank 0's share.
    """
    fingerprint: list[str] = []  # rank 0's, computed once

    def plan_on_main(store: Path, path: Path) -> FeatureCachePlan:
        if not fingerprint:
            fingerprint.append(encoder_fingerprint(model.encoder))
        return plan_feature_cache(
            store,
            path,
            model.encoder.config,
            fingerprint=fingerprint[0],
            rgb_key=tc.rgb_key,
            validity_mask=mask,
            batch_size=tc.batch_size,
        )

    def encode(store: Path, plan: FeatureCachePlan) -> None:
        def report(done: int, total: int) -> None:
            emit(
                TrainEvent("cache", batch=done, batches=total, message=f"{Path(store).name} (rank 0's share)")
            )

        try:
            encode_feature_cache_rows(
                store,
                plan,
                plan.shares(dist.world_size)[dist.rank],
                model.encoder,
                rgb_key=tc.rgb_key,
                validity_mask=mask,
                device=device,
                autocast_dtype=torch.bfloat16 if tc.precision == "bf16" else None,
                rank=dist.rank,
                progress=report if dist.is_main else None,
            )
        except FeltError as exc:
            raise on_rank(exc, dist) from exc

    paths = []
    for i, store in enumerate(stores):
        path = feature_cache_path(out_dir / "feature_cache", i, store)
        plan = run_on_main(dist, functools.partial(plan_on_main, store, path))
        if not plan.complete:
            run_everywhere(dist, functools.partial(encode, store, plan))  # a barrier too: all rows written
            run_on_main(dist, functools.partial(finish_feature_cache, plan))
        paths.append(path)
    return paths


__all__ = [
    "ABLATIONS",
    "CONFIG_SECTIONS",
    "PRECISIONS",
    "PRESETS",
    "READOUTS",
    "RUNTIME_FIELDS",
    "FrameSet",
    "LoopState",
    "RunConfig",
    "TrainConfig",
    "TrainEvent",
    "TrainResult",
    "ValidationSums",
    "apply_overrides",
    "autocast_context",
    "evaluate",
    "load_config_file",
    "preset_config",
    "readout_name",
    "train",
    "validation_sums",
]
