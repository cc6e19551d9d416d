"""Small real replay-buffer stores with tactile (and optionally RGB) data: the one store writer of the
test helpers (:func:`write_episodes`), random tactile frames and predictions for the metrics tests."""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path

import numpy as np

from feltcli.base.defaults import TACTILE_SHAPE
from feltcli.store.replay_buffer import ReplayBuffer


def write_episodes(path: Path, episodes: Iterable[dict[str, np.ndarray]], names: Iterable[str]) -> Path:
    """A new store at ``path`` with one episode per dict of key → rows, named by ``names``."""
    with ReplayBuffer.create(path) as rb:
        for episode, name in zip(episodes, names, strict=True):
            rb.add_episode(episode, name=name)
    return path


def synthetic_tactile(n: int, rng: np.random.Generator, *, contact_rate: float = 0.5) -> np.ndarray:
    """``(n, 12, 64)`` float32 in [0, 1]: sparse noise plus, on some frames, a pressed blob per pad."""
    shape = (n, *TACTILE_SHAPE)
    tactile = np.where(rng.random(shape) < 0.03, rng.random(shape) * 0.3, 0.0).astype(np.float32)
    for i in np.flatnonzero(rng.random(n) < contact_rate):
        for pad in np.flatnonzero(rng.random(2) < 0.7):
            r, c = rng.integers(0, 8), rng.integers(0, 27) + 32 * pad
            tactile[i, r : r + 4, c : c + 5] = rng.uniform(0.15, 1.0)
    return tactile


def noisy_prediction(gt: np.ndarray, rng: np.random.Generator, scale: float = 0.1) -> np.ndarray:
    """A prediction near ``gt``: scaled, noisy, with some negative values (predictions can go below 0)."""
    return (gt * rng.uniform(0.6, 1.4) + rng.normal(0.0, scale, gt.shape)).astype(np.float32)


def write_store(
    path: Path,
    tactile_episodes: list[np.ndarray],
    *,
    key: str = "camera0_tactile",
    rgb_episodes: list[np.ndarray] | None = None,
    timestamps: list[np.ndarray] | None = None,
) -> Path:
    """A store with one episode per array (plus RGB frames / timestamps when given)."""
    episodes = []
    for i, tactile in enumerate(tactile_episodes):
        episode = {key: tactile}
        if rgb_episodes is not None:
            episode["camera0_rgb"] = rgb_episodes[i]
        if timestamps is not None:
            episode["timestamp"] = timestamps[i]
        episodes.append(episode)
    return write_episodes(path, episodes, [f"demo_{i}" for i in range(len(episodes))])


def add_prediction_key(path: Path, key: str, values: np.ndarray, *, chunk_rows: int | None = None) -> None:
    """Write ``values`` (all rows) as an added key, the way baselines and felt augment do."""
    with ReplayBuffer.open(path, "a") as rb:
        writer = rb.add_key(key, row_shape=values.shape[1:], dtype=values.dtype, chunk_rows=chunk_rows)
        step = writer.chunk_rows * 4
        for lo in range(0, len(values), step):
            writer.append(values[lo : lo + step])
        writer.finish()
