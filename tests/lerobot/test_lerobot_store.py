"""`felt train` and `felt metrics` on LeRobot datasets: the results of a Zarr store of the same data."""

from __future__ import annotations

import shutil
from pathlib import Path

import numpy as np
import pytest
import torch

from feltcli.base.errors import StoreError
from feltcli.eval.metrics import evaluate_stores
from feltcli.lerobot.export import ExportConfig, export_lerobot
from feltcli.lerobot.readers import open_readable
from feltcli.model.checkpoint import read_checkpoint
from feltcli.store.replay_buffer import ReplayBuffer
from feltcli.train.loop import train
from helpers.lerobot_like_loader import LeRobotLikeDataset, decode_frames
from helpers.synthetic_tactile import micro_config, write_store
from helpers.tactile_stores import add_prediction_key, noisy_prediction

torch.set_num_threads(1)
CAMERA = "observation.images.camera0"


@pytest.fixture(scope="module")
def pair(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, Path]:
    """A LeRobot dataset exported from a paired store, and a Zarr store of its decoded frames."""
    folder = tmp_path_factory.mktemp("lr")
    store = write_store(folder / "paired.zarr", n_episodes=4, frames_per_episode=12, frame=56)
    dataset = folder / "paired_lerobot"
    export_lerobot(store, dataset, ExportConfig(vcodec="h264", crf=10))
    ds = LeRobotLikeDataset(dataset)
    video = dataset / f"videos/{CAMERA}/chunk-000/file-000.mp4"
    with open_readable(dataset) as lr:
        names = lr.episode_names  # the paired store's, which the export keeps (meta/feltcli.json)
    with ReplayBuffer.create(folder / "decoded.zarr") as rb:
        for ep in ds.episodes:
            lo, hi = ep["dataset_from_index"], ep["dataset_to_index"]
            times = [ep[f"videos/{CAMERA}/from_timestamp"] + float(t) for t in ds.columns["timestamp"][lo:hi]]
            rb.add_episode(
                {
                    "camera0_rgb": decode_frames(video, times),
                    "camera0_tactile": ds.columns["observation.tactile.camera0"][lo:hi],
                    "timestamp": ds.columns["timestamp"][lo:hi].astype(np.float64),
                },
                name=names[ep["episode_index"]],
            )
    return dataset, folder / "decoded.zarr"


def test_a_lerobot_dataset_reads_like_a_replay_buffer(pair: tuple[Path, Path]) -> None:
    dataset, decoded = pair
    with open_readable(dataset) as lr, ReplayBuffer.open(decoded) as rb:
        assert lr.n_episodes == rb.n_episodes and np.array_equal(lr.episode_ends, rb.episode_ends)
        assert {"camera0_rgb", "camera0_tactile", CAMERA, "observation.tactile.camera0"} <= set(lr.keys())
        assert (
            lr.row_shape("camera0_rgb") == rb.row_shape("camera0_rgb") and lr.dtype("camera0_rgb") == np.uint8
        )
        np.testing.assert_array_equal(lr.read("camera0_rgb", 5, 30), rb.read("camera0_rgb", 5, 30))
        rows = np.array([40, 3, 17, 3, 47])
        np.testing.assert_array_equal(lr.read_rows("camera0_rgb", rows), rb.read("camera0_rgb")[rows])
        np.testing.assert_array_equal(lr.read_rows("camera0_tactile", rows), rb.read("camera0_tactile")[rows])
        with pytest.raises(StoreError, match="has no feature"):
            lr.read("camera1_rgb", 0, 1)


def test_train_on_a_lerobot_dataset_equals_train_on_zarr_with_the_same_frames(
    pair: tuple[Path, Path], tmp_path: Path
) -> None:
    dataset, decoded = pair
    config = micro_config(epochs=1, deterministic=True)
    a = train(config, [dataset], tmp_path / "lerobot")
    b = train(config, [decoded], tmp_path / "zarr")
    assert a.status == b.status == "done" and a.steps == b.steps > 0
    wa, wb = (
        read_checkpoint(tmp_path / "lerobot/last.pt")["model"],
        read_checkpoint(tmp_path / "zarr/last.pt")["model"],
    )
    for key in wa:
        assert torch.equal(wa[key], wb[key]), key


def test_train_with_cached_features_reads_the_videos_once(pair: tuple[Path, Path], tmp_path: Path) -> None:
    dataset, _ = pair
    config = micro_config(freeze_encoder=True, cache_features=True, epochs=1)
    result = train(config, [dataset], tmp_path / "run")
    assert result.status == "done" and result.best_val["frames"] > 0


def test_metrics_on_a_lerobot_dataset_equal_metrics_on_zarr(pair: tuple[Path, Path], tmp_path: Path) -> None:
    dataset, decoded = pair
    rng = np.random.default_rng(0)
    with ReplayBuffer.open(decoded) as rb:
        prediction = noisy_prediction(rb.read("camera0_tactile"), rng)
    zarr_copy = tmp_path / "decoded.zarr"
    shutil.copytree(decoded, zarr_copy)
    add_prediction_key(zarr_copy, "camera0_tactile_pred", prediction)
    pred_store = tmp_path / "pred.zarr"
    with ReplayBuffer.create(pred_store) as rb:
        ends = ReplayBuffer.open(decoded).episode_ends
        names = ReplayBuffer.open(decoded).episode_names
        for name, lo, hi in zip(names, np.concatenate([[0], ends[:-1]]), ends, strict=True):
            rb.add_episode({"camera0_tactile": prediction[lo:hi]}, name=name)
    lerobot_pred = tmp_path / "pred_lerobot"
    export_lerobot(pred_store, lerobot_pred, ExportConfig(fps=15, vcodec="h264"))
    on_lerobot = evaluate_stores(lerobot_pred, dataset)  # camera0_tactile in both, by the felt names
    on_zarr = evaluate_stores(zarr_copy, zarr_copy, pred_key="camera0_tactile_pred")
    a, b = on_lerobot.to_dict(), on_zarr.to_dict()
    assert a["n_frames"] == b["n_frames"] == 48 and a["n_episodes"] == 4
    assert a["overall"] == b["overall"] and a["per_episode"] == b["per_episode"]
    assert set(a["overall"]) >= {"frame_accuracy", "energy_ratio", "panel_asymmetry_error"}


def test_metrics_cli_writes_a_report_with_frames_from_a_lerobot_dataset(
    pair: tuple[Path, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from feltcli.cli import main

    dataset, _ = pair
    report = tmp_path / "report"
    with pytest.raises(SystemExit) as exit_info:
        main(["metrics", str(dataset), str(dataset), "--gt-key", "camera0_tactile", "--pred-key",
              "observation.tactile.camera0", "--report", str(report), "--samples", "2"])  # fmt: skip
    assert exit_info.value.code == 0, capsys.readouterr().err
    assert (report / "index.html").is_file() and list(report.glob("*.png"))
