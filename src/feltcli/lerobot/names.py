"""What a replay-buffer key is called in a LeRobot dataset, and the axis names of its feature."""

from __future__ import annotations

import re
from collections.abc import Sequence

from feltcli.base.defaults import TACTILE_SHAPE

IMAGE_NAMES = ["height", "width", "channels"]
_CAMERA_RGB = re.compile(r"^(camera\d+)_rgb$")
_CAMERA_TACTILE = re.compile(r"^(camera\d+)_tactile(?:_(.+))?$")
TACTILE_NAMES = ["rows", "columns"]
"""Axis names of a (12, 64) tactile image: 12 taxel rows; columns 0–31 the left pad, 32–63 the right."""
LATENT_NAMES = ["panel", "rows", "columns", "channels"]
_PADS_SHAPE = (2, TACTILE_SHAPE[0], TACTILE_SHAPE[1] // 2)  # latent maps: one 12×32 map per pad


def lerobot_name(key: str) -> str:
    """The LeRobot feature of a replay-buffer key: ``camera0_rgb`` → ``observation.images.camera0``,
    ``camera0_tactile[_x]`` → ``observation.tactile.camera0[_x]``; other keys keep their name."""
    if match := _CAMERA_RGB.match(key):
        return f"observation.images.{match.group(1)}"
    if match := _CAMERA_TACTILE.match(key):
        return f"observation.tactile.{match.group(1)}" + (f"_{match.group(2)}" if match.group(2) else "")
    return key


def tactile_names(shape: Sequence[int]) -> list[str] | None:
    """``names`` of a tactile feature: axis names of an image or latent maps, one per pooled dimension."""
    shape = tuple(shape)
    if shape == TACTILE_SHAPE:
        return list(TACTILE_NAMES)
    if len(shape) == 4 and shape[:3] == _PADS_SHAPE:
        return list(LATENT_NAMES)
    if len(shape) == 1 and shape[0] % 2 == 0:  # the pooled latent: left pad's mean, then the right's
        half = shape[0] // 2
        return [f"left_{i}" for i in range(half)] + [f"right_{i}" for i in range(half)]
    return [f"axis_{i}" for i in range(len(shape))] if len(shape) > 1 else None


__all__ = ["IMAGE_NAMES", "LATENT_NAMES", "TACTILE_NAMES", "lerobot_name", "tactile_names"]
