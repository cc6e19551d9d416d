"""`felt latency` reads a session's shared streams as `felt sync` does: episodes without their own
tactile or robot file are cut from the session's (raw/session.py) instead of being unreadable."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from feltcli.latency.run import measure_latencies
from feltcli.raw.demo import DemoConfig, generate_raw_dataset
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
    logs = [dict(np.load(f / "robot.npz")) for f in folders[1:]]
    np.savez(raw / "robot.npz", **{k: np.concatenate([log[k] for log in logs]) for k in logs[0]})
    for folder in folders[1:]:
        (folder / "robot.npz").unlink()
    forget_latencies(raw)
    return raw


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
