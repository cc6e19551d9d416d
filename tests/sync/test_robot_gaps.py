"""`felt sync` never draws the robot log as a line through a hole (issue 34, cases 1 and 2).

One raw folder of three 8 s takes, 1000 s apart: the first's own robot.csv has no sample for 3 s
in the middle (rejected, naming the file, the hole and where it falls); the second has no robot file
of its own, and the session robot log at the root holds only the other two takes' samples, ~1000 s
before and after it (before, one sample beyond each edge of the cut "covered" it with ~2000 s of
invented trajectory); the third has a hole just under the 100 ms limit (kept, the interpolated values
checked by hand). `felt view` and `felt latency`, which read takes through sync's reader, follow.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import zarr

from feltcli.latency.run import measure_latencies
from feltcli.raw.demo import DemoConfig, generate_raw_dataset
from feltcli.sync.dataset import SyncSettings, sync_dataset
from helpers.cli import run_felt

CONFIG = DemoConfig(n_episodes=3, duration_s=8.0, fps=30.0, width=160, height=120, with_mask=False, seed=11)
RGB_S, ROBOT_S = CONFIG.rgb_latency_s, CONFIG.robot_latency_s
ARGS = ["--size", "32", "--workers", "1", "-q"]
HEADER = "timestamp,x,y,z,rx,ry,rz,gripper_width"


def _read_csv(path: Path) -> np.ndarray:
    return np.loadtxt(path, delimiter=",", skiprows=1, ndmin=2)


def _write_csv(path: Path, rows: np.ndarray) -> None:
    np.savetxt(path, rows, fmt="%.17g", delimiter=",", header=HEADER, comments="")


def _first_frame_s(folder: Path) -> float:
    """The episode's first frame in corrected time (the origin of "s into the video")."""
    return float(np.load(folder / "rgb_timestamps.npy")[0]) - RGB_S


@pytest.fixture(scope="module")
def raw(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root = tmp_path_factory.mktemp("robot_gaps") / "raw"
    holed, lone, nearly = generate_raw_dataset(root, CONFIG)
    # a 3 s hole: no robot sample from 4 s to 7 s into the video
    rows = _read_csv(holed / "robot.csv")
    into = rows[:, 0] - ROBOT_S - _first_frame_s(holed)
    _write_csv(holed / "robot.csv", rows[(into < 4.0) | (into > 7.0)])
    # a hole just under the limit at 5 s: the samples strictly between two ~0.095 s apart removed
    rows = _read_csv(nearly / "robot.csv")
    i = int(np.searchsorted(rows[:, 0] - ROBOT_S - _first_frame_s(nearly), 5.0))
    j = int(np.searchsorted(rows[:, 0], rows[i, 0] + 0.099)) - 1
    _write_csv(nearly / "robot.csv", np.delete(rows, np.arange(i + 1, j), axis=0))
    # the session robot log at the root: the other takes' samples only, ~1000 s before and after
    logs = [_read_csv(f / "robot.csv") for f in (holed, nearly)]  # in time order
    (lone / "robot.csv").unlink()
    _write_csv(root / "robot.csv", np.concatenate(logs))
    return root


@pytest.fixture(scope="module")
def synced(raw: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("out") / "gaps.zarr"
    report = sync_dataset(raw, out, SyncSettings(size=32), workers=1)
    return out, json.loads(json.dumps(report.to_dict()))


def _reasons(report: dict) -> dict[str, str]:
    return {e["name"]: e["reason"] for e in report["episodes"]}


def test_a_3_s_hole_in_the_robot_log_rejects_the_take_naming_the_file_and_the_hole(raw: Path, synced) -> None:
    _, report = synced
    status = {e["name"]: e["status"] for e in report["episodes"]}
    assert status == {"episode_000": "rejected", "episode_001": "rejected", "episode_002": "kept"}
    robot = _read_csv(raw / "episode_000" / "robot.csv")[:, 0] - ROBOT_S - _first_frame_s(raw / "episode_000")
    k = int(np.flatnonzero(np.diff(robot) > 1.0)[0])
    a, b = robot[k], robot[k + 1]  # the hole, by hand: the samples either side of 4..7 s
    frames = np.load(raw / "episode_000" / "rgb_timestamps.npy") - RGB_S - _first_frame_s(raw / "episode_000")
    inside = np.flatnonzero((frames > a) & (frames < b))
    assert _reasons(report)["episode_000"] == (
        f"{raw / 'episode_000' / 'robot.csv'}: robot log hole: no robot pose / gripper width sample for "
        f"{b - a:.3f} s ({a:.3f}..{b:.3f} s into the video); frames {inside[0]}..{inside[-1]} would be "
        "interpolated across it (limit 100 ms)"
    )
    assert 3.0 < b - a < 3.05 and a < 4.0 and b > 7.0


def test_a_session_log_with_only_far_samples_does_not_cover_a_take(raw: Path, synced) -> None:
    _, report = synced
    reason = _reasons(report)["episode_001"]
    received = np.load(raw / "episode_001" / "rgb_timestamps.npy") - RGB_S + ROBOT_S  # in the log's time
    first, last = float(received[0]), float(received[-1])
    log = _read_csv(raw / "robot.csv")[:, 0]
    before, after = first - log[log < first].max(), log[log > last].min() - last
    assert reason == (
        f"{raw / 'robot.csv'}: the session robot log has no sample between {first:.3f} and {last:.3f} s, "
        f"this episode's frames in its received time (its nearest samples are {before:.3f} s before and "
        f"{after:.3f} s after them; it spans {log[0]:.3f}..{log[-1]:.3f} s): the session's stream does "
        "not cover this episode"
    )
    assert 980.0 < before < 1000.0 and 980.0 < after < 1000.0


def test_a_hole_just_under_the_limit_is_interpolated_across(raw: Path, synced) -> None:
    store, report = synced
    rows = _read_csv(raw / "episode_002" / "robot.csv")
    times = rows[:, 0] - ROBOT_S
    k = int(np.argmax(np.diff(times)))
    assert 0.08 < times[k + 1] - times[k] < 0.099  # the hole that was made, under 100 ms
    group = zarr.open_group(str(store), mode="r")
    stamps = group["data/timestamp"][:]
    between = np.flatnonzero((stamps > times[k]) & (stamps < times[k + 1]))
    assert len(between) >= 2  # frames at 30 fps inside a ~0.095 s hole
    w = (stamps[between] - times[k]) / (times[k + 1] - times[k])
    expected_pos = rows[k, 1:4] + w[:, None] * (rows[k + 1, 1:4] - rows[k, 1:4])
    expected_width = rows[k, 7] + w * (rows[k + 1, 7] - rows[k, 7])
    np.testing.assert_allclose(group["data/robot0_eef_pos"][between], expected_pos, rtol=0, atol=1e-6)
    np.testing.assert_allclose(group["data/robot0_gripper_width"][between, 0], expected_width, atol=1e-6)
    assert report["episodes"][2]["frames_kept"] == len(stamps)


def test_the_robot_gap_limit_is_a_flag_a_config_setting_and_recorded(
    raw: Path, synced, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    store, report = synced
    assert "max_robot_gap_s" not in report["settings"]  # at its default, stores keep felt 0.1's bytes
    assert "max_robot_gap_s" not in zarr.open_group(str(store), mode="r").attrs["sync_settings"]
    two = tmp_path / "raw"
    shutil.copytree(raw / "episode_000", two / "episode_000")  # the take with the 3 s hole
    by_flag, by_config = tmp_path / "flag.zarr", tmp_path / "config.zarr"
    assert run_felt(["sync", str(two), str(by_flag), *ARGS, "--max-robot-gap", "3.5"], capsys)[0] == 0
    config = tmp_path / "settings.json"
    config.write_text(json.dumps({"max_robot_gap_s": 3.5}))
    kept = sync_dataset(two, by_config, SyncSettings(max_robot_gap_s=3.5))
    assert [e.status for e in kept.episodes] == ["kept"]  # the 3 s hole is allowed at 3.5 s
    for out in (by_flag, by_config):
        assert zarr.open_group(str(out), mode="r").attrs["sync_settings"]["max_robot_gap_s"] == 3.5
    assert (
        run_felt(["sync", str(two), str(tmp_path / "c.zarr"), *ARGS, "--config", str(config)], capsys)[0] == 0
    )
    assert (
        zarr.open_group(str(tmp_path / "c.zarr"), mode="r").attrs["sync_settings"]["max_robot_gap_s"] == 3.5
    )
    code, _, err = run_felt(["sync", str(two), str(by_flag), *ARGS, "--resume"], capsys)
    assert code == 2 and "max_robot_gap_s: stored 3.5, now None" in err.replace("\n", "")
    code, _, err = run_felt(
        ["sync", str(two), str(tmp_path / "bad.zarr"), *ARGS, "--max-robot-gap", "0"], capsys
    )
    assert code == 2 and "--max-robot-gap must be a finite number of seconds > 0, got 0.0" in err


def test_felt_view_and_felt_latency_read_the_takes_by_the_same_rules(
    raw: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    holed = raw / "episode_000"
    code, _, err = run_felt(["view", str(holed), "--png", str(tmp_path / "a.png"), "-q"], capsys)
    assert code == 2 and "robot.csv: robot log hole: no robot pose / gripper width sample for" in err
    args = ["view", str(holed), "--png", str(tmp_path / "b.png"), "-q", "--max-robot-gap", "3.5"]
    assert run_felt(args, capsys)[0] == 0 and (tmp_path / "b.png").is_file()
    code, _, err = run_felt(
        ["view", str(raw / "episode_001"), "--png", str(tmp_path / "c.png"), "-q"], capsys
    )
    assert code == 2 and "the session robot log has no sample between" in err.replace("\n", "")
    report = measure_latencies(raw, episodes=["episode_001"])
    [uncovered] = report.episodes
    assert uncovered.status == "undetermined"
    assert (
        "unreadable: " in uncovered.reason
        and "the session robot log has no sample between" in uncovered.reason
    )
