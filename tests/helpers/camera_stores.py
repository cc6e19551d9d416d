"""Stores with several wrist cameras (UMI's bimanual keys): ``camera{i}_rgb`` / ``camera{i}_tactile``
with different content per camera, ``robot{i}_*`` per gripper, one ``timestamp``."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from helpers.synthetic_tactile import synthetic_episode
from helpers.tactile_stores import write_episodes


def camera_episode(
    n: int,
    rng: np.random.Generator,
    *,
    frame: int,
    tactile_cameras: Sequence[int] = (0, 1),
    rgb_only_cameras: Sequence[int] = (),
) -> dict[str, np.ndarray]:
    """One episode: every camera its own synthetic scene (so camera1's frames and pads differ from
    camera0's), robot ``i`` for each camera ``i``."""
    episode: dict[str, np.ndarray] = {}
    for camera in sorted((*tactile_cameras, *rgb_only_cameras)):
        scene = synthetic_episode(n, rng, frame)
        episode[f"camera{camera}_rgb"] = scene["camera0_rgb"]
        if camera in tactile_cameras:
            episode[f"camera{camera}_tactile"] = scene["camera0_tactile"]
        episode[f"robot{camera}_eef_pos"] = rng.normal(0, 0.1, (n, 3)).astype(np.float32)
        episode[f"robot{camera}_eef_rot_axis_angle"] = rng.normal(0, 0.1, (n, 3)).astype(np.float32)
        episode[f"robot{camera}_gripper_width"] = rng.uniform(0.0, 0.08, (n, 1)).astype(np.float32)
        episode["timestamp"] = scene["timestamp"]
    return episode


def write_camera_store(
    path: Path,
    *,
    n_episodes: int = 4,
    frames_per_episode: int = 6,
    frame: int = 56,
    seed: int = 0,
    tactile_cameras: Sequence[int] = (0, 1),
    rgb_only_cameras: Sequence[int] = (),
) -> Path:
    """A store of ``n_episodes`` multi-camera episodes (``episode_000`` …)."""
    rng = np.random.default_rng(seed)
    episodes = (
        camera_episode(
            frames_per_episode,
            rng,
            frame=frame,
            tactile_cameras=tactile_cameras,
            rgb_only_cameras=rgb_only_cameras,
        )
        for _ in range(n_episodes)
    )
    return write_episodes(path, episodes, [f"episode_{e:03d}" for e in range(n_episodes)])
