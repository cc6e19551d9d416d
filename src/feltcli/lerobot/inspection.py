"""`felt inspect` on a LeRobot v3.0 dataset: its episodes, features and their statistics.

The statistics are the dataset's own ``meta/stats.json`` (LeRobot's min / max / mean / std over
every frame, per feature), reduced to one number each over a feature's dimensions, as
:mod:`feltcli.store.key_stats` gives them for a replay buffer. Nothing is decoded or written.
"""

from __future__ import annotations

import os
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from feltcli.lerobot.layout import LeRobotDir


@dataclass
class FeatureInfo:
    name: str
    dtype: str
    shape: list[int]
    stats: dict[str, float] | None  # min / max / mean / std over all dimensions; None: not recorded


@dataclass
class LeRobotInspection:
    path: str
    codebase_version: str
    robot_type: str | None
    fps: int
    n_episodes: int
    n_frames: int
    episode_lengths: dict[str, float]
    tasks: list[str]
    features: list[FeatureInfo] = field(default_factory=list)
    episode_names: list[str] = field(default_factory=list)
    store_fps: float | None = None  # a felt export's exact source rate (info.json's fps is an integer)

    def to_dict(self) -> dict[str, Any]:
        return {"format": "lerobot", **asdict(self)}


def _reduced(stats: dict[str, Any] | None) -> dict[str, float] | None:
    """Per-dimension LeRobot statistics → one min / max / mean / std for the whole feature."""
    if not stats or not all(k in stats for k in ("min", "max", "mean", "std")):
        return None
    low, high = np.asarray(stats["min"], float), np.asarray(stats["max"], float)
    mean, std = np.asarray(stats["mean"], float), np.asarray(stats["std"], float)
    overall = float(mean.mean())
    # the pooled variance of equally many values per dimension: within-dimension + between-means
    variance = float((std**2).mean() + ((mean - overall) ** 2).mean())
    return {"min": float(low.min()), "max": float(high.max()), "mean": overall, "std": variance**0.5}


def inspect_lerobot(path: str | os.PathLike[str]) -> LeRobotInspection:
    """Describe the LeRobot dataset at ``path`` from its metadata (never writes)."""
    ds = LeRobotDir.open(Path(path))
    stats = ds.stats() or {}
    lengths = np.array([e.length for e in ds.episodes], dtype=float)
    features = [
        FeatureInfo(name, str(f.get("dtype")), list(f.get("shape", [])), _reduced(stats.get(name)))
        for name, f in ds.features.items()
    ]
    return LeRobotInspection(
        path=str(path),
        codebase_version=str(ds.info.get("codebase_version")),
        robot_type=ds.info.get("robot_type"),
        fps=ds.fps,
        n_episodes=ds.n_episodes,
        n_frames=ds.n_frames,
        episode_lengths={
            "min": float(lengths.min()) if len(lengths) else 0.0,
            "median": float(np.median(lengths)) if len(lengths) else 0.0,
            "max": float(lengths.max()) if len(lengths) else 0.0,
        },
        tasks=list(ds.tasks),
        features=features,
        episode_names=ds.episode_names,
        store_fps=ds.store_fps,
    )
