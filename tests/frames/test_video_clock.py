"""A video's own clock: GoPro timecode + creation_time (UMI's rule) and a filmed QR clock (TitW's)."""

from __future__ import annotations

import datetime
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np
import pytest

from feltcli.base.errors import InputError
from feltcli.base.times import TimeTextError, parse_time_text, read_time, read_times
from feltcli.frames.video import probe_video
from feltcli.frames.video_clock import ClockError, qr_clock, timecode_clock, timecode_to_seconds

DAY = datetime.datetime(2026, 3, 1, tzinfo=datetime.UTC).timestamp()


def _write_video(
    path: Path,
    n: int,
    *,
    rate: Fraction = Fraction(30),
    timecode: str | None = None,
    creation_time: str | None = None,
    qr: dict[int, str] | None = None,
    size: tuple[int, int] = (320, 240),
) -> Path:
    width, height = size
    with av.open(str(path), "w") as container:
        if creation_time is not None:
            container.metadata["creation_time"] = creation_time
        stream = container.add_stream("libx264", rate=rate)
        stream.width, stream.height, stream.pix_fmt = width, height, "yuv420p"
        stream.options = {"crf": "10"}
        if timecode is not None:
            stream.metadata["timecode"] = timecode
        encoder = cv2.QRCodeEncoder.create()
        for i in range(n):
            image = np.full((height, width, 3), 40 + (i * 7) % 150, np.uint8)
            if qr and i in qr:
                code = encoder.encode(qr[i])
                scale = min(height, width) * 3 // 4 // code.shape[0]
                big = cv2.resize(code, None, fx=scale, fy=scale, interpolation=cv2.INTER_NEAREST)
                big = np.pad(big, 2 * scale, constant_values=255)
                image[: big.shape[0], : big.shape[1]] = big[..., None]
            for packet in stream.encode(av.VideoFrame.from_ndarray(image, format="rgb24")):
                container.mux(packet)
        for packet in stream.encode():
            container.mux(packet)
    return path


# ------------------------------------------------------------------ times as text
def test_epoch_iso_and_umi_qr_texts_read_as_the_same_epoch_seconds() -> None:
    t = DAY + 12 * 3600 + 0.25
    assert parse_time_text(f"{t:.6f}") == pytest.approx(t, abs=1e-6)
    assert parse_time_text("2026-03-01T12:00:00.250000Z") == pytest.approx(t, abs=1e-6)
    assert parse_time_text("2026-03-01T13:00:00.25+01:00") == pytest.approx(t, abs=1e-6)
    assert parse_time_text("#260301120000.250000") == pytest.approx(t, abs=1e-6)


@pytest.mark.parametrize("text", ["2026-03-01T12:00:00", "hello", "nan", "https://example.com"])
def test_texts_that_are_not_times_or_have_no_zone_are_refused(text: str) -> None:
    with pytest.raises(TimeTextError):
        parse_time_text(text)


def test_a_list_of_times_is_all_numbers_or_all_iso_never_a_mix(tmp_path: Path) -> None:
    iso = ["2026-03-01T00:00:00Z", "2026-03-01T00:00:00.5Z"]
    assert read_times(iso, what="times").tolist() == [DAY, DAY + 0.5]
    assert read_times([1.0, 2], what="times").dtype == np.float64
    with pytest.raises(InputError, match="mix ISO texts and numbers"):
        read_times([*iso, 3.0], what="times", path=tmp_path)
    with pytest.raises(InputError, match="mix numbers and texts"):
        read_times([3.0, *iso], what="times")
    with pytest.raises(InputError, match="item 1"):
        read_times(["2026-03-01T00:00:00Z", "soon"], what="times")
    assert read_time("2026-03-01T00:00:01Z", what="video_start_time") == DAY + 1
    with pytest.raises(InputError, match="video_start_time"):
        read_time(True, what="video_start_time")


# ------------------------------------------------------------------ timecode
def test_timecode_counts_frames_at_the_rounded_rate_divided_by_the_real_rate() -> None:
    # 59.94 fps: 60 frames a second are counted, each 1001/60000 s long
    ntsc = Fraction(60000, 1001)
    assert timecode_to_seconds("00:00:01:00", ntsc) == pytest.approx(60 * 1001 / 60000)
    assert timecode_to_seconds("10:00:05:12", ntsc) == pytest.approx((36005 * 60 + 12) * 1001 / 60000)
    assert timecode_to_seconds("10:00:05:12", 30) == pytest.approx(36005 + 12 / 30)
    with pytest.raises(ClockError, match="drop-frame"):
        timecode_to_seconds("10:00:05;12", ntsc)
    with pytest.raises(ClockError, match="HH:MM:SS:FF"):
        timecode_to_seconds("10:00", 30)


def test_timecode_clock_times_every_frame_from_date_timecode_offset_and_pts(tmp_path: Path) -> None:
    ntsc = Fraction(60000, 1001)
    video = _write_video(
        tmp_path / "tc.mp4", 20, rate=ntsc, timecode="10:00:05:12", creation_time="2026-03-01T10:00:06Z"
    )
    info = probe_video(video)
    clock = timecode_clock(info, camera_clock_offset_s=-0.25)
    assert clock is not None and clock.kind == "timecode"
    first = DAY + (36005 * 60 + 12) * 1001 / 60000 - 0.25
    expected = first + np.arange(20) * 1001 / 60000
    np.testing.assert_allclose(clock.frame_times(info), expected, atol=1e-6)
    assert "10:00:05:12" in clock.detail and "-0.250 s" in clock.detail


def test_timecode_without_creation_time_is_refused_and_no_timecode_is_no_clock(tmp_path: Path) -> None:
    info = probe_video(_write_video(tmp_path / "a.mp4", 3, timecode="01:02:03:04"))
    with pytest.raises(ClockError, match="no creation_time"):
        timecode_clock(info)
    assert timecode_clock(probe_video(_write_video(tmp_path / "b.mp4", 3))) is None


# ------------------------------------------------------------------ QR clock
def test_qr_clock_anchors_the_first_readable_code_plus_latency(tmp_path: Path) -> None:
    shown = DAY + 3600.5
    video = _write_video(tmp_path / "qr.mp4", 30, qr={i: f"{shown:.6f}" for i in range(12, 18)})
    info = probe_video(video)
    clock = qr_clock(info, latency_s=0.09)
    assert clock is not None and clock.kind == "qr"
    times = clock.frame_times(info)
    assert times[12] == pytest.approx(shown + 0.09, abs=1e-6)
    np.testing.assert_allclose(np.diff(times), 1 / 30, atol=1e-6)
    assert "0.40 s" in clock.detail  # frame 12 at 30 fps


def test_qr_clock_reads_iso_text_and_finds_nothing_beyond_the_search_window(tmp_path: Path) -> None:
    video = _write_video(tmp_path / "iso.mp4", 30, qr={20: "2026-03-01T01:00:00.500000Z"})
    info = probe_video(video)
    clock = qr_clock(info, latency_s=0.0)
    assert clock is not None and clock.frame_times(info)[20] == pytest.approx(DAY + 3600.5, abs=1e-6)
    assert qr_clock(info, search_s=0.5) is None  # the code is at 0.67 s


def test_a_qr_code_that_is_not_a_time_is_a_named_rejection(tmp_path: Path) -> None:
    info = probe_video(_write_video(tmp_path / "url.mp4", 8, qr={2: "https://example.com"}))
    with pytest.raises(ClockError, match=r"QR code read at 0\.07 s is not a time"):
        qr_clock(info)
