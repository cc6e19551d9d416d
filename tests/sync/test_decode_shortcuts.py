"""`felt sync`'s decoding shortcuts store the same bytes as the long way round.

Two shortcuts (issue 29): decoding starts at the keyframe before the kept span instead of at the
first frame, and ArUco tags are looked for only in the crop widened by a margin instead of in the
whole frame. The store written with them must equal, file for file, the one written without them.
"""

from __future__ import annotations

import functools
import hashlib
import os
from pathlib import Path

import av
import pytest

from feltcli.frames import video as video_module
from feltcli.frames.cleanup import TagSearch
from feltcli.frames.video import FrameReader, probe_video
from feltcli.raw.demo import DemoConfig, generate_raw_dataset
from feltcli.raw.episode import find_episodes
from feltcli.sync import episode as episode_module
from feltcli.sync.dataset import sync_dataset

GOP = 8
LATE_START_S = 1.0
DURATION_S = 1.5  # the kept span: the last 0.5 s, past 3 whole GOPs of the video's 1 s before it


def _reencode_with_short_gop(path: Path) -> None:
    """Re-encode ``path`` with a keyframe every ``GOP`` frames (same frame count and stamps)."""
    source = path.with_name("source.mp4")
    path.rename(source)
    with av.open(str(source)) as src, av.open(str(path), "w") as out:
        stream_in = src.streams.video[0]
        options = {"crf": "20", "preset": "veryfast", "g": str(GOP), "keyint_min": str(GOP)}
        options["sc_threshold"] = "0"
        stream = out.add_stream("libx264", rate=stream_in.average_rate, options=options)
        stream.width, stream.height, stream.pix_fmt = stream_in.width, stream_in.height, "yuv420p"
        for n, frame in enumerate(src.decode(stream_in)):
            image = av.VideoFrame.from_ndarray(frame.to_ndarray(format="rgb24"), format="rgb24")
            image.pts, image.time_base = n, 1 / stream_in.average_rate
            out.mux(stream.encode(image))
        out.mux(stream.encode(None))
    source.unlink()


@pytest.fixture(
    scope="module",
    params=[(640, 480), (960, 540)],
    ids=["example-640x480", "wide-960x540"],
)
def late_start(tmp_path_factory: pytest.TempPathFactory, request: pytest.FixtureRequest) -> Path:
    """One example episode whose robot log starts 1 s after its video, which has short GOPs: at the
    example data's size and at a 16:9 size past the ArUco detection width (the tag search box is
    narrower than the frame and its edges fall on the detection's reduction factor, 2 here: the
    reduced frame is 1080p's at its factor of 4, at a quarter of its pixels)."""
    width, height = request.param
    raw = tmp_path_factory.mktemp("late") / "raw"
    config = DemoConfig(n_episodes=1, duration_s=DURATION_S, width=width, height=height, seed=4)
    generate_raw_dataset(raw, config)
    folder = raw / "episode_000"
    _reencode_with_short_gop(folder / "rgb.mp4")
    robot = folder / "robot.csv"
    lines = robot.read_text().splitlines()
    t0 = float(lines[1].split(",")[0])
    kept = [row for row in lines[1:] if float(row.split(",")[0]) >= t0 + LATE_START_S]
    robot.write_text("\n".join([lines[0], *kept]) + "\n")
    return raw


def _files(store: Path) -> dict[str, str]:
    """Hash of every chunk and array metadata file (attributes carry run times, so not those)."""
    out = {}
    for folder, _, names in os.walk(store):
        for name in names:
            if name in (".zattrs", ".zgroup"):
                continue
            path = Path(folder) / name
            out[str(path.relative_to(store))] = hashlib.sha1(path.read_bytes()).hexdigest()
    return out


def test_the_kept_span_starts_past_a_keyframe(late_start: Path) -> None:
    info = probe_video(late_start / "episode_000" / "rgb.mp4")
    assert info.keyframes.tolist()[:3] == [0, GOP, 2 * GOP]
    prepared = episode_module.prepare_episode(find_episodes(late_start)[0], episode_module.SyncSettings())
    assert prepared.alignment.frame_start >= 2 * GOP  # so the seek skips whole GOPs


def test_seeking_and_searching_tags_in_the_crop_store_the_same_bytes(
    late_start: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    skipped: list[int] = []  # frames each run decoded before the kept span
    original_close = video_module.FrameReader.close

    def close(self: FrameReader) -> None:
        skipped.append(self.skipped)
        original_close(self)

    monkeypatch.setattr(video_module.FrameReader, "close", close)
    fast = tmp_path / "fast.zarr"
    report = sync_dataset(late_start, fast, workers=1)
    assert report.frames_written > 0
    with monkeypatch.context() as patch:
        # the long way: decode from frame 0 and look for tags in the whole frame
        patch.setattr(FrameReader, "_seek_start", lambda self, frame_start: 0)
        whole_frame = functools.partial(TagSearch.around.__func__, TagSearch, margin=10.0)
        patch.setattr(episode_module.TagSearch, "around", whole_frame)
        slow = tmp_path / "slow.zarr"
        sync_dataset(late_start, slow, workers=1)
    assert skipped[0] < GOP <= 2 * GOP <= skipped[1]
    fast_files, slow_files = _files(fast), _files(slow)
    assert len(fast_files) > report.frames_written  # one chunk file per frame, and more
    assert fast_files == slow_files
    tags = [e["tags_inpainted"] for e in report.to_dict()["episodes"]]
    assert tags and tags[0] > 0  # the example's tags were found and painted both ways
