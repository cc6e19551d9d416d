"""What a training run depends on: :class:`TrainConfig`, :class:`RunConfig`, the presets, config files.

The ``paper`` preset is the supplement's "Generator Training Protocol" (Tab. "generator training
hyperparameters"): frozen DINOv2-B/14, AdamW lr 2e-4, weight decay 0.003, batch 128, 40 epochs,
2-epoch linear warm-up then cosine decay, bf16 autocast, EMA 0.9999, validation every 2 epochs.
The ``tiny`` preset (the default of ``felt train`` and of the demo) trains a small ViT from scratch
with a small decoder on 2 CPU cores in minutes. ``RunConfig.to_dict()`` is what a run folder's
``config.json`` and its checkpoints hold; :mod:`feltcli.train.loop` runs one.
"""

from __future__ import annotations

import json
import os
import tomllib
from collections.abc import Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from feltcli.base.cameras import parse_cameras
from feltcli.base.defaults import DEFAULT_RGB_KEY, DEFAULT_TACTILE_KEY
from feltcli.base.errors import ConfigError
from feltcli.base.settings import field_names, reject_unknown
from feltcli.model.encoder import EncoderConfig
from feltcli.model.generator import GeneratorConfig
from feltcli.model.inference import PRECISIONS, autocast_context, check_precision
from feltcli.model.losses import LossConfig
from feltcli.train.image_augment import ImageAugmentConfig

PRESETS: tuple[str, ...] = ("tiny", "paper")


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
    precision: str = "bf16"  # autocast: "bf16", "fp16" (GPU, with loss scaling) or "fp32" (none)
    freeze_encoder: bool = True
    val_fraction: float = 0.2  # 80/20 split by episode
    seed: int = 0
    num_workers: int = 4
    prefetch_batches: int = 2
    cache_features: bool = False
    # Decode every train and validation frame once into memory when they fit in this many GiB (0: off):
    # the same batches, without a JPEG-XL decode and resize per frame per epoch. Not in the paper.
    frame_cache_gib: float = 0.0
    rgb_key: str = DEFAULT_RGB_KEY
    tactile_key: str = DEFAULT_TACTILE_KEY
    # Wrist cameras whose (camera{i}_rgb → camera{i}_tactile) pairs are pooled for the one generator;
    # None: every camera with tactile in every store (camera 0 alone in a single-camera store).
    cameras: tuple[int, ...] | None = None
    validity_mask: str | None = None  # PNG, white = valid pixel, at the stored frame size
    device: str = "auto"
    max_steps: int = 0  # stop (resumably) after this many steps in total; 0: run the whole schedule
    log_every_steps: int = 10
    checkpoint_every_minutes: float = 15.0
    deterministic: bool = False  # torch.use_deterministic_algorithms during the run

    def __post_init__(self) -> None:
        check_precision(self.precision)
        for name in ("epochs", "batch_size", "val_every_epochs", "log_every_steps"):
            if getattr(self, name) < 1:
                raise ConfigError(f"train {name} must be at least 1 (got {getattr(self, name)})")
        if self.lr <= 0 or self.weight_decay < 0 or self.warmup_epochs < 0 or self.grad_clip_norm < 0:
            raise ConfigError("lr must be positive; weight_decay, warmup_epochs, grad_clip_norm nonnegative")
        if not 0 <= self.ema_decay < 1:
            raise ConfigError(f"ema_decay must be in [0, 1) (got {self.ema_decay})")
        if self.num_workers < 0 or self.max_steps < 0 or not self.frame_cache_gib >= 0:
            raise ConfigError("num_workers, max_steps and frame_cache_gib must be nonnegative")
        if self.cameras is not None:
            try:
                cameras = parse_cameras(",".join(str(c) for c in self.cameras))
            except ValueError as exc:
                raise ConfigError(f"train cameras: {exc}") from None
            object.__setattr__(self, "cameras", cameras)


@dataclass(frozen=True)
class RunConfig:
    """Everything a run depends on; ``to_dict()`` is what ``config.json`` and checkpoints hold."""

    preset: str
    train: TrainConfig
    augment: ImageAugmentConfig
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
            augment=ImageAugmentConfig.from_dict(dict(values.get("augment", {}))),
            encoder=EncoderConfig.from_dict(dict(values.get("encoder", {}))),
            generator=GeneratorConfig.from_dict(dict(values.get("generator", {}))),
            loss=LossConfig.from_dict(dict(values.get("loss", {}))),
        )


def _dataclass_from_dict(cls: type, values: Mapping[str, Any], section: str) -> Any:
    reject_unknown(values, field_names(cls), what=f"{section} settings")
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
            augment=ImageAugmentConfig(),
            encoder=EncoderConfig.dinov2_vitb14(),
            generator=GeneratorConfig.paper(),
            loss=LossConfig(),
        )
    if name == "tiny":
        # A random frozen encoder carries nothing, so the tiny CNN trains from scratch. About a
        # thousand steps instead of the paper's ~800k: higher lr, short warm-up, EMA horizon ~50 steps,
        # and no image augmentation (in a budget of minutes it slows learning more than it helps
        # generalise; docs/train.md). The settings the paper does not have are documented there.
        return RunConfig(
            preset="tiny",
            train=TrainConfig(
                epochs=7,
                batch_size=16,
                lr=2e-3,
                warmup_epochs=0.25,
                ema_decay=0.98,
                val_every_epochs=1,
                precision="fp32",
                freeze_encoder=False,
                num_workers=1,
                grad_clip_norm=1.0,
                frame_cache_gib=2.0,
            ),
            augment=ImageAugmentConfig(enabled=False),
            encoder=EncoderConfig.tiny_conv(),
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
    reject_unknown(values, {*CONFIG_SECTIONS, "preset"}, what="config sections", path=path)
    return values


def apply_overrides(config: RunConfig, overrides: Mapping[str, Mapping[str, Any]]) -> RunConfig:
    """``config`` with ``{section: {name: value}}`` overrides applied (config file, then CLI flags)."""
    reject_unknown(overrides, {*CONFIG_SECTIONS, "preset"}, what="config sections")
    values = config.to_dict()
    for section, changes in overrides.items():
        if section == "preset":
            continue
        if not isinstance(changes, Mapping):
            raise ConfigError(f"config section {section!r} must be a table of settings (got {changes!r})")
        values[section] = {**values[section], **changes}
    return RunConfig.from_dict(values)  # RunConfig fits the generator to a changed encoder


RUNTIME_FIELDS = (
    "max_steps",
    "num_workers",
    "prefetch_batches",
    "device",
    "log_every_steps",
    "checkpoint_every_minutes",
    "frame_cache_gib",
)
"""Train settings that do not change what is learned; a resumed run may change them."""


def without_runtime(config: RunConfig) -> dict[str, Any]:
    """``config.to_dict()`` without :data:`RUNTIME_FIELDS`: what a resumed run must keep."""
    values = config.to_dict()
    for name in RUNTIME_FIELDS:
        values["train"].pop(name)
    return values


__all__ = [
    "CONFIG_SECTIONS",
    "PRECISIONS",
    "PRESETS",
    "RUNTIME_FIELDS",
    "RunConfig",
    "TrainConfig",
    "apply_overrides",
    "autocast_context",
    "load_config_file",
    "preset_config",
    "without_runtime",
]
