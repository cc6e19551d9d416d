"""The paper's tactile metrics (supplement, "Tactile Prediction Metrics"), streaming and `felt metrics`."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from feltcli.base.errors import ConfigError, InputError
from feltcli.eval.bootstrap import (
    NO_BOOTSTRAP,
    ONE_EPISODE,
    POINT_OUTSIDE,
    bootstrap_median_ci,
    covering_interval,
)
from feltcli.eval.metrics import (
    MetricAccumulator,
    MetricsConfig,
    bootstrap_ratio_ci,
    energy_ratio,
    energy_ratio_per_frame,
    episode_resample_weights,
    evaluate_stores,
    frame_accuracy,
    frame_accuracy_sweep,
    mean_absolute_error,
    pad_contact,
    panel_asymmetry_error,
    panel_asymmetry_per_frame,
    temporal_change,
)
from helpers.cli import run_felt
from helpers.tactile_stores import add_prediction_key, noisy_prediction, synthetic_tactile, write_store


def zeros(n: int) -> np.ndarray:
    return np.zeros((n, 12, 64), dtype=np.float32)


# ------------------------------------------------------------------------------------------- energy ratio
def test_energy_ratio_is_the_clipped_ratio_of_positive_prediction_to_gt_sum() -> None:
    gt, pred = zeros(4), zeros(4)
    gt[0, 0, :4] = 0.5  # GT sum 2.0
    pred[0, 0, :6] = 0.5  # positive sum 3.0 ...
    pred[0, 1, 0] = -1.0  # ... a negative cell counts as 0
    gt[1, 0, :3] = 0.5  # GT sum 1.5
    pred[1] = 0.05  # 768 * 0.05 = 38.4 -> ratio 25.6, clipped at 10
    pred[2, 0, 0] = 5.0  # zero GT energy: not a valid frame
    gt[3, 0, 0] = 0.5  # GT sum 0.5 <= 1.0: "trivial" pressure, not valid
    ratio, valid = energy_ratio_per_frame(pred, gt)
    assert valid.tolist() == [True, True, False, False]
    assert ratio[0] == pytest.approx(3.0 / (2.0 + 1e-9))
    assert ratio[1] == 10.0
    assert energy_ratio(pred, gt) == pytest.approx((1.5 + 10.0) / 2)


def test_energy_ratio_threshold_is_a_setting_and_zero_gt_energy_never_counts() -> None:
    gt, pred = zeros(2), zeros(2)
    gt[1, 0, 0] = 0.5
    pred[1, 0, 0] = 0.25
    assert energy_ratio(pred, gt, min_gt=0.0) == pytest.approx(0.5)  # frame 0 (zero GT) is left out
    assert math.isnan(energy_ratio(pred, gt))  # no frame above the default 1.0


def test_mae_is_the_mean_absolute_error_over_every_cell() -> None:
    gt, pred = zeros(2), zeros(2)
    gt[0, 0, 0] = 0.5  # |0.1 - 0.5| = 0.4
    pred[0, 0, 0] = 0.1
    pred[1, 3, 40] = 0.3  # a false contact cell on the other frame: 0.3
    assert mean_absolute_error(pred, gt) == pytest.approx(0.7 / (2 * 12 * 64))
    acc = MetricAccumulator(2)
    acc.update(pred, gt, np.array([0, 1]))
    report = acc.result()
    assert report.overall["mae"].value == pytest.approx(0.7 / (2 * 768))
    assert [e.values["mae"] for e in report.per_episode] == pytest.approx([0.4 / 768, 0.3 / 768])


# ------------------------------------------------------------------------------------------- frame accuracy
def test_frame_accuracy_counts_pads_whose_contact_state_matches() -> None:
    gt, pred = zeros(2), zeros(2)
    gt[0, 0, :12] = 0.3  # left pad: exactly 12 cells above 0.2 -> contact
    pred[0, 1, :12] = 0.3  # left pad predicted in contact -> match
    pred[0, 2, 40:51] = 0.9  # right pad: only 11 cells -> no contact, GT none -> match
    gt[1, 0, :12] = 0.2  # 0.2 does not *exceed* 0.2 -> no contact
    pred[1, 0, :12] = 0.21  # predicted contact -> mismatch; right pads both empty -> match
    assert pad_contact(gt).tolist() == [[True, False], [False, False]]
    assert pad_contact(pred).tolist() == [[True, False], [True, False]]
    assert frame_accuracy(pred, gt) == pytest.approx(3 / 4)


def test_contact_is_counted_per_pad_so_a_blob_across_the_seam_touches_neither() -> None:
    tactile = zeros(1)
    tactile[0, :2, 26:38] = 1.0  # 12 cells left of the seam and 12 right of it, over 2 rows
    assert pad_contact(tactile).tolist() == [[True, True]]
    tactile = zeros(1)
    tactile[0, 0, 26:38] = 1.0  # 6 + 6 cells
    assert pad_contact(tactile).tolist() == [[False, False]]


def test_sweep_grid_is_frame_accuracy_at_every_threshold_pair() -> None:
    rng = np.random.default_rng(3)
    gt = synthetic_tactile(60, rng)
    pred = noisy_prediction(gt, rng)
    grid = frame_accuracy_sweep(pred, gt)
    assert grid.shape == (8, 5)
    for i, n_min in enumerate((4, 6, 8, 10, 12, 14, 16, 20)):
        for j, tau in enumerate((0.10, 0.15, 0.20, 0.25, 0.30)):
            assert grid[i, j] == pytest.approx(frame_accuracy(pred, gt, tau, n_min))


# ------------------------------------------------------------------------------------------- asymmetry
def test_panel_asymmetry_error_matches_the_formula_on_gt_contact_frames() -> None:
    gt, pred = zeros(3), zeros(3)
    gt[0, 0, :12] = 0.5  # left pad in contact, right pad empty (E_R = 0)
    pred[0, 0, :12] = 0.25
    pred[0, 0, 40:44] = 0.1
    pred[0, 5, 50] = -0.5  # negative prediction is clipped to 0 before the pad mean
    gt[1, 0, :5] = 0.5  # no GT contact: not counted whatever the prediction
    pred[1, 0, 32:] = 1.0
    gt[2, :2, :32] = 0.5  # both pads in contact
    gt[2, 0, 32:] = 0.3
    pred[2] = gt[2]
    eps = 1e-6
    e0 = abs(math.log((3.0 / 384 + eps) / (0.4 / 384 + eps)) - math.log((6.0 / 384 + eps) / (0.0 + eps)))
    err, contact = panel_asymmetry_per_frame(pred, gt)
    assert contact.tolist() == [True, False, True]
    assert err[0] == pytest.approx(e0, rel=1e-7)  # float32 inputs
    assert err[2] == pytest.approx(0.0, abs=1e-9)
    assert panel_asymmetry_error(pred, gt) == pytest.approx(e0 / 2, rel=1e-7)


def test_metrics_without_contact_frames_are_nan_not_zero() -> None:
    gt, pred = zeros(3), zeros(3)
    assert math.isnan(panel_asymmetry_error(pred, gt))
    assert math.isnan(energy_ratio(pred, gt))
    assert frame_accuracy(pred, gt) == 1.0  # all pads correctly "no contact"


# ------------------------------------------------------------------------------------------- temporal
def test_temporal_change_averages_within_episode_steps_only() -> None:
    tactile = zeros(5)
    for row, value in enumerate([0.0, 0.1, 0.4, 0.9, 0.8]):
        tactile[row] = value
    # steps 0.1, 0.3 in episode 0, 0.1 in episode 1; the 0.5 jump across the boundary is not a step
    assert temporal_change(tactile, np.array([3, 5])) == pytest.approx((0.1 + 0.3 + 0.1) / 3, rel=1e-6)


# ------------------------------------------------------------------------------------------- streaming
def episodes_and_predictions(lengths: list[int], seed: int = 0) -> tuple[list[np.ndarray], list[np.ndarray]]:
    rng = np.random.default_rng(seed)
    gt = [synthetic_tactile(n, rng) for n in lengths]
    return gt, [noisy_prediction(g, rng) for g in gt]


def test_accumulator_gives_the_same_figures_for_any_blocking() -> None:
    gt_eps, pred_eps = episodes_and_predictions([40, 3, 1, 56])
    gt, pred = np.concatenate(gt_eps), np.concatenate(pred_eps)
    episode = np.repeat(np.arange(4), [40, 3, 1, 56])
    results = []
    for block in (7, 1000):
        acc = MetricAccumulator(4, sweep=True)
        for lo in range(0, len(gt), block):
            acc.update(pred[lo : lo + block], gt[lo : lo + block], episode[lo : lo + block])
        results.append(acc.result())
    a, b = results
    for name, value in a.overall.items():
        assert value.value == pytest.approx(b.overall[name].value, rel=1e-12), name
        assert value.count == b.overall[name].count
    np.testing.assert_allclose(a.sweep.accuracy, b.sweep.accuracy)
    assert a.overall["temporal_change_pred"].count == 100 - 4  # one step fewer than frames per episode


def test_store_bigger_than_a_chunk_scores_like_the_in_memory_functions(tmp_path: Path) -> None:
    lengths = [500, 37, 700, 1]
    gt_eps, pred_eps = episodes_and_predictions(lengths)
    gt_path = write_store(tmp_path / "gt.zarr", gt_eps)
    pred_path = write_store(tmp_path / "pred.zarr", pred_eps)
    gt, pred = np.concatenate(gt_eps), np.concatenate(pred_eps)
    ends = np.cumsum(lengths)
    config = MetricsConfig(bootstrap_resamples=200)
    report = evaluate_stores(pred_path, gt_path, config=config, block_rows=100, sweep=True)
    from feltcli.store.replay_buffer import ReplayBuffer

    with ReplayBuffer.open(gt_path) as rb:
        assert rb.chunk_rows("camera0_tactile") < sum(lengths) / 3  # really several chunks per block walk
    o = report.overall
    assert report.n_frames == sum(lengths)
    assert o["energy_ratio"].value == pytest.approx(energy_ratio(pred, gt), rel=1e-9)
    assert o["mae"].value == pytest.approx(mean_absolute_error(pred, gt), rel=1e-9)
    assert o["mae"].count == sum(lengths)
    assert o["frame_accuracy"].value == pytest.approx(frame_accuracy(pred, gt), rel=1e-12)
    assert o["panel_asymmetry_error"].value == pytest.approx(panel_asymmetry_error(pred, gt), rel=1e-9)
    assert o["temporal_change_pred"].value == pytest.approx(temporal_change(pred, ends), rel=1e-9)
    assert o["temporal_change_gt"].value == pytest.approx(temporal_change(gt, ends), rel=1e-9)
    np.testing.assert_allclose(report.sweep.accuracy, frame_accuracy_sweep(pred, gt), rtol=1e-12)
    for i, episode in enumerate(report.per_episode):
        assert episode.name == f"demo_{i}" and episode.n_frames == lengths[i]
        assert episode.values["frame_accuracy"] == pytest.approx(frame_accuracy(pred_eps[i], gt_eps[i]))
        expected = energy_ratio(pred_eps[i], gt_eps[i])
        assert (math.isnan(expected) and math.isnan(episode.values["energy_ratio"])) or episode.values[
            "energy_ratio"
        ] == pytest.approx(expected, rel=1e-9)
    assert math.isnan(report.per_episode[3].values["temporal_change_pred"])  # one frame: no step
    for value in o.values():
        assert value.ci_low <= value.value <= value.ci_high
    one_block = evaluate_stores(pred_path, gt_path, config=config, block_rows=10**6)
    for name, value in one_block.overall.items():
        assert value.value == pytest.approx(o[name].value, rel=1e-12)
        assert (value.ci_low, value.ci_high) == pytest.approx((o[name].ci_low, o[name].ci_high), rel=1e-9)


def test_prediction_key_next_to_the_gt_in_the_same_store(tmp_path: Path) -> None:
    gt_eps, pred_eps = episodes_and_predictions([30, 20])
    path = write_store(tmp_path / "test.zarr", gt_eps)
    add_prediction_key(path, "camera0_tactile_pred_nn", np.concatenate(pred_eps), chunk_rows=8)
    report = evaluate_stores(path, path, pred_key="camera0_tactile_pred_nn")
    assert report.overall["frame_accuracy"].value == pytest.approx(
        frame_accuracy(np.concatenate(pred_eps), np.concatenate(gt_eps))
    )


# ------------------------------------------------------------------------------------------- bootstrap
def test_bootstrap_ci_is_the_percentile_interval_of_pooled_resampled_episodes() -> None:
    rng = np.random.default_rng(0)
    num, den = rng.random(12) * 5, rng.integers(1, 9, 12).astype(float)
    weights = episode_resample_weights(12, 300, seed=4)
    assert weights.shape == (300, 12) and np.all(weights.sum(axis=1) == 12)
    manual = [(w * num).sum() / (w * den).sum() for w in weights]
    low, high = bootstrap_ratio_ci(num, den, weights, 0.95)
    assert (low, high) == pytest.approx(tuple(np.quantile(manual, [0.025, 0.975])))
    again = bootstrap_ratio_ci(num, den, episode_resample_weights(12, 300, seed=4))
    assert again == (low, high)


def test_bootstrap_ci_needs_two_episodes_and_skips_resamples_without_valid_frames() -> None:
    assert all(
        math.isnan(v) for v in bootstrap_ratio_ci(np.ones(1), np.ones(1), episode_resample_weights(1, 50, 0))
    )
    num, den = np.array([2.0, 0.0]), np.array([4.0, 0.0])  # episode 1 has no valid frame
    low, high = bootstrap_ratio_ci(num, den, episode_resample_weights(2, 100, 0))
    assert low == high == 0.5


def test_bootstrap_median_of_each_resample_is_np_median_of_its_repeated_values() -> None:
    # Issue 36: the resamples took the lower median while the point is np.median (the mean of the two
    # middle values of an even count), so the interval could exclude the point.
    rng = np.random.default_rng(5)
    values = rng.integers(0, 6, 15).astype(float)  # ties
    episode = rng.integers(0, 4, 15)
    for w in episode_resample_weights(4, 60, seed=1):
        repeated = np.repeat(values, w[episode].astype(int))
        low, high = bootstrap_median_ci(values, episode, np.vstack([w, w]))
        if len(repeated) == 0:
            assert math.isnan(low) and math.isnan(high)
        else:
            assert low == high == np.median(repeated)
    everyone = np.ones((2, 4))
    assert bootstrap_median_ci(values, episode, everyone) == (np.median(values), np.median(values))
    assert bootstrap_median_ci(np.array([1.0, 3.0]), np.array([0, 0]), everyone) == (2.0, 2.0)


def test_covering_interval_holds_its_point_or_says_why() -> None:
    assert covering_interval(2.0, 1.0, 3.0, episodes_counted=5, resamples=100) == (1.0, 3.0, None)
    assert covering_interval(2.0, 1.0, 3.0, episodes_counted=5, resamples=0)[2] == NO_BOOTSTRAP
    low, high, note = covering_interval(2.0, 2.0, 2.0, episodes_counted=1, resamples=100)
    assert math.isnan(low) and math.isnan(high) and note == ONE_EPISODE
    low, high, note = covering_interval(3.67, 2.669, 2.669, episodes_counted=2, resamples=100)
    assert math.isnan(low) and math.isnan(high) and note == POINT_OUTSIDE
    # Float rounding of the same sum in another order is not "outside": the interval is widened to it.
    assert covering_interval(0.3, 0.1 + 0.2, 0.4, episodes_counted=3, resamples=10)[:2] == (0.3, 0.4)
    low, high, note = covering_interval(math.nan, 1.0, 2.0, episodes_counted=3, resamples=10)
    assert math.isnan(low) and note is None  # nothing counted: no figure, no interval to explain


def test_every_overall_interval_holds_its_point_or_says_why_over_many_small_cases() -> None:
    """One to four episodes of one to four frames, pressures from three levels (ties, zero-energy
    frames, all-equal episodes): each figure's interval holds its value, or it has none and a note
    says why; a sweep cell's is NaN where it could not hold its point."""
    rng = np.random.default_rng(7)
    notes = set()
    for case in range(150):
        n_episodes = int(rng.integers(1, 5))
        lengths = rng.integers(1, 5, size=n_episodes)
        episode = np.repeat(np.arange(n_episodes), lengths)
        levels = np.array([0.0, 0.3, 0.6], dtype=np.float32)
        gt = levels[rng.integers(0, 3, size=(len(episode), 12, 64))] * (
            rng.random((len(episode), 1, 1)) < 0.7
        )
        pred = levels[rng.integers(0, 3, size=(len(episode), 12, 64))] * (
            rng.random((len(episode), 1, 1)) < 0.7
        )
        resamples = int(rng.choice([0, 20, 200]))
        acc = MetricAccumulator(
            n_episodes, MetricsConfig(bootstrap_resamples=resamples, bootstrap_seed=case), sweep=True
        )
        acc.update(pred.astype(np.float32), gt.astype(np.float32), episode)
        report = acc.result()
        for name, v in report.overall.items():
            if not math.isfinite(v.value):
                continue
            if math.isfinite(v.ci_low):
                assert v.ci_low <= v.value <= v.ci_high, (case, name, v)
            else:
                assert v.ci_note in (NO_BOOTSTRAP, ONE_EPISODE, POINT_OUTSIDE), (case, name, v)
                notes.add(v.ci_note)
        sweep = report.sweep
        held = np.isfinite(sweep.ci_low)
        assert np.all(sweep.ci_low[held] <= sweep.accuracy[held]), case
        assert np.all(sweep.accuracy[held] <= sweep.ci_high[held]), case
    assert {NO_BOOTSTRAP, ONE_EPISODE} <= notes  # the cases reached the reasons


# ------------------------------------------------------------------------------------------- errors
def test_mismatched_stores_are_a_clear_error(tmp_path: Path) -> None:
    gt_eps, pred_eps = episodes_and_predictions([10, 10])
    gt_path = write_store(tmp_path / "gt.zarr", gt_eps)
    longer = write_store(
        tmp_path / "longer.zarr", [pred_eps[0], np.concatenate([pred_eps[1], pred_eps[1][:1]])]
    )
    with pytest.raises(InputError, match="episode ends must be equal") as info:
        evaluate_stores(longer, gt_path)
    assert str(longer) in str(info.value) and str(gt_path) in str(info.value)
    shifted = write_store(
        tmp_path / "shifted.zarr", [pred_eps[0][:9], np.concatenate([pred_eps[0][9:], pred_eps[1]])]
    )
    with pytest.raises(InputError, match="episode ends"):
        evaluate_stores(shifted, gt_path)  # same number of rows, different boundaries
    narrow = write_store(tmp_path / "narrow.zarr", [p[:, :, :32] for p in pred_eps])
    with pytest.raises(InputError, match="differ from ground-truth rows"):
        evaluate_stores(narrow, gt_path)
    with pytest.raises(InputError, match="has no prediction key 'camera0_tactile_pred_nn'"):
        evaluate_stores(gt_path, gt_path, pred_key="camera0_tactile_pred_nn")
    with pytest.raises(ConfigError, match="same key"):
        evaluate_stores(gt_path, gt_path)


def test_timestamp_alignment_matches_each_gt_frame_to_the_nearest_prediction(tmp_path: Path) -> None:
    rng = np.random.default_rng(1)
    gt_eps = [synthetic_tactile(10, rng), synthetic_tactile(6, rng)]
    gt_times = [np.arange(10) * 0.1, 5.0 + np.arange(6) * 0.1]
    # Predictions at twice the rate, 4 ms late: GT frame k pairs with prediction row 2k.
    pred_times = [np.arange(20) * 0.05 + 0.004, 5.0 + np.arange(12) * 0.05 + 0.004]
    pred_eps = [np.repeat(g, 2, axis=0) for g in gt_eps]
    for p in pred_eps:
        p[1::2] = 0.0  # the in-between rows are wrong; they must not be picked
    gt_path = write_store(tmp_path / "gt.zarr", gt_eps, timestamps=gt_times)
    pred_path = write_store(tmp_path / "pred.zarr", pred_eps, timestamps=pred_times)
    with pytest.raises(InputError, match="episode ends"):
        evaluate_stores(pred_path, gt_path)
    report = evaluate_stores(pred_path, gt_path, align="timestamp")
    assert report.overall["frame_accuracy"].value == 1.0
    assert report.overall["temporal_change_ratio"].value == pytest.approx(1.0)
    assert report.settings["max_align_gap_s"] == pytest.approx(0.004)


# ------------------------------------------------------------------------------------------- CLI


def test_felt_metrics_prints_tables_and_writes_every_figure_to_json(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setenv("TORCH_HOME", str(tmp_path / "torch_home"))  # no AlexNet weights there
    gt_eps, pred_eps = episodes_and_predictions([50, 40, 30])
    gt_path = write_store(tmp_path / "gt.zarr", gt_eps)
    pred_path = write_store(tmp_path / "pred.zarr", pred_eps)
    out_json = tmp_path / "m.json"
    args = [
        "metrics", str(pred_path), str(gt_path), "--json", str(out_json), "--sweep", "--per-episode",
        "--bootstrap", "100",
    ]  # fmt: skip
    code, out, err = run_felt(args, capsys)
    assert code == 0, err
    assert "Frame accuracy" in out and "tau 0.20" in out and "demo_2" in out
    assert "LPIPS unavailable" in out and "AlexNet weights not found" in out
    data = json.loads(out_json.read_text())
    gt, pred = np.concatenate(gt_eps), np.concatenate(pred_eps)
    assert data["overall"]["frame_accuracy"]["value"] == pytest.approx(frame_accuracy(pred, gt))
    assert data["overall"]["energy_ratio"]["value"] == pytest.approx(energy_ratio(pred, gt))
    assert "lpips" not in data["overall"] and "not found" in data["lpips_status"]
    assert data["settings"]["metrics"]["contact_min_cells"] == 12
    assert data["settings"]["metrics"]["bootstrap_resamples"] == 100
    assert len(data["per_episode"]) == 3 and data["per_episode"][0]["n_frames"] == 50
    assert np.array(data["sweep"]["accuracy"]).shape == (8, 5)
    code, _, err = run_felt(args, capsys)
    assert code == 2 and "already exists" in err  # no silent overwrite
    code, _, err = run_felt([*args, "--overwrite", "--n-min", "4", "--tau", "0.1"], capsys)
    assert code == 0, err
    data = json.loads(out_json.read_text())
    assert data["overall"]["frame_accuracy"]["value"] == pytest.approx(frame_accuracy(pred, gt, 0.1, 4))


def test_felt_metrics_on_mismatched_stores_is_one_red_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    gt_eps, pred_eps = episodes_and_predictions([10, 10])
    gt_path = write_store(tmp_path / "gt.zarr", gt_eps)
    pred_path = write_store(tmp_path / "p.zarr", [pred_eps[0]])
    code, _, err = run_felt(["metrics", str(pred_path), str(gt_path), "--no-lpips"], capsys)
    assert code == 2 and "error:" in err and "Traceback" not in err


def test_felt_metrics_json_dash_writes_the_json_to_stdout_and_the_tables_to_stderr(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.chdir(tmp_path)
    gt_eps, pred_eps = episodes_and_predictions([20, 20])
    gt_path = write_store(tmp_path / "gt.zarr", gt_eps)
    pred_path = write_store(tmp_path / "pred.zarr", pred_eps)
    code, out, err = run_felt(["metrics", str(pred_path), str(gt_path), "--no-lpips", "--json", "-"], capsys)
    assert code == 0, err
    data = json.loads(out)
    assert data["felt"]["command"] == "metrics" and "frame_accuracy" in data["overall"]
    assert "Frame accuracy" in err
    assert not (tmp_path / "-").exists()
