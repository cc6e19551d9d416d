"""Training the FELT generator: presets, the run folder, and the resumable training loop.

The ``paper`` preset is the supplement's "Generator Training Protocol" (Tab. "generator training
hyperparameters"): frozen DINOv2-B/14, AdamW lr 2e-4, weight decay 0.003, batch 128, 40 epochs,
2-epoch linear warm-up then cosine decay, bf16 autocast, EMA 0.9999 (torch ``AveragedModel``),
validation every 2 epochs on the EMA model, the checkpoint with the lowest validation
tactile-image MAE kept as ``best.pt``. The ``tiny`` preset (the default of ``felt train`` and of the
demo) trains a small ViT from scratch with a small decoder on 2 CPU cores in minutes.

A run folder holds ``config.json`` (the full resolved config, including the data split),
``metrics.csv`` (train rows every ``log_every_steps``, validation rows), ``last.pt`` (written after
every validation, every ``checkpoint_every_minutes``, on a stop and at the end), ``best.pt``,
``summary.json`` when training ends, and ``feature_cache/`` with ``--cache-features``.
``<runs>/latest`` points at the newest run (see :mod:`feltcli.checkpoint`).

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
import tomllib
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field, fields, replace
from pathlib import Path
from typing import Any

import numpy as np
import torch
from torch import nn
from torch.optim.swa_utils import AveragedModel, get_ema_multi_avg_fn

from feltcli.checkpoint import read_checkpoint, save_checkpoint, update_latest
from feltcli.distributed import (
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
from feltcli.encoder import EncoderConfig
from feltcli.errors import ConfigError, FeltError
from feltcli.generator import ABLATIONS, FeltModel, GeneratorConfig, build_model, predicted_pressure
from feltcli.losses import (
    LossConfig,
    LossTerms,
    contact_labels,
    dilate_panels,
    felt_loss,
    intensity_weights,
)
from feltcli.metrics import panel_contact
from feltcli.outputs import aside_path, check_no_overlap, remove_ours
from feltcli.training_data import (
    DEFAULT_RGB_KEY,
    DEFAULT_TACTILE_KEY,
    AugmentConfig,
    BatchPlan,
    FeatureCachePlan,
    FrameSet,
    TactileBatches,
    build_feature_cache,
    check_global_batch,
    encode_feature_cache_rows,
    encoder_fingerprint,
    feature_cache_path,
    finish_feature_cache,
    load_validity_mask,
    make_loader,
    plan_feature_cache,
    split_by_episode,
)

PRESETS: tuple[str, ...] = ("tiny", "paper")
PRECISIONS: tuple[str, ...] = ("fp32", "bf16")
LOSS_NAMES = ("total", "contact", "focal", "dice", "logit_reg", "intensity", "bg", "shape")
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


# ---------------------------------------------------------------------------------- configuration
@dataclass(frozen=True)
class TrainConfig:
    """Optimisation, schedule and data settings; defaults are the paper's (supplement Tab. "training")."""

    epochs: int = 40
    batch_size: int = 128
    lr: float = 2e-4
    weight_decay: float = 0.003  # on Linear/Conv weights only (not norms, biases, queries, gates)
    warmup_epochs: float = 2.0  # linear warm-up, then cosine decay to min_lr_ratio · lr
    min_lr_ratio: float = 0.0
    grad_clip_norm: float = 0.0  # 0: off (the paper names no clipping)
    ema_decay: float = 0.9999
    val_every_epochs: int = 2
    val_at_start: bool = False  # also validate the untrained model (the starting point of the curve)
    precision: str = "bf16"  # autocast dtype: "bf16" or "fp32" (no autocast)
    freeze_encoder: bool = True
    val_fraction: float = 0.2  # 80/20 split by episode
    seed: int = 0
    num_workers: int = 4
    prefetch_batches: int = 2
    cache_features: bool = False
    rgb_key: str = DEFAULT_RGB_KEY
    tactile_key: str = DEFAULT_TACTILE_KEY
    validity_mask: str | None = None  # PNG, white = valid pixel, at the stored frame size
    device: str = "auto"
    max_steps: int = 0  # stop (resumably) after this many steps in total; 0: run the whole schedule
    log_every_steps: int = 10
    checkpoint_every_minutes: float = 15.0
    deterministic: bool = False  # torch.use_deterministic_algorithms during the run

    def __post_init__(self) -> None:
        if self.precision not in PRECISIONS:
            raise ConfigError(
                f"unknown precision {self.precision!r}", hint=f"choose one of {', '.join(PRECISIONS)}"
            )
        for name in ("epochs", "batch_size", "val_every_epochs", "log_every_steps"):
            if getattr(self, name) < 1:
                raise ConfigError(f"train {name} must be at least 1 (got {getattr(self, name)})")
        if self.lr <= 0 or self.weight_decay < 0 or self.warmup_epochs < 0 or self.grad_clip_norm < 0:
            raise ConfigError("lr must be positive; weight_decay, warmup_epochs, grad_clip_norm nonnegative")
        if not 0 <= self.ema_decay < 1:
            raise ConfigError(f"ema_decay must be in [0, 1) (got {self.ema_decay})")
        if self.num_workers < 0 or self.max_steps < 0:
            raise ConfigError("num_workers and max_steps must be nonnegative")


@dataclass(frozen=True)
class RunConfig:
    """Everything a run depends on; ``to_dict()`` is what ``config.json`` and checkpoints hold."""

    preset: str
    train: TrainConfig
    augment: AugmentConfig
    encoder: EncoderConfig
    generator: GeneratorConfig
    loss: LossConfig

    def __post_init__(self) -> None:
        object.__setattr__(self, "generator", self.generator.fitted_to(self.encoder))
        if self.train.cache_features:
            if not self.train.freeze_encoder:
                raise ConfigError(
                    "--cache-features needs a frozen encoder (cached tokens would go stale as it trains)",
                    hint="use the paper preset, or set train.freeze_encoder = true",
                )
            if self.augment.enabled:
                raise ConfigError(
                    "--cache-features encodes each frame once, so it cannot be combined with "
                    "image augmentation",
                    hint="add --no-augment",
                )

    def to_dict(self) -> dict[str, Any]:
        return {
            "preset": self.preset,
            "train": asdict(self.train),
            "augment": self.augment.to_dict(),
            "encoder": self.encoder.to_dict(),
            "generator": self.generator.to_dict(),
            "loss": self.loss.to_dict(),
        }

    @classmethod
    def from_dict(cls, values: Mapping[str, Any]) -> RunConfig:
        return cls(
            preset=str(values.get("preset", "custom")),
            train=_dataclass_from_dict(TrainConfig, values.get("train", {}), "train"),
            augment=AugmentConfig.from_dict(dict(values.get("augment", {}))),
            encoder=EncoderConfig.from_dict(dict(values.get("encoder", {}))),
            generator=GeneratorConfig.from_dict(dict(values.get("generator", {}))),
            loss=LossConfig.from_dict(dict(values.get("loss", {}))),
        )


def _dataclass_from_dict(cls: type, values: Mapping[str, Any], section: str) -> Any:
    known = {f.name for f in fields(cls)}
    unknown = sorted(set(values) - known)
    if unknown:
        raise ConfigError(
            f"unknown {section} settings: {', '.join(unknown)}", hint=f"known: {', '.join(sorted(known))}"
        )
    try:
        return cls(**values)
    except TypeError as exc:
        raise ConfigError(f"invalid {section} settings: {exc}") from None


def preset_config(name: str) -> RunConfig:
    """The ``paper`` preset (supplement's settings) or the ``tiny`` CPU preset."""
    if name == "paper":
        return RunConfig(
            preset="paper",
            train=TrainConfig(),
            augment=AugmentConfig(),
            encoder=EncoderConfig.dinov2_vitb14(),
            generator=GeneratorConfig.paper(),
            loss=LossConfig(),
        )
    if name == "tiny":
        # A random frozen encoder carries nothing, so the tiny ViT trains from scratch. A few
        # hundred steps instead of the paper's ~800k: higher lr, short warm-up, EMA horizon ~50 steps.
        return RunConfig(
            preset="tiny",
            train=TrainConfig(
                epochs=10,
                batch_size=32,
                lr=1e-3,
                warmup_epochs=0.5,
                ema_decay=0.98,
                val_every_epochs=1,
                precision="fp32",
                freeze_encoder=False,
                num_workers=1,
                grad_clip_norm=1.0,
            ),
            augment=AugmentConfig(),
            encoder=EncoderConfig.tiny(),
            generator=GeneratorConfig.tiny(),  # RunConfig fits it to the encoder's tokens
            loss=LossConfig(),
        )
    raise ConfigError(f"unknown preset {name!r}", hint=f"choose one of {', '.join(PRESETS)}")


CONFIG_SECTIONS = ("train", "augment", "encoder", "generator", "loss")


def load_config_file(path: str | os.PathLike[str]) -> dict[str, Any]:
    """A TOML or JSON file of overrides, in sections train, augment, encoder, generator and loss."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise ConfigError(f"cannot read the config file ({exc.strerror})", path=path) from None
    try:
        values = json.loads(text) if path.suffix == ".json" else tomllib.loads(text)
    except (json.JSONDecodeError, tomllib.TOMLDecodeError) as exc:
        raise ConfigError(
            f"not a valid {'JSON' if path.suffix == '.json' else 'TOML'} file: {exc}", path=path
        ) from None
    if not isinstance(values, dict):
        raise ConfigError("a config file must hold a table of sections", path=path)
    unknown = sorted(set(values) - set(CONFIG_SECTIONS) - {"preset"})
    if unknown:
        raise ConfigError(
            f"unknown config section(s): {', '.join(unknown)}",
            path=path,
            hint=f"sections: {', '.join(CONFIG_SECTIONS)}",
        )
    return values


def apply_overrides(config: RunConfig, overrides: Mapping[str, Mapping[str, Any]]) -> RunConfig:
    """``config`` with ``{section: {name: value}}`` overrides applied (config file, then CLI flags)."""
    values = config.to_dict()
    for section, changes in overrides.items():
        if section == "preset":
            continue
        if section not in CONFIG_SECTIONS or not isinstance(changes, Mapping):
            raise ConfigError(
                f"unknown config section {section!r}", hint=f"sections: {', '.join(CONFIG_SECTIONS)}"
            )
        values[section] = {**values[section], **changes}
    return RunConfig.from_dict(values)  # RunConfig fits the generator to a changed encoder


# ---------------------------------------------------------------------------------- events and results
@dataclass
class TrainEvent:
    """Progress reported to the caller's callback (the CLI draws bars and tables from these)."""

    kind: str  # "start" | "cache" | "epoch" | "step" | "validation" | "checkpoint" | "stopped" | "done"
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


def autocast_context(device: torch.device, precision: str) -> contextlib.AbstractContextManager[Any]:
    if precision == "bf16":
        return torch.autocast(device.type, dtype=torch.bfloat16)
    return contextlib.nullcontext()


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


READOUTS: tuple[tuple[str, float], ...] = (("expected", 0.5),) + tuple(
    ("gated", round(0.30 + 0.05 * i, 2)) for i in range(14)
)
"""The tactile-image readouts validation scores (``GeneratorConfig.pressure_readout`` and
``contact_threshold``): σ(logit)·intensity, and the intensity gated at σ(logit) ≥ 0.30 … 0.95. The
focal loss (α 0.75), soft Dice and logit penalty leave σ(logit) biased upwards and uncalibrated,
so the readout with the lowest validation MAE is chosen at every validation and stored with the
checkpoint (``readout``); :func:`feltcli.checkpoint.load_model` applies it."""


def readout_name(readout: str, threshold: float) -> str:
    return readout if readout == "expected" else f"{readout}@{threshold:.2f}"


def _readout_args(calibration: Mapping[str, Any]) -> dict[str, Any]:
    return {"readout": calibration["pressure_readout"], "threshold": calibration["contact_threshold"]}


@dataclass
class ValidationSums:
    """What validation adds up over frames. Sums over disjoint shards of the validation frames add
    up to the sums over all of them, so ranks all-reduce these and finish the metrics alike."""

    losses: dict[str, float] = field(default_factory=dict)  # each batch's loss term × its frames
    frames: int = 0
    abs_error: float = 0.0  # |predicted - true| pressure, summed over cells
    abs_target: float = 0.0  # |true| pressure: the all-zeros predictor's absolute error
    cells: int = 0
    panels: int = 0
    panel_matches: int = 0  # panels whose predicted contact flag equals the true one
    zero_matches: int = 0  # panels without contact: what the all-zeros predictor gets right
    # per READOUTS entry: summed |readout image - true| and panels whose contact flag matches
    readout_abs_error: list[float] = field(default_factory=lambda: [0.0] * len(READOUTS))
    readout_panel_matches: list[int] = field(default_factory=lambda: [0] * len(READOUTS))

    def add_batch(
        self,
        terms: LossTerms,
        pressure: torch.Tensor,
        target: torch.Tensor,
        contact_logits: torch.Tensor | None = None,
        intensity: torch.Tensor | None = None,
    ) -> None:
        n = target.shape[0]
        for k, v in terms.as_floats().items():
            self.losses[k] = self.losses.get(k, 0.0) + float(v) * n
        self.frames += n
        self.abs_error += float((pressure - target).abs().sum())
        self.abs_target += float(target.abs().sum())
        self.cells += target.numel()
        truth = panel_contact(target.cpu().numpy())  # supplement "Frame Accuracy": >= 12 cells > 0.2
        self.panel_matches += int((panel_contact(pressure.cpu().numpy()) == truth).sum())
        self.zero_matches += int((~truth).sum())
        self.panels += truth.size
        if contact_logits is not None and intensity is not None:
            for i, (readout, threshold) in enumerate(READOUTS):
                image = predicted_pressure(contact_logits.float(), intensity.float(), readout, threshold)
                self.readout_abs_error[i] += float((image - target).abs().sum())
                self.readout_panel_matches[i] += int((panel_contact(image.cpu().numpy()) == truth).sum())

    _COUNTS = ("frames", "cells", "panels", "panel_matches", "zero_matches")

    def vector(self) -> torch.Tensor:
        """Every sum in one float64 vector (counts stay exact up to 2**53), for an all-reduce."""
        values = [self.losses.get(k, 0.0) for k in LOSS_NAMES] + [self.abs_error, self.abs_target]
        values += [float(getattr(self, k)) for k in self._COUNTS]
        values += self.readout_abs_error + [float(m) for m in self.readout_panel_matches]
        return torch.tensor(values, dtype=torch.float64)

    @classmethod
    def from_vector(cls, vector: torch.Tensor) -> ValidationSums:
        values = vector.tolist()
        n, c, r = len(LOSS_NAMES), len(cls._COUNTS), len(READOUTS)
        sums = cls(
            dict(zip(LOSS_NAMES, values[:n], strict=True)), abs_error=values[n], abs_target=values[n + 1]
        )
        for k, v in zip(cls._COUNTS, values[n + 2 : n + 2 + c], strict=True):
            setattr(sums, k, round(v))
        rest = values[n + 2 + c :]
        sums.readout_abs_error = rest[:r]
        sums.readout_panel_matches = [round(v) for v in rest[r : 2 * r]]
        return sums

    def best_readout(self) -> int:
        """Index into READOUTS of the readout with the lowest MAE (the first on ties)."""
        return int(np.argmin(self.readout_abs_error))

    def all_reduced(self, dist: DistContext) -> ValidationSums:
        """The sums over every rank's shard."""
        if not dist.is_distributed:
            return self
        return self.from_vector(all_reduce_sum(dist, self.vector()))

    def metrics(self) -> dict[str, float]:
        result = {k: v / max(1, self.frames) for k, v in self.losses.items()} if self.frames else {}
        result.update(
            mae=self.abs_error / max(1, self.cells),
            frame_accuracy=self.panel_matches / max(1, self.panels),
            zeros_mae=self.abs_target / max(1, self.cells),
            zeros_frame_accuracy=self.zero_matches / max(1, self.panels),
            frames=float(self.frames),
        )
        if any(self.readout_abs_error):
            best = self.best_readout()
            result.update(
                readout_index=float(best),
                readout_mae=self.readout_abs_error[best] / max(1, self.cells),
                readout_frame_accuracy=self.readout_panel_matches[best] / max(1, self.panels),
            )
        return result


@torch.no_grad()
def evaluate(
    model: FeltModel,
    loader: Any,
    *,
    device: torch.device,
    precision: str,
    loss_config: LossConfig,
    from_tokens: bool,
    dist: DistContext = SINGLE_PROCESS,
) -> dict[str, float]:
    """Validation losses, tactile-image MAE and frame accuracy, and the all-zeros predictor's.

    With several ranks each one evaluates its shard of the batches (whole batches, so every loss
    term is the one a single process computes) and the sums are all-reduced: every rank returns
    the metrics of all the validation frames.
    """
    sums = validation_sums(
        model, loader, device=device, precision=precision, loss_config=loss_config, from_tokens=from_tokens
    )
    return sums.all_reduced(dist).metrics()


@torch.no_grad()
def validation_sums(
    model: FeltModel,
    loader: Any,
    *,
    device: torch.device,
    precision: str,
    loss_config: LossConfig,
    from_tokens: bool,
) -> ValidationSums:
    """The sums behind :func:`evaluate` over the batches of ``loader`` (this rank's shard)."""
    was_training = model.training
    model.eval()
    sums = ValidationSums()
    for batch in loader:
        target = batch["tactile"].to(device)
        with autocast_context(device, precision):
            out = (
                model.forward_tokens(batch["tokens"].to(device))
                if from_tokens
                else model(batch["images"].to(device))
            )
        terms = felt_loss(out.contact_logits, out.intensity, target, loss_config)
        sums.add_batch(terms, out.pressure.float(), target, out.contact_logits, out.intensity)
    model.train(was_training)
    return sums


# ---------------------------------------------------------------------------------- several ranks
class _TrainForward(nn.Module):
    """The training forward as one module call: DDP synchronises the gradients of what runs
    through its ``forward`` (``forward_tokens`` called on the bare model would not be)."""

    def __init__(self, model: FeltModel, from_tokens: bool, device: torch.device):
        super().__init__()
        self.model, self.from_tokens = model, from_tokens
        # DDP waits for a gradient of every trainable parameter; those the forward never uses
        # (DINOv2's mask_token) are left out of its reduction.
        self._ddp_params_and_buffers_to_ignore = self._unused_parameters(device)

    def forward(self, inputs: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        out = self.model.forward_tokens(inputs) if self.from_tokens else self.model(inputs)
        return out.contact_logits, out.intensity

    def _unused_parameters(self, device: torch.device) -> list[str]:
        """Trainable parameters without a gradient path: found with one frame of zeros (eval mode, so no
        random draws), without touching any ``.grad``."""
        cfg = self.model.encoder.config
        shape = (
            (1, cfg.num_patches, cfg.embed_dim) if self.from_tokens else (1, 3, cfg.img_size, cfg.img_size)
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


RUNTIME_FIELDS = (
    "max_steps",
    "num_workers",
    "prefetch_batches",
    "device",
    "log_every_steps",
    "checkpoint_every_minutes",
)
"""Train settings that do not change what is learned; a resumed run may change them."""


def _without_runtime(config: RunConfig) -> dict[str, Any]:
    values = config.to_dict()
    for name in RUNTIME_FIELDS:
        values["train"].pop(name)
    return values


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

    ``dist`` (from :func:`feltcli.distributed.setup` under torchrun) makes this one rank of a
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
        if config is not None and _without_runtime(config) != _without_runtime(saved_config):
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
    tc = config.train

    def split() -> tuple[FrameSet, FrameSet, tuple[int, ...], np.ndarray | None]:
        frames = split_by_episode(
            data_paths,
            val_stores=val_paths,
            val_fraction=tc.val_fraction,
            seed=tc.seed,
            rgb_key=tc.rgb_key,
            tactile_key=tc.tactile_key,
        )
        if dist.is_distributed:
            check_global_batch(len(frames[0]), tc.batch_size, dist.world_size)
        mask = load_validity_mask(tc.validity_mask, frames[2][:2]) if tc.validity_mask else None
        return (*frames, mask)

    train_frames, val_frames, frame_shape, mask = run_everywhere(dist, split)  # refusals reported once
    resolved = config.to_dict()
    resolved["data"] = {
        "train_stores": data_paths,
        "val_stores": val_paths,
        "frame_size": int(frame_shape[0]),
        "frame_shape": list(frame_shape),
        "train_frames": len(train_frames),
        "val_frames": len(val_frames),
        "split": {"train": train_frames.describe(), "val": val_frames.describe()},
    }
    if state is None and dist.is_main:
        (out_dir / "config.json").write_text(json.dumps(resolved, indent=2) + "\n")

    torch.manual_seed(tc.seed)
    weights = encoder_weights if state is None else None  # a resumed run's encoder is in last.pt
    model = run_everywhere(  # a missing weights file is reported once
        dist,
        lambda: build_model(
            config.encoder,
            config.generator,
            freeze_encoder=tc.freeze_encoder,
            encoder_weights=weights,
            require_weights=state is None and config.preset == "paper",
        ).to(device),
    )
    ema_target: nn.Module = model.generator if tc.freeze_encoder else model
    ema_scope = "generator" if tc.freeze_encoder else "model"
    ema = AveragedModel(ema_target, multi_avg_fn=get_ema_multi_avg_fn(tc.ema_decay), use_buffers=True)
    eval_model = (
        FeltModel(model.encoder, ema.module, freeze_encoder=True) if tc.freeze_encoder else ema.module
    )
    assert isinstance(eval_model, FeltModel)

    steps_per_epoch = BatchPlan.batches_per_epoch(len(train_frames), tc.batch_size, shuffle=True)
    total_steps = steps_per_epoch * tc.epochs
    warmup_steps = round(tc.warmup_epochs * steps_per_epoch)
    optimizer = torch.optim.AdamW(parameter_groups(model, tc.weight_decay), lr=tc.lr)
    scheduler = torch.optim.lr_scheduler.LambdaLR(
        optimizer,
        lambda s: lr_factor(s, warmup_steps=warmup_steps, total_steps=total_steps, min_ratio=tc.min_lr_ratio),
    )

    step = epoch = batch_in_epoch = 0
    best_mae = math.inf
    last_val: dict[str, float] = {}
    best_val: dict[str, float] = {}
    calibration: dict[str, Any] = {
        "pressure_readout": config.generator.pressure_readout,
        "contact_threshold": config.generator.contact_threshold,
    }
    if state is not None:
        calibration = dict(state.get("readout") or calibration)
        model.load_state_dict(state["model"])
        ema.load_state_dict(state["ema"])
        optimizer.load_state_dict(state["optimizer"])
        scheduler.load_state_dict(state["scheduler"])
        torch.set_rng_state(state["rng"]["torch"])
        if device.type == "cuda" and state["rng"].get("cuda") is not None:
            torch.cuda.set_rng_state_all(state["rng"]["cuda"])
        step, epoch, batch_in_epoch = int(state["step"]), int(state["epoch"]), int(state["batch_in_epoch"])
        best_mae = float(state.get("best_val_mae", math.inf))
        best_val = dict(state.get("best_val", {}))
        last_val = dict(state.get("last_val", {}))
    log = (
        MetricsLog(out_dir / "metrics.csv", truncate_after_step=step if state is not None else None)
        if dist.is_main
        else None  # rank 0 alone writes the run folder
    )

    cache_paths: list[Path] | None = None
    if tc.cache_features:
        cache_paths = _build_caches(model, train_frames.stores, out_dir, tc, mask, device, emit, dist)
    step_model: nn.Module | None = None
    if dist.is_distributed:
        step_model = torch.nn.parallel.DistributedDataParallel(
            _TrainForward(model, from_tokens=cache_paths is not None, device=device),
            device_ids=[device.index] if device.type == "cuda" else None,
            gradient_as_bucket_view=True,  # gradients live in DDP's buckets: no copy, no layout warning
        )
    dataset_args: dict[str, Any] = {
        "img_size": config.encoder.img_size,
        "rgb_key": tc.rgb_key,
        "tactile_key": tc.tactile_key,
        "validity_mask": mask,
        "feature_caches": cache_paths,
    }
    train_set = TactileBatches(train_frames, augment=config.augment, **dataset_args)
    val_set = TactileBatches(val_frames, augment=None, **dataset_args)
    pin = device.type == "cuda"

    def checkpoint_state() -> dict[str, Any]:
        return {
            "config": resolved,
            "model": model.state_dict(),
            "ema": ema.state_dict(),
            "ema_scope": ema_scope,
            "optimizer": optimizer.state_dict(),
            "scheduler": scheduler.state_dict(),
            "step": step,
            "epoch": epoch,
            "batch_in_epoch": batch_in_epoch,
            "best_val_mae": best_mae,
            "best_val": best_val,
            "last_val": last_val,
            "readout": calibration,
            "rng": {
                "torch": torch.get_rng_state(),
                "cuda": torch.cuda.get_rng_state_all() if device.type == "cuda" else None,
            },
        }

    def save_last() -> None:
        if not dist.is_main:
            return
        save_checkpoint(out_dir / "last.pt", checkpoint_state())
        emit(
            TrainEvent(
                "checkpoint",
                epoch=epoch,
                epochs=tc.epochs,
                step=step,
                total_steps=total_steps,
                message="last.pt",
            )
        )

    def validate() -> None:
        nonlocal best_mae, best_val, last_val, calibration
        plan = BatchPlan(
            len(val_frames),
            tc.batch_size,
            shuffle=False,
            rank=dist.rank,
            world_size=dist.world_size,
            shard="batches",
        )
        loader = make_loader(
            val_set, plan, num_workers=tc.num_workers, prefetch_batches=tc.prefetch_batches, pin_memory=pin
        )
        last_val = evaluate(
            eval_model,
            loader,
            device=device,
            precision=tc.precision,
            loss_config=config.loss,
            from_tokens=cache_paths is not None,
            dist=dist,
        )
        if "readout_index" in last_val:  # the readout with the lowest MAE becomes the model's
            readout, threshold = READOUTS[int(last_val.pop("readout_index"))]
            calibration = {"pressure_readout": readout, "contact_threshold": threshold}
            last_val["mae"] = last_val.pop("readout_mae")
            last_val["frame_accuracy"] = last_val.pop("readout_frame_accuracy")
        improved = last_val["mae"] < best_mae  # the same on every rank: the metrics are all-reduced
        if log is not None:
            log.write(
                {
                    "time_s": time.monotonic() - t_start,
                    "epoch": epoch,
                    "step": step,
                    "phase": "val",
                    **last_val,
                    **{k: last_val.get(k, "") for k in LOSS_NAMES},
                    "readout": readout_name(**_readout_args(calibration)),
                }
            )
        if improved:
            best_mae, best_val = last_val["mae"], {**last_val, "step": float(step), "epoch": float(epoch)}
            if dist.is_main:
                save_checkpoint(out_dir / "best.pt", checkpoint_state())
        emit(
            TrainEvent(
                "validation",
                epoch=epoch,
                epochs=tc.epochs,
                step=step,
                total_steps=total_steps,
                metrics={**last_val, "best_mae": best_mae, "improved": float(improved)},
            )
        )

    if dist.is_main:
        update_latest(out_dir)
    emit(
        TrainEvent(
            "start",
            epoch=epoch,
            epochs=tc.epochs,
            step=step,
            total_steps=total_steps,
            batches=steps_per_epoch,
            message=f"{len(train_frames)} train / {len(val_frames)} val frames",
        )
    )
    t_start = time.monotonic()
    if state is None and tc.val_at_start:
        validate()
    last_save = time.monotonic()
    status = "done"
    model.train()
    trainable = [p for p in model.parameters() if p.requires_grad]
    stop_now = False
    with _StopRequest() as stop, _peer_failures(dist, lambda: step):
        while epoch < tc.epochs:
            plan = BatchPlan(
                len(train_frames),
                tc.batch_size,
                shuffle=True,
                seed=tc.seed,
                epoch=epoch,
                start_batch=batch_in_epoch,
                augment=config.augment.enabled,
                rank=dist.rank,
                world_size=dist.world_size,
            )
            loader = make_loader(
                train_set,
                plan,
                num_workers=tc.num_workers,
                prefetch_batches=tc.prefetch_batches,
                pin_memory=pin,
            )
            emit(
                TrainEvent(
                    "epoch",
                    epoch=epoch,
                    epochs=tc.epochs,
                    step=step,
                    total_steps=total_steps,
                    batch=batch_in_epoch,
                    batches=steps_per_epoch,
                )
            )
            window = _Mean()
            t_window = time.monotonic()
            stopped = False
            for batch in loader:
                target = batch["tactile"].to(device, non_blocking=pin)
                if step_model is None:
                    with autocast_context(device, tc.precision):
                        if cache_paths is not None:
                            out = model.forward_tokens(batch["tokens"].to(device, non_blocking=pin))
                        else:
                            out = model(batch["images"].to(device, non_blocking=pin))
                    terms: LossTerms = felt_loss(out.contact_logits, out.intensity, target, config.loss)
                    loss, losses_now, frames_now = terms.total, terms.as_floats(), target.shape[0]
                else:
                    inputs = batch["tokens"] if cache_paths is not None else batch["images"]
                    with autocast_context(device, tc.precision):
                        logits, intensity = step_model(inputs.to(device, non_blocking=pin))
                    terms = felt_loss(logits, intensity, target, config.loss)
                    loss, losses_now, flags = global_batch_loss(
                        terms, target, config.loss, dist, [float(stop.requested)]
                    )
                    stop_now, frames_now = flags[0] > 0, target.shape[0] * dist.world_size
                if not math.isfinite(losses_now["total"]):
                    error = FeltError(
                        f"the training loss became {losses_now['total']} at step {step + 1}",
                        path=out_dir,
                        hint="lower --lr (last.pt holds the last good state; --resume continues from it)",
                    )
                    raise error if dist.is_main else ReportedByRankZero(error.problem)
                optimizer.zero_grad(set_to_none=True)
                loss.backward()
                if tc.grad_clip_norm > 0:
                    torch.nn.utils.clip_grad_norm_(trainable, tc.grad_clip_norm)
                optimizer.step()
                scheduler.step()
                ema.update_parameters(ema_target)
                step += 1
                batch_in_epoch += 1
                window.add(losses_now, frames_now)
                if batch_in_epoch % tc.log_every_steps == 0 or batch_in_epoch == steps_per_epoch:
                    elapsed = max(1e-9, time.monotonic() - t_window)
                    losses = window.means()
                    fps = window.count / elapsed
                    lr = optimizer.param_groups[0]["lr"]
                    if log is not None:
                        log.write(
                            {
                                "time_s": time.monotonic() - t_start,
                                "epoch": epoch,
                                "step": step,
                                "phase": "train",
                                "lr": lr,
                                "frames_per_s": fps,
                                **losses,
                            }
                        )
                    emit(
                        TrainEvent(
                            "step",
                            epoch=epoch,
                            epochs=tc.epochs,
                            step=step,
                            total_steps=total_steps,
                            batch=batch_in_epoch,
                            batches=steps_per_epoch,
                            frames_per_s=fps,
                            lr=lr,
                            losses=losses,
                        )
                    )
                    window, t_window = _Mean(), time.monotonic()
                if step_model is None:
                    stop_now = stop.requested  # several ranks agreed on theirs before backward
                if stop_now or (tc.max_steps and step >= tc.max_steps):
                    stopped = True
                    break
                if time.monotonic() - last_save > tc.checkpoint_every_minutes * 60:
                    save_last()
                    last_save = time.monotonic()
            del loader
            if stopped and batch_in_epoch < steps_per_epoch:
                status = "stopped"
                break
            epoch += 1
            batch_in_epoch = 0
            validated = epoch % tc.val_every_epochs == 0 or epoch == tc.epochs
            if validated:
                validate()
            due = time.monotonic() - last_save > tc.checkpoint_every_minutes * 60
            if validated or stopped or due or epoch == tc.epochs:
                save_last()
                last_save = time.monotonic()
            if stopped:
                status = "stopped" if epoch < tc.epochs else "done"
                break
        if status == "stopped":
            save_last()
        interrupted = stop.requested if step_model is None else stop_now

    result = TrainResult(
        run_dir=out_dir,
        status=status,
        steps=step,
        epochs_done=epoch,
        best_checkpoint=(out_dir / "best.pt") if (out_dir / "best.pt").exists() else None,
        last_checkpoint=out_dir / "last.pt",
        best_val=best_val,
        last_val=last_val,
        config=resolved,
    )
    if status == "done" and dist.is_main:
        summary = {
            "status": status,
            "steps": step,
            "epochs": epoch,
            "best_val": best_val,
            "last_val": last_val,
        }
        (out_dir / "summary.json").write_text(json.dumps(summary, indent=2) + "\n")
        finish_run_dir(out_dir)
    emit(
        TrainEvent(
            "done" if status == "done" else "stopped",
            epoch=epoch,
            epochs=tc.epochs,
            step=step,
            total_steps=total_steps,
            metrics=best_val,
        )
    )
    if interrupted:
        raise KeyboardInterrupt
    return result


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
    "PRESETS",
    "RunConfig",
    "TrainConfig",
    "TrainEvent",
    "TrainResult",
    "apply_overrides",
    "evaluate",
    "load_config_file",
    "preset_config",
    "train",
    "FrameSet",
]
