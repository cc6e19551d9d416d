"""`felt sync` on Touch-in-the-Wild takes: a filmed QR clock beats the camera's timecode, and the
lead-in (the QR frames and the black stretch after them) is not stored (issue 34, cases 3 and 4).

Each stored frame is identified by its content (the index code the generator draws into it,
``tests/helpers/frame_times.py``), and its stored time is compared with that frame's true capture
time in ``truth.npz``.
"""

from __future__ import annotations

import dataclasses
import json
import shutil
from pathlib import Path

import numpy as np
import pytest
import zarr

from feltcli.cli import main
from feltcli.raw.demo import DemoConfig, generate_raw_dataset
from feltcli.raw.demo_clocks import qr_lead_in_frames
from feltcli.sync.dataset import SyncSettings, sync_dataset
from helpers.frame_times import check_frame_times, stored_frame_indices

FPS = 60.0
CAMERA_OFFSET_S = 2.0  # host time = camera clock + 2 s: the camera clock runs 2 s behind
TITW = DemoConfig(
    n_episodes=1,
    duration_s=2.5,  # 1 s of QR and 0.5 s black, then 1 s of demonstration
    width=160,
    height=120,
    with_mask=False,
    clock="qr",
    qr_shown_s=1.0,
    qr_black_s=0.5,
    qr_timecode=True,
    camera_clock_offset_s=CAMERA_OFFSET_S,
    seed=11,
    frame_code=True,
)
N_QR, N_BLACK = qr_lead_in_frames(TITW)


def _episode(root: Path, name: str, config: DemoConfig) -> Path:
    [made] = generate_raw_dataset(root / f".gen-{name}", config)
    target = root / "raw" / name
    shutil.move(made, target)
    return target


@pytest.fixture(scope="module")
def takes(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A TitW take (QR 1 s, black 0.5 s, a timecode 2 s off), one black from its QR to its end, and a
    GoPro take with a timecode and no QR."""
    root = tmp_path_factory.mktemp("titw")
    (root / "raw").mkdir()
    _episode(root, "titw", TITW)
    _episode(root, "blackend", dataclasses.replace(TITW, qr_black_s=TITW.duration_s, seed=12))
    _episode(root, "noqr", dataclasses.replace(TITW, clock="timecode", camera_clock_offset_s=0.0, seed=13))
    return root / "raw"


def _sync_cli(raw: Path, out: Path, *flags: str) -> dict:
    report = out.with_suffix(".json")
    with pytest.raises(SystemExit) as caught:
        main(["sync", str(raw), str(out), "-w", "1", "-q", "--json", str(report), *flags])
    assert caught.value.code == 0
    return json.loads(report.read_text())


@pytest.fixture(scope="module")
def synced(takes: Path, tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("out") / "titw.zarr"
    return out, _sync_cli(takes, out)


def _rows(store: Path) -> dict[str, slice]:
    group = zarr.open_group(str(store), mode="r")
    ends = group["meta/episode_ends"][:]
    starts = np.concatenate([[0], ends[:-1]])
    names = group.attrs["episode_names"]
    return {n: slice(int(a), int(b)) for n, a, b in zip(names, starts, ends, strict=True)}


def _timing_error_s(store: Path, folder: Path, name: str) -> tuple[np.ndarray, np.ndarray]:
    """(video frame index of every stored frame, read from the index code drawn into it; stored time
    − that frame's true capture time)."""
    group = zarr.open_group(str(store), mode="r")
    rows = _rows(store)[name]
    index = stored_frame_indices(group["data/camera0_rgb"][rows], name)
    truth = np.load(folder / "truth.npz")["rgb_time"]
    return index, group["data/timestamp"][rows] - truth[index]


def test_the_filmed_qr_clock_times_the_frames_not_the_camera_timecode(takes: Path, synced) -> None:
    store, report = synced
    group = zarr.open_group(str(store), mode="r")
    rows = _rows(store)["titw"]
    stored, images = group["data/timestamp"][rows], group["data/camera0_rgb"][rows]
    truth = np.load(takes / "titw" / "truth.npz")["rgb_time"]
    index = check_frame_times(stored, images, truth, what="titw")  # each frame at its capture time
    assert np.all(np.diff(index) == 1)
    with pytest.raises(AssertionError, match="from its capture time"):  # one frame late fails
        check_frame_times(stored + 1 / FPS, images, truth, what="titw")
    [titw] = [e for e in report["episodes"] if e["name"] == "titw"]
    assert titw["clock"] == "qr"
    assert titw["latencies_s"]["rgb"] == 0.0
    # the camera clock runs 2 s behind the host: the offset a UMI user would calibrate, on the
    # camera's frame grid (within half a frame)
    assert titw["camera_clock_offset_s"] == pytest.approx(CAMERA_OFFSET_S, abs=0.5 / FPS)
    assert "camera clock offset +2.0" in titw["clock_detail"]
    stats = zarr.open_group(str(store), mode="r").attrs["sync_episodes"]["titw"]
    assert stats["camera_clock_offset_s"] == titw["camera_clock_offset_s"]
    assert stats["clock_detail"] == titw["clock_detail"]


def test_the_lead_in_is_not_stored_and_its_frames_are_counted(takes: Path, synced) -> None:
    store, report = synced
    index, _ = _timing_error_s(store, takes / "titw", "titw")
    [titw] = [e for e in report["episodes"] if e["name"] == "titw"]
    assert (N_QR, N_BLACK) == (60, 30)
    assert titw["lead_in_frames"] == N_QR + N_BLACK
    assert index[0] == N_QR + N_BLACK  # the first stored frame is the demonstration's first
    assert titw["frames_kept"] == len(index)
    assert "lead-in 90 frames (QR up to frame 59 and 30 black)" in titw["clock_detail"]
    stats = zarr.open_group(str(store), mode="r").attrs["sync_episodes"]["titw"]
    assert stats["lead_in_frames"] == N_QR + N_BLACK


def test_a_lead_in_that_never_ends_is_rejected_by_name(takes: Path, synced) -> None:
    _, report = synced
    [black] = [e for e in report["episodes"] if e["name"] == "blackend"]
    assert black["status"] == "rejected"
    assert (
        "the QR lead-in never ends: the video is black (mean luma < 10) from 1.00 s (frame 60)"
        in black["reason"]
    )
    assert str(takes / "blackend" / "rgb.mp4") in black["reason"]


def test_a_take_without_a_qr_keeps_its_timecode_and_every_frame(takes: Path, synced) -> None:
    store, report = synced
    [plain] = [e for e in report["episodes"] if e["name"] == "noqr"]
    assert plain["clock"] == "timecode"
    assert plain["lead_in_frames"] == 0 and plain["camera_clock_offset_s"] is None
    index, error = _timing_error_s(store, takes / "noqr", "noqr")
    assert np.abs(error).max() < 1e-3
    assert index[0] < 0.2 * FPS  # only the streams' ragged start is trimmed
    stats = zarr.open_group(str(store), mode="r").attrs["sync_episodes"]["noqr"]
    assert "lead_in_frames" not in stats and "camera_clock_offset_s" not in stats


def test_clock_timecode_forces_the_camera_clock(takes: Path, tmp_path: Path) -> None:
    raw = tmp_path / "raw"
    raw.mkdir()
    (raw / "titw").symlink_to(takes / "titw")
    forced = tmp_path / "tc.zarr"
    report = _sync_cli(raw, forced, "--clock", "timecode")
    [episode] = report["episodes"]
    assert episode["clock"] == "timecode" and episode["lead_in_frames"] == 0
    _, error = _timing_error_s(forced, takes / "titw", "titw")
    # the camera's clock: every frame 2 s early, paired with touches 2 s before it was filmed
    assert np.abs(error + CAMERA_OFFSET_S).max() < 1e-3
    # the offset the QR measured, given back, makes the camera clock right
    offset = f"{CAMERA_OFFSET_S:.6f}"
    calibrated = tmp_path / "calibrated.zarr"
    _sync_cli(raw, calibrated, "--clock", "timecode", "--camera-clock-offset", offset)
    _, error = _timing_error_s(calibrated, takes / "titw", "titw")
    assert np.abs(error).max() < 1e-3


def test_keep_lead_in_stores_it_and_is_recorded_in_the_settings(takes: Path, synced, tmp_path: Path) -> None:
    store, _ = synced
    raw = tmp_path / "raw"
    raw.mkdir()
    (raw / "titw").symlink_to(takes / "titw")
    kept = tmp_path / "kept.zarr"
    report = _sync_cli(raw, kept, "--keep-lead-in")
    [episode] = report["episodes"]
    assert episode["lead_in_frames"] == 0 and episode["clock"] == "qr"
    index, error = _timing_error_s(kept, takes / "titw", "titw")
    assert np.abs(error).max() < 1e-3
    assert index[0] < N_QR  # the QR frames are stored (from the streams' common start)
    dropped = _rows(store)["titw"]
    assert episode["frames_kept"] == dropped.stop - dropped.start + N_QR + N_BLACK - index[0]
    settings = zarr.open_group(str(kept), mode="r").attrs["sync_settings"]
    assert settings["keep_lead_in"] is True
    assert "keep_lead_in" not in zarr.open_group(str(store), mode="r").attrs["sync_settings"]
    config = tmp_path / "config.json"
    config.write_text(json.dumps({"keep_lead_in": True}))
    from_config = sync_dataset(raw, tmp_path / "config.zarr", SyncSettings(keep_lead_in=True))
    assert from_config.episodes[0].frames_kept == episode["frames_kept"]
    [from_file] = _sync_cli(raw, tmp_path / "cfg.zarr", "--config", str(config))["episodes"]
    assert from_file["lead_in_frames"] == 0 and from_file["frames_kept"] == episode["frames_kept"]
    with pytest.raises(Exception, match="keep_lead_in"):
        sync_dataset(raw, kept, SyncSettings(), resume=True)


def test_a_qr_take_without_a_black_stretch_drops_the_frames_up_to_its_last_code(tmp_path: Path) -> None:
    plain_qr = dataclasses.replace(TITW, qr_shown_s=0.5, qr_black_s=0.0, qr_timecode=False, seed=14)
    folder = _episode(tmp_path, "qr", plain_qr)
    report = sync_dataset(folder.parent, tmp_path / "out.zarr", SyncSettings())
    [episode] = report.episodes
    n_qr, _ = qr_lead_in_frames(plain_qr)
    assert episode.clock == "qr" and episode.camera_clock_offset_s is None
    assert episode.lead_in_frames == n_qr
    assert f"QR up to frame {n_qr - 1}, no black stretch" in episode.clock_detail
    index, error = _timing_error_s(tmp_path / "out.zarr", folder, "qr")
    assert index[0] == n_qr and np.abs(error).max() < 1e-3
