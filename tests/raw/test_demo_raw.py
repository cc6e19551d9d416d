"""The example raw dataset: layout (docs/raw-format.md), timing, tactile physics, visual cues, formats."""

from __future__ import annotations

import dataclasses
import importlib.util
import json
from pathlib import Path

import av
import cv2
import numpy as np
import pytest

from feltcli.base.errors import ConfigError, FeltError
from feltcli.raw.demo import DemoConfig, generate_raw_dataset
from feltcli.raw.demo_config import PAD_COLS
from feltcli.raw.demo_scene import GRIPPER_OPEN_M, LEFT_FINGER_RGB, RIGHT_FINGER_RGB, sample_episode
from feltcli.raw.demo_video import estimate_gripper_opening, opening_to_gripper_width_m

TINY = DemoConfig(n_episodes=2, duration_s=1.5, width=320, height=240, seed=3)
TOPIC_L, TOPIC_R = "topic:/tactile_input_left", "topic:/tactile_input_right"


@pytest.fixture(scope="module")
def raw_json(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """json tactile + csv robot, with rgb_timestamps.npy and mask."""
    return generate_raw_dataset(tmp_path_factory.mktemp("a") / "raw", TINY)


@pytest.fixture(scope="module")
def raw_npz(tmp_path_factory: pytest.TempPathFactory) -> list[Path]:
    """Same seed, npz tactile + npz robot, no rgb_timestamps.npy, a dropout in episode 1."""
    config = DemoConfig(
        n_episodes=2,
        duration_s=1.5,
        width=320,
        height=240,
        seed=3,
        tactile_format="npz",
        robot_format="npz",
        write_rgb_timestamps=False,
        dropout_episodes=(1,),
    )
    return generate_raw_dataset(tmp_path_factory.mktemp("b") / "raw", config)


def decode(path: Path) -> tuple[list[np.ndarray], np.ndarray, av.VideoStream]:
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        frames, pts = [], []
        for frame in container.decode(stream):
            frames.append(frame.to_ndarray(format="rgb24"))
            pts.append(float(frame.pts * frame.time_base))
        info = (stream.codec_context.name, stream.codec_context.pix_fmt, stream.width, stream.height)
    return frames, np.array(pts), info


def center_crop_224(frame: np.ndarray) -> np.ndarray:
    h, w = frame.shape[:2]
    side = min(h, w)
    y0, x0 = (h - side) // 2, (w - side) // 2
    return cv2.resize(frame[y0 : y0 + side, x0 : x0 + side], (224, 224), interpolation=cv2.INTER_AREA)


def read_json_tactile(folder: Path) -> dict[str, np.ndarray]:
    doc = json.loads((folder / "tactile.json").read_text())
    return {
        "left_times": np.array(doc[TOPIC_L]["times"]),
        "left": np.array(doc[TOPIC_L]["values"]).reshape(-1, 12, 32),
        "right_times": np.array(doc[TOPIC_R]["times"]),
        "right": np.array(doc[TOPIC_R]["values"]).reshape(-1, 12, 32),
    }


def test_layout_and_file_contents_match_raw_format(raw_json: list[Path]) -> None:
    root = raw_json[0].parent
    names = sorted(p.name for p in root.iterdir())
    assert names == ["episode_000", "episode_001"] == [p.name for p in raw_json]
    for folder in raw_json:
        names = {p.name for p in folder.iterdir()}
        assert names == {
            "rgb.mp4",
            "rgb_timestamps.npy",
            "tactile.json",
            "robot.csv",
            "meta.json",
            "mask.png",
            "truth.npz",
        }
        meta = json.loads((folder / "meta.json").read_text())
        assert set(meta) == {"video_start_time", "mask"} and meta["mask"] == "mask.png"
        assert 1.7e9 < meta["video_start_time"] < 1.8e9
        doc = json.loads((folder / "tactile.json").read_text())
        assert set(doc) == {TOPIC_L, TOPIC_R}
        for topic in (TOPIC_L, TOPIC_R):
            assert set(doc[topic]) == {"times", "values"}
            assert len(doc[topic]["times"]) == len(doc[topic]["values"]) > 20
            assert {len(row) for row in doc[topic]["values"]} == {384}
            values = np.array(doc[topic]["values"])
            assert values.min() >= 0.0 and values.max() <= 1.0
        lines = (folder / "robot.csv").read_text().splitlines()
        assert lines[0] == "timestamp,x,y,z,rx,ry,rz,gripper_width"
        table = np.loadtxt(folder / "robot.csv", delimiter=",", skiprows=1)
        assert table.shape[1] == 8 and np.all(np.diff(table[:, 0]) > 0)
        assert np.all((table[:, 7] > 0.0) & (table[:, 7] <= 0.08))
        stamps = np.load(folder / "rgb_timestamps.npy")
        assert stamps.dtype == np.float64 and stamps.ndim == 1 and np.all(np.diff(stamps) > 0)
        mask = cv2.imread(str(folder / "mask.png"), cv2.IMREAD_UNCHANGED)
        assert mask.shape == (240, 320) and set(np.unique(mask)) == {0, 255}
        # the black part of the mask covers the lens smudge written into truth.npz
        x0, y0, x1, y1 = np.load(folder / "truth.npz")["smudge_box_px"]
        cx, cy = (x0 + x1) // 2, (y0 + y1) // 2
        assert mask[cy, cx] == 0 and (mask == 0).mean() < 0.1


def test_npz_formats_have_the_documented_arrays(raw_npz: list[Path]) -> None:
    folder = raw_npz[0]
    assert not (folder / "rgb_timestamps.npy").exists()
    with np.load(folder / "tactile.npz") as tac:
        assert set(tac.files) == {"left_times", "left", "right_times", "right"}
        assert tac["left"].shape == (len(tac["left_times"]), 12, 32) and tac["left"].dtype == np.float32
        assert tac["right"].shape == (len(tac["right_times"]), 12, 32)
    with np.load(folder / "robot.npz") as rob:
        assert set(rob.files) == {"timestamp", "eef_pos", "eef_rot_axis_angle", "gripper_width"}
        n = len(rob["timestamp"])
        assert rob["eef_pos"].shape == (n, 3) and rob["eef_rot_axis_angle"].shape == (n, 3)
        assert rob["gripper_width"].shape == (n,)


def test_mp4_decodes_to_expected_frames_and_timestamps(raw_json: list[Path], raw_npz: list[Path]) -> None:
    for folder, npz_folder in zip(raw_json, raw_npz, strict=True):
        frames, pts, (codec, pix_fmt, w, h) = decode(folder / "rgb.mp4")
        truth = np.load(folder / "truth.npz")
        assert codec == "h264" and pix_fmt == "yuv420p" and (w, h) == (320, 240)
        assert len(frames) == len(truth["rgb_time"]) == len(np.load(folder / "rgb_timestamps.npy"))
        assert frames[0].shape == (240, 320, 3)
        assert np.allclose(np.diff(pts), 1 / 60, atol=1e-4)
        start = json.loads((folder / "meta.json").read_text())["video_start_time"]
        assert np.abs(start + pts - np.load(folder / "rgb_timestamps.npy")).max() < 0.002
        # without rgb_timestamps.npy the frame times come from video_start_time + PTS alone
        npz_start = json.loads((npz_folder / "meta.json").read_text())["video_start_time"]
        assert np.abs(npz_start + pts - (truth["rgb_time"] + 0.315)).max() < 1e-4


def test_recorded_times_are_truth_plus_latency(raw_json: list[Path]) -> None:
    for folder in raw_json:
        truth = np.load(folder / "truth.npz")
        tac = read_json_tactile(folder)
        robot = np.loadtxt(folder / "robot.csv", delimiter=",", skiprows=1)
        rgb = np.load(folder / "rgb_timestamps.npy")
        assert np.allclose(tac["left_times"] - truth["left_time"], 0.020, atol=1e-6, rtol=0)
        assert np.allclose(tac["right_times"] - truth["right_time"], 0.020, atol=1e-6, rtol=0)
        assert np.allclose(robot[:, 0] - truth["robot_time"], 0.001, atol=1e-6, rtol=0)
        lag = rgb - truth["rgb_time"]
        assert abs(lag.mean() - 0.315) < 3e-4 and 0 < lag.std() < 1e-3  # tiny receive jitter
        # ragged starts: the four streams do not start at the same instant
        starts = [truth[k][0] for k in ("rgb_time", "left_time", "right_time", "robot_time")]
        assert np.ptp(starts) > 1e-3


def test_tactile_is_about_23_hz_with_jitter_and_pads_differ(raw_json: list[Path]) -> None:
    for folder in raw_json:
        tac = read_json_tactile(folder)
        for side in ("left_times", "right_times"):
            dt = np.diff(tac[side])
            assert 21.0 < 1.0 / dt.mean() < 25.0
            assert dt.std() > 0.002  # jittered, not a perfect clock
        assert not np.isin(tac["left_times"], tac["right_times"]).any()  # each pad has its own clock
        assert tac["left_times"][0] != pytest.approx(tac["right_times"][0], abs=1e-3)


def test_contact_appears_only_while_that_finger_touches(raw_json: list[Path]) -> None:
    for folder in raw_json:
        truth = np.load(folder / "truth.npz")
        tac = read_json_tactile(folder)
        for side in ("left", "right"):
            touching = truth[f"{side}_sample_contact"]
            assert touching.any() and (~touching).any()
            peak = tac[side].max(axis=(1, 2))
            np.testing.assert_array_equal(peak > 0.05, touching)
            # non-contact cells stay (mostly) below 0.01
            assert (tac[side][~touching] < 0.01).mean() > 0.99


def test_off_centre_object_gives_asymmetric_pads(raw_json: list[Path]) -> None:
    truth = np.load(raw_json[1] / "truth.npz")  # odd episodes start with a clearly off-centre object
    offset = truth["grasp_offset0_m"][0]
    assert abs(offset) > 0.005
    tac = read_json_tactile(raw_json[1])
    near, far = ("left", "right") if offset < 0 else ("right", "left")
    first = {s: truth[f"{s}_time"][truth[f"{s}_sample_contact"]][0] for s in ("left", "right")}
    assert first[near] < first[far]  # the nearer finger touches first
    both = {s: tac[s][truth[f"{s}_sample_contact"]].max(axis=(1, 2)).mean() for s in ("left", "right")}
    assert both[near] > 1.1 * both[far]  # ...and presses harder


def test_pressure_increases_with_squeeze(raw_json: list[Path]) -> None:
    for folder in raw_json:
        truth = np.load(folder / "truth.npz")
        tac = read_json_tactile(folder)
        for side in ("left", "right"):
            touching = truth[f"{side}_sample_contact"]
            squeeze = np.interp(truth[f"{side}_time"], truth["time"], truth["squeeze"])[touching]
            total = tac[side][touching].sum(axis=(1, 2))
            assert np.ptp(squeeze) > 0.5
            assert np.corrcoef(squeeze, total)[0, 1] > 0.9
            slope = np.polyfit(squeeze, total, 1)[0]  # pad total gained from no squeeze to full squeeze
            assert slope > 0.5 * total.mean()


def test_contact_blob_follows_object_position_and_size() -> None:
    centroids, along, extents, lengths = [], [], [], []
    for seed in range(30):
        episode = sample_episode(DemoConfig(duration_s=3.0, seed=seed), 0)
        grasp = episode.plan.grasps[0]
        pad = episode.left[np.argmax(episode.left.sum(axis=(1, 2)))]
        profile = pad.sum(axis=0)
        centroids.append((profile * (np.arange(PAD_COLS) + 0.5)).sum() / profile.sum())
        along.append(grasp.along_u * PAD_COLS)
        if grasp.shape == "box":  # a flat face: the blob is as long as the object
            extents.append((pad.max(axis=0) > 0.5 * pad.max()).sum())
            lengths.append(grasp.length_m)
    assert np.corrcoef(centroids, along)[0, 1] > 0.9
    assert len(extents) >= 4 and np.corrcoef(extents, lengths)[0, 1] > 0.8


def test_estimate_gripper_opening_on_a_drawn_frame() -> None:
    frame = np.full((120, 200, 3), 128, dtype=np.uint8)
    frame[40:, 20:60] = LEFT_FINGER_RGB
    frame[40:, 130:170] = RIGHT_FINGER_RGB
    assert estimate_gripper_opening(frame) == pytest.approx(70 / 200, abs=1 / 200)
    assert np.isnan(estimate_gripper_opening(np.full((120, 200, 3), 128, dtype=np.uint8)))


def test_estimate_gripper_opening_tracks_width_on_decoded_frames(raw_json: list[Path]) -> None:
    for folder in raw_json:
        frames, _, _ = decode(folder / "rgb.mp4")
        truth = np.load(folder / "truth.npz")
        width = np.interp(truth["rgb_time"], truth["time"], truth["gripper_width"])
        assert np.ptp(width) > 0.02
        full = np.array([estimate_gripper_opening(f) for f in frames])
        crop = np.array([estimate_gripper_opening(center_crop_224(f)) for f in frames])
        assert np.corrcoef(full, width)[0, 1] > 0.95 and np.corrcoef(crop, width)[0, 1] > 0.95
        err_full = np.abs(opening_to_gripper_width_m(full, 320, 240, center_cropped=False) - width)
        err_crop = np.abs(opening_to_gripper_width_m(crop, 320, 240, center_cropped=True) - width)
        assert err_full.max() < 0.002 and err_crop.max() < 0.003
        # frames paired with the robot state 0.315 s (19 frames) off match clearly worse
        lag = 19
        err_misaligned = np.abs(opening_to_gripper_width_m(full[lag:], 320, 240, False) - width[:-lag])
        assert err_misaligned.mean() > 3 * err_full.mean()


def test_wide_video_keeps_fingers_and_tags_inside_the_centre_crop(tmp_path: Path) -> None:
    config = DemoConfig(n_episodes=1, duration_s=1.5, width=320, height=180, fps=59.94, seed=1)
    folder = generate_raw_dataset(tmp_path / "raw", config)[0]
    frames, pts, _ = decode(folder / "rgb.mp4")
    truth = np.load(folder / "truth.npz")
    np.testing.assert_allclose(truth["rgb_time"] - truth["rgb_time"][0], pts - pts[0], atol=1e-6)
    width = np.interp(truth["rgb_time"], truth["time"], truth["gripper_width"])
    crop = np.array([estimate_gripper_opening(center_crop_224(f)) for f in frames])
    assert not np.isnan(crop).any()
    assert np.abs(opening_to_gripper_width_m(crop, 320, 180, center_cropped=True) - width).max() < 0.003
    detector = cv2.aruco.ArucoDetector(
        cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), cv2.aruco.DetectorParameters()
    )
    middle = cv2.cvtColor(center_crop_224(frames[len(frames) // 2]), cv2.COLOR_RGB2GRAY)
    _, ids, _ = detector.detectMarkers(middle)
    assert ids is not None and set(ids.ravel().tolist()) <= set(truth["aruco_ids"].tolist())


def test_aruco_tag_is_detectable_in_decoded_frames(raw_json: list[Path]) -> None:
    detector = cv2.aruco.ArucoDetector(
        cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), cv2.aruco.DetectorParameters()
    )
    for folder in raw_json:
        frames, _, _ = decode(folder / "rgb.mp4")
        placed = np.load(folder / "truth.npz")["aruco_ids"].tolist()
        for prepare in (np.asarray, center_crop_224):
            seen = []
            for frame in frames[::4]:
                _, ids, _ = detector.detectMarkers(cv2.cvtColor(prepare(frame), cv2.COLOR_RGB2GRAY))
                seen.append(set() if ids is None else set(ids.ravel().tolist()))
            assert set().union(*seen) <= set(placed)  # no false detections
            for tag in placed:  # each tag is found in most frames (the object may pass in front of it)
                assert np.mean([tag in s for s in seen]) > 0.8


def test_json_and_npz_and_csv_give_identical_physical_data(raw_json: list[Path], raw_npz: list[Path]) -> None:
    a = read_json_tactile(raw_json[0])
    with np.load(raw_npz[0] / "tactile.npz") as b:
        for key in ("left_times", "right_times"):
            np.testing.assert_array_equal(a[key], b[key])
        for key in ("left", "right"):
            np.testing.assert_array_equal(a[key].astype(np.float32), b[key])
    table = np.loadtxt(raw_json[0] / "robot.csv", delimiter=",", skiprows=1)
    with np.load(raw_npz[0] / "robot.npz") as rob:
        np.testing.assert_array_equal(table[:, 0], rob["timestamp"])
        np.testing.assert_array_equal(table[:, 1:4], rob["eef_pos"])
        np.testing.assert_array_equal(table[:, 4:7], rob["eef_rot_axis_angle"])
        np.testing.assert_array_equal(table[:, 7], rob["gripper_width"])


def test_dropout_episode_has_a_tactile_gap_over_100_ms(raw_json: list[Path], raw_npz: list[Path]) -> None:
    def max_gap(folder: Path, tac: dict[str, np.ndarray]) -> float:
        return max(np.diff(tac["left_times"]).max(), np.diff(tac["right_times"]).max())

    assert max_gap(raw_json[1], read_json_tactile(raw_json[1])) < 0.1
    with np.load(raw_npz[1] / "tactile.npz") as dropped:
        assert max_gap(raw_npz[1], dict(dropped)) > 0.2
        truth = np.load(raw_npz[1] / "truth.npz")
        window = truth["dropout_time"]
        assert window.shape == (2,) and window[1] - window[0] == pytest.approx(0.25)
        # the gap lies inside the recording, not at a ragged end; only the removed samples differ
        full = read_json_tactile(raw_json[1])
        for side in ("left", "right"):
            kept = np.isin(full[f"{side}_times"], dropped[f"{side}_times"])
            np.testing.assert_array_equal(full[f"{side}_times"][kept], dropped[f"{side}_times"])
            removed = full[f"{side}_times"][~kept] - 0.020
            assert np.all((removed >= window[0]) & (removed < window[1]))
    assert (raw_npz[0] / "truth.npz").exists() and np.load(raw_npz[0] / "truth.npz")["dropout_time"].size == 0


def test_same_seed_is_deterministic_whatever_the_resolution(raw_json: list[Path], tmp_path: Path) -> None:
    small = DemoConfig(n_episodes=1, duration_s=1.5, width=160, height=120, seed=3)
    folder = generate_raw_dataset(tmp_path / "raw", small)[0]
    assert (folder / "tactile.json").read_bytes() == (raw_json[0] / "tactile.json").read_bytes()
    assert (folder / "robot.csv").read_bytes() == (raw_json[0] / "robot.csv").read_bytes()
    a, b = np.load(folder / "truth.npz"), np.load(raw_json[0] / "truth.npz")
    for key in ("time", "gripper_width", "left_pressure", "rgb_time", "eef_pos", "aruco_ids"):
        np.testing.assert_array_equal(a[key], b[key])
    other = sample_episode(DemoConfig(n_episodes=1, duration_s=1.5, seed=4), 0)
    assert not np.array_equal(other.robot_width, sample_episode(small, 0).robot_width)


def test_refuses_to_overwrite_without_the_flag(tmp_path: Path) -> None:
    config = DemoConfig(n_episodes=1, duration_s=1.0, width=128, height=96)
    out = tmp_path / "raw"
    generate_raw_dataset(out, config)
    before = (out / "episode_000" / "robot.csv").read_bytes()
    with pytest.raises(ConfigError, match="not empty"):
        generate_raw_dataset(out, config)
    assert (out / "episode_000" / "robot.csv").read_bytes() == before
    generate_raw_dataset(
        out, DemoConfig(n_episodes=1, duration_s=1.0, width=128, height=96, seed=1), overwrite=True
    )
    assert (out / "episode_000" / "robot.csv").read_bytes() != before
    (out / "notes.txt").write_text("mine")
    with pytest.raises(ConfigError, match="refusing"):
        generate_raw_dataset(out, config, overwrite=True)
    assert (out / "notes.txt").exists()
    assert sorted(p.name for p in tmp_path.iterdir()) == ["raw"]  # no partial folders left behind


def test_unwritable_location_is_a_clear_error(tmp_path: Path) -> None:
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    with pytest.raises(FeltError, match="cannot create"):
        generate_raw_dataset(blocker / "raw", DemoConfig(n_episodes=1, duration_s=1.0, width=128, height=96))


@pytest.mark.parametrize(
    ("field", "value", "match"),
    [
        ("codec", "vp9", "codec"),
        ("width", 321, "even"),
        ("tactile_format", "csv", "tactile_format"),
        ("dropout_episodes", (5,), "dropout"),
        ("duration_s", 0.5, "duration"),
    ],
)
def test_bad_config_is_a_clear_error(tmp_path: Path, field: str, value: object, match: str) -> None:
    base = DemoConfig(n_episodes=1, duration_s=1.0, width=128, height=96)
    config = dataclasses.replace(base, **{field: value})
    with pytest.raises(ConfigError, match=match):
        generate_raw_dataset(tmp_path / "raw", config)
    assert list(tmp_path.iterdir()) == []


def test_hevc_video_decodes(tmp_path: Path) -> None:
    config = DemoConfig(n_episodes=1, duration_s=1.0, width=128, height=96, codec="hevc")
    folder = generate_raw_dataset(tmp_path / "raw", config)[0]
    frames, _, (codec, _, w, h) = decode(folder / "rgb.mp4")
    assert codec == "hevc" and (w, h) == (128, 96)
    assert len(frames) == len(np.load(folder / "truth.npz")["rgb_time"])


def test_example_script_writes_and_refuses(tmp_path: Path) -> None:
    path = Path(__file__).resolve().parents[2] / "examples" / "make_demo_raw.py"
    spec = importlib.util.spec_from_file_location("make_demo_raw", path)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    args = [
        str(tmp_path / "raw"),
        "--episodes",
        "2",
        "--duration",
        "1",
        "--width",
        "128",
        "--height",
        "96",
        "--tactile-format",
        "npz",
        "--robot-format",
        "npz",
        "--dropout",
        "1",
        "--no-timestamps",
    ]
    assert module.main(args) == 0
    folder = tmp_path / "raw" / "episode_001"
    assert (folder / "tactile.npz").exists() and not (folder / "rgb_timestamps.npy").exists()
    assert np.load(folder / "truth.npz")["dropout_time"].shape == (2,)
    assert module.main(args) == 2
    assert module.main([*args, "--overwrite"]) == 0


def test_robot_motion_is_smooth_and_within_physical_range() -> None:
    for index in range(6):  # seed 0 has one- and two-grasp episodes
        episode = sample_episode(DemoConfig(duration_s=8.0, seed=0), index)
        assert episode.robot_width.max() <= GRIPPER_OPEN_M + 1e-12
        assert episode.robot_width.min() > 0.015
        dt = np.diff(episode.robot_t)[:, None]
        assert np.abs(np.diff(episode.robot_pos, axis=0) / dt).max() < 0.5  # m/s
        assert np.abs(np.diff(episode.robot_rotvec, axis=0) / dt).max() < 2.0  # rad/s, no jumps or wraps
        assert np.linalg.norm(episode.robot_rotvec, axis=1).max() < np.pi - 0.2
    assert {len(sample_episode(DemoConfig(seed=0), i).plan.grasps) for i in range(6)} == {1, 2}
