"""`felt latency` reads a session's shared streams as `felt sync` does: episodes without their own
tactile or robot file are cut from the session's (raw/session.py) instead of being unreadable.

The session robot log is what a rig records: one log running through the whole session, the robot
resting and moving between takes, not two takes' logs joined across a ~1000 s hole (which the old
cut bridged with a sample of the other take, and this test did not notice)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation, Slerp

from feltcli.latency.run import measure_latencies
from feltcli.raw.demo import DemoConfig, generate_raw_dataset
from feltcli.raw.episode import RawEpisode
from feltcli.raw.session import SharedStreams
from feltcli.sync.episode import SHARED_MARGIN_S, SyncSettings, read_episode
from helpers.latency_recordings import forget_latencies

RGB_S, TACTILE_S = 0.26, 0.035


@pytest.fixture(scope="module")
def session(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Three episodes: every pad in one session bag (tactile.json at the root); episodes 1 and 2
    read the session's robot log (robot.npz at the root), episode 0 keeps its own."""
    raw = tmp_path_factory.mktemp("session") / "raw"
    config = DemoConfig(
        n_episodes=3, duration_s=5.0, width=160, height=120, rgb_latency_s=RGB_S, tactile_latency_s=TACTILE_S,
        robot_format="npz", with_mask=False, seed=5, shared_tactile_episodes=(0, 1, 2),
    )  # fmt: skip
    folders = generate_raw_dataset(raw, config)
    first, second = (dict(np.load(f / "robot.npz")) for f in folders[1:])
    parts = (first, _between_takes(first, second), second)
    np.savez(raw / "robot.npz", **{k: np.concatenate([part[k] for part in parts]) for k in first})
    for folder in folders[1:]:
        (folder / "robot.npz").unlink()
    forget_latencies(raw)
    return raw


def _between_takes(before: dict, after: dict, hz: float = 60.0, move_s: float = 5.0) -> dict:
    """The session log between two takes at ``hz``: the robot rests in its last pose, then moves to
    the next take's first pose over the last ``move_s`` seconds."""
    t = np.arange(before["timestamp"][-1] + 1 / hz, after["timestamp"][0] - 0.5 / hz, 1 / hz)
    w = np.clip((t - (after["timestamp"][0] - move_s)) / move_s, 0.0, 1.0)
    ends = {k: (before[k][-1], after[k][0]) for k in ("eef_pos", "eef_rot_axis_angle", "gripper_width")}
    lerp = {k: a + np.multiply.outer(w, b - a) for k, (a, b) in ends.items() if k != "eef_rot_axis_angle"}
    turn = Slerp([0.0, 1.0], Rotation.from_rotvec(np.stack(ends["eef_rot_axis_angle"])))
    return {"timestamp": t, **lerp, "eef_rot_axis_angle": turn(w).as_rotvec()}


def test_the_session_log_runs_through_the_session_and_each_take_reads_only_its_own_stretch(
    session: Path, tmp_path: Path
) -> None:
    log = np.load(session / "robot.npz")["timestamp"]
    assert np.diff(log).max() < 0.1  # no hole anywhere: the robot gap rule holds on the whole log
    shared = SharedStreams.prepare(session, tmp_path / "cache")
    cuts = {}
    for name in ("episode_001", "episode_002"):
        inputs = read_episode(RawEpisode(name, session / name), SyncSettings(), shared)
        frames = inputs.clock.times - inputs.latencies["rgb"] + inputs.latencies["robot"]
        robot = inputs.streams.robot.times
        cuts[name] = robot, frames
        # the frames' stretch and the margin, nothing of the other take ~1000 s away
        assert robot[0] >= frames[0] - SHARED_MARGIN_S and robot[-1] <= frames[-1] + SHARED_MARGIN_S
    # the log between the takes gives real samples after the first one's frames and before the second's
    (robot, frames), (robot_2, frames_2) = cuts["episode_001"], cuts["episode_002"]
    assert robot[-1] > frames[-1] + 0.9 and robot_2[0] < frames_2[0] - 0.9


def test_episodes_reading_the_sessions_streams_are_measured_near_the_truth(session: Path) -> None:
    report = measure_latencies(session)
    shared = {e.name: e.shared_streams for e in report.episodes}
    assert shared == {
        "episode_000": ("tactile",),
        "episode_001": ("tactile", "robot"),
        "episode_002": ("tactile", "robot"),
    }
    assert all(e.status == "ok" and not e.reason for e in report.episodes)
    rgb, tactile = report.pooled["rgb"], report.pooled["tactile"]
    assert rgb.episodes_used == tactile.episodes_used == 3
    assert abs(rgb.estimate_s - RGB_S) <= 0.005 and abs(tactile.estimate_s - TACTILE_S) <= 0.010
    assert [e["shared_streams"] for e in report.to_dict()["detail"]["episodes"]][1] == ["tactile", "robot"]


def test_the_session_streams_are_parsed_outside_the_raw_folder(session: Path) -> None:
    before = sorted(p.relative_to(session) for p in session.rglob("*"))
    measure_latencies(session)
    assert sorted(p.relative_to(session) for p in session.rglob("*")) == before
