"""`felt export lerobot`: the dataset LeRobot's rules read back, values, stats, resume, refusals."""

from __future__ import annotations

import json
import shlex
import signal
import subprocess
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
import pyarrow.parquet as pq
import pytest

from feltcli.base.errors import ConfigError, InputError, StoreError
from feltcli.cli import main
from feltcli.lerobot.export import (
    ExportConfig,
    action_rows,
    dimension_names,
    export_lerobot,
    fps_from_timestamps,
    plan_export,
)
from feltcli.lerobot.layout import read_felt_meta
from feltcli.lerobot.stats import PixelStats, aggregate_stats, feature_stats, sample_indices
from feltcli.store.replay_buffer import ReplayBuffer, zip_folder_store
from helpers import forked_felt
from helpers.lerobot_like_loader import FrameTimestampError, LeRobotLikeDataset, decode_frames

FPS = 15
SIZE = 48
H264 = ExportConfig(vcodec="h264", crf=4, block_rows=5)


def camera_frames(n: int, seed: int) -> np.ndarray:
    """Smooth frames (a moving gradient) that a video codec keeps close at low crf."""
    y, x = np.mgrid[0:SIZE, 0:SIZE]
    t = np.arange(n)[:, None, None]
    base = 40 + 2 * x[None] + y[None] + 6 * t + 30 * seed
    return np.stack([base, base[:, ::-1], 200 - base // 2], axis=-1).clip(0, 255).astype(np.uint8)


def make_store(path: Path, lengths: list[int], *, seed: int = 0, fps: float = FPS) -> Path:
    rng = np.random.default_rng(seed)
    with ReplayBuffer.create(path) as rb:
        for e, n in enumerate(lengths):
            rb.add_episode(
                {
                    "camera0_rgb": camera_frames(n, e),
                    "camera0_tactile": rng.random((n, 12, 64), dtype=np.float32),
                    "robot0_eef_pos": rng.random((n, 3), dtype=np.float32),
                    "robot0_eef_rot_axis_angle": rng.random((n, 3), dtype=np.float32),
                    "robot0_gripper_width": rng.random((n, 1), dtype=np.float32),
                    "robot0_demo_start_pose": rng.random((n, 6), dtype=np.float32),
                    "timestamp": 1000.0 + e * 60 + np.arange(n) / fps + rng.normal(0, 0.002, n),
                },
                name=f"demo_{e}",
            )
    return path


@pytest.fixture
def store(tmp_path: Path) -> Path:
    return make_store(tmp_path / "demos.zarr", [11, 7, 9])


def test_export_reads_back_by_lerobots_rules_with_the_stores_values(store: Path, tmp_path: Path) -> None:
    out = tmp_path / "demos_lerobot"
    report = export_lerobot(store, out, H264)
    assert (report.episodes, report.frames, report.fps) == (3, 27, FPS)
    ds = LeRobotLikeDataset(out)
    with ReplayBuffer.open(store) as rb:
        state = np.concatenate(
            [
                rb.read("robot0_eef_pos"),
                rb.read("robot0_eef_rot_axis_angle"),
                rb.read("robot0_gripper_width"),
            ],
            1,
        )
        np.testing.assert_array_equal(ds.columns["observation.state"], state)
        np.testing.assert_array_equal(ds.columns["observation.tactile.camera0"], rb.read("camera0_tactile"))
        np.testing.assert_array_equal(ds.columns["robot0_demo_start_pose"], rb.read("robot0_demo_start_pose"))
        ends = rb.episode_ends
        starts = np.concatenate([[0], ends[:-1]])
        for e, (s, t) in enumerate(zip(starts, ends, strict=True)):
            # action[t] = state[t + 1] inside the episode; the last frame repeats its own state
            np.testing.assert_array_equal(ds.columns["action"][s : t - 1], state[s + 1 : t])
            np.testing.assert_array_equal(ds.columns["action"][t - 1], state[t - 1])
            np.testing.assert_array_equal(ds.columns["frame_index"][s:t], np.arange(t - s))
            np.testing.assert_array_equal(ds.columns["episode_index"][s:t], e)
            assert ds.columns["timestamp"].dtype == np.float32
            np.testing.assert_array_equal(
                ds.columns["timestamp"][s:t], (np.arange(t - s) / FPS).astype(np.float32)
            )
        rgb = rb.read("camera0_rgb")
    info = ds.info
    assert info["features"]["observation.state"]["names"] == [
        "robot0_eef_pos_x", "robot0_eef_pos_y", "robot0_eef_pos_z",
        "robot0_eef_rot_axis_angle_rx", "robot0_eef_rot_axis_angle_ry", "robot0_eef_rot_axis_angle_rz",
        "robot0_gripper_width",
    ]  # fmt: skip
    assert info["features"]["observation.tactile.camera0"] == {
        "dtype": "float32", "shape": [12, 64], "names": ["rows", "columns"],
    }  # fmt: skip
    video = info["features"]["observation.images.camera0"]
    assert video["shape"] == [SIZE, SIZE, 3] and video["info"]["video.codec"] == "h264"
    assert video["info"]["video.fps"] == FPS
    # every frame of every episode by both of LeRobot's decoding rules, near the stored frame
    for backend in ("pyav", "torchcodec"):
        ds.backend = backend
        for i in range(len(ds)):
            frame = ds[i]["observation.images.camera0"]
            assert np.abs(frame.astype(int) - rgb[i]).mean() < 3.0, (backend, i)
    assert ds[12]["task"] == "demonstration"


def test_a_time_off_the_frame_grid_is_refused_as_lerobot_refuses_it(store: Path, tmp_path: Path) -> None:
    out = tmp_path / "lr"
    export_lerobot(store, out, H264)
    path = out / "videos/observation.images.camera0/chunk-000/file-000.mp4"
    assert decode_frames(path, [11 / FPS]).shape == (1, SIZE, SIZE, 3)  # episode 1's first frame
    with pytest.raises(FrameTimestampError):
        decode_frames(path, [11 / FPS + 0.5 / FPS])


def test_delta_timestamps_pad_outside_the_episode(store: Path, tmp_path: Path) -> None:
    out = tmp_path / "lr"
    export_lerobot(store, out, H264)
    ds = LeRobotLikeDataset(
        out, delta_timestamps={"action": [0, 1 / FPS, 2 / FPS], "observation.images.camera0": [-1 / FPS, 0]}
    )
    first = ds[11]  # episode 1, frame 0
    assert first["observation.images.camera0_is_pad"].tolist() == [True, False]
    assert first["observation.images.camera0"].shape == (2, SIZE, SIZE, 3)
    last = ds[17]  # episode 1, frame 6 of 7
    assert last["action_is_pad"].tolist() == [False, True, True]
    np.testing.assert_array_equal(last["action"][1], last["action"][0])  # clamped to the episode's last row


def test_stats_are_lerobots_per_episode_statistics_aggregated(store: Path, tmp_path: Path) -> None:
    out = tmp_path / "lr"
    export_lerobot(store, out, H264)
    ds = LeRobotLikeDataset(out)
    episodes = pq.read_table(out / "meta/episodes/chunk-000/file-000.parquet").to_pylist()
    with ReplayBuffer.open(store) as rb:
        per_episode = []
        for e in range(rb.n_episodes):
            sl = rb.episode_slice(e)
            tactile = rb.read("camera0_tactile", sl.start, sl.stop)
            pixels = PixelStats()
            frames = rb.read("camera0_rgb", sl.start, sl.stop)
            for i in sample_indices(len(frames)):
                pixels.add(frames[i])
            per_episode.append({"observation.tactile.camera0": feature_stats(tactile),
                                "observation.images.camera0": pixels.result()})  # fmt: skip
            np.testing.assert_allclose(
                episodes[e]["stats/observation.tactile.camera0/mean"],
                tactile.reshape(-1, 64).mean(0),
                rtol=1e-6,
            )
            assert episodes[e]["stats/observation.images.camera0/count"] == [sl.stop - sl.start]
    expected = aggregate_stats(per_episode)
    for feature in ("observation.tactile.camera0", "observation.images.camera0"):
        for name in ("min", "max", "mean", "std", "q50", "count"):
            np.testing.assert_allclose(
                np.asarray(ds.stats[feature][name]), expected[feature][name], rtol=1e-6
            )
    assert np.asarray(ds.stats["observation.images.camera0"]["mean"]).shape == (3, 1, 1)
    assert ds.stats["timestamp"]["max"] == [10 / FPS]


def test_resume_after_an_interruption_equals_an_uninterrupted_export(
    store: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    reference = tmp_path / "reference"
    export_lerobot(store, reference, H264)
    out = tmp_path / "lr"
    from feltcli.lerobot import export_episodes

    original = export_episodes.EpisodeExporter.export_episode
    calls = []

    def interrupted(self, index: int, *args) -> None:  # type: ignore[no-untyped-def]
        calls.append(index)
        if index == 2:
            raise KeyboardInterrupt
        original(self, index, *args)

    monkeypatch.setattr(export_episodes.EpisodeExporter, "export_episode", interrupted)
    with pytest.raises(KeyboardInterrupt):
        export_lerobot(store, out, H264)
    assert not out.exists() and (tmp_path / "lr.partial").is_dir()
    monkeypatch.setattr(export_episodes.EpisodeExporter, "export_episode", original)
    report = export_lerobot(store, out, replace(H264, resume=True))
    assert report.resumed_episodes == 2 and not (tmp_path / "lr.partial").exists()
    _assert_same_dataset(reference, out)
    again = export_lerobot(store, out, replace(H264, resume=True))
    assert again.already_complete and again.frames == 27
    _assert_same_dataset(reference, out)


def _assert_same_dataset(a: Path, b: Path) -> None:
    files_a = sorted(p.relative_to(a) for p in a.rglob("*") if p.is_file())
    assert files_a == sorted(p.relative_to(b) for p in b.rglob("*") if p.is_file())
    for rel in files_a:
        if rel.suffix == ".parquet":
            assert pq.read_table(a / rel).equals(pq.read_table(b / rel)), rel
        elif rel.name == "feltcli.json":
            continue
        elif rel.suffix == ".mp4" and (a / rel).read_bytes() != (b / rel).read_bytes():
            _assert_same_frames(a / rel, b / rel)
        else:
            assert (a / rel).read_bytes() == (b / rel).read_bytes(), rel


def _assert_same_frames(a: Path, b: Path) -> None:
    """Two encodings of the same frames: the same frames at the same times, pixels within the
    near-lossless codec's noise. The bytes usually match; under CPU load x264 sometimes encodes the
    same frames to another stream (mdat size at byte 42 differs; the cause is not found, the
    one-thread RGB -> yuv420p conversion cut it from 4 of 15 in-process exports to 0 of 15), so a
    resume is checked by what a loader decodes rather than by the encoder's exact choices."""
    import av

    def frames(path: Path) -> tuple[list[int], np.ndarray]:
        with av.open(str(path)) as container:
            decoded = [(f.pts, f.to_ndarray(format="rgb24")) for f in container.decode(video=0)]
        return [pts for pts, _ in decoded], np.stack([img for _, img in decoded]).astype(np.int16)

    pts_a, pixels_a = frames(a)
    pts_b, pixels_b = frames(b)
    assert pts_a == pts_b, a
    difference = np.abs(pixels_a - pixels_b)
    assert difference.mean() < 1.0 and difference.max() <= 16, (a, difference.mean(), difference.max())


@pytest.mark.slow
def test_kill_9_mid_export_then_resume_equals_an_uninterrupted_export(tmp_path: Path) -> None:
    """Slow: a `felt export` process killed after its 2nd of 6 episodes, the reference export and
    the resume of the other 4."""
    store = make_store(tmp_path / "long.zarr", [60] * 6)
    reference = tmp_path / "reference"
    export_lerobot(store, reference, H264)
    out = tmp_path / "lr"
    args = ["felt", "export", "lerobot", str(store), str(out), "--vcodec", "h264", "--crf", "4"]
    proc = forked_felt.start(args, stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    work = tmp_path / "lr.partial" / ".feltcli-export"
    deadline = time.monotonic() + 60
    while time.monotonic() < deadline and len(list(work.glob("*/episode.json"))) < 2:
        time.sleep(0.01)
    proc.send_signal(signal.SIGKILL)
    proc.wait()
    assert not out.exists()
    done = len(list(work.glob("*/episode.json")))
    assert 2 <= done < 6
    with pytest.raises(SystemExit) as resumed:  # the resume needs no process of its own
        main([*args[1:], "--resume"])
    assert resumed.value.code in (0, None)
    _assert_same_dataset(reference, out)


def test_refusals_name_the_path_and_leave_nothing(store: Path, tmp_path: Path) -> None:
    with pytest.raises(ConfigError, match="lies inside the input"):
        export_lerobot(store, store / "inside", H264)
    with pytest.raises(ConfigError, match="is the input"):
        export_lerobot(store, store, H264)
    with pytest.raises(ConfigError, match="contains the input"):
        export_lerobot(store, store.parent, H264)
    other = tmp_path / "someone_elses"
    other.mkdir()
    (other / "notes.txt").write_text("keep me")
    with pytest.raises(StoreError, match="LeRobot dataset already exists"):
        export_lerobot(store, other, H264)
    with pytest.raises(StoreError, match="not a LeRobot dataset written by felt"):
        export_lerobot(store, other, replace(H264, overwrite=True))
    assert (other / "notes.txt").read_text() == "keep me"
    with pytest.raises(ConfigError, match="does not resample"):
        export_lerobot(store, tmp_path / "x", replace(H264, fps=30))
    with pytest.raises(ConfigError, match="vcodec"):
        export_lerobot(store, tmp_path / "x", replace(H264, vcodec="mpeg2"))
    assert not (tmp_path / "x").exists() and not (tmp_path / "x.partial").exists()


def test_overwrite_replaces_a_dataset_felt_exported(store: Path, tmp_path: Path) -> None:
    out = tmp_path / "lr"
    export_lerobot(store, out, H264)
    export_lerobot(store, out, replace(H264, overwrite=True, task="pick"))
    assert LeRobotLikeDataset(out).tasks == {0: "pick"}
    assert not (tmp_path / "lr.replaced").exists()


def test_task_file_gives_each_episode_its_task(store: Path, tmp_path: Path) -> None:
    tasks = tmp_path / "tasks.json"
    tasks.write_text(json.dumps({"demo_0": "pick", "demo_1": "place", "demo_2": "pick"}))
    out = tmp_path / "lr"
    export_lerobot(store, out, replace(H264, task_file=tasks))
    ds = LeRobotLikeDataset(out)
    assert ds.tasks == {0: "pick", 1: "place"}
    assert [ds[i]["task"] for i in (0, 11, 18)] == ["pick", "place", "pick"]
    lines = tmp_path / "tasks.txt"
    lines.write_text("a\nb\n")
    with pytest.raises(InputError, match="2 task lines for 3 episodes"):
        export_lerobot(store, tmp_path / "y", replace(H264, task_file=lines))


def test_cli_exports_with_the_default_codec_and_prints_one_line_errors(
    store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "lr"
    with pytest.raises(SystemExit) as exit_info:
        main(["export", "lerobot", str(store), str(out), "--task", "pick the box"])
    assert exit_info.value.code == 0
    ds = LeRobotLikeDataset(out)
    assert ds.info["features"]["observation.images.camera0"]["info"]["video.codec"] == "av1"
    assert ds[0]["observation.images.camera0"].shape == (SIZE, SIZE, 3)
    with pytest.raises(SystemExit) as exit_info:
        main(["export", "lerobot", str(store), str(out)])
    assert exit_info.value.code == 2
    assert "LeRobot dataset already exists" in capsys.readouterr().err


def test_mapping_of_keys_to_features() -> None:
    shapes = {
        "camera0_rgb": ((224, 224, 3), np.dtype(np.uint8)),
        "camera1_rgb": ((224, 224, 3), np.dtype(np.uint8)),
        "camera0_tactile": ((12, 64), np.dtype(np.float32)),
        "camera0_tactile_latent": ((2, 12, 32, 8), np.dtype(np.float16)),
        "robot0_eef_pos": ((3,), np.dtype(np.float32)),
        "robot0_gripper_width": ((1,), np.dtype(np.float32)),
        "timestamp": ((), np.dtype(np.float64)),
    }
    plan = plan_export(shapes, ExportConfig())
    features = plan.features
    assert features["observation.images.camera1"]["dtype"] == "video"
    assert features["observation.tactile.camera0_latent"] == {
        "dtype": "float16", "shape": [2, 12, 32, 8], "names": ["panel", "rows", "columns", "channels"],
    }  # fmt: skip
    assert features["observation.state"]["shape"] == [4] and "timestamp" not in features
    assert features["action"]["names"] == features["observation.state"]["names"]
    assert "action" not in plan_export(shapes, ExportConfig(action="none")).features
    with pytest.raises(ConfigError, match="does not have"):
        plan_export(shapes, ExportConfig(state_keys=("robot1_eef_pos",)))
    assert dimension_names("robot1_eef_rot_axis_angle", 3)[2] == "robot1_eef_rot_axis_angle_rz"


def test_actions_and_frame_rate_from_arrays() -> None:
    state = np.arange(8, dtype=np.float32).reshape(4, 2)
    np.testing.assert_array_equal(action_rows(state, "next-state"), [[2, 3], [4, 5], [6, 7], [6, 7]])
    np.testing.assert_array_equal(action_rows(state, "state"), state)
    times = np.concatenate([np.arange(10) / 30.0, 50 + np.arange(5) / 30.0])
    assert fps_from_timestamps(times, np.array([10, 15])) == pytest.approx(30.0)


def test_a_zipped_store_exports_with_hevc_and_hevc_refuses_frames_libx265_cannot_take(
    store: Path, tmp_path: Path
) -> None:
    with pytest.raises(ConfigError, match="at least 64 px"):
        export_lerobot(store, tmp_path / "small", replace(H264, vcodec="hevc"))  # 48-px frames
    assert not (tmp_path / "small.partial").exists()
    big = tmp_path / "big.zarr"
    with ReplayBuffer.create(big) as rb:
        rgb = np.concatenate([camera_frames(6, 0)] * 2, axis=1)[:, :, :, :].repeat(1, axis=0)
        rgb = np.ascontiguousarray(np.concatenate([rgb, rgb], axis=2))  # 96×96
        rb.add_episode({"camera0_rgb": rgb, "timestamp": np.arange(6) / FPS})
    zipped = tmp_path / "big.zarr.zip"
    zip_folder_store(big, zipped)
    out = tmp_path / "lr"
    export_lerobot(zipped, out, replace(H264, vcodec="hevc"))
    ds = LeRobotLikeDataset(out)
    assert ds.info["features"]["observation.images.camera0"]["info"]["video.codec"] == "hevc"
    assert np.abs(ds[3]["observation.images.camera0"].astype(int) - rgb[3]).mean() < 3.0


def test_episode_names_and_the_exact_frame_rate_survive_the_export(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    # issue 38: gp0_karma became episode_0 in inspect and view, and 29.97 fps became 30 without a word
    from feltcli.lerobot.readers import open_readable

    rate = 30_000 / 1001
    path = tmp_path / "gp.zarr"
    rng = np.random.default_rng(3)
    with ReplayBuffer.create(path) as rb:
        for e, (name, n) in enumerate((("gp0_karma", 8), ("gp1_max_heromode", 6))):
            rb.add_episode(
                {
                    "camera0_rgb": camera_frames(n, e),
                    "camera0_tactile": rng.random((n, 12, 64), dtype=np.float32),
                    "timestamp": 1574091932.0086668 + e * 60 + np.arange(n) / rate,
                },
                name=name,
            )
    monkeypatch.setenv("COLUMNS", "200")
    out = tmp_path / "gp_lerobot"
    with pytest.raises(SystemExit) as exit_info:
        main(["export", "lerobot", str(path), str(out), "--vcodec", "h264"])
    printed = " ".join(capsys.readouterr().out.split())
    assert exit_info.value.code == 0
    assert (
        "note: the store runs at 29.970 frames/s; LeRobot v3.0's fps is an integer, so info.json says 30"
        in printed
    )
    info = json.loads((out / "meta" / "info.json").read_text())
    assert info["fps"] == 30  # LeRobot's loaders take an integer
    felt = json.loads((out / "meta" / "feltcli.json").read_text())
    assert felt["episode_names"] == ["gp0_karma", "gp1_max_heromode"] and felt["store_fps"] == 29.97
    with open_readable(out) as opened:
        assert opened.episode_names == ["gp0_karma", "gp1_max_heromode"]
    with pytest.raises(SystemExit):
        main(["inspect", str(out)])
    printed = " ".join(capsys.readouterr().out.split())
    assert "30 fps (the store's 29.970)" in printed and "gp0_karma, gp1_max_heromode" in printed


def test_sigterm_mid_export_finishes_the_episode_exits_143_and_the_resume_command_equals_one_export(
    tmp_path: Path,
) -> None:
    """Slow (~4 s): a felt process that sends itself SIGTERM at its 2nd write into the dataset."""
    store = make_store(tmp_path / "s.zarr", [30] * 4)
    reference = tmp_path / "reference"
    export_lerobot(store, reference, H264)
    out = tmp_path / "lr"
    moments = str(Path(__file__).parents[1] / "helpers" / "store_moments.py")
    cmd = [moments, "2:SIGTERM", str(out), "felt", "export", "lerobot", str(store), str(out),
           "--vcodec", "h264", "--crf", "4", "-q"]  # fmt: skip
    run = forked_felt.run(cmd, timeout=300)
    assert run.returncode == 143, run.stderr
    assert "Traceback" not in run.stderr and "stopped by SIGTERM" in run.stderr
    work = tmp_path / "lr.partial" / ".feltcli-export"
    folders = sorted(work.glob("episode-*"))
    assert not out.exists() and 1 <= len(folders) < 4
    assert all((folder / "episode.json").is_file() for folder in folders)  # finished, none half made
    line = next(line for line in run.stderr.splitlines() if line.strip().startswith("felt export"))
    command = shlex.split(line)
    assert command[1:] == ["export", "lerobot", str(store), str(out), "--vcodec", "h264", "--crf", "4", "-q",
                           "--resume"]  # fmt: skip
    with pytest.raises(SystemExit) as info:
        main(command[1:])
    assert info.value.code == 0
    _assert_same_dataset(reference, out)


def test_resume_of_an_interrupted_overwrite_replaces_the_old_dataset_as_that_run_would(
    store: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The command a stopped `--overwrite` export prints has `--resume` in place of `--overwrite`."""
    reference = tmp_path / "reference"
    export_lerobot(store, reference, H264)
    out = tmp_path / "lr"
    export_lerobot(store, out, replace(H264, crf=20))  # an earlier export, other settings
    from feltcli.lerobot import export_episodes

    original = export_episodes.EpisodeExporter.export_episode

    def interrupted(self, index: int, *args) -> None:  # type: ignore[no-untyped-def]
        if index == 1:
            raise KeyboardInterrupt
        original(self, index, *args)

    monkeypatch.setattr(export_episodes.EpisodeExporter, "export_episode", interrupted)
    with pytest.raises(KeyboardInterrupt):
        export_lerobot(store, out, replace(H264, overwrite=True))
    assert read_felt_meta(out)["settings"]["crf"] == 20  # the old dataset until the new one is done
    monkeypatch.setattr(export_episodes.EpisodeExporter, "export_episode", original)
    report = export_lerobot(store, out, replace(H264, resume=True))
    assert report.resumed_episodes == 1 and not (tmp_path / "lr.partial").exists()
    _assert_same_dataset(reference, out)
