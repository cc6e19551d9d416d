"""Video decoding with PyAV on small MP4s written by the test: frame times, order, crop geometry, errors."""

from __future__ import annotations

import dataclasses
import threading
from fractions import Fraction
from pathlib import Path

import av
import numpy as np
import pytest

from feltcli.base.errors import InputError
from feltcli.frames.cleanup import CropBox, TagSearch
from feltcli.frames.video import FrameReader, VideoInfo, estimate_frame_count, frame_times, probe_video

WIDTH, HEIGHT, FPS, N_FRAMES = 96, 64, 30, 12
GREEN, BLUE, RED = (0, 200, 0), (0, 0, 200), (200, 0, 0)
# the crop widened past the frame's edges: the whole frame's luma, halved once
WHOLE_FRAME_LUMA = TagSearch.around(CropBox.centered(WIDTH, HEIGHT), WIDTH, HEIGHT, factor=2, margin=1.0)


def frame_image(i: int) -> np.ndarray:
    """Red outside the centre square (x < 16 or x >= 80), green | blue inside; row 0..7 encode ``i``."""
    img = np.zeros((HEIGHT, WIDTH, 3), dtype=np.uint8)
    img[:, :] = RED
    img[:, 16:48] = GREEN
    img[:, 48:80] = BLUE
    img[:8, 16:80] = 10 + 20 * i  # grey level = frame number
    return img


def write_mp4(path: Path, n_frames: int = N_FRAMES) -> Path:
    with av.open(str(path), "w") as container:
        stream = container.add_stream("libx264", rate=FPS, options={"qp": "0", "preset": "ultrafast"})
        stream.width, stream.height, stream.pix_fmt = WIDTH, HEIGHT, "yuv420p"
        for i in range(n_frames):
            container.mux(stream.encode(av.VideoFrame.from_ndarray(frame_image(i), format="rgb24")))
        container.mux(stream.encode(None))
    return path


@pytest.fixture(scope="module")
def video(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_mp4(tmp_path_factory.mktemp("video") / "rgb.mp4")


def test_probe_reads_size_codec_and_every_frame_stamp(video: Path) -> None:
    info = probe_video(video)
    assert (info.width, info.height, info.codec, info.n_frames) == (WIDTH, HEIGHT, "h264", N_FRAMES)
    np.testing.assert_allclose(
        info.pts_seconds() - info.pts_seconds()[0], np.arange(N_FRAMES) / FPS, atol=1e-6
    )
    assert estimate_frame_count(video) == N_FRAMES


def test_frame_times_from_start_time_and_pts_or_from_the_timestamp_file(video: Path) -> None:
    info = probe_video(video)
    times = frame_times(info, rgb_timestamps=None, video_start_time=1000.0)
    np.testing.assert_allclose(times, 1000.0 + info.pts_seconds())
    stamps = 5.0 + np.arange(N_FRAMES) * 0.02
    np.testing.assert_array_equal(frame_times(info, rgb_timestamps=stamps, video_start_time=1000.0), stamps)
    with pytest.raises(InputError, match=r"rgb_timestamps.npy has 11 times for the 12 frames of .*\.mp4"):
        frame_times(info, rgb_timestamps=stamps[:-1], video_start_time=None)
    longer = np.r_[stamps, stamps[-1] + np.arange(1, 72) * 0.02]  # the recorder saw 83 frames
    with pytest.raises(
        InputError, match=r"\.mp4 looks truncated: 12 decodable frames, rgb_timestamps.npy has 83"
    ):
        frame_times(info, rgb_timestamps=longer, video_start_time=None)
    with pytest.raises(InputError, match="neither rgb_timestamps.npy nor meta.json video_start_time"):
        frame_times(info, rgb_timestamps=None, video_start_time=None)


def test_frames_come_in_order_cropped_to_the_centre_square_and_resized(video: Path) -> None:
    info = probe_video(video)
    with FrameReader(info, size=32) as reader:
        frames = list(reader.frames(3, 7))
    assert [f.index for f in frames] == [3, 4, 5, 6]
    for f in frames:
        assert f.image.shape == (32, 32, 3) and f.image.dtype == np.uint8 and f.luma is None
        grey = f.image[:3, :, :].mean()
        assert grey == pytest.approx(10 + 20 * f.index, abs=4)
    body = frames[0].image[8:]
    # The red columns outside the square are cut; the square's left half is green, its right half blue.
    np.testing.assert_allclose(body[:, :14].mean(axis=(0, 1)), GREEN, atol=8)
    np.testing.assert_allclose(body[:, 18:].mean(axis=(0, 1)), BLUE, atol=8)


def test_a_reader_without_a_size_hands_out_native_frames_and_refuses_to_convert(video: Path) -> None:
    info = probe_video(video)
    with FrameReader(info) as reader:
        decoded = list(reader.decoded(2, 5))
        assert [i for i, _ in decoded] == [2, 3, 4]
        assert all((f.width, f.height, f.format.name) == (WIDTH, HEIGHT, "yuv420p") for _, f in decoded)
        with pytest.raises(ValueError, match="no output size"):
            next(reader.frames(0, 1))


def test_reduced_luma_for_tag_detection(video: Path) -> None:
    info = probe_video(video)
    with FrameReader(info, size=32, luma_search=WHOLE_FRAME_LUMA) as reader:
        frame = next(reader.frames(0, 1))
    assert (
        frame.luma is not None
        and frame.luma.shape == (HEIGHT // 2, WIDTH // 2)
        and frame.luma.dtype == np.uint8
    )


def test_map_frames_in_worker_threads_equals_the_serial_path_in_order(video: Path) -> None:
    info = probe_video(video)
    threads: set[str] = set()

    def grey(frame):  # runs in the pool's threads
        threads.add(threading.current_thread().name)
        return frame.index, frame.image.copy(), frame.luma.copy()

    with FrameReader(info, size=32, luma_search=WHOLE_FRAME_LUMA) as reader:
        serial = list(reader.map_frames(2, 11, grey, workers=1))
    with FrameReader(info, size=32, luma_search=WHOLE_FRAME_LUMA) as reader:
        pooled = list(reader.map_frames(2, 11, grey, workers=3))
    assert [i for i, _, _ in pooled] == list(range(2, 11))
    for (_, image_a, luma_a), (_, image_b, luma_b) in zip(serial, pooled, strict=True):
        np.testing.assert_array_equal(image_a, image_b)
        np.testing.assert_array_equal(luma_a, luma_b)
    assert any(name.startswith("felt-frame") for name in threads)


def test_map_frames_raises_decoding_errors_and_the_functions_own(video: Path) -> None:
    info = probe_video(video)
    longer = dataclasses.replace(info, pts=np.arange(20))
    with FrameReader(longer, size=16) as reader, pytest.raises(InputError, match="ended after 12 decoded"):
        list(reader.map_frames(0, 20, lambda f: f.index, workers=2))

    def fail_at_5(frame):
        if frame.index == 5:
            raise ValueError("boom at 5")
        return frame.index

    with FrameReader(info, size=16) as reader, pytest.raises(ValueError, match="boom at 5"):
        list(reader.map_frames(0, 12, fail_at_5, workers=2))


def test_a_video_with_fewer_frames_than_announced_is_an_error(video: Path) -> None:
    info = probe_video(video)
    longer = VideoInfo(
        path=info.path,
        width=info.width,
        height=info.height,
        codec=info.codec,
        pix_fmt=info.pix_fmt,
        time_base=Fraction(info.time_base),
        pts=np.arange(20),
    )
    with (
        FrameReader(longer, size=16) as reader,
        pytest.raises(InputError, match="ended after 12 decoded frames"),
    ):
        list(reader.frames(0, 20))


def test_truncated_missing_and_non_video_files_are_input_errors(video: Path, tmp_path: Path) -> None:
    truncated = tmp_path / "truncated.mp4"
    truncated.write_bytes(video.read_bytes()[: video.stat().st_size // 2])
    with pytest.raises(InputError, match="not a readable video") as info:
        probe_video(truncated)
    assert info.value.path == str(truncated)
    with pytest.raises(InputError, match="missing video file"):
        probe_video(tmp_path / "nope.mp4")
    text = tmp_path / "text.mp4"
    text.write_text("hello")
    with pytest.raises(InputError, match="not a readable video"):
        probe_video(text)
    assert estimate_frame_count(text) == 0


def write_short_gop_mp4(path: Path, n_frames: int, gop: int) -> Path:
    """Like :func:`write_mp4` with a keyframe every ``gop`` frames (and no scene-cut keyframes)."""
    with av.open(str(path), "w") as container:
        options = {"qp": "0", "preset": "ultrafast", "g": str(gop), "keyint_min": str(gop)}
        options["sc_threshold"] = "0"
        stream = container.add_stream("libx264", rate=FPS, options=options)
        stream.width, stream.height, stream.pix_fmt = WIDTH, HEIGHT, "yuv420p"
        for i in range(n_frames):
            container.mux(stream.encode(av.VideoFrame.from_ndarray(frame_image(i % 12), format="rgb24")))
        container.mux(stream.encode(None))
    return path


def test_decoding_a_late_span_starts_at_the_keyframe_before_it(tmp_path: Path) -> None:
    info = probe_video(write_short_gop_mp4(tmp_path / "gop.mp4", n_frames=48, gop=10))
    assert info.keyframes.tolist() == [0, 10, 20, 30, 40]
    with FrameReader(info, size=32) as reader:
        late = [(f.index, f.image) for f in reader.frames(25, 37)]
        assert reader.skipped == 5  # frames 20..24, not 0..24
    with FrameReader(info, size=32) as reader:
        whole = [(f.index, f.image) for f in reader.frames(0, 37)][25:]
    assert [i for i, _ in late] == list(range(25, 37))
    for (_, a), (_, b) in zip(late, whole, strict=True):
        np.testing.assert_array_equal(a, b)


def test_a_span_starting_before_the_second_keyframe_is_decoded_from_the_start(tmp_path: Path) -> None:
    info = probe_video(write_short_gop_mp4(tmp_path / "gop.mp4", n_frames=24, gop=10))
    with FrameReader(info, size=32) as reader:
        assert [f.index for f in reader.frames(7, 12)] == list(range(7, 12))
        assert reader.skipped == 7


def test_after_a_seek_frames_whose_stamps_are_unlisted_are_counted_from_the_start(tmp_path: Path) -> None:
    info = probe_video(write_short_gop_mp4(tmp_path / "gop.mp4", n_frames=48, gop=10))
    shifted = dataclasses.replace(info, pts=info.pts + 1)  # the demuxer's list no longer matches
    with FrameReader(shifted, size=32) as reader:
        late = [(f.index, f.image) for f in reader.frames(25, 37)]
        assert reader.skipped == 25  # fell back to decoding from the first frame
    with FrameReader(info, size=32) as reader:
        whole = [f.image for f in reader.frames(0, 37)][25:]
    assert [i for i, _ in late] == list(range(25, 37))
    for (_, a), b in zip(late, whole, strict=True):
        np.testing.assert_array_equal(a, b)
