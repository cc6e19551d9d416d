"""Confidence intervals by a cluster bootstrap: episodes resampled with replacement.

Not in the paper (it reports point values); every figure of ``felt metrics`` is a ratio of
per-episode sums, so each resample's value is that ratio over the resampled episodes.
"""

from __future__ import annotations

import math

import numpy as np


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
