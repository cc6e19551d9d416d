"""Phases 1 and 2 of ``felt augment`` (:mod:`feltcli.augment.run`): open the target, choose the
checkpoint. Every refusal about the input, the key or the model happens here, before anything is
written; under torchrun every rank does both and the ranks agree on the outcome.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from feltcli.augment.checkpoint_choice import check_run_warnings, key_settings, resolve_checkpoint
from feltcli.augment.config import AugmentConfig
from feltcli.augment.formats import open_format
from feltcli.augment.protocols import FrameSource, KeyTarget
from feltcli.base.errors import CheckpointError, InputError
from feltcli.model.inference import TactileGenerator


@dataclass
class OpenedTarget:
    """Phase 1's result: the input's frames and where the key goes."""

    config: AugmentConfig  # with the format's key names
    source: FrameSource
    target: KeyTarget


@dataclass
class Inputs:
    """What every rank checks and loads before anything is written (phase 2's result)."""

    source: FrameSource
    target: KeyTarget
    config: AugmentConfig  # with the generator's device and precision, and the format's key names
    generator: TactileGenerator
    settings: dict[str, Any]
    row_shape: tuple[int, ...]
    dtype: np.dtype
    warnings: list[str] = field(default_factory=list)  # what the checkpoint's run recorded


def stored_dtype(config: AugmentConfig) -> np.dtype:
    """fp32 tactile images; float16 latent maps (the issue's storage format); fp32 pooled vectors (tiny)."""
    if config.output_kind == "latent":
        return np.dtype(np.float16)
    return np.dtype(np.float32)


def open_target(store: str | os.PathLike[str], config: AugmentConfig) -> OpenedTarget:
    """1. The format of ``store`` (:mod:`~feltcli.augment.formats`): its frames and its key target,
    with the target's refusals (e.g. recorded data under the key) before any copy or model load."""
    config, source, target = open_format(Path(store), config)
    target.check(config)
    return OpenedTarget(config, source, target)


def choose_checkpoint(
    opened: OpenedTarget,
    checkpoint: str | os.PathLike[str] | None,
    runs_dir: str | os.PathLike[str] | None,
    generator: TactileGenerator | None,
) -> Inputs:
    """2. The generator (``generator``, else the checkpoint :func:`resolve_checkpoint` finds), checked
    against the frames; what the key records and the shape and type of its rows."""
    config, source, target = opened.config, opened.source, opened.target
    warnings: list[str] = []
    if generator is None:
        path = resolve_checkpoint(checkpoint, runs_dir=runs_dir)
        warnings = check_run_warnings(path, force=config.force)  # before the model loads
        generator = TactileGenerator.from_checkpoint(
            path,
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
        source,
        target,
        config,
        generator,
        settings,
        tuple(shapes[config.output_kind]),
        stored_dtype(config),
        warnings,
    )


__all__ = ["Inputs", "OpenedTarget", "choose_checkpoint", "open_target", "stored_dtype"]
