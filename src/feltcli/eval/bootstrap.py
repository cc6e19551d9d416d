"""Confidence intervals by a cluster bootstrap: episodes resampled with replacement.

Not in the paper (it reports point values); every figure of ``felt metrics`` is a ratio of
per-episode sums, so each resample's value is that ratio over the resampled episodes, or (the
contact events' median absolute error) the median of the resampled episodes' values, computed as the
point's median is. :func:`covering_interval` reports an interval only where it holds its point, and
says why not otherwise.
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
    ci_note: str | None = None  # why there is no interval, where there is a reason (NO_BOOTSTRAP, ...)

    def to_dict(self) -> dict[str, Any]:
        """Non-finite values as ``None``; ``ci_note`` only when there is one."""
        fields = asdict(self)
        if fields["ci_note"] is None:
            del fields["ci_note"]
        return {k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in fields.items()}


# Why a figure has no interval (MetricValue.ci_note); short, they stand in the table's CI column.
NO_BOOTSTRAP = "bootstrap off"
ONE_EPISODE = "one episode only"
POINT_OUTSIDE = "excludes the point"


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
    ``np.median`` of the values so repeated: of an even count, the mean of the two middle values, as
    the point estimate ``np.median(values)`` is (the resample drawing every episode once is the
    point). NaN when fewer than two episodes or no value.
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
        # The sorted, repeated sample's 0-based positions (total - 1) // 2 and total // 2: the values
        # at which the cumulative count first exceeds them (counts are whole numbers).
        lower = np.argmax(cumulative >= np.floor((total[:, None] - 1) / 2) + 1, axis=1)
        upper = np.argmax(cumulative >= np.floor(total[:, None] / 2) + 1, axis=1)
        medians.append((sorted_values[lower[ok]] + sorted_values[upper[ok]]) / 2)
    drawn = np.concatenate(medians)
    if len(drawn) == 0:
        return math.nan, math.nan
    alpha = (1.0 - confidence) / 2.0
    low, high = np.quantile(drawn, [alpha, 1.0 - alpha])
    return float(low), float(high)


def covering_interval(
    point: float, low: float, high: float, *, episodes_counted: int, resamples: int
) -> tuple[float, float, str | None]:
    """``(low, high, note)``: the percentile interval of a figure whose value is ``point``, or NaN
    bounds and why there is none.

    - ``resamples`` 0: :data:`NO_BOOTSTRAP`.
    - fewer than two episodes hold what the figure counts (``episodes_counted``: e.g. the episodes
      with a matched pair): every resample holds that one episode's data or nothing, so the interval
      would be the point itself, a precision resampling episodes cannot show: :data:`ONE_EPISODE`.
    - the interval excludes ``point`` beyond float rounding (a skewed, lumpy resample distribution,
      few episodes): :data:`POINT_OUTSIDE`. Within rounding (1e-9 relative) it is widened to hold it.

    A NaN ``point`` (nothing counted) has no interval and needs no reason.
    """
    if not math.isfinite(point):
        return math.nan, math.nan, None
    if resamples == 0:
        return math.nan, math.nan, NO_BOOTSTRAP
    if episodes_counted < 2:
        return math.nan, math.nan, ONE_EPISODE
    if not (math.isfinite(low) and math.isfinite(high)):
        return math.nan, math.nan, None
    rounding = 1e-9 * max(1.0, abs(point))
    if not low - rounding <= point <= high + rounding:
        return math.nan, math.nan, POINT_OUTSIDE
    return min(low, point), max(high, point), None
