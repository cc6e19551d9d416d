"""`felt inspect` (verdicts, --content), `select`, `merge`, `export lerobot` and `baseline` on a store
with two wrist cameras (UMI's bimanual keys): every camera's keys kept, checked and named."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest

from feltcli.cli import main
from feltcli.eval.baselines import nearest_neighbour_baseline
from feltcli.eval.content import camera_content_reports, flag_filter
from feltcli.lerobot.export import ExportConfig, export_lerobot
from feltcli.lerobot.format import LeRobotDir
from feltcli.store.inspection import inspect_store
from feltcli.store.merge import merge_stores
from feltcli.store.replay_buffer import ReplayBuffer
from feltcli.store.select import select_episodes
from helpers.camera_stores import camera_episode, write_camera_store
from helpers.tactile_stores import write_episodes

CAMERA_KEYS = ("camera1_rgb", "camera1_tactile", "robot1_eef_pos", "robot1_gripper_width")


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three episodes; camera 1's pads never touch in episode 1 (``no-contact`` on camera 1 only)."""
    rng = np.random.default_rng(2)
    episodes = [camera_episode(8, rng, frame=56) for _ in range(3)]
    episodes[1]["camera1_tactile"][:] = 0.0
    path = tmp_path_factory.mktemp("cameras") / "bimanual.zarr"
    return write_episodes(path, episodes, [f"episode_{e:03d}" for e in range(3)])


def _read(path: Path, key: str) -> np.ndarray:
    with ReplayBuffer.open(path) as rb:
        return rb.read(key)


def test_verdicts_need_every_cameras_keys(store: Path, tmp_path: Path) -> None:
    names = [check.name for check in inspect_store(store).verdicts["touch_in_the_wild"]]
    assert {"camera0_rgb", "camera1_rgb", "camera0_tactile", "camera1_tactile"} <= set(names)
    with ReplayBuffer.open(store) as rb:
        episode = {k: rb.read(k, 0, 8) for k in rb.keys() if k != "camera1_tactile"}
    no_tactile = write_episodes(tmp_path / "half.zarr", [episode], ["e"])
    failing = [c.problem for c in inspect_store(no_tactile).verdicts["touch_in_the_wild"] if c.fails]
    assert failing[-1] == "no data/camera1_tactile"
    one = write_camera_store(tmp_path / "one.zarr", n_episodes=1, tactile_cameras=(0,))
    assert "camera1_rgb" not in [c.name for c in inspect_store(one).verdicts["umi"]]


def test_content_is_reported_per_camera_and_flags_drop_an_episode_any_camera_flags(store: Path) -> None:
    reports = camera_content_reports(store)
    assert [r.key for r in reports] == ["camera0_tactile", "camera1_tactile"]
    assert reports[1].episodes_with(["no-contact"]) == [1] and reports[0].episodes_with(["no-contact"]) == []
    with ReplayBuffer.open(store) as rb:
        assert flag_filter(["no-contact"])(rb) == {"no-contact": [1]}


def test_inspect_content_prints_and_writes_every_camera(
    store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "inspect.json"
    with pytest.raises(SystemExit):
        main(["inspect", str(store), "--content", "--json", str(path)])
    out = capsys.readouterr().out
    assert "content of camera0_tactile" in out and "content of camera1_tactile" in out
    written = json.loads(path.read_text())
    assert written["content"]["key"] == "camera0_tactile"
    assert set(written["content_per_camera"]) == {"camera0_tactile", "camera1_tactile"}


def test_select_and_merge_keep_every_cameras_keys(store: Path, tmp_path: Path) -> None:
    kept = tmp_path / "kept.zarr"
    select_episodes(store, kept, drop=flag_filter(["no-contact"]))
    for key in CAMERA_KEYS:
        np.testing.assert_array_equal(
            _read(kept, key), np.concatenate([_read(store, key)[:8], _read(store, key)[16:]])
        )
    merged = tmp_path / "merged.zarr"
    merge_stores([store, kept], merged, prefix_names=True)
    for key in CAMERA_KEYS:
        np.testing.assert_array_equal(
            _read(merged, key), np.concatenate([_read(store, key), _read(kept, key)])
        )


def test_export_lerobot_has_a_video_and_tactile_per_camera_and_each_robots_state(
    store: Path, tmp_path: Path
) -> None:
    export_lerobot(store, tmp_path / "lr", ExportConfig(vcodec="h264", crf=10))
    features = LeRobotDir.open(tmp_path / "lr").features
    for camera in (0, 1):
        assert features[f"observation.images.camera{camera}"]["dtype"] == "video"
        assert features[f"observation.tactile.camera{camera}"]["shape"] == [12, 64]
    names = features["observation.state"]["names"]
    assert (
        len(names) == 14 and names[0].startswith("robot0_eef_pos") and names[7].startswith("robot1_eef_pos")
    )


def test_nn_baseline_runs_per_camera(store: Path, tmp_path: Path) -> None:
    def mean_colour(frames: np.ndarray) -> np.ndarray:
        colour = frames.reshape(len(frames), -1, 3).mean(axis=1)
        return colour / np.linalg.norm(colour, axis=1, keepdims=True)

    target = write_camera_store(tmp_path / "target.zarr", n_episodes=1, seed=5)
    result = nearest_neighbour_baseline(
        store,
        target,
        mean_colour,
        key="camera1_tactile_pred_nn",
        rgb_key="camera1_rgb",
        tactile_key="camera1_tactile",
    )
    assert result.key == "camera1_tactile_pred_nn"
    train_rgb, train_tactile = _read(store, "camera1_rgb"), _read(store, "camera1_tactile")
    nearest = (mean_colour(_read(target, "camera1_rgb")) @ mean_colour(train_rgb).T).argmax(axis=1)
    np.testing.assert_array_equal(_read(target, "camera1_tactile_pred_nn"), train_tactile[nearest])
