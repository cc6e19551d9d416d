"""Intervals that cover (issue 36): an estimate's interval is never narrower than what its samples can
time, and on example takes the pooled 95 % intervals hold the true latencies."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from feltcli.latency.estimate import Reference, gripper_moves, pool_latencies, rgb_resolution, tactile_latency
from feltcli.latency.run import measure_latencies
from feltcli.latency.search import LagFit, LagWindow, sampling_resolution
from feltcli.raw.demo import DemoConfig, generate_raw_dataset
from helpers.latency_recordings import forget_latencies

TACTILE_HZ = 23.0


def _grasp_width(t: np.ndarray) -> np.ndarray:
    """Open 0.08 m, closes to 0.03 m between 1 and 2 s, holds, opens between 3 and 4 s."""
    closing = np.clip(t - 1.0, 0.0, 1.0) - np.clip(t - 3.0, 0.0, 1.0)
    return 0.08 - 0.05 * closing


def _reference() -> Reference:
    t = np.arange(0.0, 5.0, 1 / 60)
    return Reference(t, _grasp_width(t), np.zeros((len(t), 3)), np.zeros((len(t), 3)))


def _step_pad(times_s: np.ndarray, latency_s: float) -> np.ndarray:
    """A pad that presses while the fingers are closer than 0.05 m, at a level that wanders (a real
    sensor's, not a peak-normalised one) but follows no width: pressure that jumps, so only its start
    and stop time it (a wrong lag within a sample interval fits as well)."""
    on = (_grasp_width(times_s - latency_s) < 0.05).astype(np.float32)
    level = 0.6 + 0.005 * np.sin(2 * np.pi * 0.7 * times_s)
    values = np.zeros((len(times_s), 12, 32), dtype=np.float32)
    values[:, 3:9, 10:20] = (level * on)[:, None, None]
    return values + np.random.default_rng(1).uniform(0, 0.002, values.shape).astype(np.float32)


def test_sampling_resolution_is_the_interval_over_root_twelve_per_event() -> None:
    period = 1 / TACTILE_HZ
    assert sampling_resolution(np.full(50, period), 1) == pytest.approx(period / np.sqrt(12))
    assert sampling_resolution(np.full(50, period), 4) == pytest.approx(period / np.sqrt(12 * 4))
    # two pads sampled 10 ms apart: gaps of 10 and 33.5 ms time worse than an even 21.7 ms
    uneven = np.tile([0.010, period - 0.010], 25)
    by_hand = np.sqrt((0.010**3 + (period - 0.010) ** 3) / (12 * period))
    assert sampling_resolution(uneven, 1) == pytest.approx(by_hand)
    assert by_hand > (period / 2) / np.sqrt(12)
    assert sampling_resolution(np.zeros(0), 3) == 0.0


def test_gripper_moves_counts_each_closing_and_opening() -> None:
    t = np.linspace(0.0, 5.0, 300)
    assert gripper_moves(_grasp_width(t)) == 2
    assert gripper_moves(np.concatenate([_grasp_width(t), _grasp_width(t)])) == 4
    assert gripper_moves(0.08 + 0.001 * np.sin(t * 20)) == 0  # jitter under 3 mm is no move
    frames = np.arange(0.0, 5.0, 1 / 60)
    assert rgb_resolution(frames, _grasp_width(frames)) == pytest.approx((1 / 60) / np.sqrt(12 * 2))


def test_a_tactile_interval_is_never_narrower_than_its_samples_can_time() -> None:
    """Pressure that only jumps: the fit's curve is flat within a sample interval, and its curvature
    alone claimed a standard error of 1 ms, a quarter of what the samples can time."""
    latency = 0.047
    left_t = np.arange(0.0, 5.0, 1 / TACTILE_HZ) + latency
    right_t = left_t + 0.5 / TACTILE_HZ
    fit = tactile_latency(
        left_t,
        _step_pad(left_t, latency),
        right_t,
        _step_pad(right_t, latency),
        _reference(),
        LagWindow(0.02),
    )
    assert fit.status == "ok"
    # one contact (2 edges) sampled by both pads, interleaved every half period
    stated = (0.5 / TACTILE_HZ) / np.sqrt(12 * 2)
    assert fit.resolution_s == pytest.approx(stated, rel=0.05)
    assert fit.standard_error_s >= fit.resolution_s
    pooled = pool_latencies([fit.latency_s] * 3, [fit.standard_error_s] * 3)
    low, high = pooled.ci95_s
    assert high - low >= 2 * 1.959 * fit.standard_error_s / np.sqrt(3)
    assert low <= latency <= high


def test_pooled_intervals_never_narrower_than_the_episodes_own_errors() -> None:
    """Episodes that agree by chance (or share a bias) leave the bootstrap over episodes narrow."""
    se = [0.002, 0.003, 0.002, 0.004]
    pooled = pool_latencies([0.050, 0.050, 0.050, 0.050], se)
    low, high = pooled.ci95_s
    half = 1.959964 * np.sqrt(np.sum(np.square(se))) / 4
    assert low <= 0.050 - half + 1e-12 and high >= 0.050 + half - 1e-12


def test_resolved_adds_the_resolution_in_quadrature_and_leaves_an_undetermined_fit() -> None:
    fit = LagFit("ok", latency_s=0.1, standard_error_s=0.003).resolved(0.004)
    assert fit.standard_error_s == pytest.approx(0.005) and fit.resolution_s == 0.004
    undetermined = LagFit.undetermined("flat fit").resolved(0.004)
    assert undetermined.standard_error_s is None and undetermined.resolution_s == 0.0


COVERAGE_SEEDS = (100, 200)
"""Two of bench/latency_coverage_bench.py's datasets whose RGB intervals missed the truth before
the intervals carried the frames' resolution (+4.7 ms outside a 6.9 ms interval, +1.3 outside 2.7)."""
RGB_S, TACTILE_S = 0.22, 0.008


@pytest.fixture(scope="module")
def coverage_sets(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    root = tmp_path_factory.mktemp("coverage")
    sets = []
    for seed in COVERAGE_SEEDS:
        config = DemoConfig(
            n_episodes=3, duration_s=5.0, width=160, height=120, seed=seed, rgb_latency_s=RGB_S,
            tactile_latency_s=TACTILE_S, tactile_format="npz", robot_format="npz", with_mask=False,
        )  # fmt: skip
        generate_raw_dataset(root / str(seed), config)
        forget_latencies(root / str(seed))
        sets.append(root / str(seed))
    return sets


@pytest.mark.slow
def test_pooled_intervals_hold_the_true_latencies(coverage_sets: list[Path]) -> None:
    """Two small datasets (3 takes of 5 s at 160×120 each, ≈ 10 s to write and measure on 2 cores):
    the smallest that showed an interval missing its truth."""
    for raw in coverage_sets:
        report = measure_latencies(raw)
        for stream, truth in (("rgb", RGB_S), ("tactile", TACTILE_S)):
            pooled = report.pooled[stream]
            assert pooled.episodes_used == 3, (raw.name, stream)
            low, high = pooled.ci95_s
            assert low <= truth <= high, (raw.name, stream, pooled)
            assert abs(pooled.estimate_s - truth) <= 0.006, (raw.name, stream)
        for episode in report.to_dict()["detail"]["episodes"]:  # the JSON states each resolution
            for stream in ("rgb", "tactile"):
                resolution = episode[f"{stream}_resolution_s"]
                assert resolution > 0.001 and episode[f"{stream}_standard_error_s"] >= resolution
