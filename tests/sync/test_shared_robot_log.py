"""One session robot log carrying several robots' streams (issue 39): robot i's under ``robot{i}_``
columns of the root ``robot.csv`` (arrays of a ``robot.npz``), taken by a camera folder without a
robot log of its own, cut to that camera's frames (docs/raw-format.md, "Several cameras")."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import zarr

from feltcli.base.errors import InputError
from feltcli.raw.demo import DemoConfig, generate_raw_dataset
from feltcli.raw.episode import read_robot, read_session_robot, robot_csv_columns
from feltcli.raw.session import SharedStreams
from feltcli.sync.dataset import sync_dataset
from feltcli.sync.episode import SyncSettings

TAKE = DemoConfig(n_episodes=1, duration_s=1.0, width=64, height=64, with_mask=False, cameras=2, seed=4)
ROBOT_KEYS = ("eef_pos", "eef_rot_axis_angle", "gripper_width")


def _sync(raw: Path, out: Path) -> zarr.Group:
    report = sync_dataset(raw, out, SyncSettings(), workers=1)
    assert [e.status for e in report.episodes] == ["kept"], report.episodes[0].reason
    return zarr.open_group(str(out), mode="r")


@pytest.fixture(scope="module")
def own_logs_store(tmp_path_factory: pytest.TempPathFactory) -> zarr.Group:
    """The same take with each camera folder's own robot log: what the session log must reproduce."""
    root = tmp_path_factory.mktemp("own")
    generate_raw_dataset(root / "raw", TAKE)
    return _sync(root / "raw", root / "out.zarr")


@pytest.mark.parametrize("robot_format", ["csv", "npz"])
def test_one_session_log_carries_both_robots_and_syncs_to_the_generators_truth(
    robot_format: str, own_logs_store: zarr.Group, tmp_path: Path
) -> None:
    config = DemoConfig(**{**TAKE.__dict__, "robot_format": robot_format, "shared_robot_episodes": (0,)})
    generate_raw_dataset(tmp_path / "raw", config)
    episode = tmp_path / "raw" / "episode_000"
    assert not list(episode.glob("robot.*")) and not list((episode / "camera1").glob("robot.*"))
    logs = read_session_robot(tmp_path / "raw" / f"robot.{robot_format}")
    assert sorted(logs) == [0, 1] and len(logs[0].times) != len(logs[1].times)  # ragged CSV columns
    report = sync_dataset(tmp_path / "raw", tmp_path / "out.zarr", SyncSettings(), workers=1)
    [kept] = report.episodes
    assert kept.status == "kept" and kept.shared_streams == ["robot"], kept.reason
    assert [(c["camera"], c["shared_streams"]) for c in kept.cameras] == [("camera1", ["robot"])]
    group = zarr.open_group(str(tmp_path / "out.zarr"), mode="r")
    rows_s = group["data/timestamp"][:]
    for robot, folder in ((0, episode), (1, episode / "camera1")):
        truth = np.load(folder / "truth.npz")
        pos = np.stack([np.interp(rows_s, truth["time"], truth["eef_pos"][:, k]) for k in range(3)], axis=1)
        assert np.abs(group[f"data/robot{robot}_eef_pos"][:] - pos).max() < 1e-3
        width = np.interp(rows_s, truth["time"], truth["gripper_width"])
        assert np.abs(group[f"data/robot{robot}_gripper_width"][:, 0] - width).max() < 1e-3
        for key in ROBOT_KEYS:  # exactly the rows of the camera folders' own logs
            name = f"data/robot{robot}_{key}"
            np.testing.assert_array_equal(group[name][:], own_logs_store[name][:], err_msg=name)
    assert np.abs(group["data/robot0_eef_pos"][:] - group["data/robot1_eef_pos"][:]).max() > 5e-3


def test_a_camera_folder_without_a_robot_log_names_the_missing_robot1_stream(tmp_path: Path) -> None:
    config = DemoConfig(**{**TAKE.__dict__, "shared_robot_episodes": (0,)})
    generate_raw_dataset(tmp_path / "raw", config)
    log = tmp_path / "raw" / "robot.csv"
    lines = log.read_text().splitlines()
    width = len(robot_csv_columns(0))
    kept = [",".join(line.split(",")[:width]) for line in lines]  # robot0's columns only
    log.write_text("\n".join(line for line in kept if line.strip(",")) + "\n")
    shared = SharedStreams.prepare(tmp_path / "raw", tmp_path / "cache")
    assert shared is not None and shared.robot_cameras == (0,)
    report = sync_dataset(tmp_path / "raw", tmp_path / "out.zarr", SyncSettings(), workers=1)
    [episode] = report.episodes
    assert episode.status == "rejected"
    assert "carries no robot1 stream" in episode.reason and "camera1" in episode.reason


def test_a_session_csv_reads_each_robots_columns_as_its_own_stream(tmp_path: Path) -> None:
    path = tmp_path / "robot.csv"
    header = ",".join(robot_csv_columns(0) + robot_csv_columns(2))
    path.write_text(f"{header}\n1,0,0,0,0,0,0,.05,1.5,1,1,1,0,0,0,.02\n2,0,0,0,0,0,0,.06,,,,,,,,\n")
    logs = read_session_robot(path)
    assert sorted(logs) == [0, 2]
    np.testing.assert_array_equal(logs[0].times, [1.0, 2.0])
    np.testing.assert_array_equal(logs[2].times, [1.5])
    np.testing.assert_array_equal(logs[2].eef_pos, [[1.0, 1.0, 1.0]])
    assert logs[2].gripper_width.tolist() == [0.02]
    with pytest.raises(InputError, match="header is"):
        read_robot(path)  # an episode's own log stays one robot's
    path.write_text(f"{header}\n1,0,0,0,0,0,0,.05,,,,,,,,\n2,0,0,0,0,0,0,.06,1.5,1,1,1,0,0,0,.02\n")
    with pytest.raises(InputError, match="line 3: the columns from robot2_timestamp"):
        read_session_robot(path)
    path.write_text(",".join(robot_csv_columns(0)) + ",robot1_x\n")
    with pytest.raises(InputError, match="robot{i}_timestamp"):
        read_session_robot(path)


def test_robot1s_stream_is_cut_apart_and_a_rejection_names_it(tmp_path: Path) -> None:
    raw = tmp_path / "raw"
    raw.mkdir()
    t0 = 1_700_000_000.0
    t = t0 + np.arange(0, 10, 1 / 60)
    arm0 = {"timestamp": t, "eef_pos": np.zeros((len(t), 3)), "eef_rot_axis_angle": np.zeros((len(t), 3)),
            "gripper_width": np.full(len(t), 0.05)}  # fmt: skip
    arm1 = {f"robot1_{k}": v[: len(t) // 2] + (100.0 if k == "timestamp" else 1.0) for k, v in arm0.items()}
    np.savez(raw / "robot.npz", **arm0, **arm1)
    shared = SharedStreams.prepare(raw, tmp_path / "cache")
    assert shared is not None and shared.robot_cameras == (0, 1)
    cut = shared.cut_robot(t0 + 102.0, t0 + 103.0, camera=1)
    assert cut.times[0] >= t0 + 102.0 and cut.times[-1] <= t0 + 103.0 and (cut.eef_pos == 1.0).all()
    assert len(shared.cut_robot(t0 + 2.0, t0 + 3.0).times) == 61  # robot0's as before
    with pytest.raises(InputError, match="the session robot log has no robot1 sample between"):
        shared.cut_robot(t0 + 2.0, t0 + 3.0, camera=1)
    arm1["robot1_timestamp"][5] = arm1["robot1_timestamp"][4]
    np.savez(raw / "robot.npz", **arm0, **arm1)
    with pytest.raises(InputError, match="robot1 timestamps do not increase at sample 5"):
        SharedStreams.prepare(raw, tmp_path / "cache2")
