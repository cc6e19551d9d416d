"""`felt sync` of bimanual takes: camera1 (its own clock, gripper, pads and robot log) on camera0's
timeline (issue 39).

The example generator writes camera1 timed by a GoPro timecode 1.25 s behind the host, its frames
0.3 of a period after camera0's, and draws every frame's index into it: each stored frame of both
cameras is identified by its content, so a camera1 frame one frame off (±16.7 ms) fails where the
0.3-period phase (5 ms) passes; pads and robot states are compared with the generator's truth.
"""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import zarr
from scipy.spatial.transform import Rotation

from feltcli.base.errors import ConfigError
from feltcli.cli import main
from feltcli.frames.video import estimate_frame_count
from feltcli.raw.demo import DemoConfig, generate_raw_dataset
from feltcli.raw.episode import RawEpisode, read_session_tactile, read_tactile, tactile_topics
from feltcli.raw.session import SharedStreams
from feltcli.sync.dataset import sync_dataset
from feltcli.sync.episode import EpisodeReport, PreparedEpisode, SyncSettings, prepare_or_reject, stored_keys
from feltcli.sync.further_cameras import missed_frames
from feltcli.sync.store_writer import FrameEstimates, block_frames
from helpers.arrays import assert_arrays_equal
from helpers.frame_times import FRAME_TIME_TOLERANCE_S, check_frame_times, stored_frame_indices
from helpers.sync_examples import BIMANUAL_RAW

PHASE_S = BIMANUAL_RAW.extra_camera_phase / BIMANUAL_RAW.fps  # camera1's frames after camera0's


def test_missed_frames_counts_the_rows_without_a_camera_frame_within_half_a_period() -> None:
    period = 1 / 60
    timeline = 100.0 + np.arange(60) * period
    phased = timeline + 0.3 * period  # camera1 of the example data: never misses
    assert not missed_frames(timeline, phased)[0].any()
    holed = np.delete(phased, np.arange(20, 30))  # 10 frames dropped: the rows nearest them miss
    missed, gap = missed_frames(timeline, holed)
    assert missed.sum() == 10 and missed[20:30].all() and gap[25] == pytest.approx(5.3 * period)
    half_rate = timeline[::2] + 0.5 * period  # 30 fps: half its rows lie a half period away (kept)
    assert not missed_frames(timeline, half_rate)[0].any()
    assert missed_frames(timeline, timeline[::3])[0].sum() == 40  # 20 fps: two rows in three miss
    late = timeline + 1.0  # a clock one second off: only the overlap has frames
    assert missed_frames(timeline, late)[0].sum() == 60


@pytest.fixture(scope="module")
def stored(bimanual_store: Path) -> dict[str, dict[str, np.ndarray]]:
    """Every episode's rows of every key (read once), and the video frame index each stored frame
    of each camera shows (``index0``, ``index1``)."""
    group = zarr.open_group(str(bimanual_store), mode="r")
    ends = group["meta/episode_ends"][:]
    starts = np.concatenate([[0], ends[:-1]])
    data = {key: group[f"data/{key}"][:] for key in group["data"].array_keys()}
    episodes = {}
    for name, lo, hi in zip(group.attrs["episode_names"], starts, ends, strict=True):
        rows = {key: value[lo:hi] for key, value in data.items()}
        for camera in (0, 1):
            rows[f"index{camera}"] = stored_frame_indices(
                rows[f"camera{camera}_rgb"], f"{name} camera{camera}"
            )
        episodes[name] = rows
    return episodes


def _camera_folder(raw: Path, name: str, camera: int) -> Path:
    return raw / name if camera == 0 else raw / name / f"camera{camera}"


def test_the_store_has_umis_bimanual_keys(bimanual_store: Path) -> None:
    group = zarr.open_group(str(bimanual_store), mode="r")
    per_robot = ("eef_pos", "eef_rot_axis_angle", "gripper_width", "demo_start_pose", "demo_end_pose")
    want = {f"camera{i}_{k}" for i in (0, 1) for k in ("rgb", "tactile")}
    want |= {f"robot{i}_{k}" for i in (0, 1) for k in per_robot} | {"timestamp"}
    assert set(group["data"].array_keys()) == want
    assert group["data/camera1_rgb"].shape[1:] == (224, 224, 3)
    assert group["data/camera1_tactile"].shape[1:] == (12, 64)
    entry = group.attrs["sync_episodes"]["episode_000"]["cameras"][0]
    assert entry["camera"] == "camera1" and entry["clock"] == "timecode" and entry["missed_share"] == 0.0


def test_every_frame_of_both_cameras_is_the_right_one(bimanual_raw: Path, stored: dict) -> None:
    for name, data in stored.items():
        truth0 = np.load(bimanual_raw / name / "truth.npz")["rgb_time"]
        truth1 = np.load(bimanual_raw / name / "camera1" / "truth.npz")["rgb_time"]
        index0 = check_frame_times(data["timestamp"], data["camera0_rgb"], truth0, what=name)
        index1 = data["index1"]
        assert len(index1) == len(index0) >= 0.85 * len(truth0)
        # camera1's stored frame is the one captured 0.3 of a period after camera0's (a frame off: ±16.7 ms)
        after = truth1[index1] - truth0[index0]
        assert np.abs(after - PHASE_S).max() < FRAME_TIME_TOLERANCE_S, name


def test_sync_times_each_camera1_frame_within_1_ms_of_its_capture(bimanual_raw: Path, stored: dict) -> None:
    for name, data in stored.items():
        prepared = prepare_or_reject(RawEpisode(name, bimanual_raw / name), SyncSettings())
        assert isinstance(prepared, PreparedEpisode)
        rows = prepared.cameras[0].rows
        np.testing.assert_array_equal(rows.frame_index, data["index1"])  # the frames it planned are stored
        camera = rows.camera
        synced = camera.clock.times[rows.frame_index] - camera.latencies["rgb"]
        truth1 = np.load(bimanual_raw / name / "camera1" / "truth.npz")["rgb_time"]
        assert np.abs(synced - truth1[data["index1"]]).max() < FRAME_TIME_TOLERANCE_S, name


def test_a_camera1_clock_one_frame_off_picks_other_frames_than_those_checked(
    bimanual_raw: Path, stored: dict, tmp_path: Path
) -> None:
    folder = tmp_path / "episode_000"
    shutil.copytree(bimanual_raw / "episode_000", folder)
    meta = json.loads((folder / "camera1" / "meta.json").read_text())
    meta["camera_clock_offset_s"] += 1 / BIMANUAL_RAW.fps
    (folder / "camera1" / "meta.json").write_text(json.dumps(meta))
    prepared = prepare_or_reject(RawEpisode(folder.name, folder), SyncSettings())
    assert isinstance(prepared, PreparedEpisode)  # a whole frame off: no gap betrays it, the content does
    data = stored["episode_000"]
    both, new_rows, old_rows = np.intersect1d(
        prepared.alignment.frame_times, data["timestamp"], return_indices=True
    )
    assert len(both) > 100
    np.testing.assert_array_equal(
        prepared.cameras[0].rows.frame_index[new_rows], data["index1"][old_rows] - 1
    )


def _nearest_unambiguous(sample_s: np.ndarray, query_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index of the nearest sample to each query, and whether it is nearest by more than 1 ms
    (camera0's received frame times carry ~0.3 ms of jitter)."""
    after = np.searchsorted(sample_s, query_s).clip(1, len(sample_s) - 1)
    d_before, d_after = query_s - sample_s[after - 1], sample_s[after] - query_s
    index = np.where(d_before <= d_after, after - 1, after)
    return index, np.abs(d_before - d_after) > 1e-3


@pytest.mark.parametrize("camera", [0, 1])
def test_each_grippers_pads_and_robot_state_are_its_own(
    bimanual_raw: Path, stored: dict, camera: int
) -> None:
    for name, data in stored.items():
        folder = _camera_folder(bimanual_raw, name, camera)
        truth = np.load(folder / "truth.npz")
        row_s = np.load(bimanual_raw / name / "truth.npz")["rgb_time"][data["index0"]]  # each row's true time
        pads = read_tactile(folder / "tactile.json")
        tactile = data[f"camera{camera}_tactile"]
        for side, cells, stream in (("left", slice(0, 32), pads.left), ("right", slice(32, 64), pads.right)):
            index, sure = _nearest_unambiguous(truth[f"{side}_time"], row_s)
            assert sure.mean() > 0.9
            np.testing.assert_array_equal(tactile[sure][:, :, cells], stream.values[index[sure]])
        pos = np.stack([np.interp(row_s, truth["time"], truth["eef_pos"][:, k]) for k in range(3)], axis=1)
        assert np.abs(data[f"robot{camera}_eef_pos"] - pos).max() < 1e-3, name
        width = np.interp(row_s, truth["time"], truth["gripper_width"])
        assert np.abs(data[f"robot{camera}_gripper_width"][:, 0] - width).max() < 1e-3, name
        assert np.abs(data["robot0_eef_pos"] - data["robot1_eef_pos"]).max() > 5e-3  # two grippers' logs


@pytest.fixture
def take(bimanual_raw: Path, tmp_path: Path) -> Path:
    """A copy of the first bimanual take to change."""
    folder = tmp_path / "raw" / "episode_000"
    shutil.copytree(bimanual_raw / "episode_000", folder)
    return folder


def _prepare(folder: Path, settings: SyncSettings = SyncSettings()) -> PreparedEpisode | EpisodeReport:
    return prepare_or_reject(RawEpisode(folder.name, folder), settings)


def _set_meta(folder: Path, **changes: object) -> dict:
    meta = json.loads((folder / "meta.json").read_text())
    meta.update(changes)
    meta = {k: v for k, v in meta.items() if v is not None}
    (folder / "meta.json").write_text(json.dumps(meta))
    return meta


def test_a_camera_whose_clock_is_a_second_off_is_rejected_by_name(take: Path) -> None:
    offset = json.loads((take / "camera1" / "meta.json").read_text())["camera_clock_offset_s"]
    assert isinstance(_prepare(take), PreparedEpisode)
    _set_meta(take / "camera1", camera_clock_offset_s=offset + 1.0)
    report = _prepare(take)
    assert isinstance(report, EpisodeReport) and report.status == "rejected"
    assert "camera1/rgb.mp4" in report.reason and "camera1: " in report.reason
    assert "dropped frames or a wrong clock" in report.reason


def _timestamps_clock(take: Path, hole_s: float) -> None:
    """camera1 timed by the host's receive times instead (rgb_timestamps.npy, read before the
    timecode), with ``hole_s`` of frames lost from its middle on: the frames after the hole are
    stamped as late as they arrived."""
    truth = np.load(take / "camera1" / "truth.npz")["rgb_time"]
    stamps = truth + SyncSettings().rgb_latency_s
    stamps[len(stamps) // 2 :] += hole_s
    np.save(take / "camera1" / "rgb_timestamps.npy", stamps)


def test_a_camera_that_dropped_frames_is_rejected_by_name(take: Path) -> None:
    _timestamps_clock(take, hole_s=0.0)
    prepared = _prepare(take)
    assert isinstance(prepared, PreparedEpisode) and prepared.report.cameras[0]["clock"] == "timestamps"
    _timestamps_clock(take, hole_s=0.3)
    report = _prepare(take)
    assert isinstance(report, EpisodeReport) and report.status == "rejected"
    assert "camera1/rgb_timestamps.npy" in report.reason and "camera1: " in report.reason
    # the same hole within the stated share is kept
    assert isinstance(_prepare(take, SyncSettings(max_camera_miss_share=0.5)), PreparedEpisode)


def test_camera1s_clock_offset_from_the_config_when_its_meta_json_has_none(take: Path) -> None:
    offset = json.loads((take / "camera1" / "meta.json").read_text())["camera_clock_offset_s"]
    _set_meta(take / "camera1", camera_clock_offset_s=None)
    assert isinstance(_prepare(take), EpisodeReport)  # 1.25 s off: half the take has no camera1 frame
    settings = SyncSettings(cameras={"camera1": {"camera_clock_offset_s": offset}})
    prepared = _prepare(take, settings)
    assert isinstance(prepared, PreparedEpisode), prepared
    assert settings.to_dict()["cameras"] == {"camera1": {"camera_clock_offset_s": offset}}
    assert (
        "cameras" not in SyncSettings().to_dict() and "max_camera_miss_share" not in SyncSettings().to_dict()
    )


@pytest.mark.parametrize(
    "cameras, problem",
    [
        ({"camera0": {}}, "unknown camera"),
        ({"camera1": {"size": 64}}, "size"),
        ({"camera1": {"clock": "x"}}, "clock"),
    ],
)
def test_per_camera_settings_are_checked(cameras: dict, problem: str) -> None:
    with pytest.raises(ConfigError, match=problem):
        SyncSettings(cameras=cameras).validate()


def test_a_gripper_without_pads_stores_no_tactile_key(take: Path) -> None:
    (take / "camera1" / "tactile.json").unlink()
    prepared = _prepare(take)
    assert isinstance(prepared, PreparedEpisode)
    assert (
        prepared.cameras[0].tactile(0, 4) is None and prepared.report.cameras[0]["max_tactile_gap_ms"] is None
    )
    assert "robot1_eef_pos" in prepared.lowdim


def test_camera1s_tactile_dropout_names_its_file(take: Path) -> None:
    doc = json.loads((take / "camera1" / "tactile.json").read_text())
    topic = doc["topic:/tactile_input_left"]
    keep = [i for i in range(len(topic["times"])) if not 20 <= i < 30]  # ~0.43 s without the left pad
    doc["topic:/tactile_input_left"] = {k: [topic[k][i] for i in keep] for k in ("times", "values")}
    (take / "camera1" / "tactile.json").write_text(json.dumps(doc))
    report = _prepare(take)
    assert isinstance(report, EpisodeReport)
    assert "camera1/tactile.json" in report.reason and "camera1 tactile dropout" in report.reason


@pytest.mark.slow
def test_felt_sync_with_workers_stores_the_same_rows_and_rejects_a_take_of_other_cameras(
    bimanual_raw: Path, stored: dict, tmp_path: Path
) -> None:
    """Over ~5 s: a second sync (one bimanual take, two worker processes, the blocks pickled to the
    writer) is what shows the worker path stores camera1's rows as the one-process run does."""
    raw = tmp_path / "raw"
    shutil.copytree(bimanual_raw / "episode_000", raw / "episode_000")
    shutil.copytree(bimanual_raw / "episode_001", raw / "episode_001")
    shutil.rmtree(raw / "episode_001" / "camera1")  # one camera: no camera1_rgb, no robot1_* keys
    args = ["sync", str(raw), str(tmp_path / "out.zarr"), "--workers", "2", "--max-camera-miss", "0.05"]
    with pytest.raises(SystemExit) as done:
        main([*args, "--json", str(tmp_path / "report.json")])
    assert done.value.code == 0
    episodes = json.loads((tmp_path / "report.json").read_text())["episodes"]
    assert [e["status"] for e in episodes] == ["kept", "rejected"]
    assert "lacks camera1_rgb, camera1_tactile, robot1_demo_end_pose" in episodes[1]["reason"]
    assert episodes[0]["cameras"][0]["clock"] == "timecode" and "cameras" not in episodes[1]
    group = zarr.open_group(str(tmp_path / "out.zarr"), mode="r")
    for key, rows in stored["episode_000"].items():
        if not key.startswith("index"):
            assert_arrays_equal(group[f"data/{key}"][:], rows, err_msg=key)


ZARR2 = os.environ.get("FELT_ZARR2_PYTHON")
UMI_BIMANUAL = Path(__file__).parents[1] / "helpers" / "umi_bimanual_loader.py"


@pytest.mark.skipif(
    not ZARR2, reason="FELT_ZARR2_PYTHON is not set (make test sets it to a zarr-python 2.x env)"
)
def test_umis_bimanual_sampler_reads_the_store_and_its_wrt_poses_are_right(
    bimanual_store: Path, stored: dict, tmp_path: Path
) -> None:
    out = tmp_path / "umi.json"
    subprocess.run([ZARR2, str(UMI_BIMANUAL), str(out), str(bimanual_store)], check=True, timeout=600)
    result = json.loads(out.read_text())
    assert result["ok"], result.get("traceback")
    lengths = [len(rows["timestamp"]) for rows in stored.values()]
    assert result["len"] == sum(n - 45 for n in lengths)  # 16 actions every 3rd row: 46 rows ahead
    rows = {key: np.concatenate([e[key] for e in stored.values()]) for key in stored["episode_000"]}
    for idx in ("0", str(result["len"] // 2), str(result["len"] - 1)):
        sample = result[idx]
        for key, meta in UMI_BIMANUAL_OBS.items():
            assert sample["shapes"][key] == [2, *meta], key
        now = sample["current"]
        obs = {k: np.array(v) for k, v in sample["obs"].items()}
        for i, j in ((0, 1), (1, 0)):  # robot i in robot j's frame at the current row, by scipy
            r_j = Rotation.from_rotvec(rows[f"robot{j}_eef_rot_axis_angle"][now].astype(np.float64))
            p_i, p_j = rows[f"robot{i}_eef_pos"][now], rows[f"robot{j}_eef_pos"][now]
            np.testing.assert_allclose(
                obs[f"robot{i}_eef_pos_wrt{j}"][-1], r_j.inv().apply(p_i - p_j), atol=1e-5
            )
            r_i = Rotation.from_rotvec(rows[f"robot{i}_eef_rot_axis_angle"][now].astype(np.float64))
            rot6d = (r_j.inv() * r_i).as_matrix()[:2].reshape(6)
            np.testing.assert_allclose(obs[f"robot{i}_eef_rot_axis_angle_wrt{j}"][-1], rot6d, atol=1e-5)
            np.testing.assert_allclose(obs[f"robot{i}_eef_pos"][-1], 0.0, atol=1e-6)  # relative to itself
        rgb = rows["camera1_rgb"][[max(now - 3, 0), now]].astype(np.float64) / 255.0
        np.testing.assert_allclose(sample["rgb_sum"]["camera1_rgb"], rgb.sum(axis=(1, 2, 3)), rtol=1e-6)
        action = np.array(sample["action"])
        assert action.shape == (16, 20)
        np.testing.assert_allclose(
            action[:, 19], rows["robot1_gripper_width"][now : now + 46 : 3, 0], atol=1e-7
        )


UMI_BIMANUAL_OBS = {
    **{f"camera{i}_rgb": [3, 224, 224] for i in (0, 1)},
    **{f"robot{i}_eef_pos": [3] for i in (0, 1)},
    **{f"robot{i}_eef_rot_axis_angle": [6] for i in (0, 1)},
    **{f"robot{i}_gripper_width": [1] for i in (0, 1)},
    "robot0_eef_pos_wrt1": [3],
    "robot0_eef_rot_axis_angle_wrt1": [6],
    "robot1_eef_pos_wrt0": [3],
    "robot1_eef_rot_axis_angle_wrt0": [6],
}
"""The observations of UMI's ``umi_bimanual`` task (``diffusion_policy/config/task/umi_bimanual.yaml``),
each of horizon 2, as its ``UmiDataset`` hands them out."""


class _Estimates:
    """What :class:`FrameEstimates` tells its store writer: each episode's estimate."""

    def __init__(self) -> None:
        self.frames: dict[str, int] = {}

    def estimated(self, name: str, frames: int) -> None:
        self.frames[name] = frames


def test_the_free_space_estimate_and_progress_count_every_cameras_frames(bimanual_raw: Path) -> None:
    raws = [RawEpisode(name, bimanual_raw / name) for name in ("episode_000", "episode_001")]
    per_camera = {
        raw.name: [
            estimate_frame_count(raw.folder / "rgb.mp4"),
            estimate_frame_count(raw.folder / "camera1" / "rgb.mp4"),
        ]
        for raw in raws
    }
    assert all(min(counts) > 100 for counts in per_camera.values())
    out, totals = _Estimates(), []
    with FrameEstimates(out, raws, totals.append):  # type: ignore[arg-type]
        waited = time.monotonic()
        while not totals and time.monotonic() - waited < 30:  # the headers are read in a thread
            time.sleep(0.01)
    assert out.frames == {name: sum(counts) for name, counts in per_camera.items()}
    assert totals == [sum(map(sum, per_camera.values()))]  # what the free-space check is given
    block = {"timestamp": np.zeros(7), "camera0_rgb": None, "camera1_rgb": None, "camera1_tactile": None}
    assert block_frames(block) == 14 and block_frames({"timestamp": np.zeros(7), "camera0_rgb": None}) == 7


def _into_one_bag(folder: Path, root: Path) -> None:
    """Move the take's two tactile.json (camera0's, camera1's) into one session bag at ``root``,
    camera1's pads under its own topics."""
    bag = json.loads((folder / "tactile.json").read_text())
    for side, topic in tactile_topics(1).items():
        bag[topic] = json.loads((folder / "camera1" / "tactile.json").read_text())[tactile_topics(0)[side]]
    (root / "tactile.json").write_text(json.dumps(bag))
    (folder / "tactile.json").unlink()
    (folder / "camera1" / "tactile.json").unlink()


def test_one_session_bag_carries_both_grippers_pads(bimanual_raw: Path, stored: dict, tmp_path: Path) -> None:
    raw = tmp_path / "raw"
    shutil.copytree(bimanual_raw / "episode_000", raw / "episode_000")
    _into_one_bag(raw / "episode_000", raw)
    report = sync_dataset(raw, tmp_path / "out.zarr", SyncSettings(), workers=1)
    assert [e.status for e in report.episodes] == ["kept"], report.episodes[0].reason
    group = zarr.open_group(str(tmp_path / "out.zarr"), mode="r")
    for key in ("timestamp", "camera0_tactile", "camera1_tactile", "robot1_eef_pos"):
        assert_arrays_equal(group[f"data/{key}"][:], stored["episode_000"][key], err_msg=key)
    assert not np.array_equal(group["data/camera0_tactile"][:], group["data/camera1_tactile"][:])


def test_a_session_bag_without_camera1s_topics_leaves_camera1_without_pads(
    bimanual_raw: Path, tmp_path: Path
) -> None:
    raw = tmp_path / "raw"
    shutil.copytree(bimanual_raw / "episode_000", raw / "episode_000")
    shutil.move(raw / "episode_000" / "tactile.json", raw / "tactile.json")  # camera0's topics only
    (raw / "episode_000" / "camera1" / "tactile.json").unlink()
    shared = SharedStreams.prepare(raw, tmp_path / "cache")
    assert shared is not None and shared.tactile_cameras == (0,)
    keys = stored_keys(RawEpisode("episode_000", raw / "episode_000"), shared)
    assert keys is not None and "camera1_tactile" not in keys and "camera0_tactile" in keys
    bag_npz = tmp_path / "bag.npz"  # the npz form: camera1_left … arrays
    pads = read_tactile(bimanual_raw / "episode_000" / "camera1" / "tactile.json")
    own = read_tactile(bimanual_raw / "episode_000" / "tactile.json")
    np.savez(bag_npz, left_times=own.left.times, left=own.left.values, right_times=own.right.times,
             right=own.right.values, camera1_left_times=pads.left.times, camera1_left=pads.left.values,
             camera1_right_times=pads.right.times, camera1_right=pads.right.values)  # fmt: skip
    streams = read_session_tactile(bag_npz)
    assert sorted(streams) == [0, 1]
    np.testing.assert_array_equal(streams[1].right.values, pads.right.values)


def test_the_example_generator_puts_every_grippers_pads_into_the_session_bag(tmp_path: Path) -> None:
    config = DemoConfig(n_episodes=1, duration_s=1.0, width=64, height=64, with_mask=False, cameras=2,
                        shared_tactile_episodes=(0,), seed=2)  # fmt: skip
    generate_raw_dataset(tmp_path / "raw", config)
    episode = tmp_path / "raw" / "episode_000"
    assert not (episode / "tactile.json").exists() and not (episode / "camera1" / "tactile.json").exists()
    bag = json.loads((tmp_path / "raw" / "tactile.json").read_text())
    assert set(bag) == {*tactile_topics(0).values(), *tactile_topics(1).values()}
    for camera, folder in ((0, episode), (1, episode / "camera1")):
        truth = np.load(folder / "truth.npz")
        received = np.asarray(bag[tactile_topics(camera)["left"]]["times"])
        np.testing.assert_allclose(received, truth["left_time"] + config.tactile_latency_s, atol=1e-6)
