"""A video's own clock: GoPro timecode + creation_time (UMI's rule) and a filmed QR clock (TitW's)."""

from __future__ import annotations

import datetime
import json
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np
import pytest

from feltcli.base.errors import InputError
from feltcli.base.times import TimeTextError, parse_time_text, read_time, read_times
from feltcli.frames.video import probe_video
from feltcli.frames.video_clock import (
    ClockError,
    qr_clock,
    timecode_clock,
    timecode_start,
    timecode_to_seconds,
)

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


def test_a_frame_opencv_cannot_decode_is_a_frame_without_a_code_not_a_crash(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """OpenCV's detector raises cv2.error ("Invalid QR code source points", contour area 0) on
    some frames of a take with no filmed clock (seen on a camera1 of the bimanual example under CI
    load); the scan goes on past such a frame."""
    shown = DAY + 3600.5
    video = _write_video(tmp_path / "qr.mp4", 30, qr={i: f"{shown:.6f}" for i in range(12, 18)})
    real = cv2.QRCodeDetector()
    calls = [0]

    class Degenerate:
        def detectAndDecode(self, image: np.ndarray):  # noqa: ANN201, N802  (OpenCV's name)
            calls[0] += 1
            if calls[0] <= 3:  # the first probes hit the degenerate candidate
                raise cv2.error("Invalid QR code source points")
            return real.detectAndDecode(image)

    monkeypatch.setattr(cv2, "QRCodeDetector", Degenerate)
    info = probe_video(video)
    clock = qr_clock(info, latency_s=0.09)
    assert calls[0] > 3 and clock is not None
    assert clock.frame_times(info)[12] == pytest.approx(shown + 0.09, abs=1e-6)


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


# ------------------------------------------------------------------ the timecode's day and zone
@pytest.mark.parametrize(
    ("timecode", "creation_time", "start", "note"),
    [
        # a take that starts before midnight, its creation_time written after it: the day before
        ("23:59:58:15", "2026-03-02T00:00:03Z", DAY + 86398.5, "the day before creation_time"),
        # a take that starts after midnight, creation_time a second before it (as karma.mp4's): the day after
        ("00:00:00:15", "2026-02-28T23:59:59Z", DAY + 0.5, "the day after creation_time"),
        # both on one day, creation_time 11 h 59 min later: that day, nothing noted
        ("00:00:30:00", "2026-03-01T12:00:00Z", DAY + 30.0, ""),
        ("10:00:05:12", "2026-03-01T10:00:06+00:00", DAY + 36005.4, ""),
    ],
)
def test_the_timecode_day_is_the_one_nearest_creation_time(
    timecode: str, creation_time: str, start: float, note: str
) -> None:
    got = timecode_start(timecode, 30, creation_time)
    assert got.time_s == pytest.approx(start, abs=1e-6)
    assert note in got.note and bool(got.note) == bool(note)
    assert got.day == datetime.datetime.fromtimestamp(start, datetime.UTC).date()


def test_a_zone_offset_makes_the_timecode_that_zones_time_of_day_and_no_zone_is_said() -> None:
    zoned = timecode_start("10:00:00:00", 30, "2026-03-01T10:00:01+02:00")
    assert zoned.time_s == DAY + 8 * 3600  # 10:00 at UTC+2 is 08:00 UTC
    assert "zone UTC+02:00" in zoned.note
    # the zone's own date decides: 00:30 on 1 March at UTC+2 is 22:30 UTC on 28 February
    early = timecode_start("00:30:00:00", 30, "2026-03-01T00:30:02+02:00")
    assert early.time_s == DAY - 1.5 * 3600 and early.day == datetime.date(2026, 3, 1)
    west = timecode_start("23:30:00:00", 30, "2026-02-28T23:30:02-05:00")
    assert west.time_s == DAY + 4.5 * 3600 and "UTC-05:00" in west.note
    bare = timecode_start("10:00:00:00", 30, "2026-03-01T10:00:01")
    assert bare.time_s == DAY + 36000 and bare.note == "creation_time has no zone: read as UTC"
    with pytest.raises(ClockError, match="not an ISO-8601 time"):
        timecode_start("10:00:00:00", 30, "1 March 2026")


def test_a_take_started_before_midnight_and_written_after_it_is_timed_on_its_own_day(tmp_path: Path) -> None:
    video = _write_video(
        tmp_path / "late.mp4", 6, timecode="23:59:59:28", creation_time="2026-03-02T00:00:01.000000Z"
    )
    info = probe_video(video)
    clock = timecode_clock(info)
    assert clock is not None
    expected = DAY + 86399 + 28 / 30 + np.arange(6) / 30  # 23:59:59.933 on 1 March
    np.testing.assert_allclose(clock.frame_times(info), expected, atol=1e-6)
    assert clock.frame_times(info)[2] >= DAY + 86400  # the take runs into 2 March
    assert "on 2026-03-01 (the day before creation_time 2026-03-02T00:00:01.000000Z" in clock.detail


# ------------------------------------------------------------------ GoPro's own sample files
# tests/fixtures/gopro_samples.json: the metadata of gopro/gpmf-parser's samples/karma.mp4 and
# samples/max-heromode.mp4 (HERO5 Black on a Karma, MAX in hero mode; 29.97 fps, a 'GoPro TCD' tmcd
# track), read once with PyAV, ffprobe and felt's probe_video; the MP4s themselves are not needed.
GOPRO = json.loads((Path(__file__).parents[1] / "fixtures" / "gopro_samples.json").read_text())["samples"]


def _umi_start_s(timecode: str, frame_rate: Fraction, creation_time: str) -> float:
    """UMI's ``stream_get_start_datetime`` (real-stanford/universal_manipulation_interface,
    ``umi/common/timecode_util.py``) as written there, its naive datetime read as UTC."""
    h, m, s, f = (int(x) for x in timecode.split(":"))
    seconds = float(((3600 * h + 60 * m + s) * round(frame_rate) + f) / frame_rate)
    created = datetime.datetime.strptime(creation_time, r"%Y-%m-%dT%H:%M:%S.%fZ")
    start = created.replace(hour=0, minute=0, second=0, microsecond=0) + datetime.timedelta(seconds=seconds)
    return start.replace(tzinfo=datetime.UTC).timestamp()


@pytest.mark.parametrize("name", sorted(GOPRO))
def test_gopro_samples_start_where_umis_rule_puts_them(name: str) -> None:
    sample = GOPRO[name]
    video = sample["video"]
    [tmcd] = [t for t in sample["tracks"] if t.get("handler_name") == "GoPro TCD"]
    stream = sample["tracks"][0]
    rate = Fraction(video["average_rate"])
    assert rate == Fraction(30000, 1001) and tmcd["codec_tag"] == "tmcd"
    # the tmcd track: one sample over the whole video holding the first frame's count at 30 a second
    assert tmcd["frames"] == 1 and tmcd["duration_ts"] == stream["duration_ts"]
    h, m, s, f = (int(x) for x in stream["timecode"].split(":"))
    assert sample["tmcd_sample"]["frame_count"] == (3600 * h + 60 * m + s) * 30 + f
    assert video["pts_steps"] == [3003] and video["time_base"] == "1/90000"  # 1001/30000 s a frame
    umi = _umi_start_s(stream["timecode"], rate, stream["creation_time"])
    felt = timecode_start(stream["timecode"], rate, stream["creation_time"])
    assert felt.time_s == pytest.approx(umi, abs=1e-6) and felt.note == ""
    assert sample["felt_start_s"] == pytest.approx(umi, abs=1e-6)  # felt's reader on the real file
    # the camera wrote creation_time at the start (to the whole second, up to 1.2 s before the
    # first frame the timecode gives): why the nearest day is creation_time's own away from midnight
    created = datetime.datetime.fromisoformat(stream["creation_time"]).timestamp()
    assert 0.0 <= umi - created < 1.2


@pytest.mark.parametrize("name", sorted(GOPRO))
def test_a_gopro_sample_moved_to_just_after_midnight_is_dated_a_day_after_umis_rule(name: str) -> None:
    # the same camera 19 h later: its first frame 0.4 s after midnight, creation_time written as in
    # the sample (to the second, before the first frame): 23:59:59 of the day before
    stream = GOPRO[name]["tracks"][0]
    rate = Fraction(GOPRO[name]["video"]["average_rate"])
    day = stream["creation_time"][:10]
    creation = f"{day}T23:59:59.000000Z"
    felt = timecode_start("00:00:00:12", rate, creation)
    umi = _umi_start_s("00:00:00:12", rate, creation)
    assert felt.time_s == pytest.approx(umi + 86400, abs=1e-6)  # UMI's date is a day early here
    midnight = datetime.datetime.fromisoformat(f"{day}T00:00:00+00:00").timestamp() + 86400
    assert felt.time_s == pytest.approx(midnight + 12 * 1001 / 30000, abs=1e-6)


@pytest.mark.parametrize("name", sorted(GOPRO))
def test_felts_reader_times_a_video_tagged_as_a_gopro_sample_by_umis_rule(name: str, tmp_path: Path) -> None:
    stream = GOPRO[name]["tracks"][0]
    rate = Fraction(GOPRO[name]["video"]["average_rate"])
    video = _write_video(
        tmp_path / name, 9, rate=rate, timecode=stream["timecode"], creation_time=stream["creation_time"]
    )
    info = probe_video(video)
    clock = timecode_clock(info)
    assert clock is not None
    umi = _umi_start_s(stream["timecode"], rate, stream["creation_time"])
    np.testing.assert_allclose(clock.frame_times(info), umi + np.arange(9) * 1001 / 30000, atol=1e-6)
    assert clock.detail == GOPRO[name]["felt_detail"]
