"""`felt sync` end to end on the example dataset (feltcli.raw.demo): real MP4s, real stores.

The example's ``truth.npz`` holds the physical times and scene state, so a stored frame, its tactile
row and its robot rows can be checked to belong to the same instant.
"""

from __future__ import annotations

import json
import os
import shlex
import shutil
import signal
import subprocess
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, NamedTuple

import av
import numpy as np
import pytest
import zarr

from feltcli import ReplayBuffer
from feltcli.base.errors import StoreError
from feltcli.cli import main
from feltcli.frames.cleanup import TagDetector
from feltcli.raw.demo import DemoConfig, generate_raw_dataset
from feltcli.raw.demo_video import estimate_gripper_opening, opening_to_gripper_width_m
from feltcli.store.replay_buffer import JOURNAL_FILE
from feltcli.sync.dataset import OUTPUT_KEYS, SyncProgress, SyncReport, SyncSettings, sync_dataset
from helpers import forked_felt
from helpers.arrays import assert_arrays_equal, assert_same_store, episode_rows, read_store
from helpers.sync_examples import EXAMPLE_RAW

CONFIG = EXAMPLE_RAW  # written once a session (tests/sync/conftest.py)
WIDTH, HEIGHT = CONFIG.width, CONFIG.height
KEPT = ["episode_000", "episode_002"]


@pytest.fixture(scope="module")
def raw_json(example_raw: Path) -> Path:
    """CONFIG's episodes (tests/sync/conftest.py's session-wide copy, shared with test_sync_writers)."""
    return example_raw


@pytest.fixture(scope="module")
def raw_npz(tmp_path_factory: pytest.TempPathFactory, raw_json: Path) -> Path:
    """The same physical episodes with tactile.npz and robot.npz (and the same MP4 bytes)."""
    out = tmp_path_factory.mktemp("raw") / "npz"
    generate_raw_dataset(
        out, DemoConfig(**{**CONFIG.__dict__, "tactile_format": "npz", "robot_format": "npz"})
    )
    for episode in raw_json.iterdir():
        shutil.copyfile(episode / "rgb.mp4", out / episode.name / "rgb.mp4")
    return out


class SyncedRun(NamedTuple):
    path: Path
    report: SyncReport
    events: list[SyncProgress]
    opencv_threads_during: set[int]  # OpenCV's thread count at each "frames" event (3 before the run)
    opencv_threads_after: int


@pytest.fixture(scope="module")
def synced(tmp_path_factory: pytest.TempPathFactory, raw_json: Path) -> SyncedRun:
    """CONFIG synced once with the default settings (read only), OpenCV set to 3 threads before."""
    import cv2

    cv2.setNumThreads(3)
    out = tmp_path_factory.mktemp("stores") / "out.zarr"
    events: list[SyncProgress] = []
    during: set[int] = set()

    def seen(event: SyncProgress) -> None:
        events.append(event)
        if event.event == "frames":
            during.add(cv2.getNumThreads())

    report = sync_dataset(raw_json, out, workers=1, on_progress=seen)
    return SyncedRun(out, report, events, during, cv2.getNumThreads())


@pytest.fixture(scope="module")
def reference(synced: SyncedRun) -> dict[str, Any]:
    """The synced store's every row, read once: what an uninterrupted run of CONFIG writes."""
    return read_store(synced.path)


def test_opencv_runs_single_threaded_during_a_sync_and_is_restored_after(synced: SyncedRun) -> None:
    assert synced.opencv_threads_during == {1}  # frames already run in parallel; OpenCV's own pool only spins
    assert synced.opencv_threads_after == 3


def run_cli(args: list[str]) -> int:
    with pytest.raises(SystemExit) as info:
        main(args)
    return int(info.value.code or 0)


def test_good_episodes_are_kept_and_the_dropout_episode_rejected(synced: SyncedRun) -> None:
    report, events = synced.report, synced.events
    assert [(e.name, e.status) for e in report.episodes] == [
        ("episode_000", "kept"),
        ("episode_001", "rejected"),
        ("episode_002", "kept"),
    ]
    rejected = report.episodes[1]
    assert "tactile dropout" in rejected.reason and "limit 100 ms" in rejected.reason
    for e in report.kept:
        assert 0 < e.frames_kept <= e.frames_total and e.max_tactile_gap_ms < 100 and e.tags_inpainted > 0
    assert report.exit_code == 0 and report.store_episodes == 2
    assert events[-1].episodes_done == 3 and events[-1].frames_done == report.frames_written
    assert events[-1].frames_total == report.frames_written  # the estimate ends exact: bars reach 100 %
    assert {e.event for e in events} == {"start", "episode_started", "frames", "episode_done"}


def test_store_has_the_output_keys_names_and_settings(synced: SyncedRun) -> None:
    path, report = synced.path, synced.report
    rb = ReplayBuffer.open(path)
    assert sorted(rb.keys()) == sorted(OUTPUT_KEYS)
    n = rb.n_steps
    shapes = {
        "camera0_rgb": ((224, 224, 3), np.uint8),
        "camera0_tactile": ((12, 64), np.float32),
        "robot0_eef_pos": ((3,), np.float32),
        "robot0_eef_rot_axis_angle": ((3,), np.float32),
        "robot0_gripper_width": ((1,), np.float32),
        "robot0_demo_start_pose": ((6,), np.float32),
        "robot0_demo_end_pose": ((6,), np.float32),
        "timestamp": ((), np.float64),
    }
    for key, (shape, dtype) in shapes.items():
        assert rb.row_shape(key) == shape and rb.dtype(key) == dtype, key
    assert rb.episode_names == KEPT
    assert n == sum(e.frames_kept for e in report.kept)
    attrs = rb.attrs
    assert attrs["sync_settings"] == SyncSettings().to_dict()
    assert sorted(attrs["sync_episodes"]) == KEPT and "episode_001" in attrs["sync_rejected"]
    assert attrs["feltcli_version"]


def test_each_stored_frame_and_its_rows_belong_to_the_same_instant(synced: SyncedRun, raw_json: Path) -> None:
    path = synced.path
    rb = ReplayBuffer.open(path)
    for index, name in enumerate(rb.episode_names):
        ep = rb.get_episode(index)
        truth = np.load(raw_json / name / "truth.npz")
        t = ep["timestamp"]
        # Corrected frame times are the physical capture times (up to the 0.3 ms receive jitter).
        assert np.abs(t[:, None] - truth["rgb_time"][None]).min(axis=1).max() < 2e-3
        # The finger gap seen in each stored frame matches the stored gripper width of that row ...
        seen = np.array([estimate_gripper_opening(f) for f in ep["camera0_rgb"]])
        seen_m = opening_to_gripper_width_m(seen, WIDTH, HEIGHT, center_cropped=True)
        width = ep["robot0_gripper_width"][:, 0]
        assert np.isfinite(seen_m).all()
        error = np.abs(seen_m - width)
        assert error.mean() < 1.5e-3 and error.max() < 3e-3
        # ... and would not if the video were off by the RGB latency (19 frames at 60 fps).
        assert np.abs(seen_m[19:] - width[:-19]).mean() > 5 * error.mean()
        # Tactile rows show contact exactly when the fingers touch the object.
        grid = np.clip(np.searchsorted(truth["time"], t), 0, len(truth["time"]) - 1)
        for pad, cols in (("left", slice(0, 32)), ("right", slice(32, 64))):
            contact = ep["camera0_tactile"][:, :, cols].sum(axis=(1, 2)) > 1.0
            assert (contact == truth[f"{pad}_contact"][grid]).mean() >= 0.95
            assert truth[f"{pad}_contact"][grid].any()
        pos = np.stack([np.interp(t, truth["time"], truth["eef_pos"][:, k]) for k in range(3)], axis=1)
        assert np.abs(pos - ep["robot0_eef_pos"]).max() < 1e-3
        pose = np.concatenate([ep["robot0_eef_pos"], ep["robot0_eef_rot_axis_angle"]], axis=1)
        assert_arrays_equal(ep["robot0_demo_start_pose"], np.repeat(pose[:1], len(t), axis=0))
        assert_arrays_equal(ep["robot0_demo_end_pose"], np.repeat(pose[-1:], len(t), axis=0))


def test_mask_region_is_painted_black(synced: SyncedRun, raw_json: Path) -> None:
    path = synced.path
    frames = ReplayBuffer.open(path).read("camera0_rgb", 0, 20)
    x0, y0, x1, y1 = np.load(raw_json / "episode_000" / "truth.npz")["smudge_box_px"]
    # The smudge centre, mapped into the 224² crop of the 320×240 frame.
    crop_x0, scale = (WIDTH - HEIGHT) // 2, 224 / HEIGHT
    cx, cy = int(((x0 + x1) / 2 - crop_x0) * scale), int((y0 + y1) / 2 * scale)
    assert (frames[:, cy - 2 : cy + 3, cx - 2 : cx + 3] == 0).all()
    assert frames[:, 150:, 100:120].mean() > 30  # elsewhere the picture is not black


def test_a_tag_visible_in_the_raw_frame_is_not_detectable_in_the_stored_frame(
    reference: dict[str, Any], raw_json: Path, tmp_path: Path
) -> None:
    detector = TagDetector("DICT_4X4_50")
    with av.open(str(raw_json / "episode_000" / "rgb.mp4")) as container:
        raw_frame = next(container.decode(video=0)).to_ndarray(format="rgb24")
    ids = np.load(raw_json / "episode_000" / "truth.npz")["aruco_ids"]
    assert set(detector.ids(raw_frame)) >= set(ids.tolist())
    assert all(detector.ids(frame) == [] for frame in reference["camera0_rgb"])
    # Control: without inpainting the stored frames do show the tags.
    one = tmp_path / "raw"
    one.mkdir()
    (one / "episode_000").symlink_to(raw_json / "episode_000")
    plain = tmp_path / "plain.zarr"
    sync_dataset(one, plain, SyncSettings(inpaint=False))
    plain_frames = ReplayBuffer.open(plain).read("camera0_rgb", 0, 30)
    assert sum(detector.ids(frame) != [] for frame in plain_frames) >= 25


def test_tactile_json_and_npz_robot_csv_and_npz_give_the_same_store(
    reference: dict[str, Any], raw_npz: Path, tmp_path: Path
) -> None:
    sync_dataset(raw_npz, tmp_path / "npz.zarr")
    assert_same_store(tmp_path / "npz.zarr", reference)


def test_two_workers_write_the_same_store_in_sorted_order(
    synced: SyncedRun, reference: dict[str, Any], raw_json: Path, tmp_path: Path
) -> None:
    report = synced.report
    out, report_file = tmp_path / "w2.zarr", tmp_path / "report.json"
    code = run_cli(["sync", str(raw_json), str(out), "--workers", "2", "--json", str(report_file), "-q"])
    assert code == 0
    assert_same_store(out, reference)
    written = json.loads(report_file.read_text())
    assert written["workers"] == 2 and written["kept"] == 2 and written["rejected"] == 1
    assert [e["status"] for e in written["episodes"]] == ["kept", "rejected", "kept"]
    assert [e["frames_kept"] for e in written["episodes"]] == [e.frames_kept for e in report.episodes]
    assert not list(tmp_path.glob(f".{out.name}.sync-spill-*"))  # the spill folder is removed


def _signal_sync_mid_episode(
    raw: Path,
    out: Path,
    signum: int,
    *,
    again: bool = False,
    first_episode: bool = False,
    workers: int = 1,
    whole_group: bool = False,
    size: int | None = None,
) -> tuple[int, bytes] | None:
    """Run ``felt sync -w WORKERS [--size SIZE]`` in a subprocess and send it ``signum`` once one
    episode is committed and the next one half written (``first_episode``: once the first one is
    half written); ``again``: a second time 20 ms later; ``whole_group``: to every process of the
    run (its workers too), as a terminal's Ctrl-C and a scheduler do. Returns its exit status and
    stderr."""
    cmd = [
        "felt",
        "sync",
        str(raw),
        str(out),
        "-w",
        str(workers),
        "--block-frames",
        "8",
        *(["--size", str(size)] if size is not None else []),
        "-q",
    ]
    # (the forked process has Python's own SIGINT handler, even where a background job inherits
    # SIGINT as ignored)
    proc = forked_felt.start(cmd, stdout=subprocess.DEVNULL, start_new_session=whole_group)

    def send() -> None:
        if whole_group:
            os.killpg(proc.pid, signum)
        else:
            proc.send_signal(signum)

    sent = False
    deadline = time.monotonic() + 120
    try:
        while proc.poll() is None and time.monotonic() < deadline:
            try:
                # Only the journal is read (a small JSON file), so a loaded machine still looks often
                # enough: rows_from is the committed row count the append started from, and the
                # rows of the episode being written lie past the shapes up to rows_high_water.
                # (a new store is built beside the output until its first episode is committed)
                folder = out if out.exists() else out.with_name(out.name + ".partial")
                journal = json.loads((folder / JOURNAL_FILE).read_text())
            except Exception:  # the store is being created, or no episode is being written: look again
                time.sleep(0.002)
                continue
            if first_episode:
                mid_episode = journal["rows_high_water"] > journal["rows_from"] == 0
            else:
                mid_episode = journal["rows_high_water"] > journal["rows_from"] > 0
            if journal["op"] == "append" and mid_episode:
                send()
                if again:  # once the first has been handled, before the episode is finished
                    time.sleep(0.02)
                    send()
                sent = True
                break
            time.sleep(0.002)
        _, stderr = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    if not sent:  # a loaded machine: the run finished before the poll saw it mid-episode
        return None
    return proc.returncode, stderr


def _signalled_mid_episode(
    raw: Path, out: Path, signum: int, *, lands: Callable[[int, bytes], bool] | None = None, **how: Any
) -> tuple[int, bytes, Path]:
    """:func:`_signal_sync_mid_episode` until the signal landed where the test needs it (up to 4
    runs, each into its own output): the poll may miss the moment, or (``lands``: the second of two
    signals) come after the run already stopped on the first, when the machine is loaded. Every run
    that missed must still have ended cleanly (no traceback). Returns the status, stderr and output."""
    for attempt in range(4):
        target = out if attempt == 0 else out.with_name(f"{out.stem}-{attempt}{out.suffix}")
        result = _signal_sync_mid_episode(raw, target, signum, **how)
        if result is None:
            continue
        returncode, stderr = result
        if lands is None or lands(returncode, stderr):
            return returncode, stderr, target
        assert b"Traceback" not in stderr, stderr
    raise AssertionError("four runs, and the signal never landed mid-episode")


def test_kill_9_mid_episode_then_resume_equals_an_uninterrupted_run(
    reference: dict[str, Any], raw_json: Path, tmp_path: Path
) -> None:
    out = tmp_path / "killed.zarr"
    _, _, out = _signalled_mid_episode(raw_json, out, signal.SIGKILL)
    assert ReplayBuffer.open(out).n_episodes == 1  # the half-written episode is not visible
    report = sync_dataset(raw_json, out, resume=True)
    assert [e.status for e in report.episodes] == ["skipped", "rejected", "kept"]
    assert_same_store(out, reference)
    stats = ReplayBuffer.open(out).attrs["sync_episodes"]
    assert sorted(stats) == KEPT


def test_a_second_ctrl_c_mid_episode_exits_130_keeps_committed_episodes_and_resume_finishes(
    reference: dict[str, Any], raw_json: Path, tmp_path: Path
) -> None:
    out = tmp_path / "interrupted.zarr"

    def second_landed(returncode: int, stderr: bytes) -> bool:
        # a second Ctrl-C that came after the run had stopped on the first (exit 130, "stopped by
        # SIGINT"), or while the interpreter was exiting (-2), did not land mid-episode
        return b"interrupted" in stderr

    returncode, stderr, out = _signalled_mid_episode(
        raw_json, out, signal.SIGINT, again=True, lands=second_landed
    )
    assert returncode == 130 and b"interrupted" in stderr and b"Traceback" not in stderr
    rb = ReplayBuffer.open(out)
    assert rb.episode_names == ["episode_000"]
    on_disk = zarr.open_group(str(out), mode="r")
    # the half-written episode is rolled back, or, where the second Ctrl-C came inside its commit
    # (the journal-covered window in which the shapes have grown before episode_ends), left to the
    # journal that the next writer finishes or undoes, as after kill -9 there
    assert on_disk["data/camera0_rgb"].shape[0] == rb.n_steps or (out / JOURNAL_FILE).exists()
    report = sync_dataset(raw_json, out, resume=True)
    assert [e.status for e in report.episodes] == ["skipped", "rejected", "kept"]
    assert_same_store(out, reference)


def _resume_command(stderr: bytes) -> list[str]:
    lines = stderr.decode().splitlines()
    return shlex.split(next(line for line in lines if line.strip().startswith("felt sync")))


def test_sigterm_mid_episode_finishes_it_exits_143_and_the_printed_resume_command_equals_one_run(
    reference: dict[str, Any], raw_json: Path, tmp_path: Path
) -> None:
    """Slow (~3 s): a `felt sync` process signalled from outside, as a scheduler does."""
    out = tmp_path / "stopped.zarr"
    returncode, stderr, out = _signalled_mid_episode(raw_json, out, signal.SIGTERM, first_episode=True)
    assert returncode == 143 and b"stopped by SIGTERM" in stderr and b"Traceback" not in stderr, stderr
    rb = ReplayBuffer.open(out)
    assert rb.episode_names == ["episode_000"]  # finished, not rolled back
    first = reference["camera0_rgb"][: reference["episode_ends"][0]]
    assert_arrays_equal(rb.read("camera0_rgb"), first)
    assert b"the store holds 1 episode (resumable)" in stderr
    command = _resume_command(stderr)
    given = ["sync", str(raw_json), str(out), "-w", "1", "--block-frames", "8", "-q"]
    assert command[1:] == [*given, "--resume"]
    assert run_cli(command[1:]) == 0
    assert_same_store(out, reference)


SHORT_THEN_LONG = (
    DemoConfig(n_episodes=1, duration_s=1.0, width=160, height=120, with_mask=False, seed=7),
    DemoConfig(n_episodes=1, duration_s=4.0, width=160, height=120, with_mask=False, seed=8),
)
"""A 1 s take, then a 4 s one: a run stopped while the first is written has the second still to do."""
SHORT_THEN_LONG_SIZE = 64  # the stored frames' side: the signal test needs no detail in them


@pytest.fixture(scope="module")
def short_then_long(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict[str, Any]]:
    """:data:`SHORT_THEN_LONG` as episode_000 and episode_001, and the store one run writes of them
    (at :data:`SHORT_THEN_LONG_SIZE`)."""
    root = tmp_path_factory.mktemp("short_then_long")
    raw = root / "raw"
    raw.mkdir()
    for index, config in enumerate(SHORT_THEN_LONG):
        [folder] = generate_raw_dataset(root / f"take{index}", config)
        folder.rename(raw / f"episode_{index:03d}")
    sync_dataset(raw, root / "one_run.zarr", SyncSettings(size=SHORT_THEN_LONG_SIZE), workers=1)
    return raw, read_store(root / "one_run.zarr")


@pytest.mark.slow
@pytest.mark.skipif(not hasattr(signal, "SIGUSR1"), reason="SIGUSR1 is a POSIX signal")
def test_sigusr1_to_a_sync_and_its_workers_exits_138_quietly_and_resume_equals_one_run(
    short_then_long: tuple[Path, dict[str, Any]], tmp_path: Path
) -> None:
    """The signal goes to every process of the run, as `sbatch --signal=USR1@120` and a terminal's
    Ctrl-C send it: the workers leave it to the writer. Slow (~5 s): the run (forked) and four new
    interpreters (its two spawned workers, the printed resume command's two).

    It comes while the 1 s take is written; the other worker has the 4 s take in hand, so the
    writer meets the stop with work left (with CONFIG's three 2 s takes the other worker finished
    first about 1 run in 5, and the run exited 0 with nothing left to stop)."""
    raw, one_run = short_then_long
    out = tmp_path / "w2.zarr"
    returncode, stderr, out = _signalled_mid_episode(
        raw, out, signal.SIGUSR1, first_episode=True, workers=2, whole_group=True, size=SHORT_THEN_LONG_SIZE
    )
    assert returncode == 128 + signal.SIGUSR1 and b"stopped by SIGUSR1" in stderr, stderr
    assert b"Traceback" not in stderr and b"resource_tracker" not in stderr, stderr
    assert ReplayBuffer.open(out).episode_names == ["episode_000"][: ReplayBuffer.open(out).n_episodes]
    assert not list(tmp_path.glob(f".{out.name}.sync-spill-*"))  # the spill folder is removed
    assert run_cli(_resume_command(stderr)[1:]) == 0
    assert_same_store(out, one_run)


def test_resume_refuses_a_store_synced_with_other_settings(
    synced: SyncedRun, raw_json: Path, tmp_path: Path
) -> None:
    path = synced.path
    copy = tmp_path / "copy.zarr"
    shutil.copytree(path, copy)
    with pytest.raises(StoreError, match=r"other settings \(size: stored 224, now 112\)"):
        sync_dataset(raw_json, copy, SyncSettings(size=112), resume=True)
    report = sync_dataset(raw_json, copy, resume=True)
    assert [e.status for e in report.episodes] == ["skipped", "rejected", "skipped"]
    assert report.exit_code == 0 and report.frames_written == 0


def test_an_existing_output_is_refused_without_resume_or_overwrite(
    synced: SyncedRun, raw_json: Path, capsys
) -> None:
    path = synced.path
    before = ReplayBuffer.open(path).read("timestamp")
    assert run_cli(["sync", str(raw_json), str(path), "-q"]) == 2
    err = capsys.readouterr().err
    assert "output already exists" in err and "--resume" in err and "--overwrite" in err
    assert len(err.strip().splitlines()) == 1  # one red line, no traceback, no progress residue
    assert_arrays_equal(ReplayBuffer.open(path).read("timestamp"), before)


@pytest.mark.parametrize("flag", [None, "--resume", "--overwrite"])
def test_a_plain_file_as_the_output_is_named_a_file_that_no_flag_takes(
    raw_json: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str], flag: str | None
) -> None:
    # issue 38: a plain file got "pass --resume … or --overwrite" and both then refused
    out = tmp_path / "notes.txt"
    out.write_text("mine")
    assert run_cli(["sync", str(raw_json), str(out), "-q", *([flag] if flag else [])]) == 2
    err = " ".join(capsys.readouterr().err.split())
    assert "is a file, not a store felt wrote: neither --resume nor --overwrite applies to it" in err
    assert "pass --resume" not in err and out.read_text() == "mine"


def test_exit_code_1_when_every_episode_is_rejected(raw_json: Path, tmp_path: Path) -> None:
    report_file = tmp_path / "r.json"
    code = run_cli(["sync", str(raw_json), str(tmp_path / "o.zarr"), "--max-tactile-gap", "0.001", "-w", "1"]
                   + ["--json", str(report_file), "-q"])  # fmt: skip
    assert code == 1
    written = json.loads(report_file.read_text())
    assert written["kept"] == 0 and written["exit_code"] == 1
    assert all("limit 1 ms" in e["reason"] for e in written["episodes"])


def test_broken_episodes_are_rejected_with_their_reason_and_the_others_unaffected(
    reference: dict[str, Any], raw_json: Path, tmp_path: Path
) -> None:
    raw = tmp_path / "raw"
    shutil.copytree(raw_json, raw)
    mp4 = raw / "episode_000" / "rgb.mp4"
    mp4.write_bytes(mp4.read_bytes()[: mp4.stat().st_size // 3])  # truncated recording
    (raw / "episode_002" / "tactile.json").write_text('{"topic:/tactile_input_left": ')  # cut-off JSON
    shutil.copytree(raw_json / "episode_000", raw / "episode_003")  # an intact copy of episode_000
    shutil.copytree(raw_json / "episode_000", raw / "episode_004")
    (raw / "episode_004" / "robot.csv").unlink()
    out = tmp_path / "broken.zarr"
    report_file = tmp_path / "r.json"
    assert run_cli(["sync", str(raw), str(out), "-w", "2", "--json", str(report_file), "-q"]) == 0
    episodes = json.loads(report_file.read_text())["episodes"]
    assert [e["status"] for e in episodes] == ["rejected", "rejected", "rejected", "kept", "rejected"]
    assert "rgb.mp4: not a readable video" in episodes[0]["reason"]
    assert "tactile dropout" in episodes[1]["reason"]
    assert "tactile.json: bad JSON" in episodes[2]["reason"]
    assert "missing robot.csv or robot.npz" in episodes[4]["reason"]
    rb = ReplayBuffer.open(out)
    assert rb.episode_names == ["episode_003"]
    for key in OUTPUT_KEYS:
        assert_arrays_equal(rb.get_episode(0, [key])[key], episode_rows(reference, key, 0), err_msg=key)


def test_frame_times_from_video_start_time_and_pts(raw_json: Path, tmp_path: Path) -> None:
    raw = tmp_path / "raw"
    shutil.copytree(raw_json / "episode_000", raw / "episode_000")
    (raw / "episode_000" / "rgb_timestamps.npy").unlink()
    out = tmp_path / "pts.zarr"
    sync_dataset(raw, out)
    t = ReplayBuffer.open(out).read("timestamp")
    truth = np.load(raw / "episode_000" / "truth.npz")["rgb_time"]
    # meta.json's video_start_time is the first frame's received time, so PTS times are the physical ones.
    assert np.abs(t[:, None] - truth[None]).min(axis=1).max() < 1e-4


def test_the_store_opens_with_zarr_python_2(synced: SyncedRun, reference: dict[str, Any]) -> None:
    python = os.environ.get("FELT_ZARR2_PYTHON")
    if not python:
        pytest.skip("FELT_ZARR2_PYTHON is not set (make test sets it to a zarr-python 2.x environment)")
    path = synced.path
    code = (
        "import sys, json, numpy as np, imagecodecs.numcodecs as c; c.register_codecs();"
        "import zarr; assert zarr.__version__.startswith('2.'), zarr.__version__;"
        "g = zarr.open_group(sys.argv[1], mode='r');"
        "d = {k: g['data'][k] for k in g['data'].array_keys()};"
        "print(json.dumps({'ends': g['meta/episode_ends'][:].tolist(),"
        " 'shapes': {k: list(v.shape) for k, v in d.items()},"
        " 'rgb': int(d['camera0_rgb'][:].astype('int64').sum()),"
        " 'tac': float(d['camera0_tactile'][:].astype('float64').sum()),"
        " 'ts': d['timestamp'][:].tolist(), 'names': g.attrs['episode_names']}))"
    )
    out = subprocess.run([python, "-c", code, str(path)], capture_output=True, text=True, check=True)
    got = json.loads(out.stdout)
    want = reference
    assert got["ends"] == want["episode_ends"].tolist() and got["names"] == KEPT
    assert got["shapes"] == {
        k: list(v.shape) for k, v in want.items() if k not in ("episode_ends", "episode_names")
    }
    assert got["rgb"] == int(want["camera0_rgb"].astype(np.int64).sum())
    assert got["tac"] == pytest.approx(float(want["camera0_tactile"].astype(np.float64).sum()))
    assert got["ts"] == want["timestamp"].tolist()


def test_blocks_of_an_episode_ahead_of_the_writer_are_spilled_and_written_in_order(tmp_path: Path) -> None:
    from feltcli.sync.episode import EpisodeReport
    from feltcli.sync.store_writer import StoreWriter
    from feltcli.sync.workers import InOrderWriter

    def block(episode: int, rows: range) -> dict[str, np.ndarray]:
        return {
            "timestamp": np.array([100.0 * episode + r for r in rows]),
            "camera0_tactile": np.zeros((len(rows), 2)),
        }

    def report(name: str, status: str = "kept") -> dict:
        return EpisodeReport(name=name, status=status, frames_kept=4).to_dict()

    rb = ReplayBuffer.create(tmp_path / "o.zarr")
    names = ["a", "b", "c"]
    ordered = InOrderWriter(StoreWriter(rb, None, {n: 4 for n in names}, 3), list(enumerate(names)), tmp_path)
    messages = [
        ("plan", 1, 4), ("block", 1, block(1, range(0, 2))),  # b runs ahead of a: spilled
        ("plan", 2, 4), ("block", 2, block(2, range(0, 2))), ("rejected", 2, report("c", "rejected")),
        ("plan", 0, 4), ("block", 0, block(0, range(0, 2))), ("block", 1, block(1, range(2, 4))),
        ("done", 1, report("b")),  # b finished while a is still being written
        ("block", 0, block(0, range(2, 4))), ("done", 0, report("a")),
    ]  # fmt: skip
    for message in messages:
        assert not ordered.done
        ordered.handle(message)
    assert ordered.done and ordered.spilled_blocks == 3
    assert [ordered.reports[i].status for i in range(3)] == ["kept", "kept", "rejected"]
    assert rb.episode_names == ["a", "b"]
    assert_arrays_equal(rb.read("timestamp"), [0, 1, 2, 3, 100, 101, 102, 103])
    assert not list(tmp_path.glob("episode_*.pkl"))  # spills are replayed or discarded, then removed


def test_settings_from_a_config_file_are_checked_and_flags_win(
    raw_json: Path, tmp_path: Path, capsys
) -> None:
    from feltcli.base.errors import ConfigError

    with pytest.raises(ConfigError, match="setting size must be int, got 'big'"):
        SyncSettings(size="big").validate()  # type: ignore[arg-type]
    config = tmp_path / "sync.json"
    config.write_text(json.dumps({"size": 64, "bogus": 1}))
    assert run_cli(["sync", str(raw_json), str(tmp_path / "a.zarr"), "--config", str(config), "-q"]) == 2
    assert "unknown settings: bogus" in capsys.readouterr().err and not (tmp_path / "a.zarr").exists()
    config.write_text(json.dumps({"size": 64, "max_tactile_gap_s": 0.5}))
    one = tmp_path / "raw"
    one.mkdir()
    (one / "episode_001").symlink_to(
        raw_json / "episode_001"
    )  # the dropout episode: kept with a 500 ms limit
    args = [
        "sync",
        str(one),
        str(tmp_path / "b.zarr"),
        "--config",
        str(config),
        "--size",
        "32",
        "-q",
        "-w",
        "1",
    ]
    assert run_cli(args) == 0
    rb = ReplayBuffer.open(tmp_path / "b.zarr")
    assert (
        rb.row_shape("camera0_rgb") == (32, 32, 3) and rb.attrs["sync_settings"]["max_tactile_gap_s"] == 0.5
    )


def test_shard_is_refused_under_torchrun_where_each_rank_takes_its_share(
    raw_json: Path, tmp_path: Path
) -> None:
    from feltcli.base.distributed import DistContext
    from feltcli.base.errors import ConfigError
    from feltcli.sync.command import run_sync

    rank0 = DistContext(rank=0, world_size=2, local_rank=0, local_world_size=2)
    with pytest.raises(ConfigError, match="--shard and torchrun exclude each other"):
        run_sync(raw_json, tmp_path / "o.zarr", SyncSettings(), shard="0/2", dist=rank0)
    assert not (tmp_path / "o.zarr").exists()


def _blocks_failing_in(episode: str, exc: BaseException, after_blocks: int = 1):
    """``episode_blocks`` that raises ``exc`` in ``episode`` after ``after_blocks`` real blocks."""
    import feltcli.sync.dataset as sync_module

    real = sync_module.episode_blocks

    def blocks(prepared, **kw):
        for i, block in enumerate(real(prepared, **kw)):
            if prepared.raw.name == episode and i == after_blocks:
                raise exc
            yield block

    return blocks


def test_one_worker_rolls_back_an_episode_rejected_after_blocks_were_handed_to_the_writer(
    synced: SyncedRun, reference: dict[str, Any], raw_json: Path, tmp_path: Path, monkeypatch
) -> None:
    from feltcli.base.errors import InputError

    failure = InputError("decoding failed at frame 9", path=raw_json / "episode_000" / "rgb.mp4")
    monkeypatch.setattr("feltcli.sync.episode.episode_blocks", _blocks_failing_in("episode_000", failure))
    out = tmp_path / "o.zarr"
    report = sync_dataset(raw_json, out, workers=1, block_frames=8)
    assert [e.status for e in report.episodes] == ["rejected", "rejected", "kept"]
    assert "decoding failed at frame 9" in report.episodes[0].reason
    rb = ReplayBuffer.open(out)
    assert rb.episode_names == ["episode_002"] and rb.n_steps == len(episode_rows(reference, "timestamp", 1))
    for key in OUTPUT_KEYS:  # the rolled-back rows left nothing behind: episode_002 starts at row 0
        assert rb.read(key).shape[0] == rb.n_steps, key
        assert_arrays_equal(rb.get_episode(0, [key])[key], episode_rows(reference, key, 1), err_msg=key)


def test_one_worker_interrupted_mid_episode_keeps_the_committed_one_and_nothing_of_the_next(
    synced: SyncedRun, reference: dict[str, Any], raw_json: Path, tmp_path: Path, monkeypatch
) -> None:
    import threading

    monkeypatch.setattr(
        "feltcli.sync.episode.episode_blocks",
        _blocks_failing_in("episode_002", KeyboardInterrupt(), after_blocks=2),
    )
    out = tmp_path / "o.zarr"
    with pytest.raises(KeyboardInterrupt):
        sync_dataset(raw_json, out, workers=1, block_frames=8)
    assert not [t for t in threading.enumerate() if t.name.startswith("felt-sync")]
    rb, first = ReplayBuffer.open(out, "a"), episode_rows(reference, "camera0_rgb", 0)
    assert rb.episode_names == ["episode_000"]  # handed over before the interrupt: committed
    assert rb.read("camera0_rgb").shape[0] == len(first)  # episode_002's rows rolled back
    assert_arrays_equal(rb.get_episode(0, ["camera0_rgb"])["camera0_rgb"], first)
    monkeypatch.undo()
    sync_dataset(raw_json, out, resume=True, workers=1)
    assert_same_store(out, reference)


def test_a_store_error_in_the_writer_thread_stops_the_run_with_that_error(
    raw_json: Path, tmp_path: Path, monkeypatch
) -> None:
    from feltcli.store.replay_buffer import EpisodeWriter

    real_append = EpisodeWriter.append

    def append(self, block):
        if self._name == "episode_002":
            raise StoreError("disk full", path=tmp_path)
        real_append(self, block)

    monkeypatch.setattr(EpisodeWriter, "append", append)
    out = tmp_path / "o.zarr"
    with pytest.raises(StoreError, match="disk full"):
        sync_dataset(raw_json, out, workers=1, block_frames=8)
    rb = ReplayBuffer.open(out)
    assert rb.episode_names == ["episode_000"] and rb.read("timestamp").shape[0] == rb.n_steps


def test_the_next_episode_is_prepared_while_one_is_processed_and_no_further_ahead(monkeypatch) -> None:
    from concurrent.futures import ThreadPoolExecutor

    from feltcli.raw.episode import RawEpisode
    from feltcli.sync.in_process import prepared_one_ahead

    prepared: list[str] = []
    monkeypatch.setattr(
        "feltcli.sync.episode.prepare_episode",
        lambda raw, settings, shared=None: prepared.append(raw.name) or raw.name,
    )
    todo = [(i, RawEpisode(f"e{i}", Path(f"/nowhere/e{i}"))) for i in range(4)]
    with ThreadPoolExecutor(1) as pool:
        for index, raw, result in prepared_one_ahead(todo, SyncSettings(), pool):
            assert result == raw.name == f"e{index}"
            time.sleep(0.05)  # "processing": the next one is prepared meanwhile, not the one after
            assert prepared == [f"e{i}" for i in range(min(index + 2, 4))]


def test_the_first_episode_does_not_wait_for_the_progress_estimates(
    raw_json: Path, tmp_path: Path, monkeypatch
) -> None:
    from feltcli.frames import video

    def slow_estimate(path) -> int:  # a container open on a slow network share
        time.sleep(2.0)
        return video.estimate_frame_count(path)

    monkeypatch.setattr("feltcli.sync.store_writer.estimate_frame_count", slow_estimate)
    seen: list[tuple[float, SyncProgress]] = []
    started = time.perf_counter()
    report = sync_dataset(
        raw_json, tmp_path / "o.zarr", workers=1, on_progress=lambda e: seen.append((time.perf_counter(), e))
    )
    first_episode = next(t for t, e in seen if e.event == "episode_started")
    assert seen[0][1].event == "start" and first_episode - started < 1.5  # three estimates take 6 s
    assert seen[-1][1].frames_total == report.frames_written  # still exact at the end
