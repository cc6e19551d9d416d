"""`felt metrics` says plainly when its figures would mislead (issue 27): a model no better than all
zeros, an energy ratio outside [0.5, 2]; the report's heat maps share one fixed 0–1 scale."""

from __future__ import annotations

import numpy as np
import pytest

from feltcli.eval.metrics import MetricAccumulator
from feltcli.eval.report import ReportSample, samples_figure


def _scored(pred: np.ndarray, gt: np.ndarray):  # noqa: ANN202 - a MetricsReport
    acc = MetricAccumulator(2)
    acc.update(pred, gt, np.repeat([0, 1], len(gt) // 2))
    return acc.result()


@pytest.fixture
def gt() -> np.ndarray:
    rng = np.random.default_rng(0)
    frames = rng.uniform(0.0, 0.02, (40, 12, 64)).astype(np.float32)
    frames[5:30, 3:9, 4:20] = rng.uniform(0.4, 0.9, (25, 6, 16))  # a contact on the left pad
    frames[5:30, 3:9, 36:52] = rng.uniform(0.4, 0.9, (25, 6, 16))
    return frames


def test_the_all_zeros_mae_is_reported_beside_the_mae(gt: np.ndarray) -> None:
    report = _scored(gt * 0.9, gt)
    assert report.overall["zeros_mae"].value == pytest.approx(float(np.abs(gt).mean()), rel=1e-6)
    assert report.to_dict()["overall"]["zeros_mae"]["value"] == pytest.approx(
        float(np.abs(gt).mean()), rel=1e-6
    )


def test_a_good_prediction_gets_no_warning(gt: np.ndarray) -> None:
    report = _scored(gt * 0.95 + 0.001, gt)
    assert report.warnings() == []
    assert report.to_dict()["warnings"] == []


def test_a_prediction_no_better_than_zeros_is_called_out(gt: np.ndarray) -> None:
    [warning] = [w for w in _scored(np.zeros_like(gt), gt).warnings() if "all zeros" in w]
    assert "MAE" in warning and "all-zeros MAE" in warning
    worse = _scored(np.roll(gt, 20, axis=0), gt)  # contact at the wrong times: worse than zeros
    assert any("no better than predicting all zeros" in w for w in worse.warnings())


def test_an_energy_ratio_outside_half_to_double_is_called_out(gt: np.ndarray) -> None:
    faint = _scored(gt * 0.01, gt)
    [warning] = [w for w in faint.warnings() if "energy ratio" in w]
    assert "outside [0.5, 2]" in warning
    assert not any("energy ratio" in w for w in _scored(gt * 1.5, gt).warnings())
    assert any("energy ratio" in w for w in _scored(gt * 3.0, gt).to_dict()["warnings"])


def test_every_report_heat_map_uses_the_same_fixed_0_to_1_scale(gt: np.ndarray) -> None:
    noise = np.full((12, 64), 0.006, np.float32)  # GT noise must not fill the colour range
    samples = [
        ReportSample(0, "a", 0, None, noise, noise),
        ReportSample(1, "b", 7, None, gt[10], gt[10] * 0.5),
    ]
    figure = samples_figure(samples)
    images = [image for ax in figure.axes for image in ax.get_images()]
    assert len(images) == 4
    assert {image.get_clim() for image in images} == {(0.0, 1.0)}
    assert len(figure.axes) == 6  # a colour bar per row


def test_a_model_no_better_than_the_nearest_neighbour_baseline_beside_the_gt_is_called_out(
    tmp_path, gt: np.ndarray
) -> None:
    from feltcli.base.defaults import BASELINE_KEYS
    from feltcli.eval.run import MetricsRequest, run_metrics
    from feltcli.store.replay_buffer import ReplayBuffer

    def write(path, **keys: np.ndarray):  # noqa: ANN202
        with ReplayBuffer.create(path) as rb:
            for lo, hi in ((0, 20), (20, 40)):
                rb.add_episode({k: v[lo:hi] for k, v in keys.items()}, name=f"e{lo}")
        return path

    nn = gt * 0.98  # the nearest-neighbour prediction `felt baseline nn` wrote beside the GT
    gt_store = write(tmp_path / "gt.zarr", camera0_tactile=gt, **{BASELINE_KEYS["nn"]: nn})
    pred_store = write(tmp_path / "pred.zarr", camera0_tactile=gt * 0.8)
    report = run_metrics(MetricsRequest(pred_store, gt_store, use_lpips=False, events=False)).report
    assert report.baseline_mae["nearest neighbour"] == pytest.approx(float(np.abs(nn - gt).mean()), rel=1e-5)
    assert any("no better than the nearest neighbour baseline" in w for w in report.warnings())
    better = write(tmp_path / "better.zarr", camera0_tactile=gt * 0.99)
    report = run_metrics(MetricsRequest(better, gt_store, use_lpips=False, events=False)).report
    assert not any("nearest neighbour" in w for w in report.warnings())
    nn_key = BASELINE_KEYS["nn"]
    scoring_nn = MetricsRequest(gt_store, gt_store, pred_key=nn_key, use_lpips=False, events=False)
    assert run_metrics(scoring_nn).report.baseline_mae == {}  # the baseline itself is not its own yardstick
