"""`felt train` on several wrist cameras: every camera's (camera{i}_rgb → camera{i}_tactile) pairs
pooled for one generator, split by whole episode, the cameras recorded in the run's config."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from feltcli.base.cameras import cameras_with, key_for_camera, parse_cameras
from feltcli.base.errors import ConfigError, InputError
from feltcli.cli import main
from feltcli.store.replay_buffer import ReplayBuffer
from feltcli.train.data import BatchRequest, TactileBatches, split_by_episode, training_cameras
from feltcli.train.loop import TrainEvent, train
from helpers.camera_stores import write_camera_store
from helpers.synthetic_tactile import micro_config, micro_toml

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def two_cameras(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Five episodes of six frames; camera 2 has RGB but no tactile."""
    path = tmp_path_factory.mktemp("cameras") / "bimanual.zarr"
    return write_camera_store(path, n_episodes=5, frames_per_episode=6, rgb_only_cameras=(2,))


def test_camera_keys_and_lists() -> None:
    assert key_for_camera("camera0_tactile_latent", 1) == "camera1_tactile_latent"
    assert cameras_with(["camera0_rgb", "camera1_rgb", "camera1_rgb_x", "robot0_rgb"], "rgb") == (0, 1)
    assert parse_cameras(" 1,0 ") == (1, 0)
    for bad in ("", "0,0", "4", "a"):
        with pytest.raises(ValueError):
            parse_cameras(bad)


def test_default_cameras_are_those_with_tactile(two_cameras: Path) -> None:
    pairs, skipped = training_cameras([two_cameras])
    assert [(p.camera, p.rgb_key, p.tactile_key) for p in pairs] == [
        (0, "camera0_rgb", "camera0_tactile"),
        (1, "camera1_rgb", "camera1_tactile"),
    ]
    assert skipped == (2,)


def test_split_pools_both_cameras_by_whole_episode(two_cameras: Path) -> None:
    train_frames, val_frames, shape = split_by_episode([two_cameras], seed=3)
    assert shape == (56, 56, 3)
    assert len(train_frames) + len(val_frames) == 2 * 5 * 6  # both cameras' pairs, every frame
    assert len(val_frames.episodes) == 1 and not set(train_frames.episodes) & set(val_frames.episodes)
    for frames in (train_frames, val_frames):
        cameras = frames.camera_of_frames()
        assert np.bincount(cameras).tolist() == [len(frames) // 2] * 2
        # each camera's frames are the same rows: an episode goes one way with all its cameras
        assert frames.rows[cameras == 0].tolist() == frames.rows[cameras == 1].tolist()
    only_one, _, _ = split_by_episode([two_cameras], seed=3, cameras=[1])
    assert len(only_one) == len(train_frames) // 2 and [p.camera for p in only_one.cameras] == [1]


def test_each_frame_is_read_from_its_cameras_keys(two_cameras: Path) -> None:
    frames, _, _ = split_by_episode([two_cameras], seed=0)
    dataset = TactileBatches(frames, img_size=56)
    batch = dataset[BatchRequest(np.arange(len(frames)), seed=None)]
    with ReplayBuffer.open(two_cameras) as rb:
        expected = {c: rb.read(f"camera{c}_tactile", 0, rb.n_steps) for c in (0, 1)}
    for position, (camera, row) in enumerate(zip(frames.camera_of_frames(), frames.rows, strict=True)):
        np.testing.assert_array_equal(batch["tactile"][position].numpy(), expected[int(camera)][row])
    assert not np.array_equal(expected[0], expected[1])  # the test can tell the cameras apart


def test_a_named_camera_without_tactile_is_refused(two_cameras: Path) -> None:
    with pytest.raises(InputError, match="has no key 'camera2_tactile'"):
        split_by_episode([two_cameras], cameras=[0, 2])
    with pytest.raises(ConfigError, match="names no camera"):
        training_cameras([two_cameras], [0, 1], rgb_key="rgb", tactile_key="touch")


def test_a_single_camera_store_trains_on_camera0_alone(tmp_path: Path) -> None:
    single = write_camera_store(tmp_path / "one.zarr", n_episodes=2, tactile_cameras=(0,))
    pairs, skipped = training_cameras([single])
    assert [p.camera for p in pairs] == [0] and skipped == ()
    train_frames, val_frames, _ = split_by_episode([single], seed=0)
    assert len(train_frames) + len(val_frames) == 12 and train_frames.camera_index is None


def test_a_run_trains_on_both_cameras_and_records_them(two_cameras: Path, tmp_path: Path) -> None:
    """A whole micro run (6 steps and a validation, about 5 s on 2 cores): what the run folder records."""
    events: list[TrainEvent] = []
    config = micro_config(epochs=1, batch_size=8)
    result = train(config, [two_cameras], tmp_path / "run", on_event=events.append)
    config = json.loads((tmp_path / "run" / "config.json").read_text())
    assert config["data"]["cameras"] == [0, 1] and config["data"]["skipped_cameras"] == [2]
    assert config["data"]["train_frames"] == 48 and config["data"]["val_frames"] == 12
    assert result.steps == 6 and result.best_val["frames"] == 12
    notes = [e.message for e in events if e.kind == "note"]
    assert "camera 2 without tactile in every store: not trained on" in notes
    start = next(e for e in events if e.kind == "start")
    assert start.message == "48 train / 12 val frames of cameras 0, 1"


def test_cached_features_are_per_camera(two_cameras: Path, tmp_path: Path) -> None:
    config = micro_config(freeze_encoder=True, cache_features=True, epochs=1, batch_size=8)
    result = train(config, [two_cameras], tmp_path / "run")
    cache = tmp_path / "run" / "feature_cache"
    assert sorted(p.name for p in cache.iterdir()) == ["camera0", "camera1"]
    assert [p.name for p in (cache / "camera1").iterdir()] == ["00-bimanual.zarr"]
    assert result.best_val["frames"] == 12


def test_felt_train_cameras_flag(two_cameras: Path, tmp_path: Path) -> None:
    toml = micro_toml(tmp_path / "micro.toml", log_every_steps=2)
    run = tmp_path / "run"
    with pytest.raises(SystemExit) as info:
        main(["train", str(two_cameras), "--out", str(run), "--config", str(toml), "--epochs", "1",
              "--batch-size", "8", "--no-augment", "--cameras", "1"])  # fmt: skip
    assert info.value.code == 0
    config = json.loads((run / "config.json").read_text())
    assert config["train"]["cameras"] == [1] and config["data"]["cameras"] == [1]
    assert config["data"]["train_frames"] + config["data"]["val_frames"] == 30
    with pytest.raises(SystemExit) as info:
        main(["train", str(two_cameras), "--out", str(tmp_path / "bad"), "--cameras", "0,0"])
    assert info.value.code == 2
