"""`felt sync` on handheld recordings: frames timed by the MP4 timecode or a filmed QR clock, ISO
tactile times, a session's shared tactile bag (issue 24).

The example generator writes each episode timed only one way, draws each frame's index into it and
keeps every frame's true capture time in ``truth.npz``: each stored frame is identified by the index it
shows, and its stored ``timestamp`` must be within 1 ms of *that* frame's capture time (a clock one
frame off fails, which matching the nearest true time would not see).
"""

from __future__ import annotations

import dataclasses
import json
import re
import shutil
from fractions import Fraction
from pathlib import Path

import av
import numpy as np
import pytest
import zarr

from feltcli.base.outputs import write_json_report
from feltcli.cli import main
from feltcli.raw.demo import DemoConfig, generate_raw_dataset
from feltcli.raw.episode import read_robot, read_tactile
from feltcli.sync.dataset import SyncSettings, sync_dataset
from helpers.frame_times import check_frame_times

BASE = DemoConfig(n_episodes=2, duration_s=2.0, width=160, height=120, with_mask=False, frame_code=True)
MIDNIGHT = 1700006400.0  # 2023-11-15T00:00:00Z, the first UTC midnight after the generator's host clock
TACTILE_LATENCY_S, ROBOT_LATENCY_S = BASE.tactile_latency_s, BASE.robot_latency_s

# (folder prefix, generator settings): every way a handheld episode is timed, in one raw folder
VARIANTS = {
    "tc": dict(clock="timecode", seed=1),
    "tcoff": dict(clock="timecode", camera_clock_offset_s=-2.75, seed=2, iso_times=True),
    "qrepoch": dict(clock="qr", qr_text="epoch", seed=3),
    "qriso": dict(clock="qr", qr_text="iso", seed=4, iso_times=True),
    "tc2997": dict(clock="timecode", fps=30000 / 1001, seed=7),
    # starts ~1 s before UTC midnight; the camera dates the file when it closes it, after midnight
    "midnight": dict(
        clock="timecode", host_clock_base_s=MIDNIGHT - 1.5, creation_time_at="last_frame", seed=10
    ),
}


def _episodes(root: Path, prefix: str, config: DemoConfig) -> list[Path]:
    made = generate_raw_dataset(root / f".gen-{prefix}", config)
    moved = []
    for folder in made:
        target = root / "raw" / f"{prefix}_{folder.name}"
        shutil.move(folder, target)
        moved.append(target)
    return moved


@pytest.fixture(scope="module")
def handheld(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """One raw folder: timecode (with and without offset), QR (epoch, ISO), ISO tactile times, one
    episode reading its pads from the session's bag at the root, and one episode with no clock."""
    root = tmp_path_factory.mktemp("handheld")
    (root / "raw").mkdir()
    for prefix, changes in VARIANTS.items():
        _episodes(root, prefix, dataclasses.replace(BASE, n_episodes=1, **changes))
    # the session bag: generated with it, then the bag moved to this raw folder's root
    bagged = generate_raw_dataset(
        root / ".gen-bag",
        dataclasses.replace(BASE, n_episodes=1, clock="timecode", seed=5, shared_tactile_episodes=(0,)),
    )
    shutil.move(bagged[0], root / "raw" / "bag_episode_000")
    shutil.move(root / ".gen-bag" / "tactile.json", root / "raw" / "tactile.json")
    # no clock at all: a timestamps episode without its timestamps and video_start_time
    [lost] = _episodes(root, "noclock", dataclasses.replace(BASE, n_episodes=1, seed=6))
    (lost / "rgb_timestamps.npy").unlink()
    (lost / "meta.json").write_text("{}")
    return root / "raw"


@pytest.fixture(scope="module")
def synced(handheld: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("out") / "handheld.zarr"
    report_path = out.with_suffix(".json")
    assert main_exit(["sync", str(handheld), str(out), "--workers", "1", "--json", str(report_path)]) == 0
    return out, json.loads(report_path.read_text())


def main_exit(args: list[str]) -> int:
    with pytest.raises(SystemExit) as caught:
        main(args)
    return int(caught.value.code)


def _episode_rows(store: Path) -> dict[str, slice]:
    group = zarr.open_group(str(store), mode="r")
    ends = group["meta/episode_ends"][:]
    names = group.attrs["episode_names"]
    starts = np.concatenate([[0], ends[:-1]])
    return {name: slice(int(a), int(b)) for name, a, b in zip(names, starts, ends, strict=True)}


def _nearest(times: np.ndarray, queries: np.ndarray) -> np.ndarray:
    after = np.searchsorted(times, queries).clip(1, len(times) - 1)
    return np.where(np.abs(times[after - 1] - queries) <= np.abs(times[after] - queries), after - 1, after)


def _stored(store: Path, span: slice) -> tuple[np.ndarray, np.ndarray]:
    group = zarr.open_group(str(store), mode="r")
    return group["data/timestamp"][span], group["data/camera0_rgb"][span]


@dataclasses.dataclass(frozen=True)
class StoredTake:
    """One synced episode's stored times and frames, and its frames' true capture times."""

    stored: np.ndarray
    images: np.ndarray
    truth: np.ndarray
    period_s: float  # the video's frame period


@pytest.fixture(scope="module")
def stored_takes(handheld: Path, synced) -> dict[str, StoredTake]:
    """Every synced episode read back once for the tests that check its frames (read only)."""
    store, _ = synced
    takes = {}
    for name, span in _episode_rows(store).items():
        with av.open(str(handheld / name / "rgb.mp4")) as container:
            period = float(1 / container.streams.video[0].average_rate)
        stored, images = _stored(store, span)
        truth = np.load(handheld / name / "truth.npz")["rgb_time"]
        takes[name] = StoredTake(stored, images, truth, period)
    return takes


def test_every_handheld_frame_is_timed_within_1_ms_of_its_true_capture_time(
    handheld: Path, synced, stored_takes: dict[str, StoredTake]
) -> None:
    _, report = synced
    assert sorted(stored_takes) == sorted(
        p.name for p in handheld.iterdir() if p.is_dir() and p.name != "noclock_episode_000"
    )
    lead_in = {e["name"]: e.get("lead_in_frames", 0) for e in report["episodes"]}
    for name, take in stored_takes.items():
        stored, truth = take.stored, take.truth
        check_frame_times(stored, take.images, truth, what=name)
        # every frame after a QR take's lead-in (the filmed code, cut as Touch-in-the-Wild does)
        assert len(stored) >= 0.9 * (len(truth) - lead_in[name]), name


@pytest.mark.parametrize("frames", [1, -1, 2])
def test_a_clock_whole_frames_off_fails_the_frame_check_though_the_nearest_time_matches(
    stored_takes: dict[str, StoredTake], frames: int
) -> None:
    assert len(stored_takes) == 7  # every episode but the one without a clock
    for name, take in stored_takes.items():
        truth, period = take.truth, take.period_s
        shifted = take.stored + frames * period
        with pytest.raises(AssertionError, match="ms from its capture time") as caught:
            check_frame_times(shifted, take.images, truth, what=name)
        [error_ms] = re.findall(r"timed ([+-][\d.]+) ms", str(caught.value))
        assert float(error_ms) == pytest.approx(frames * period * 1e3, abs=0.01), name
        inner = slice(2, -2)  # away from the video's ends, a nearest true time is always there
        assert np.abs(truth[_nearest(truth, shifted)] - shifted)[inner].max() < 1e-3, name


def test_a_camera_clock_offset_one_frame_wrong_is_caught(handheld: Path, tmp_path: Path) -> None:
    # the tcoff take with its meta.json offset one 60 fps frame late: felt times every frame 16.7 ms
    # late, each at the capture time of the frame after it
    folder = tmp_path / "raw" / "tcoff_episode_000"
    shutil.copytree(handheld / "tcoff_episode_000", folder)
    meta = json.loads((folder / "meta.json").read_text())
    meta["camera_clock_offset_s"] += 1 / 60
    (folder / "meta.json").write_text(json.dumps(meta))
    report = sync_dataset(folder.parent, tmp_path / "late.zarr")
    assert report.episodes[0].status == "kept"
    stored, images = _stored(tmp_path / "late.zarr", slice(None))
    truth = np.load(folder / "truth.npz")["rgb_time"]
    with pytest.raises(AssertionError, match=r"timed \+16\.66\d ms from its capture time"):
        check_frame_times(stored, images, truth, what=folder.name)


def test_a_take_across_utc_midnight_and_a_29_97_fps_take_are_timed_to_the_frame(
    handheld: Path, synced
) -> None:
    store, report = synced
    by_name = {e["name"]: e for e in report["episodes"]}
    truth = np.load(handheld / "midnight_episode_000" / "truth.npz")["rgb_time"]
    assert truth[0] < MIDNIGHT < truth[-1]
    with av.open(str(handheld / "midnight_episode_000" / "rgb.mp4")) as container:
        tags = container.streams.video[0].metadata
        assert tags["timecode"].startswith("23:59:5") and container.metadata["creation_time"] >= "2023-11-15"
    midnight = by_name["midnight_episode_000"]
    assert midnight["status"] == "kept" and midnight["clock"] == "timecode"
    assert "on 2023-11-14 (the day before creation_time 2023-11-15T00:00:0" in midnight["clock_detail"]
    stored, _ = _stored(store, _episode_rows(store)["midnight_episode_000"])
    assert stored[0] < MIDNIGHT < stored[-1]
    with av.open(str(handheld / "tc2997_episode_000" / "rgb.mp4")) as container:
        assert container.streams.video[0].average_rate == Fraction(30000, 1001)
    assert "at 29.970 fps" in by_name["tc2997_episode_000"]["clock_detail"]


def test_each_frame_gets_its_nearest_tactile_sample_and_the_interpolated_robot_state(
    handheld: Path, synced
) -> None:
    store, _ = synced
    group = zarr.open_group(str(store), mode="r")
    for name, span in _episode_rows(store).items():
        folder = handheld / name
        own = folder / "tactile.json"
        pads = read_tactile(own if own.exists() else handheld / "tactile.json")
        frames = group["data/timestamp"][span]
        tactile = group["data/camera0_tactile"][span]
        for side, pad in (("left", pads.left), ("right", pads.right)):
            index = _nearest(pad.times - TACTILE_LATENCY_S, frames)
            cells = slice(0, 32) if side == "left" else slice(32, 64)
            np.testing.assert_array_equal(tactile[:, :, cells], pad.values[index], err_msg=f"{name} {side}")
        robot = read_robot(folder / "robot.csv")
        width = np.interp(frames, robot.times - ROBOT_LATENCY_S, robot.gripper_width)
        np.testing.assert_allclose(group["data/robot0_gripper_width"][span][:, 0], width, atol=1e-6)


def test_the_report_and_the_store_say_which_clock_timed_each_episode(synced) -> None:
    store, report = synced
    by_name = {e["name"]: e for e in report["episodes"]}
    assert by_name["tc_episode_000"]["clock"] == "timecode"
    assert by_name["tcoff_episode_000"]["clock"] == "timecode"
    assert "-2.750 s" in by_name["tcoff_episode_000"]["clock_detail"]
    assert by_name["qrepoch_episode_000"]["clock"] == "qr"
    assert "Z'" in by_name["qriso_episode_000"]["clock_detail"]  # the QR showed ISO text
    assert by_name["bag_episode_000"]["shared_streams"] == ["tactile"]
    assert by_name["tc_episode_000"]["shared_streams"] == []
    for name in ("tc_episode_000", "qriso_episode_000"):
        assert by_name[name]["latencies_s"]["rgb"] == 0.0  # capture times: no streaming latency
    stats = zarr.open_group(str(store), mode="r").attrs["sync_episodes"]
    assert stats["qrepoch_episode_000"]["clock"] == "qr"
    assert stats["bag_episode_000"]["shared_streams"] == ["tactile"]


def test_an_episode_without_any_clock_is_rejected_with_everything_looked_for(synced) -> None:
    _, report = synced
    [lost] = [e for e in report["episodes"] if e["name"] == "noclock_episode_000"]
    assert lost["status"] == "rejected"
    assert (
        "no frame clock: no rgb_timestamps.npy, no video_start_time, no timecode tag, "
        "no QR code in the first 10 s" in lost["reason"]
    )


def test_forced_clocks_and_their_absence(tmp_path: Path) -> None:
    [plain] = generate_raw_dataset(tmp_path / "raw", dataclasses.replace(BASE, n_episodes=1))
    by_meta = sync_dataset(plain.parent, tmp_path / "meta.zarr", SyncSettings(clock="meta"))
    assert by_meta.episodes[0].clock == "meta"
    stored, images = _stored(tmp_path / "meta.zarr", slice(None))
    truth = np.load(plain / "truth.npz")["rgb_time"]
    # video_start_time + PTS: the receive time of frame 0 plus exact frame steps (no receive jitter)
    check_frame_times(stored, images, truth, what="meta clock")
    forced = sync_dataset(plain.parent, tmp_path / "tc.zarr", SyncSettings(clock="timecode"))
    assert forced.episodes[0].status == "rejected"
    assert "--clock timecode: no frame clock: no timecode tag" in forced.episodes[0].reason
    assert not (tmp_path / "tc.zarr").exists()


def test_59_94_fps_timecodes_time_frames_to_the_millisecond(tmp_path: Path) -> None:
    config = dataclasses.replace(BASE, n_episodes=1, fps=60000 / 1001, duration_s=2.0, clock="timecode")
    [folder] = generate_raw_dataset(tmp_path / "raw", config)
    with av.open(str(folder / "rgb.mp4")) as container:
        assert container.streams.video[0].average_rate == Fraction(60000, 1001)
    report = sync_dataset(folder.parent, tmp_path / "out.zarr")
    assert report.episodes[0].clock == "timecode"
    stored, images = _stored(tmp_path / "out.zarr", slice(None))
    truth = np.load(folder / "truth.npz")["rgb_time"]
    check_frame_times(stored, images, truth, what="59.94 fps")


def _copy_video(source: Path, target: Path, **stream_tags: str) -> None:
    """Re-encode ``source`` into ``target`` with only the given video stream tags (no creation_time)."""
    with av.open(str(source)) as src, av.open(str(target), "w") as dst:
        stream = dst.add_stream("libx264", rate=src.streams.video[0].average_rate)
        stream.width, stream.height, stream.pix_fmt = BASE.width, BASE.height, "yuv420p"
        for key, value in stream_tags.items():
            stream.metadata[key] = value
        for frame in src.decode(video=0):
            dst.mux(stream.encode(frame.reformat(format="yuv420p")))
        dst.mux(stream.encode(None))


def test_broken_handheld_clocks_are_named_rejections(tmp_path: Path) -> None:
    raw = tmp_path / "raw"
    [undated] = _episodes(tmp_path, "undated", dataclasses.replace(BASE, n_episodes=1, clock="timecode"))
    with av.open(str(undated / "rgb.mp4")) as c:
        timecode = c.streams.video[0].metadata["timecode"]
    _copy_video(undated / "rgb.mp4", undated / "copy.mp4", timecode=timecode)
    (undated / "copy.mp4").replace(undated / "rgb.mp4")
    [far] = _episodes(tmp_path, "far", dataclasses.replace(BASE, n_episodes=1, clock="timecode", seed=8))
    (far / "meta.json").write_text(json.dumps({"camera_clock_offset_s": 5000.0}))
    [uncovered] = _episodes(
        tmp_path, "nobag", dataclasses.replace(BASE, n_episodes=1, seed=9, shared_tactile_episodes=(0,))
    )
    generate_raw_dataset(
        tmp_path / ".other", dataclasses.replace(BASE, n_episodes=3, shared_tactile_episodes=(2,))
    )
    shutil.move(tmp_path / ".other" / "tactile.json", raw / "tactile.json")  # a bag of another span
    report = sync_dataset(raw, tmp_path / "out.zarr")
    reasons = {e.name: e.reason for e in report.episodes}
    assert all(e.status == "rejected" for e in report.episodes)
    assert "has timecode" in reasons[undated.name] and "no creation_time" in reasons[undated.name]
    assert "the timecode clock puts the video at" in reasons[far.name]
    assert "outside the tactile and robot span" in reasons[far.name]
    assert "the session tactile bag has no left-pad sample between" in reasons[uncovered.name]
    assert str(raw / "tactile.json") in reasons[uncovered.name]


@pytest.mark.slow
def test_workers_resume_and_settings_keep_working_with_the_new_clocks(
    handheld: Path, synced, tmp_path: Path
) -> None:
    """Stays slow: every handheld take synced again by two spawned workers (each starts a Python and
    imports felt) and compared array by array with the one-worker store."""
    store, _ = synced
    two = tmp_path / "two.zarr"
    assert main_exit(["sync", str(handheld), str(two), "--workers", "2"]) == 0
    a, b = zarr.open_group(str(store), mode="r"), zarr.open_group(str(two), mode="r")
    for key in ("timestamp", "camera0_tactile", "robot0_eef_pos"):
        np.testing.assert_array_equal(a[f"data/{key}"][:], b[f"data/{key}"][:])
    resumed = sync_dataset(handheld, two, resume=True)
    assert {e.status for e in resumed.episodes} == {"skipped", "rejected"}
    with pytest.raises(Exception, match="qr_latency_s"):
        sync_dataset(handheld, two, SyncSettings(qr_latency_s=0.2), resume=True)


def test_default_clock_settings_leave_the_stored_settings_as_before(tmp_path: Path) -> None:
    settings = SyncSettings().to_dict()
    assert not {"clock", "camera_clock_offset_s", "qr_latency_s", "qr_search_s"} & set(settings)
    assert SyncSettings(clock="qr").to_dict()["clock"] == "qr"
    [folder] = generate_raw_dataset(tmp_path / "raw", dataclasses.replace(BASE, n_episodes=1))
    sync_dataset(folder.parent, tmp_path / "out.zarr")
    stored = zarr.open_group(str(tmp_path / "out.zarr"), mode="r")
    received = np.load(folder / "rgb_timestamps.npy") - BASE.rgb_latency_s
    np.testing.assert_array_equal(
        stored["data/timestamp"][:], received[np.isin(received, stored["data/timestamp"][:])]
    )
    assert stored.attrs["sync_settings"] == settings


def test_sync_takes_the_latencies_a_felt_latency_report_measured(tmp_path: Path) -> None:
    [folder] = generate_raw_dataset(tmp_path / "raw", dataclasses.replace(BASE, n_episodes=1))
    latencies = tmp_path / "latency.json"
    write_json_report(
        latencies,
        {
            "reference": "robot",
            "rgb_latency_s": {"estimate": 0.3, "ci95": [0.29, 0.31], "episodes_used": 1},
            "tactile_latency_s": {"estimate": 0.025, "ci95": [0.02, 0.03], "episodes_used": 1},
        },
        command="latency",
    )
    out = tmp_path / "out.zarr"
    assert (
        main_exit(
            ["sync", str(folder.parent), str(out), "--latencies", str(latencies), "--robot-latency", "0.002"]
        )
        == 0
    )
    settings = zarr.open_group(str(out), mode="r").attrs["sync_settings"]
    assert (settings["rgb_latency_s"], settings["tactile_latency_s"], settings["robot_latency_s"]) == (
        0.3,
        0.025,
        0.002,
    )
    again = tmp_path / "again.zarr"
    assert (
        main_exit(
            ["sync", str(folder.parent), str(again), "--latencies", str(latencies), "--rgb-latency", "0.31"]
        )
        == 0
    )
    assert zarr.open_group(str(again), mode="r").attrs["sync_settings"]["rgb_latency_s"] == 0.31  # flags win
