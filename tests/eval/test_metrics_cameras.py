"""`felt metrics` on several wrist cameras: each camera's key scored as a single camera's, and the
pooled figures over every camera's frames (CIs resampling whole episodes), in the table and --json."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from feltcli.base.errors import ConfigError, InputError
from feltcli.cli import main
from feltcli.eval.cameras import metric_cameras, run_camera_metrics
from feltcli.eval.metrics import MetricsConfig
from feltcli.eval.run import MetricsRequest, run_metrics
from feltcli.store.replay_buffer import ReplayBuffer
from helpers.tactile_stores import noisy_prediction, synthetic_tactile, write_episodes

LENGTHS = (30, 20, 25)


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Ground truth and a prediction per camera; camera 1's prediction is much worse than camera 0's."""
    rng = np.random.default_rng(4)
    episodes = []
    for n in LENGTHS:
        episode: dict[str, np.ndarray] = {"timestamp": np.arange(n) / 30.0}
        for camera, noise in ((0, 0.02), (1, 0.3)):
            gt = synthetic_tactile(n, rng)
            episode[f"camera{camera}_tactile"] = gt
            episode[f"camera{camera}_tactile_pred"] = noisy_prediction(gt, rng, noise)
        episodes.append(episode)
    path = tmp_path_factory.mktemp("metrics") / "bimanual.zarr"
    return write_episodes(path, episodes, [f"demo_{i}" for i in range(len(LENGTHS))])


def request(store: Path, **changes: object) -> MetricsRequest:
    settings = {
        "pred_key": "camera0_tactile_pred",
        "use_lpips": False,
        "config": MetricsConfig(bootstrap_resamples=200),
    }
    return MetricsRequest(store, store, **{**settings, **changes})  # type: ignore[arg-type]


def test_the_default_scores_every_camera_with_both_keys(store: Path) -> None:
    assert metric_cameras(request(store)) == (0, 1)
    assert metric_cameras(request(store, pred_key="camera0_tactile")) == (0, 1)
    assert metric_cameras(request(store, gt_key="camera1_tactile", pred_key="camera1_tactile_pred")) == (0, 1)
    with pytest.raises(ConfigError, match="names no camera"):
        metric_cameras(request(store, pred_key="prediction"), [0, 1])


def test_each_camera_is_its_single_camera_score_and_pooled_adds_their_frames(store: Path) -> None:
    result = run_camera_metrics(request(store))
    assert result.cameras == (0, 1)
    for camera, run in zip(result.cameras, result.runs, strict=True):
        alone = run_metrics(
            request(store, pred_key=f"camera{camera}_tactile_pred", gt_key=f"camera{camera}_tactile")
        ).report
        assert run.report.overall["mae"] == alone.overall["mae"]
    with ReplayBuffer.open(store) as rb:
        errors = [
            np.abs(rb.read(f"camera{c}_tactile_pred").astype(np.float64) - rb.read(f"camera{c}_tactile"))
            for c in (0, 1)
        ]
    pooled = result.pooled["mae"]
    assert pooled.value == pytest.approx(float(np.concatenate(errors).mean()), rel=1e-9)
    assert pooled.count == 2 * sum(LENGTHS)
    camera_maes = [run.report.overall["mae"].value for run in result.runs]
    assert camera_maes[0] < pooled.value < camera_maes[1]
    assert pooled.ci_low < pooled.value < pooled.ci_high
    assert result.pooled["frame_accuracy"].count == 4 * sum(LENGTHS)


def test_a_named_camera_the_store_lacks_is_refused(store: Path) -> None:
    with pytest.raises(InputError, match="camera2_tactile_pred"):
        run_camera_metrics(request(store), [0, 2])


def test_a_single_camera_store_reports_as_before(tmp_path: Path) -> None:
    rng = np.random.default_rng(0)
    gt = synthetic_tactile(20, rng)
    one = write_episodes(
        tmp_path / "one.zarr", [{"camera0_tactile": gt, "camera0_tactile_pred": gt * 0.9}], ["a"]
    )
    result = run_camera_metrics(request(one, json_path=tmp_path / "m.json"))
    assert result.cameras is None
    written = json.loads((tmp_path / "m.json").read_text())
    assert "overall" in written and "per_camera" not in written


def test_felt_metrics_prints_a_row_per_camera_and_the_pooled_row(
    store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "metrics.json"
    with pytest.raises(SystemExit) as info:
        main(["metrics", str(store), str(store), "--pred-key", "camera0_tactile_pred", "--no-lpips",
              "--bootstrap", "50", "--json", str(path)])  # fmt: skip
    assert info.value.code == 0
    out = capsys.readouterr().out
    assert "camera 0" in out and "camera 1" in out and "pooled" in out
    assert all(len(line) <= 80 for line in out.splitlines())
    written = json.loads(path.read_text())
    assert written["cameras"] == [0, 1] and set(written["per_camera"]) == {"camera0", "camera1"}
    assert written["per_camera"]["camera1"]["settings"]["pred_key"] == "camera1_tactile_pred"
    assert written["pooled"]["n_frames"] == 2 * sum(LENGTHS)
    assert written["pooled"]["overall"]["mae"]["count"] == 2 * sum(LENGTHS)
