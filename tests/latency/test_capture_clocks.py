"""`felt latency` on episodes whose frames a capture clock times (MP4 timecode, filmed QR clock):
the RGB estimate is the video clock's residual offset, pooled apart from receive-time episodes, and
the suggested flag is the one sync honours for that clock — checked by syncing with it."""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import zarr

from feltcli.base.defaults import QR_LATENCY_S
from feltcli.latency.report import LatencyReport
from feltcli.latency.run import measure_latencies
from feltcli.raw.demo import DemoConfig, generate_raw_dataset
from feltcli.raw.episode import RawEpisode
from feltcli.sync.dataset import SyncSettings, sync_dataset
from feltcli.sync.episode import read_episode
from helpers.cli import run_felt
from helpers.latency_recordings import forget_latencies

BASE = DemoConfig(n_episodes=2, duration_s=4.0, width=160, height=120, with_mask=False, robot_format="npz")
RECEIVE_RGB_S = 0.25  # true RGB latency of the episodes timed at reception
CAMERA_OFFSET_S = 0.2  # host time = camera clock + this; meta.json forgets it, so sync uses 0
QR_TRUE_LATENCY_S = 0.15  # the QR clock's true latency; meta.json forgets it, sync uses the default


def _forget(raw: Path, *keys: str) -> None:
    for meta_path in raw.glob("*/meta.json"):
        meta = json.loads(meta_path.read_text())
        for key in keys:
            meta.pop(key, None)
        meta_path.write_text(json.dumps(meta))


def _gather(root: Path, parts: dict[str, DemoConfig]) -> Path:
    """One raw folder of the episodes of several generated datasets, named ``<prefix>_episode_NNN``."""
    raw = root / "raw"
    raw.mkdir()
    for prefix, config in parts.items():
        for folder in generate_raw_dataset(root / f".gen-{prefix}", config):
            shutil.move(folder, raw / f"{prefix}_{folder.name}")
    forget_latencies(raw)
    _forget(raw, "camera_clock_offset_s", "qr_latency_s")
    return raw


@pytest.fixture(scope="module")
def mixed(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """Two episodes timed at reception, two by a timecode whose camera clock offset is unknown."""
    return _gather(
        tmp_path_factory.mktemp("mixed"),
        {
            "rx": dataclasses.replace(BASE, rgb_latency_s=RECEIVE_RGB_S, seed=11),
            "tc": dataclasses.replace(BASE, clock="timecode", camera_clock_offset_s=CAMERA_OFFSET_S, seed=12),
        },
    )


def _timing_errors(raw: Path, store: Path, settings: SyncSettings) -> dict[str, float]:
    """Per episode, the largest |stored frame timestamp − that frame's true capture time| (s). Each
    stored row is matched to its frame by the frame clock sync read (a nearest-time match would
    forgive a shift by whole frames)."""
    group = zarr.open_group(str(store), mode="r")
    ends = group["meta/episode_ends"][:]
    starts = np.concatenate([[0], ends[:-1]])
    errors = {}
    for name, a, b in zip(group.attrs["episode_names"], starts, ends, strict=True):
        inputs = read_episode(RawEpisode(name, raw / name), settings)
        corrected = inputs.clock.times - inputs.latencies["rgb"]
        stored = group["data/timestamp"][int(a) : int(b)]
        index = np.abs(corrected[None, :] - stored[:, None]).argmin(axis=1)
        assert np.abs(corrected[index] - stored).max() < 1e-4  # the row is that frame
        truth = np.load(raw / name / "truth.npz")["rgb_time"]
        errors[name] = float(np.abs(truth[index] - stored).max())
    return errors


@pytest.fixture(scope="module")
def mixed_report(mixed: Path) -> LatencyReport:
    """``measure_latencies(mixed)``, measured once for the tests that read it."""
    return measure_latencies(mixed)


def test_clock_families_are_pooled_apart_and_each_gets_its_own_flag(
    mixed: Path, mixed_report: LatencyReport
) -> None:
    report = mixed_report
    by_name = {e.name: e for e in report.episodes}
    assert {e.clock.name for e in report.episodes if e.clock} == {"timestamps", "timecode"}
    assert all(by_name[n].clock.applied_rgb_s == 0.0 for n in by_name if n.startswith("tc_"))
    # the top-level RGB estimate is the receive-time episodes' alone: what --rgb-latency sets
    rgb = report.pooled["rgb"]
    assert rgb.episodes_used == 2 and abs(rgb.estimate_s - RECEIVE_RGB_S) <= 0.005
    assert rgb.ci95_s[0] <= RECEIVE_RGB_S <= rgb.ci95_s[1]
    # the timecode episodes' frames are 0.2 s early on the host clock: L = −0.2, offset = +0.2
    timecode = report.rgb_clocks["timecode"]
    assert timecode.latency.episodes_used == 2
    assert abs(timecode.latency.estimate_s + CAMERA_OFFSET_S) <= 0.005
    assert abs(timecode.value.estimate_s - CAMERA_OFFSET_S) <= 0.005
    assert timecode.value.ci95_s[0] <= CAMERA_OFFSET_S <= timecode.value.ci95_s[1]
    flags = report.flag_values()
    assert list(flags) == ["--rgb-latency", "--tactile-latency", "--camera-clock-offset"]
    detail = report.to_dict()["detail"]
    assert detail["rgb_by_clock"]["timecode"]["flag"] == "--camera-clock-offset"
    assert detail["rgb_by_clock"]["receive"]["clocks"] == ["timestamps"]
    assert {e["name"]: e["clock"] for e in detail["episodes"]}["tc_episode_000"] == "timecode"


@pytest.mark.slow
def test_syncing_with_the_suggested_flags_times_every_frame_right(
    mixed: Path, mixed_report: LatencyReport, tmp_path: Path
) -> None:
    """Stays slow: the four takes synced twice (the defaults, the suggested flags), every frame checked."""
    report = mixed_report
    flags = report.flag_values()
    before = sync_dataset(mixed, tmp_path / "before.zarr", SyncSettings(), workers=1)
    assert before.exit_code == 0
    wrong = _timing_errors(mixed, tmp_path / "before.zarr", SyncSettings())
    assert min(wrong.values()) > 0.05  # every episode mistimed by the defaults
    settings = SyncSettings(
        rgb_latency_s=flags["--rgb-latency"], camera_clock_offset_s=flags["--camera-clock-offset"]
    )
    assert sync_dataset(mixed, tmp_path / "after.zarr", settings, workers=1).exit_code == 0
    assert max(_timing_errors(mixed, tmp_path / "after.zarr", settings).values()) <= 0.006


@pytest.mark.slow
def test_sync_latencies_file_applies_the_capture_clock_correction(
    mixed: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Stays slow: `felt latency --json` then `felt sync --latencies` on the four takes, as a user runs
    them (the file between the two commands is what is tested)."""
    report_path = tmp_path / "latency.json"
    code, out, _ = run_felt(["latency", str(mixed), "-q", "-w", "1", "--json", str(report_path)], capsys)
    detail = json.loads(report_path.read_text())["detail"]
    offset = detail["rgb_by_clock"]["timecode"]["value"]["estimate"]
    assert code == 0 and abs(offset - CAMERA_OFFSET_S) <= 0.005
    assert f"--camera-clock-offset {offset:.3f}" in detail["sync_flags"]
    assert detail["sync_flags"] in " ".join(out.split())  # printed as it is in the file
    code, _, _ = run_felt(
        ["sync", str(mixed), str(tmp_path / "out.zarr"), "-w", "1", "--latencies", str(report_path)], capsys
    )
    assert code == 0
    settings = zarr.open_group(str(tmp_path / "out.zarr"), mode="r").attrs["sync_settings"]
    assert abs(settings["camera_clock_offset_s"] - CAMERA_OFFSET_S) <= 0.005
    used = SyncSettings(**{k: settings[k] for k in ("rgb_latency_s", "camera_clock_offset_s")})
    assert max(_timing_errors(mixed, tmp_path / "out.zarr", used).values()) <= 0.006


@pytest.mark.slow
def test_a_qr_clock_gets_the_qr_latency_that_times_its_frames(tmp_path: Path) -> None:
    """Stays slow: two QR takes written, measured and synced with the suggested QR latency (the filmed
    codes are read at each step)."""
    raw = _gather(
        tmp_path, {"qr": dataclasses.replace(BASE, clock="qr", qr_latency_s=QR_TRUE_LATENCY_S, seed=13)}
    )
    report = measure_latencies(raw)
    assert report.pooled["rgb"].episodes_used == 0  # no receive-time episode
    qr = report.rgb_clocks["qr"]
    assert qr.value.episodes_used == 2 and abs(qr.value.estimate_s - QR_TRUE_LATENCY_S) <= 0.005
    assert report.exit_code == 0
    settings = SyncSettings(qr_latency_s=report.flag_values()["--qr-latency"])
    assert sync_dataset(raw, tmp_path / "qr.zarr", settings, workers=1).exit_code == 0
    assert max(_timing_errors(raw, tmp_path / "qr.zarr", settings).values()) <= 0.006
    assert QR_LATENCY_S != QR_TRUE_LATENCY_S  # the default was wrong for these recordings
