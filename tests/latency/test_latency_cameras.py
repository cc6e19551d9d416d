"""`felt latency` on bimanual takes (``camera1/``): each further camera's RGB latency and its
gripper's tactile latency, measured against its own robot log with its own clock, reported apart
from camera0's (whose report stays what a single camera's is).

The module fixture generates and measures two 4 s two-camera takes once (~20 s on the 2-core
machine): the fits need a grasp in every camera's take."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest

import feltcli.latency.run as latency_run
from feltcli.latency.report import LatencyReport
from feltcli.latency.run import LatencySettings, measure_latencies
from feltcli.raw.demo import DemoConfig, generate_raw_dataset
from helpers.cli import run_felt

TAKES = DemoConfig(
    n_episodes=2, duration_s=4.0, width=320, height=240, with_mask=False, robot_format="npz",
    cameras=2, tactile_latency_s=0.04, seed=21,
)  # fmt: skip
"""camera1 timed by a GoPro timecode 1.25 s behind the host (its meta.json says so), both
grippers' pads 40 ms late (each camera folder's meta.json says so)."""


@pytest.fixture(scope="module")
def raw(tmp_path_factory: pytest.TempPathFactory) -> Path:
    raw = tmp_path_factory.mktemp("bimanual") / "raw"
    generate_raw_dataset(raw, TAKES)
    return raw


@pytest.fixture(scope="module")
def report(raw: Path) -> LatencyReport:
    return measure_latencies(raw, LatencySettings(), workers=1)


def test_each_further_camera_is_measured_against_its_own_robot_log(report: LatencyReport) -> None:
    assert [e.name for e in report.episodes] == ["episode_000", "episode_001"]  # camera0: as before
    camera1 = report.cameras["camera1"]
    assert [e.name for e in camera1.episodes] == ["episode_000/camera1", "episode_001/camera1"]
    assert {e.clock.name for e in camera1.episodes if e.clock is not None} == {"timecode"}
    tactile = camera1.pooled["tactile"]
    assert tactile.episodes_used == 2 and abs(tactile.estimate_s - TAKES.tactile_latency_s) <= 0.01
    timecode = camera1.rgb_clocks["timecode"]  # meta.json's offset is right: the clock is off by ~0
    assert timecode.value.episodes_used == 2
    assert abs(timecode.value.estimate_s - TAKES.extra_camera_clock_offset_s) <= 0.01
    assert camera1.setting_values()["camera_clock_offset_s"] == timecode.value.estimate_s


def test_the_json_and_the_printout_name_each_camera(
    raw: Path, report: LatencyReport, tmp_path: Path, capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:  # fmt: skip
    data = report.to_dict()
    assert list(data)[-2:] == ["detail", "cameras"] and list(data["cameras"]) == ["camera1"]
    assert data["cameras"]["camera1"]["episodes"][0]["name"] == "episode_000/camera1"
    single = dataclasses.replace(report, cameras={})
    assert "cameras" not in single.to_dict()  # a single camera's report: the schema as it was
    monkeypatch.setattr(latency_run, "measure_latencies", lambda *args, **kwargs: report)  # measured once
    path = tmp_path / "latency.json"
    code, out, _ = run_felt(["latency", str(raw), "--json", str(path), "-q"], capsys)
    assert code == 0 and "camera1 (reference: its own robot log)" in out
    entry = out.split("camera{i}/meta.json):")[1].strip().splitlines()[0]
    camera1 = report.cameras["camera1"].setting_values()
    assert json.loads("{" + entry + "}") == {"camera1": {k: round(v, 3) for k, v in camera1.items()}}
    assert max(len(line) for line in out.splitlines()) <= 80
    assert json.loads(path.read_text())["cameras"]["camera1"]["reference"] == "robot"


def test_a_camera_folder_without_a_robot_log_is_measured_against_the_session_logs_robot1(
    raw: Path, report: LatencyReport, tmp_path: Path
) -> None:
    """The first take again (one more measurement), both robots' logs moved into one session
    ``robot.npz`` (robot1's under ``robot1_`` arrays): camera1 is measured as from its own log."""
    take = tmp_path / "raw" / "episode_000"
    shutil.copytree(raw / "episode_000", take)
    own, arm1 = np.load(take / "robot.npz"), np.load(take / "camera1" / "robot.npz")
    np.savez(tmp_path / "raw" / "robot.npz", **own, **{f"robot1_{k}": arm1[k] for k in arm1.files})
    (take / "robot.npz").unlink()
    (take / "camera1" / "robot.npz").unlink()
    shared = measure_latencies(tmp_path / "raw", LatencySettings(), workers=1)
    [camera1] = shared.cameras["camera1"].episodes
    before = report.cameras["camera1"].episodes[0]
    assert camera1.tactile.status == "ok" and camera1.tactile.latency_s == before.tactile.latency_s
    assert camera1.rgb.status == before.rgb.status and camera1.rgb.latency_s == before.rgb.latency_s
    assert camera1.name == "episode_000/camera1"
