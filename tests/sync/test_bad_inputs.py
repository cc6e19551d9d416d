"""Broken inputs of every family: a clear refusal or rejection, the good parts untouched.

For every case: the exit code; one error line that names the file and the problem, no traceback;
good episodes bit-identical to a clean run; every path that existed before unchanged. The episode
cases all live in one raw folder (one `felt sync` run rejects each with its reason); the run-level
cases (outputs, stores, checkpoints, settings) are one command each. What each kind of input gets
is documented in docs/errors.md.
"""

from __future__ import annotations

import hashlib
import json
import os
import shutil
from collections.abc import Callable
from pathlib import Path

import av
import numpy as np
import pytest
import zarr

from feltcli.cli import main
from feltcli.raw.demo import DemoConfig, generate_raw_dataset
from feltcli.store.replay_buffer import ReplayBuffer
from helpers.arrays import assert_arrays_equal

RAW = DemoConfig(n_episodes=1, duration_s=1.0, width=160, height=120, seed=4)
SIZE = ["--size", "32", "--workers", "1", "-q"]


# ---------------------------------------------------------------------- helpers
def run(args: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    with pytest.raises(SystemExit) as info:
        main(args)
    captured = capsys.readouterr()
    return int(info.value.code or 0), captured.out, captured.err


def tree_digest(path: Path) -> dict[str, str]:
    """Every file under ``path`` (or the file itself) with the sha256 of its bytes; links by target."""
    if path.is_symlink():
        return {"": "link:" + os.readlink(path)}
    if path.is_file():
        return {"": hashlib.sha256(path.read_bytes()).hexdigest()}
    out = {}
    for p in sorted(path.rglob("*")):
        if p.is_symlink():
            out[str(p.relative_to(path))] = "link:" + os.readlink(p)
        elif p.is_file():
            out[str(p.relative_to(path))] = hashlib.sha256(p.read_bytes()).hexdigest()
    return out


def assert_refused(code: int, err: str, *, names: str, says: str) -> None:
    """Exit 2, one red line naming ``names`` and saying ``says``, no traceback."""
    lines = [line for line in err.strip().splitlines() if line.strip()]
    assert code == 2, err
    assert "Traceback" not in err
    assert len(lines) == 1 and lines[0].startswith("error:"), err
    assert names in lines[0] and says in lines[0], lines[0]


def reencode(
    src: Path,
    dst: Path,
    *,
    size: tuple[int, int] | None = None,
    pix_fmt: str = "yuv420p",
    codec: str = "libx264",
    audio: bool = False,
) -> None:
    """The same frames (count and times) in another encoding."""
    with av.open(str(src)) as inp:
        stream = inp.streams.video[0]
        rate = stream.average_rate
        frames = [f.to_ndarray(format="rgb24") for f in inp.decode(stream)]
    width, height = size or (frames[0].shape[1], frames[0].shape[0])
    with av.open(str(dst), "w") as out:
        video = out.add_stream(codec, rate=rate, options={"crf": "20", "x265-params": "log-level=error"})
        video.width, video.height, video.pix_fmt = width, height, pix_fmt
        sound = out.add_stream("aac", rate=48000) if audio else None
        for i, rgb in enumerate(frames):
            frame = av.VideoFrame.from_ndarray(rgb, format="rgb24").reformat(width, height)
            frame.pts, frame.time_base = i, 1 / rate
            out.mux(video.encode(frame))
            if sound is not None:
                samples = np.zeros((1, 800), np.float32)
                chunk = av.AudioFrame.from_ndarray(samples, format="fltp", layout="mono")
                chunk.sample_rate, chunk.pts = 48000, i * 800
                out.mux(sound.encode(chunk))
        out.mux(video.encode(None))
        if sound is not None:
            out.mux(sound.encode(None))


def edit_json(path: Path, change: Callable[[object], None]) -> None:
    data = json.loads(path.read_text())
    change(data)
    path.write_text(json.dumps(data))


def edit_npy(path: Path, change: Callable[[np.ndarray], np.ndarray]) -> None:
    np.save(path, change(np.load(path)))


def left_topic(data: object) -> dict:
    return data["topic:/tactile_input_left"]  # type: ignore[index]


def truncate(path: Path, fraction: float) -> None:
    data = path.read_bytes()
    path.write_bytes(data[: int(len(data) * fraction)])


def faststart_then_truncate(path: Path) -> None:
    """The moov atom first (as cameras write it), then the file cut: frames listed, data missing."""
    tmp = path.with_name("fast.mp4")
    with av.open(str(path)) as inp, av.open(str(tmp), "w", options={"movflags": "faststart"}) as out:
        stream = out.add_stream_from_template(inp.streams.video[0])
        for packet in inp.demux(inp.streams.video[0]):
            if packet.dts is not None:
                packet.stream = stream
                out.mux(packet)
    os.replace(tmp, path)
    truncate(path, 0.45)


def remove_samples(path: Path, lo_s: float, hi_s: float) -> None:
    def cut(data: object) -> None:
        for stream in data.values():  # type: ignore[union-attr]
            t = np.asarray(stream["times"])
            keep = (t < t[0] + lo_s) | (t > t[0] + hi_s)
            stream["times"] = t[keep].tolist()
            stream["values"] = [v for v, k in zip(stream["values"], keep, strict=True) if k]

    edit_json(path, cut)


# The episode cases: (name, how the copy of a good episode is broken, what the rejection says).
# The file the reason names is the file named here (or the episode folder for "").
EPISODE_CASES: list[tuple[str, Callable[[Path], None], str, str]] = [
    ("video_cut", lambda e: truncate(e / "rgb.mp4", 0.4), "rgb.mp4", "truncated"),
    ("video_cut_after_its_index", lambda e: faststart_then_truncate(e / "rgb.mp4"), "rgb.mp4", "truncated"),
    ("video_empty", lambda e: (e / "rgb.mp4").write_bytes(b""), "rgb.mp4", "video file is empty (0 bytes)"),
    ("video_not_a_video", lambda e: (e / "rgb.mp4").write_text("hello"), "rgb.mp4", "not a readable video"),
    ("video_missing", lambda e: (e / "rgb.mp4").unlink(), "rgb.mp4", "missing video file"),
    (
        "times_float32",
        lambda e: edit_npy(e / "rgb_timestamps.npy", lambda t: t.astype(np.float32)),
        "rgb_timestamps.npy",
        "epoch seconds need float64",
    ),
    (
        "times_backwards",
        lambda e: edit_npy(e / "rgb_timestamps.npy", lambda t: t[[0, 2, 1, *range(3, len(t))]]),
        "rgb_timestamps.npy",
        "timestamps go backwards",
    ),
    (
        "times_nan",
        lambda e: edit_npy(e / "rgb_timestamps.npy", lambda t: np.where(np.arange(len(t)) == 5, np.nan, t)),
        "rgb_timestamps.npy",
        "NaN or infinite",
    ),
    (
        "times_too_few",
        lambda e: edit_npy(e / "rgb_timestamps.npy", lambda t: t[:-3]),
        "rgb_timestamps.npy",
        "one time per frame",
    ),
    (
        "times_none",
        lambda e: ((e / "rgb_timestamps.npy").unlink(), (e / "meta.json").unlink()),
        "",
        "no frame clock: no rgb_timestamps.npy, no video_start_time, no timecode tag",
    ),
    ("tactile_bad_json", lambda e: (e / "tactile.json").write_text("{not json"), "tactile.json", "bad JSON"),
    (
        "tactile_pad_shape",
        lambda e: edit_json(e / "tactile.json", lambda d: left_topic(d)["values"][3].pop()),
        "tactile.json",
        "wrong pad shape",
    ),
    (
        "tactile_nan",
        lambda e: edit_json(
            e / "tactile.json", lambda d: left_topic(d)["values"][2].__setitem__(7, float("nan"))
        ),
        "tactile.json",
        "NaN or infinite",
    ),
    (
        "tactile_missing_topic",
        lambda e: edit_json(e / "tactile.json", lambda d: d.pop("topic:/tactile_input_left")),
        "tactile.json",
        "tactile_input_left",
    ),
    (
        "tactile_times_backwards",
        lambda e: edit_json(
            e / "tactile.json", lambda d: left_topic(d)["times"].__setitem__(4, left_topic(d)["times"][1])
        ),
        "tactile.json",
        "tactile left pad: timestamps go backwards",
    ),
    (
        "tactile_dropout",
        lambda e: remove_samples(e / "tactile.json", 0.35, 0.65),
        "tactile.json",
        "tactile dropout",
    ),
    (
        "tactile_two_files",
        lambda e: (e / "tactile.npz").write_bytes(b""),
        "",
        "has both tactile.json and tactile.npz",
    ),
    ("robot_header", lambda e: (e / "robot.csv").write_text("t,x\n1,2\n"), "robot.csv", "header is t,x"),
    (
        "robot_nan",
        lambda e: (e / "robot.csv").write_text(
            (e / "robot.csv").read_text().replace("\n", "\nnan,0,0,0,0,0,0,0\n", 1)
        ),
        "robot.csv",
        "NaN",
    ),
    ("robot_missing", lambda e: (e / "robot.csv").unlink(), "", "missing robot.csv or robot.npz"),
    (
        "mask_wrong_size",
        lambda e: _write_png(e / "mask.png", (10, 10)),
        "mask.png",
        "mask is 10×10 but the video frames are 160×120",
    ),
    (
        "mask_not_an_image",
        lambda e: (e / "mask.png").write_text("no image"),
        "mask.png",
        "not a readable image",
    ),
    (
        "meta_negative_latency",
        lambda e: edit_json(e / "meta.json", lambda d: d.update(rgb_latency_s=-0.315)),
        "meta.json",
        "rgb_latency_s must be >= 0",
    ),
    (
        "meta_unknown_key",
        lambda e: edit_json(e / "meta.json", lambda d: d.update(fps=60)),
        "meta.json",
        "unknown keys: fps",
    ),
    (
        "meta_not_a_number",
        lambda e: edit_json(e / "meta.json", lambda d: d.update(tactile_latency_s="20ms")),
        "meta.json",
        "must be a finite number",
    ),
    (
        "meta_mask_climbs_out",
        lambda e: edit_json(e / "meta.json", lambda d: d.update(mask="../../etc/x.png")),
        "",
        "meta.json mask leads outside the episode folder: '../../etc/x.png'",
    ),
    (
        "meta_mask_absolute",
        lambda e: edit_json(e / "meta.json", lambda d: d.update(mask="/etc/x.png")),
        "",
        "meta.json mask leads outside the episode folder: '/etc/x.png'",
    ),
]
# Unusual but valid: kept, and where the frames are the same, equal to the good episode.
KEPT_CASES: dict[str, Callable[[Path], None]] = {
    "ep with spaces": lambda e: None,
    "épisode_ünicode": lambda e: None,
    "video_audio_track": lambda e: reencode(e / "rgb.mp4", e / "rgb.mp4", audio=True),
    "video_10bit_hevc": lambda e: reencode(
        e / "rgb.mp4", e / "rgb.mp4", codec="libx265", pix_fmt="yuv420p10le"
    ),
    "video_odd_size": lambda e: (
        reencode(e / "rgb.mp4", e / "rgb.mp4", size=(161, 121), pix_fmt="yuv444p"),
        edit_json(e / "meta.json", lambda d: d.pop("mask")),
    ),
}


def _write_png(path: Path, size: tuple[int, int]) -> None:
    import cv2

    cv2.imwrite(str(path), np.full((size[1], size[0]), 255, np.uint8))


@pytest.fixture(scope="module")
def raw(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """A clean raw folder with one good episode, and a broken one with a copy per case."""
    base = tmp_path_factory.mktemp("bad")
    clean = base / "clean"
    generate_raw_dataset(clean, RAW)
    good = clean / "episode_000"
    broken = base / "broken"
    broken.mkdir()
    shutil.copytree(good, broken / "episode_000")
    for name, breakage, _, _ in EPISODE_CASES:
        shutil.copytree(good, broken / name)
        breakage(broken / name)
    for name, change in KEPT_CASES.items():
        shutil.copytree(good, broken / name)
        change(broken / name)
    (broken / "zz_dangling").symlink_to(base / "not_mounted" / "episode_009")
    (broken / "README.txt").write_text("notes, not an episode")
    return {"clean": clean, "broken": broken}


@pytest.fixture(scope="module")
def clean_store(raw: dict[str, Path], tmp_path_factory: pytest.TempPathFactory) -> Path:
    """`felt sync` of the clean raw folder, written once (read only: :func:`store` is a copy)."""
    out = tmp_path_factory.mktemp("clean_store") / "s.zarr"
    with pytest.raises(SystemExit) as info:
        main(["sync", str(raw["clean"]), str(out), *SIZE])
    assert info.value.code == 0
    return out


def test_every_broken_episode_is_rejected_with_its_file_and_reason_and_the_rest_is_kept(
    raw: dict[str, Path], clean_store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    before = tree_digest(raw["broken"])
    out = tmp_path / "out.zarr"
    code, _, err = run(
        ["sync", str(raw["broken"]), str(out), *SIZE, "--json", str(tmp_path / "r.json")], capsys
    )
    assert code == 0 and "Traceback" not in err
    report = {e["name"]: e for e in json.loads((tmp_path / "r.json").read_text())["episodes"]}
    assert "README.txt" not in report  # a stray file is no episode
    for name, _, file, says in EPISODE_CASES:
        entry = report[name]
        assert entry["status"] == "rejected", (name, entry)
        where = str(raw["broken"] / name / file) if file else str(raw["broken"] / name)
        assert entry["reason"].startswith(where), (name, entry["reason"])
        assert says in entry["reason"], (name, entry["reason"])
    dangling = report["zz_dangling"]
    assert dangling["status"] == "rejected" and "does not exist" in dangling["reason"]
    assert "not_mounted/episode_009" in dangling["reason"]
    for name in KEPT_CASES:
        assert report[name]["status"] == "kept", (name, report[name])
    assert tree_digest(raw["broken"]) == before  # sync reads its inputs, never writes them
    # good episodes: bit-identical to the clean run's
    clean_rb, rb = ReplayBuffer.open(clean_store), ReplayBuffer.open(out)
    want = clean_rb.get_episode(0)
    names = rb.episode_names
    for name in ("episode_000", "ep with spaces", "épisode_ünicode"):
        got = rb.get_episode(names.index(name))
        for key in want:
            assert_arrays_equal(got[key], want[key], err_msg=f"{name}: {key}")
    for name in ("video_audio_track", "video_10bit_hevc"):  # re-encoded: the same frames and times
        assert rb.episode_lengths[names.index(name)] == clean_rb.episode_lengths[0]


def test_a_run_that_rejects_every_episode_exits_1_and_leaves_no_output(
    raw: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    only_broken = tmp_path / "raw"
    only_broken.mkdir()
    for name in ("video_empty", "tactile_dropout"):
        shutil.copytree(raw["broken"] / name, only_broken / name)
    out = tmp_path / "out.zarr"
    code, stdout, err = run(["sync", str(only_broken), str(out), *SIZE], capsys)
    assert code == 1 and "no episode was written" in stdout and "Traceback" not in err
    assert not out.exists() and not list(tmp_path.glob("out.zarr*"))


# ---------------------------------------------------------------------- outputs
def test_an_output_that_is_contains_or_lies_inside_the_input_is_refused(
    raw: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    data = tmp_path / "data"
    shutil.copytree(raw["clean"], data / "raw")
    before = tree_digest(data)
    for out, says in (
        (data / "raw", "is the input"),
        (data, "contains the input"),
        (data / "raw" / "out.zarr", "lies inside the input"),
    ):
        code, _, err = run(["sync", str(data / "raw"), str(out), *SIZE, "--overwrite"], capsys)
        assert_refused(code, err, names=str(out), says=says)
    assert tree_digest(data) == before  # the raw recordings are untouched


def test_overwrite_refuses_a_folder_of_the_users_own_files(
    raw: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "thesis.tex").write_text("years of work")
    before = tree_digest(mine)
    code, _, err = run(["sync", str(raw["clean"]), str(mine), *SIZE, "--overwrite"], capsys)
    assert_refused(code, err, names=str(mine), says="not a store written by felt")
    assert tree_digest(mine) == before and not (tmp_path / "mine.partial").exists()


def test_overwrite_of_a_felt_store_keeps_the_old_one_until_the_new_one_is_complete(
    raw: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "out.zarr"
    assert run(["sync", str(raw["clean"]), str(out), *SIZE], capsys)[0] == 0
    old = ReplayBuffer.open(out).read("camera0_rgb")
    code, _, err = run(["sync", str(raw["clean"]), str(out), *SIZE], capsys)
    assert_refused(code, err, names=str(out), says="already exists")
    # an overwrite whose every episode is rejected replaces nothing
    broken = tmp_path / "raw"
    shutil.copytree(raw["broken"] / "video_empty", broken / "video_empty")
    assert run(["sync", str(broken), str(out), *SIZE, "--overwrite"], capsys)[0] == 1
    np.testing.assert_array_equal(ReplayBuffer.open(out).read("camera0_rgb"), old)
    assert run(["sync", str(raw["clean"]), str(out), *SIZE, "--size", "16", "--overwrite"], capsys)[0] == 0
    assert ReplayBuffer.open(out).row_shape("camera0_rgb") == (16, 16, 3)
    assert not list(tmp_path.glob("out.zarr.*"))  # no staging or replaced store left


def test_a_json_report_over_a_file_felt_did_not_write_is_refused(
    raw: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    notes = tmp_path / "notes.json"
    notes.write_text('{"mine": true}')
    code, _, err = run(
        ["sync", str(raw["clean"]), str(tmp_path / "o.zarr"), *SIZE, "--json", str(notes), "--overwrite"],
        capsys,
    )
    assert_refused(code, err, names=str(notes), says="not a JSON report written by felt")
    assert notes.read_text() == '{"mine": true}' and not (tmp_path / "o.zarr").exists()


def test_negative_latency_flag_is_refused_naming_the_flag(
    raw: dict[str, Path], tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, _, err = run(
        ["sync", str(raw["clean"]), str(tmp_path / "o.zarr"), "--rgb-latency", "-0.315"], capsys
    )
    assert code == 2 and "--rgb-latency must be a finite number of seconds >= 0, got -0.315" in err
    assert "Traceback" not in err and not (tmp_path / "o.zarr").exists()


# ---------------------------------------------------------------------- stores and checkpoints
@pytest.fixture
def store(clean_store: Path, tmp_path: Path) -> Path:
    """A copy of :func:`clean_store` to change."""
    out = tmp_path / "s.zarr"
    shutil.copytree(clean_store, out)
    return out


def test_a_store_with_inconsistent_episode_ends_is_refused_and_never_repaired(
    store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    ends = zarr.open_group(store, mode="r+")["meta/episode_ends"]
    n = int(ends[0])
    ends.resize((3,))
    ends[:] = [10, n, 20]  # the issue's [10, 40, 20]
    before = tree_digest(store)
    code, _, err = run(["augment", str(store), "--checkpoint", str(tmp_path / "x.pt")], capsys)
    assert_refused(code, err, names=str(store), says="not strictly increasing (entry 2 is 20 after")
    code, _, err = run(["metrics", str(store), str(store), "--pred-key", "robot0_eef_pos"], capsys)
    assert_refused(code, err, names=str(store), says="not strictly increasing")
    code, _, err = run(["train", str(store), "--out", str(tmp_path / "run")], capsys)
    assert_refused(code, err, names=str(store), says="not strictly increasing")
    assert tree_digest(store) == before


@pytest.mark.parametrize(
    "make, says",
    [
        (lambda p: p.write_text("not a store"), "not a readable Zarr store"),
        (lambda p: p.mkdir(), "not a readable Zarr store"),
        (
            lambda p: zarr.open_group(p, mode="w", zarr_format=2).create_array(
                "data/x", shape=(3,), dtype="f4"
            ),
            "no meta/episode_ends",
        ),
    ],
    ids=["a file", "an empty folder", "no episode_ends"],
)
def test_what_is_not_a_store_is_refused_by_every_reader(
    make: Callable[[Path], object], says: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "thing.zarr"
    make(path)
    before = tree_digest(path)
    for args in (
        ["augment", str(path), "--checkpoint", str(tmp_path / "x.pt")],
        ["metrics", str(path), str(path), "--gt-key", "other"],
        ["train", str(path), "--out", str(tmp_path / "run")],
        ["baseline", "zeros", str(path)],
    ):
        code, _, err = run(args, capsys)
        assert_refused(code, err, names=str(path), says=says)
    assert tree_digest(path) == before


def test_missing_keys_and_wrong_shapes_are_named(
    store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    code, _, err = run(
        ["augment", str(store), "--rgb-key", "camera1_rgb", "--checkpoint", str(tmp_path / "x.pt")], capsys
    )
    assert_refused(code, err, names=str(store), says="has no RGB key 'camera1_rgb'")
    code, _, err = run(
        ["augment", str(store), "--rgb-key", "camera0_tactile", "--checkpoint", str(tmp_path / "x.pt")],
        capsys,
    )
    assert_refused(code, err, names=str(store), says="not uint8 RGB images")
    code, _, err = run(["metrics", str(store), str(store), "--pred-key", "robot0_eef_pos"], capsys)
    assert_refused(code, err, names=str(store), says="rows of shape (3,)")


@pytest.mark.parametrize(
    "content, says",
    [(None, "no such checkpoint"), (b"not torch", "not a")],
    ids=["missing", "not a checkpoint"],
)
def test_a_bad_checkpoint_is_named(
    store: Path, tmp_path: Path, content: bytes | None, says: str, capsys: pytest.CaptureFixture[str]
) -> None:
    checkpoint = tmp_path / "best.pt"
    if content is not None:
        checkpoint.write_bytes(content)
    before = tree_digest(store)
    code, _, err = run(["augment", str(store), "--key", "generated", "--checkpoint", str(checkpoint)], capsys)
    assert code == 2 and str(checkpoint) in err and "Traceback" not in err
    assert says in err.lower()
    assert tree_digest(store) == before


def test_non_finite_predictions_are_refused_with_key_and_count_or_left_out_on_request(
    store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    rb = ReplayBuffer.open(store, "a")
    tactile = rb.read("camera0_tactile")
    pred = tactile.copy()
    pred[[3, 4], 0, :5] = np.nan
    pred[7, 2, 2] = np.inf
    writer = rb.add_key("pred", row_shape=(12, 64), dtype=np.float32)
    writer.append(pred)
    writer.finish()
    code, _, err = run(["metrics", str(store), str(store), "--pred-key", "pred", "--no-lpips"], capsys)
    assert_refused(
        code, err, names=str(store), says="prediction key 'pred' has 11 NaN or infinite values in 3 frames"
    )
    report = tmp_path / "m.json"
    code, out, _ = run(
        [
            "metrics",
            str(store),
            str(store),
            "--pred-key",
            "pred",
            "--no-lpips",
            "--allow-nonfinite",
            "--json",
            str(report),
        ],
        capsys,
    )
    assert code == 0 and "left out" in out
    result = json.loads(report.read_text())
    assert result["excluded_nonfinite_frames"] == {"prediction (pred)": 3, "frames left out": 3}
    assert result["n_frames"] == len(tactile) - 3
    assert result["overall"]["mae"]["value"] == pytest.approx(0.0, abs=1e-12)  # the rest equals the GT


def test_report_and_augment_outputs_refuse_a_users_folder(
    store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep")
    before = tree_digest(mine)
    code, _, err = run(
        [
            "metrics",
            str(store),
            str(store),
            "--gt-key",
            "camera0_tactile",
            "--pred-key",
            "camera0_tactile",
            "--report",
            str(mine),
            "--overwrite",
        ],
        capsys,
    )
    assert code == 2 and "Traceback" not in err
    code, _, err = run(
        ["augment", str(store), "--output", str(mine), "--overwrite", "--checkpoint", str(tmp_path / "x.pt")],
        capsys,
    )
    assert code == 2 and "Traceback" not in err
    assert tree_digest(mine) == before


def test_readers_never_write_and_augment_adds_only_its_key(
    store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    from helpers.micro_models import MICRO_ENCODER, MICRO_GENERATOR, make_checkpoint

    before = tree_digest(store)
    assert run(["inspect", str(store), "--json", "-"], capsys)[0] in (0, 1)
    code, _, err = run(
        ["metrics", str(store), str(store), "--pred-key", "camera0_tactile", "--gt-key", "camera0_tactile"],
        capsys,
    )
    assert code == 2  # the same key twice: refused, and nothing written either way
    assert tree_digest(store) == before
    checkpoint = make_checkpoint(tmp_path / "micro.pt", MICRO_ENCODER, MICRO_GENERATOR)
    assert run(["augment", str(store), "--key", "generated", "--checkpoint", str(checkpoint)], capsys)[0] == 0
    after = tree_digest(store)
    added = {name for name in after if name not in before}
    assert {name: after[name] for name in before} == before  # nothing that was there changed
    assert added and all(name.startswith("data/generated/") for name in added), sorted(added)
