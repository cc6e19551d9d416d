"""The estimators on arrays built from formulas: a known lag comes back, a still log says why not."""

from __future__ import annotations

import numpy as np

from feltcli.latency.estimate import Reference, pool_latencies, tactile_latency
from feltcli.latency.search import LagWindow


def _grasp_width(t: np.ndarray) -> np.ndarray:
    """Open 0.08 m, closes to 0.03 m between 1 and 2 s, holds, opens between 3 and 4 s."""
    closing = np.clip(t - 1.0, 0.0, 1.0) - np.clip(t - 3.0, 0.0, 1.0)
    return 0.08 - 0.05 * closing


def _reference(width=_grasp_width) -> Reference:  # noqa: ANN001 - a function of time
    t = np.arange(0.0, 5.0, 1 / 60)
    return Reference(t, width(t), np.zeros((len(t), 3)), np.zeros((len(t), 3)))


def _pad(times_s: np.ndarray, latency_s: float, size_m: float = 0.045) -> np.ndarray:
    """Pads that press in proportion to how far the fingers close past the object's size."""
    squeeze = np.clip((size_m - _grasp_width(times_s - latency_s)) / 0.015, 0.0, 1.0)
    values = np.zeros((len(times_s), 12, 32), dtype=np.float32)
    values[:, 3:9, 10:20] = squeeze[:, None, None]
    return values + np.random.default_rng(1).uniform(0, 0.002, values.shape).astype(np.float32)


def test_tactile_latency_recovers_a_known_lag_from_both_pads() -> None:
    latency = 0.047
    left_t = np.arange(0.0, 5.0, 1 / 23) + latency
    right_t = np.arange(0.01, 5.0, 1 / 23) + latency
    fit = tactile_latency(
        left_t, _pad(left_t, latency), right_t, _pad(right_t, latency), _reference(), LagWindow(0.02)
    )
    assert fit.status == "ok"
    assert abs(fit.latency_s - latency) < 0.005


def test_tactile_latency_of_a_still_gripper_says_no_grasp() -> None:
    t = np.arange(0.0, 5.0, 1 / 23)
    fit = tactile_latency(
        t, _pad(t, 0.0), t, _pad(t, 0.0), _reference(lambda t: 0.08 + 0 * t), LagWindow(0.02)
    )
    assert fit.status == "undetermined" and fit.reason.startswith("no grasp") and "no motion" in fit.reason


def test_pooling_one_episode_gives_its_own_standard_error_as_the_interval() -> None:
    pooled = pool_latencies([0.25], [0.002])
    assert pooled.estimate_s == 0.25 and pooled.episodes_used == 1
    lo, hi = pooled.ci95_s
    assert abs(lo - (0.25 - 1.96 * 0.002)) < 4e-4 and abs(hi - (0.25 + 1.96 * 0.002)) < 4e-4


def test_pooling_never_reports_a_negative_latency() -> None:
    pooled = pool_latencies([-0.002, 0.001], [0.001, 0.001])
    assert pooled.estimate_s == 0.0 and pooled.ci95_s[0] == 0.0


def test_pooling_no_episode_gives_no_estimate() -> None:
    pooled = pool_latencies([], [])
    assert (pooled.estimate_s, pooled.ci95_s, pooled.episodes_used) == (None, None, 0)
