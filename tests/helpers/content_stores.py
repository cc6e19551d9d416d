"""Small stores whose tactile content is known: clean episodes (a 23 Hz stream matched to 60 fps
frames, edge cells never touched, optionally every contact frame scaled to peak 1.0, as
Touch-in-the-Wild records) and episodes with one planted defect each."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import numpy as np

from feltcli.store.replay_buffer import ReplayBuffer

FPS = 60.0
TACTILE_HZ = 23.0
N_FRAMES = 240  # 4 s
BLOB_ROWS, BLOB_COLS = slice(3, 9), slice(8, 20)  # inside each pad: edge cells are never touched
GRASP = (0.25, 0.75)  # the fingers close over this part of the episode


def clean_episode(seed: int, *, n: int = N_FRAMES, normalise: bool = False) -> dict[str, np.ndarray]:
    """Both pads pressed in the middle half, noise below 0.04 otherwise, tactile sampled at 23 Hz
    and repeated onto 60 fps frames; the gripper closes 40 mm; every RGB frame differs."""
    rng = np.random.default_rng(seed)
    times = np.arange(n) / FPS
    samples = int(np.ceil(n / FPS * TACTILE_HZ)) + 1
    values = (rng.random((samples, 12, 64)) * 0.04).astype(np.float32)
    sample_t = np.arange(samples) / TACTILE_HZ
    grasped = (sample_t >= GRASP[0] * n / FPS) & (sample_t < GRASP[1] * n / FPS)
    for s in np.flatnonzero(grasped):
        for pad in (0, 1):
            cols = slice(BLOB_COLS.start + 32 * pad, BLOB_COLS.stop + 32 * pad)
            values[s, BLOB_ROWS, cols] = 0.5 + 0.2 * rng.random((6, 12))
        if normalise:
            values[s] /= values[s].max()
    tactile = values[np.floor(times * TACTILE_HZ).astype(int)]
    in_grasp = (times >= GRASP[0] * n / FPS) & (times < GRASP[1] * n / FPS)
    width = np.where(in_grasp, 0.04, 0.08) + rng.normal(0, 0.0002, n)
    return {
        "camera0_rgb": rng.integers(0, 256, (n, 16, 16, 3), dtype=np.uint8),
        "camera0_tactile": tactile,
        "robot0_gripper_width": width.astype(np.float32).reshape(n, 1),
        "timestamp": 1000.0 + times,
    }


def hot_patch(ep: dict[str, np.ndarray]) -> None:
    ep["camera0_tactile"][:, 1:3, 32 + 25 : 32 + 27] = 0.5  # 4 shorted cells of the right pad


def frozen_stretch(ep: dict[str, np.ndarray]) -> None:
    ep["camera0_tactile"][80:150, :, :32] = ep["camera0_tactile"][80, :, :32]  # left pad stuck ≈ 1.2 s


def drifting_baseline(ep: dict[str, np.ndarray]) -> None:
    n = len(ep["camera0_tactile"])
    ep["camera0_tactile"][:, :, 32:] += np.linspace(0.0, 0.1, n, dtype=np.float32)[:, None, None]


def one_sided(ep: dict[str, np.ndarray]) -> None:
    ep["camera0_tactile"][:, :, 32:] = np.minimum(ep["camera0_tactile"][:, :, 32:], 0.04)


def rgb_freeze(ep: dict[str, np.ndarray]) -> None:
    ep["camera0_rgb"][100:150] = ep["camera0_rgb"][100]  # ≈ 0.83 s of one frame


def no_contact(ep: dict[str, np.ndarray]) -> None:
    ep["camera0_tactile"][:] = np.minimum(ep["camera0_tactile"], 0.04)


def no_grasp(ep: dict[str, np.ndarray]) -> None:
    ep["robot0_gripper_width"][:] = 0.08 + 0.001 * np.sin(np.arange(len(ep["robot0_gripper_width"])))[:, None]


DEFECTS: dict[str, Callable[[dict[str, np.ndarray]], None]] = {
    "hot-cells": hot_patch,
    "frozen-tactile": frozen_stretch,
    "drift": drifting_baseline,
    "one-sided": one_sided,
    "frozen-rgb": rgb_freeze,
    "no-contact": no_contact,
    "no-grasp": no_grasp,
}


def write_episodes(path: Path, episodes: list[tuple[str, dict[str, np.ndarray]]]) -> Path:
    with ReplayBuffer.create(path) as rb:
        for name, episode in episodes:
            rb.add_episode(episode, name=name)
    return path


def defect_store(path: Path) -> tuple[Path, dict[str, list[str]]]:
    """Three clean episodes (one peak-normalised: flagged ``normalised-tactile``, nothing else) and
    one episode per defect; returns the expected flags by episode name."""
    episodes = [("clean_0", clean_episode(0)), ("clean_1", clean_episode(1, normalise=True))]
    expected: dict[str, list[str]] = {"clean_0": [], "clean_1": ["normalised-tactile"]}
    for k, (flag, plant) in enumerate(DEFECTS.items()):
        episode = clean_episode(10 + k)
        plant(episode)
        episodes.append((flag, episode))
        expected[flag] = [flag]
    episodes.append(("clean_2", clean_episode(2)))
    expected["clean_2"] = []
    return write_episodes(path, episodes), expected
