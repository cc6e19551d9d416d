"""Several wrist cameras in one store: UMI's per-camera key names and the ``--cameras`` list.

UMI's bimanual layout (its ``umi_bimanual`` task config) numbers cameras and robots from 0:
``camera{i}_rgb``, ``camera{i}_tactile``, ``robot{i}_eef_pos``, … Camera ``i`` is the wrist camera
of gripper ``i``. A key of another camera is the camera-0 key with ``camera0_`` replaced
(``camera0_tactile_latent`` → ``camera1_tactile_latent``). Imports nothing: ``felt --help`` stays
instant.
"""

from __future__ import annotations

import re
from collections.abc import Iterable

MAX_CAMERAS = 4
"""The most wrist cameras one episode may hold (issue 39's raw layout)."""
_CAMERA_KEY = re.compile(r"^camera(\d+)_(.+)$")
_CAMERA_NAME = re.compile(r"(^|\.)(camera|robot)\d+(?=_|$)")  # in a key or a LeRobot feature name


def rgb_key(camera: int) -> str:
    """``camera{i}_rgb``."""
    return f"camera{camera}_rgb"


def tactile_key(camera: int) -> str:
    """``camera{i}_tactile``."""
    return f"camera{camera}_tactile"


def camera_of(key: str) -> int | None:
    """The camera a ``camera{i}_…`` key belongs to; None for any other key."""
    match = _CAMERA_KEY.match(key)
    return int(match.group(1)) if match else None


def key_for_camera(key: str, camera: int) -> str:
    """``key`` for camera ``camera``: ``camera0_tactile`` → ``camera1_tactile``,
    ``observation.images.camera0`` → ``observation.images.camera1`` (a LeRobot feature), and its
    gripper's: ``robot0_gripper_width`` → ``robot1_gripper_width``.

    A key that names no camera is returned unchanged for camera 0 and refused (ValueError) for another.
    """
    if _CAMERA_NAME.search(key) is None:
        if camera == 0:
            return key
        raise ValueError(f"{key!r} names no camera (camera{{i}}_...), so it has no camera{camera} form")
    return _CAMERA_NAME.sub(lambda m: f"{m.group(1)}{m.group(2)}{camera}", key, count=1)


def cameras_with(keys: Iterable[str], suffix: str) -> tuple[int, ...]:
    """The cameras ``i`` for which ``camera{i}_{suffix}`` is among ``keys``, in order."""
    found = {c for k in keys if (c := camera_of(k)) is not None and k == f"camera{c}_{suffix}"}
    return tuple(sorted(found))


def parse_cameras(text: str) -> tuple[int, ...]:
    """``"0,1"`` → ``(0, 1)``: distinct camera numbers, 0 ≤ i < :data:`MAX_CAMERAS`; ValueError if not."""
    parts = [p.strip() for p in text.split(",") if p.strip()]
    if not parts:
        raise ValueError("no camera given (e.g. --cameras 0,1)")
    cameras: list[int] = []
    for part in parts:
        if not part.isdigit() or int(part) >= MAX_CAMERAS:
            raise ValueError(f"{part!r} is not a camera number 0..{MAX_CAMERAS - 1} (e.g. --cameras 0,1)")
        if int(part) in cameras:
            raise ValueError(f"camera {part} is named twice")
        cameras.append(int(part))
    return tuple(cameras)
