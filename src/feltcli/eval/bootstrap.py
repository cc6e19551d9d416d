"""Confidence intervals by a cluster bootstrap: episodes resampled with replacement.

Not in the paper (it reports point values); every figure of ``felt metrics`` is a ratio of
per-episode sums, so each resample's value is that ratio over the resampled episodes.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np


@dataclass
class MetricValue:
    """One figure: the pooled value, its bootstrap interval, and how many frames (or steps) it counts."""

    value: float
    ci_low: float = math.nan
    ci_high: float = math.nan
    count: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in asdict(self).items()
        }


def episode_resample_weights(n_episodes: int, resamples: int, seed: int) -> np.ndarray:
    """``(resamples, n_episodes)`` counts: how often each episode is drawn in each resample.

    Drawing ``n_episodes`` episodes with replacement is a multinomial draw of the counts.
    """
    if n_episodes == 0:
        return np.zeros((resamples, 0))
    rng = np.random.default_rng(seed)
    return rng.multinomial(n_episodes, np.full(n_episodes, 1.0 / n_episodes), size=resamples).astype(
        np.float64
    )


def bootstrap_ratio_ci(
    numerators: np.ndarray, denominators: np.ndarray, weights: np.ndarray, confidence: float = 0.95
) -> tuple[float, float]:
    """Percentile interval of ``sum(num) / sum(den)`` over episode resamples (cluster bootstrap).

    ``numerators`` / ``denominators`` are per-episode sums (e.g. sum of energy ratios and the number
    of valid frames), so each resample's value is the pooled metric of the resampled episodes,
    exactly as the point estimate pools all frames. Resamples whose denominator is 0 (no valid frame
    drawn) are left out. NaN when fewer than two episodes or no usable resample.
    """
    if weights.shape[0] == 0 or weights.shape[1] < 2:
        return math.nan, math.nan
    num = weights @ numerators
    den = weights @ denominators
    ok = den > 0
    if not ok.any():
        return math.nan, math.nan
    values = num[ok] / den[ok]
    alpha = (1.0 - confidence) / 2.0
    low, high = np.quantile(values, [alpha, 1.0 - alpha])
    return float(low), float(high)


def bootstrap_median_ci(
    values: np.ndarray,
    episode: np.ndarray,
    weights: np.ndarray,
    confidence: float = 0.95,
    *,
    resamples_per_pass: int = 64,
) -> tuple[float, float]:
    """Percentile interval of the median of pooled ``values`` over episode resamples.

    ``episode[i]`` is the episode of ``values[i]``; in a resample each value counts as often as its
    episode was drawn (``weights``, :func:`episode_resample_weights`), and the resample's median is
    the lower weighted median. NaN when fewer than two episodes or no value.
    """
    values = np.asarray(values, dtype=np.float64)
    if weights.shape[0] == 0 or weights.shape[1] < 2 or len(values) == 0:
        return math.nan, math.nan
    order = np.argsort(values, kind="stable")
    sorted_values, sorted_episode = values[order], np.asarray(episode, dtype=np.int64)[order]
    medians = []
    for lo in range(0, weights.shape[0], resamples_per_pass):  # bounded memory: pass x values
        w = weights[lo : lo + resamples_per_pass][:, sorted_episode]
        cumulative = np.cumsum(w, axis=1)
        total = cumulative[:, -1]
        ok = total > 0
        at = np.argmax(cumulative >= total[:, None] / 2.0, axis=1)
        medians.append(sorted_values[at[ok]])
    drawn = np.concatenate(medians)
    if len(drawn) == 0:
        return math.nan, math.nan
    alpha = (1.0 - confidence) / 2.0
    low, high = np.quantile(drawn, [alpha, 1.0 - alpha])
    return float(low), float(high)
