"""`felt baseline` on a store with two wrist cameras: each camera's prediction key from that camera's
keys (``camera{i}_rgb`` → ``camera{i}_tactile_pred_…``), checked before any is written; a single
camera's store is the run it always was."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from feltcli.base.errors import ConfigError, StoreError
from feltcli.cli import main
from feltcli.eval.baseline_cameras import (
    mean_train_frame_cameras,
    nearest_neighbour_cameras,
    zeros_cameras,
)
from feltcli.store.replay_buffer import ReplayBuffer
from helpers.camera_stores import write_camera_store
from helpers.tactile_stores import write_episodes


def _read(path: Path, key: str) -> np.ndarray:
    with ReplayBuffer.open(path) as rb:
        return rb.read(key)


def _keys(path: Path) -> set[str]:
    with ReplayBuffer.open(path) as rb:
        return set(rb.keys())


def _felt(*args: str) -> int | str | None:
    """``felt ARGS``' exit code."""
    with pytest.raises(SystemExit) as done:
        main(list(args))
    return done.value.code


def _mean_colour(frames: np.ndarray) -> np.ndarray:
    colour = frames.reshape(len(frames), -1, 3).mean(axis=1)
    return colour / np.linalg.norm(colour, axis=1, keepdims=True)


@pytest.fixture(scope="module")
def train(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_camera_store(tmp_path_factory.mktemp("train") / "train.zarr", n_episodes=3, seed=1)


@pytest.fixture
def target(tmp_path: Path) -> Path:
    return write_camera_store(tmp_path / "target.zarr", n_episodes=2, seed=7)


def test_zeros_cli_writes_a_key_per_camera_and_a_json_per_camera(target: Path, tmp_path: Path) -> None:
    report = tmp_path / "zeros.json"
    assert _felt("baseline", "zeros", str(target), "--json", str(report), "-q") == 0
    for camera in (0, 1):
        predicted = _read(target, f"camera{camera}_tactile_pred_zeros")
        assert predicted.shape == (12, 12, 64) and not predicted.any()
    data = json.loads(report.read_text())
    assert data["cameras"] == [0, 1]
    assert [k["key"] for k in data["keys"]] == ["camera0_tactile_pred_zeros", "camera1_tactile_pred_zeros"]
    assert data["felt"]["command"] == "baseline zeros"


def test_mean_train_frame_is_each_cameras_own_mean(train: Path, target: Path) -> None:
    result = mean_train_frame_cameras(train, target)
    assert result.cameras == (0, 1)
    means = [_read(train, f"camera{c}_tactile").astype(np.float64).mean(axis=0) for c in (0, 1)]
    assert np.abs(means[0] - means[1]).max() > 1e-3  # the cameras' pads differ: a mix-up would show
    for camera, mean in enumerate(means):
        predicted = _read(target, f"camera{camera}_tactile_pred_mean")
        np.testing.assert_allclose(predicted, np.broadcast_to(mean, predicted.shape), atol=1e-6)
        assert result.results[camera].attrs["tactile_key"] == f"camera{camera}_tactile"


def test_nn_retrieves_from_the_same_cameras_training_frames(train: Path, target: Path) -> None:
    result = nearest_neighbour_cameras(train, target, _mean_colour)
    assert [r.key for r in result.results] == ["camera0_tactile_pred_nn", "camera1_tactile_pred_nn"]
    for camera in (0, 1):
        bank = _mean_colour(_read(train, f"camera{camera}_rgb"))
        nearest = (_mean_colour(_read(target, f"camera{camera}_rgb")) @ bank.T).argmax(axis=1)
        expected = _read(train, f"camera{camera}_tactile")[nearest]
        np.testing.assert_array_equal(_read(target, f"camera{camera}_tactile_pred_nn"), expected)
        assert result.results[camera].attrs["rgb_key"] == f"camera{camera}_rgb"


def test_cameras_option_picks_the_cameras(train: Path, target: Path) -> None:
    assert _felt("baseline", "mean-train-frame", str(train), str(target), "--cameras", "1", "-q") == 0
    keys = _keys(target)
    assert "camera1_tactile_pred_mean" in keys and "camera0_tactile_pred_mean" not in keys
    assert _felt("baseline", "zeros", str(target), "--cameras", "0,0") == 2  # a usage error


def test_any_cameras_refusal_comes_before_any_key_is_written(target: Path) -> None:
    zeros_cameras(target, cameras=[1])
    with pytest.raises(StoreError, match="camera1_tactile_pred_zeros"):
        zeros_cameras(target)
    assert "camera0_tactile_pred_zeros" not in _keys(target)
    with pytest.raises(ConfigError, match="names no camera"):
        zeros_cameras(target, cameras=[0, 1], key="pred_zeros")


def test_named_keys_or_one_camera_are_the_single_camera_run(
    train: Path, target: Path, tmp_path: Path
) -> None:
    result = zeros_cameras(target, tactile_key="camera1_tactile")
    assert result.cameras is None and result.results[0].key == "camera0_tactile_pred_zeros"
    assert "camera1_tactile_pred_zeros" not in _keys(target)
    rng = np.random.default_rng(3)
    one = {"camera0_rgb": rng.integers(0, 255, (5, 8, 8, 3), dtype=np.uint8)}
    one["camera0_tactile"] = rng.random((5, 12, 64), dtype=np.float32)
    single = write_episodes(tmp_path / "one.zarr", [one], ["episode_000"])
    result = mean_train_frame_cameras(train, single, key="camera0_tactile_pred_mean")
    assert result.cameras is None  # the key named: one camera, whatever the training store holds
    assert result.to_dict() == result.results[0].to_dict()
    assert zeros_cameras(single).cameras is None
