"""LeRobot's statistics: shapes and values against formulas computed by hand on small arrays."""

from __future__ import annotations

import numpy as np
import pytest

from feltcli.lerobot.stats import (
    FeatureStats,
    PixelStats,
    RunningQuantileStats,
    aggregate_stats,
    downsample_stride,
    feature_stats,
    sample_indices,
)


def test_a_scalar_column_gives_one_value_per_statistic_and_count_n() -> None:
    values = np.array([0.0, 1.0, 2.0, 3.0])
    stats = feature_stats(values)
    assert {k: v.shape for k, v in stats.items()} == {k: (1,) for k in stats}
    assert stats["min"][0] == 0.0 and stats["max"][0] == 3.0 and stats["mean"][0] == 1.5
    assert stats["std"][0] == pytest.approx(np.sqrt(1.25))  # population std
    assert stats["count"].tolist() == [4]


def test_a_tactile_image_is_reduced_over_frames_and_rows_per_column_as_lerobot_reshapes_it() -> None:
    rng = np.random.default_rng(0)
    values = rng.random((5, 12, 64)).astype(np.float32)
    stats = feature_stats(values)
    columns = values.reshape(-1, 64)
    assert stats["mean"].shape == (64,)
    np.testing.assert_allclose(stats["mean"], columns.mean(axis=0), rtol=1e-6)
    np.testing.assert_allclose(stats["min"], columns.min(axis=0))
    np.testing.assert_allclose(stats["std"], columns.std(axis=0), rtol=1e-4)
    assert stats["count"].tolist() == [5]


def test_quantiles_interpolate_a_5000_bin_histogram_between_min_and_max() -> None:
    values = np.arange(101, dtype=np.float64).reshape(-1, 1)  # 0..100
    stats = feature_stats(values)
    # 101 values over [−1e-10, 100+1e-10]: the q50 target count 50.5 lies in the bin of value 50
    assert stats["q50"][0] == pytest.approx(50.0, abs=0.03)
    assert stats["q01"][0] == pytest.approx(1.0, abs=0.03)
    assert stats["q99"][0] == pytest.approx(99.0, abs=0.03)


def test_one_frame_episode_has_the_mean_as_every_quantile() -> None:
    stats = feature_stats(np.array([[2.0, 4.0]], dtype=np.float32))
    assert stats["q10"].tolist() == [2.0, 4.0] and stats["std"].tolist() == [0.0, 0.0]


def test_blocks_past_the_budget_give_the_same_min_max_mean_std() -> None:
    rng = np.random.default_rng(1)
    values = rng.normal(size=(400, 3)).astype(np.float32)
    streamed = FeatureStats(budget_bytes=1000)  # one update every ~80 rows
    for lo in range(0, 400, 50):
        streamed.add(values[lo : lo + 50])
    whole = feature_stats(values)
    result = streamed.result()
    for name in ("min", "max", "mean", "std"):
        np.testing.assert_allclose(result[name], whole[name], rtol=1e-5, atol=1e-6)
    assert result["count"].tolist() == [400]


def test_pixel_counts_equal_the_running_statistics_of_the_promoted_pixels() -> None:
    rng = np.random.default_rng(2)
    frames = rng.integers(0, 256, (4, 20, 30, 3), dtype=np.uint8)
    pixels = PixelStats()
    for f in frames:
        pixels.add(f)
    running = RunningQuantileStats()
    running.update(frames.reshape(-1, 3).astype(np.float64))
    reference = running.statistics()
    result = pixels.result()
    assert result["mean"].shape == (3, 1, 1) and result["count"].tolist() == [4]
    for name in ("min", "max", "mean", "std", "q01", "q50", "q99"):
        np.testing.assert_allclose(result[name].ravel(), reference[name] / 255.0, rtol=1e-9, atol=1e-12)


def test_frames_of_300_px_or_more_are_strided_as_lerobot_downsamples_them() -> None:
    assert downsample_stride(224, 224) == 1
    assert downsample_stride(480, 640) == 4  # int(640 / 150)
    assert downsample_stride(1080, 1920) == 12


def test_sampled_frames_are_evenly_spaced_and_at_most_n() -> None:
    assert sample_indices(5).tolist() == [0, 1, 2, 3, 4]
    indices = sample_indices(1000)
    assert len(indices) == 177 and indices[0] == 0 and indices[-1] == 999


def test_aggregate_weights_means_by_count_and_combines_variances() -> None:
    a = feature_stats(np.array([0.0, 2.0]))  # mean 1, var 1
    b = feature_stats(np.array([4.0, 4.0, 4.0, 4.0]))  # mean 4, var 0
    total = aggregate_stats([{"x": a}, {"x": b}])["x"]
    assert total["count"].tolist() == [6]
    assert total["mean"][0] == pytest.approx(3.0)  # (2·1 + 4·4) / 6
    # (2·(1 + 4) + 4·(0 + 1)) / 6 = 14 / 6
    assert total["std"][0] == pytest.approx(np.sqrt(14 / 6))
    assert total["min"][0] == 0.0 and total["max"][0] == 4.0
