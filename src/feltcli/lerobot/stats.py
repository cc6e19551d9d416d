"""Feature statistics computed as LeRobot computes them (``meta/stats.json``, per-episode ``stats/*``).

Written from ``lerobot/datasets/compute_stats.py`` of lerobot 0.4.4 (the loader felt targets), so a
dataset felt writes normalises in a LeRobot policy exactly as if LeRobot had recorded it:

- every numeric feature of an episode is reduced over its first axis *after* LeRobot's
  ``batch.reshape(-1, shape[-1])``: a ``(N,)`` column gives ``(1,)`` statistics, ``(N, D)`` gives
  ``(D,)``, and a ``(N, 12, 64)`` tactile image gives ``(64,)`` (one value per column, over frames and
  rows); ``count`` is ``N``;
- min, max, mean, std (population, from the running mean of squares) and the quantiles q01, q10,
  q50, q90, q99 read off a 5000-bin histogram between the batch's min and max (``RunningQuantileStats``);
- video features: a fixed sample of each episode's frames (:func:`sample_indices`), strided down
  when a side is 300 px or more, per-channel statistics divided by 255, shape ``(3, 1, 1)``;
- ``stats.json`` aggregates the episodes: min of mins, max of maxes, count-weighted mean, the
  parallel-variance std, count-weighted quantiles.

One deliberate difference: lerobot 0.4.4 squares uint8 pixels without promoting them (``batch**2``
wraps modulo 256, so its image ``std`` is wrong, often 0); later LeRobot promotes the batch to at least
float32 first, and so does this module, for every dtype.

Pixels are counted exactly per value (:class:`PixelStats`): 256 counts per channel give the same
min, max, mean, std and histogram quantiles as LeRobot's pass over the sampled frames, in constant
memory. Numeric features are held per episode up to a budget and reduced in one update, as LeRobot
does; an episode past the budget is reduced block by block (LeRobot's own streaming path), where the
quantiles are the running histogram's estimate.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

QUANTILES: tuple[float, ...] = (0.01, 0.10, 0.50, 0.90, 0.99)
QUANTILE_KEYS: tuple[str, ...] = tuple(f"q{int(q * 100):02d}" for q in QUANTILES)
HISTOGRAM_BINS = 5000
IMAGE_DOWNSAMPLE_FROM_PX = 300
IMAGE_DOWNSAMPLE_TARGET_PX = 150
EPISODE_BUDGET_BYTES = 256 << 20
"""Rows of one numeric feature held per episode before they are reduced block by block."""

Stats = dict[str, np.ndarray]


def _promote(batch: np.ndarray) -> np.ndarray:
    return batch.astype(np.result_type(batch.dtype, np.float32), copy=False)


class RunningQuantileStats:
    """LeRobot's running statistics over vectors (all axes but the last are batch axes)."""

    def __init__(self, bins: int = HISTOGRAM_BINS):
        self.bins = bins
        self.count = 0
        self._mean: np.ndarray | None = None
        self._mean_sq: np.ndarray | None = None
        self._min: np.ndarray | None = None
        self._max: np.ndarray | None = None
        self._hist: list[np.ndarray] = []
        self._edges: list[np.ndarray] = []

    def update(self, batch: np.ndarray) -> None:
        batch = _promote(np.asarray(batch))
        batch = batch.reshape(-1, batch.shape[-1])
        n, width = batch.shape
        if self.count == 0:
            self._mean = np.mean(batch, axis=0)
            self._mean_sq = np.mean(batch**2, axis=0)
            self._min, self._max = np.min(batch, axis=0), np.max(batch, axis=0)
            self._hist = [np.zeros(self.bins) for _ in range(width)]
            self._edges = [
                np.linspace(self._min[i] - 1e-10, self._max[i] + 1e-10, self.bins + 1) for i in range(width)
            ]
        else:
            assert self._mean is not None and self._mean_sq is not None
            assert self._min is not None and self._max is not None
            if width != self._mean.size:
                raise ValueError(f"vectors of length {width}, expected {self._mean.size}")
            new_max, new_min = np.max(batch, axis=0), np.min(batch, axis=0)
            changed = bool(np.any(new_max > self._max) or np.any(new_min < self._min))
            self._max, self._min = np.maximum(self._max, new_max), np.minimum(self._min, new_min)
            if changed:
                self._rebin()
        self.count += n
        self._mean += (np.mean(batch, axis=0) - self._mean) * (n / self.count)
        self._mean_sq += (np.mean(batch**2, axis=0) - self._mean_sq) * (n / self.count)
        for i in range(width):
            self._hist[i] += np.histogram(batch[:, i], bins=self._edges[i])[0]

    def _rebin(self) -> None:
        assert self._min is not None and self._max is not None
        for i in range(len(self._hist)):
            padding = (self._max[i] - self._min[i]) * 1e-10
            edges = np.linspace(self._min[i] - padding, self._max[i] + padding, self.bins + 1)
            centres = (self._edges[i][:-1] + self._edges[i][1:]) / 2
            hist = np.zeros(self.bins)
            for centre, count in zip(centres, self._hist[i], strict=True):
                if count > 0:
                    hist[min(max(np.searchsorted(edges, centre) - 1, 0), self.bins - 1)] += count
            self._hist[i], self._edges[i] = hist, edges

    def statistics(self) -> Stats:
        if self.count < 2:
            raise ValueError("statistics need at least 2 vectors")
        assert self._mean is not None and self._mean_sq is not None
        assert self._min is not None and self._max is not None
        stats: Stats = {
            "min": self._min.copy(),
            "max": self._max.copy(),
            "mean": self._mean.copy(),
            "std": np.sqrt(np.maximum(0, self._mean_sq - self._mean**2)),
            "count": np.array([self.count]),
        }
        for key, q in zip(QUANTILE_KEYS, QUANTILES, strict=True):
            stats[key] = np.array(
                [_quantile(h, e, q * self.count) for h, e in zip(self._hist, self._edges, strict=True)]
            )
        return stats


def _quantile(hist: np.ndarray, edges: np.ndarray, target: float) -> float:
    cumsum = np.cumsum(hist)
    idx = int(np.searchsorted(cumsum, target))
    if idx == 0:
        return float(edges[0])
    if idx >= len(cumsum):
        return float(edges[-1])
    before = cumsum[idx - 1]
    inside = cumsum[idx] - before
    if inside == 0:
        return float(edges[idx])
    return float(edges[idx] + (target - before) / inside * (edges[idx + 1] - edges[idx]))


def _basic_stats(rows: np.ndarray, count: int) -> Stats:
    """LeRobot's statistics of fewer than 2 vectors: the quantiles are the mean."""
    rows = _promote(rows)
    stats: Stats = {
        "min": np.min(rows, axis=0),
        "max": np.max(rows, axis=0),
        "mean": np.mean(rows, axis=0),
        "std": np.std(rows, axis=0),
        "count": np.array([count]),
    }
    for key in QUANTILE_KEYS:
        stats[key] = stats["mean"].copy()
    return stats


def feature_stats(values: np.ndarray) -> Stats:
    """One episode's statistics of a numeric feature ``(N, ...)``, as ``compute_episode_stats``."""
    values = np.asarray(values)
    n = values.shape[0]
    rows = values.reshape(-1, 1) if values.ndim == 1 else values
    flat = rows.reshape(-1, rows.shape[-1])
    if flat.shape[0] < 2:
        stats = _basic_stats(flat, n)
    else:
        running = RunningQuantileStats()
        running.update(rows)
        stats = running.statistics()
        stats["count"] = np.array([n])
    if values.ndim == 1:  # keepdims for a (N,) column: (1,)
        stats = {k: v if k == "count" else np.asarray(v).reshape(1) for k, v in stats.items()}
    return stats


class FeatureStats:
    """One episode of a numeric feature, fed in blocks: one LeRobot update under the budget."""

    def __init__(self, budget_bytes: int = EPISODE_BUDGET_BYTES):
        self.budget_bytes = budget_bytes
        self._held: list[np.ndarray] = []
        self._held_bytes = 0
        self._running: RunningQuantileStats | None = None
        self._rows = 0
        self._ndim: int | None = None

    def add(self, block: np.ndarray) -> None:
        block = np.asarray(block)
        if not len(block):
            return
        self._ndim = block.ndim
        self._rows += len(block)
        self._held.append(block)
        self._held_bytes += block.nbytes
        if self._held_bytes > self.budget_bytes:
            self._flush()

    def _flush(self) -> None:
        if not self._held:
            return
        rows = np.concatenate(self._held)
        rows = rows.reshape(-1, 1) if rows.ndim == 1 else rows
        if self._running is None:
            self._running = RunningQuantileStats()
        self._running.update(rows)
        self._held, self._held_bytes = [], 0

    def result(self) -> Stats:
        if self._rows == 0:
            raise ValueError("no rows")
        if self._running is None:
            return feature_stats(np.concatenate(self._held))
        self._flush()
        stats = self._running.statistics()
        stats["count"] = np.array([self._rows])
        if self._ndim == 1:
            stats = {k: v if k == "count" else np.asarray(v).reshape(1) for k, v in stats.items()}
        return stats


def estimate_num_samples(
    n: int, min_samples: int = 100, max_samples: int = 10_000, power: float = 0.75
) -> int:
    """How many frames of an episode of ``n`` frames LeRobot samples for image statistics."""
    if n < min_samples:
        min_samples = n
    return max(min_samples, min(int(n**power), max_samples))


def sample_indices(n: int) -> np.ndarray:
    """The frames LeRobot samples (evenly spaced, rounded), possibly with repeats for short episodes."""
    return np.round(np.linspace(0, n - 1, estimate_num_samples(n))).astype(int)


def downsample_stride(height: int, width: int) -> int:
    """LeRobot's ``auto_downsample_height_width`` stride (1: the frame is used whole)."""
    if max(width, height) < IMAGE_DOWNSAMPLE_FROM_PX:
        return 1
    return (
        int(width / IMAGE_DOWNSAMPLE_TARGET_PX)
        if width > height
        else int(height / IMAGE_DOWNSAMPLE_TARGET_PX)
    )


class PixelStats:
    """Exact per-channel counts of 8-bit pixel values over an episode's sampled frames.

    Feed it the frames of :func:`sample_indices` (HWC uint8, a frame sampled twice counts twice);
    :meth:`result` equals LeRobot's statistics of the same pixels, divided by 255, shape (C, 1, 1).
    """

    def __init__(self, channels: int = 3):
        self.counts = np.zeros((channels, 256), dtype=np.int64)
        self.frames = 0

    def add(self, frame: np.ndarray, times: int = 1) -> None:
        stride = downsample_stride(frame.shape[0], frame.shape[1])
        pixels = frame[::stride, ::stride].reshape(-1, frame.shape[-1])
        for c in range(self.counts.shape[0]):
            self.counts[c] += times * np.bincount(pixels[:, c], minlength=256)
        self.frames += times

    def result(self) -> Stats:
        values = np.arange(256, dtype=np.float64)
        channels = self.counts.shape[0]
        n_pixels = int(self.counts[0].sum())
        out: dict[str, list[float]] = {k: [] for k in ("min", "max", "mean", "std", *QUANTILE_KEYS)}
        for c in range(channels):
            counts = self.counts[c]
            present = np.flatnonzero(counts)
            lo, hi = float(present[0]), float(present[-1])
            mean = float(np.dot(counts, values) / n_pixels)
            mean_sq = float(np.dot(counts, values**2) / n_pixels)
            out["min"].append(lo)
            out["max"].append(hi)
            out["mean"].append(mean)
            if n_pixels < 2:
                out["std"].append(0.0)
                for key in QUANTILE_KEYS:
                    out[key].append(mean)
                continue
            out["std"].append(float(np.sqrt(max(0.0, mean_sq - mean**2))))
            edges = np.linspace(lo - 1e-10, hi + 1e-10, HISTOGRAM_BINS + 1)
            hist = np.histogram(values[present], bins=edges, weights=counts[present])[0]
            for key, q in zip(QUANTILE_KEYS, QUANTILES, strict=True):
                out[key].append(_quantile(hist, edges, q * n_pixels))
        stats: Stats = {k: (np.array(v) / 255.0).reshape(channels, 1, 1) for k, v in out.items()}
        stats["count"] = np.array([self.frames])
        return stats


def aggregate_feature_stats(episodes: Sequence[Mapping[str, np.ndarray]]) -> Stats:
    """One feature's statistics over episodes (``aggregate_feature_stats`` of lerobot 0.4.4)."""
    means = np.stack([np.asarray(s["mean"], dtype=np.float64) for s in episodes])
    variances = np.stack([np.asarray(s["std"], dtype=np.float64) ** 2 for s in episodes])
    counts = np.stack([np.asarray(s["count"]) for s in episodes])
    total = counts.sum(axis=0)
    while counts.ndim < means.ndim:
        counts = np.expand_dims(counts, axis=-1)
    mean = (means * counts).sum(axis=0) / total
    variance = ((variances + (means - mean) ** 2) * counts).sum(axis=0) / total
    out: Stats = {
        "min": np.min(np.stack([np.asarray(s["min"]) for s in episodes]), axis=0),
        "max": np.max(np.stack([np.asarray(s["max"]) for s in episodes]), axis=0),
        "mean": mean,
        "std": np.sqrt(variance),
        "count": total,
    }
    for key in QUANTILE_KEYS:
        if all(key in s for s in episodes):
            values = np.stack([np.asarray(s[key], dtype=np.float64) for s in episodes])
            out[key] = (values * counts).sum(axis=0) / total
    return out


def aggregate_stats(episodes: Sequence[Mapping[str, Mapping[str, np.ndarray]]]) -> dict[str, Stats]:
    """``stats.json`` from per-episode statistics: every feature any episode has."""
    keys = sorted({key for stats in episodes for key in stats})
    return {key: aggregate_feature_stats([s[key] for s in episodes if key in s]) for key in keys}


def to_json(stats: Mapping[str, Mapping[str, Any]]) -> dict[str, dict[str, Any]]:
    """Nested lists and plain numbers, as LeRobot's ``serialize_dict`` writes them."""
    return {
        feature: {name: np.asarray(value).tolist() for name, value in values.items()}
        for feature, values in stats.items()
    }


def from_json(stats: Mapping[str, Mapping[str, Any]]) -> dict[str, Stats]:
    return {
        feature: {name: np.asarray(value) for name, value in values.items()}
        for feature, values in stats.items()
    }


__all__ = [
    "QUANTILE_KEYS",
    "FeatureStats",
    "PixelStats",
    "RunningQuantileStats",
    "aggregate_feature_stats",
    "aggregate_stats",
    "downsample_stride",
    "feature_stats",
    "from_json",
    "sample_indices",
    "to_json",
]
