"""Per-key value statistics (min / max / mean / std over every value), streamed block by block.

``felt inspect`` shows them so a scale error (tactile in raw ADC counts, not 0–1), a dead stream
(std 0) or NaNs are visible before training. Memory is one block of rows; the mean and variance
are merged over blocks with Chan et al.'s pairwise update, so a long store loses no precision to a
running sum of squares. Image keys are not decoded (it would take minutes on a large store, and
pixel statistics say little): they are listed as skipped.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from feltcli.store.replay_buffer import ReplayBuffer

STATS_BLOCK_ROWS = 4096


@dataclass
class KeyStats:
    """The statistics of one key's finite values; ``nonfinite`` counts NaN / inf values left out."""

    count: int = 0
    min: float = math.nan
    max: float = math.nan
    mean: float = math.nan
    std: float = math.nan
    nonfinite: int = 0
    _m2: float = 0.0

    def add(self, block: np.ndarray) -> None:
        values = np.asarray(block, dtype=np.float64).ravel()
        finite = values[np.isfinite(values)]
        self.nonfinite += int(values.size - finite.size)
        if not finite.size:
            return
        n_b, mean_b = finite.size, float(finite.mean())
        m2_b = float(((finite - mean_b) ** 2).sum())
        if self.count == 0:
            self.count, self.mean, self._m2 = n_b, mean_b, m2_b
            self.min, self.max = float(finite.min()), float(finite.max())
        else:
            n = self.count + n_b
            delta = mean_b - self.mean
            self.mean += delta * n_b / n
            self._m2 += m2_b + delta * delta * self.count * n_b / n
            self.count = n
            self.min, self.max = min(self.min, float(finite.min())), max(self.max, float(finite.max()))
        self.std = math.sqrt(self._m2 / self.count)

    def to_dict(self) -> dict[str, float | int]:
        return {"count": self.count, "min": self.min, "max": self.max, "mean": self.mean, "std": self.std,
                "nonfinite": self.nonfinite}  # fmt: skip


def is_image_key(rb: ReplayBuffer, key: str) -> bool:
    """A key of camera frames: uint8 rows of height × width × channels."""
    return rb.dtype(key) == np.uint8 and len(rb.row_shape(key)) == 3


def key_statistics(rb: ReplayBuffer, keys: list[str] | None = None) -> dict[str, KeyStats | None]:
    """Statistics of each key (``None`` for an image key, which is not read)."""
    out: dict[str, KeyStats | None] = {}
    for key in rb.keys() if keys is None else keys:
        if is_image_key(rb, key):
            out[key] = None
            continue
        stats = KeyStats()
        for _, block in rb.iter_blocks(key, block_rows=STATS_BLOCK_ROWS):
            stats.add(block)
        out[key] = stats
    return out
