"""A video's own clock, for handheld recordings that carry no host time per frame.

Two clocks a GoPro recording really carries, each giving every frame's *capture* time:

- **Timecode** (UMI's ``umi/common/timecode_util.py``): the video stream's ``timecode`` tag (backed
  by a ``tmcd`` track) counts frames since midnight at the rounded frame rate (59.94 fps counts 60
  a second), so seconds since midnight = frames ÷ the stream's real ``average_rate``; the day is
  the one of ``creation_time``'s date or its neighbours that puts the first frame nearest to
  ``creation_time`` (:func:`timecode_start`). First frame = that midnight + those seconds, plus the
  camera clock offset (seconds added to the camera clock to get host time, UMI's
  ``calibrate_timecode_offset.py``).
- **QR clock** (Touch-in-the-Wild's ``02_cut_and_match.py``): a phone films the host time as a QR
  code; the first frame where one is read was captured at QR time + ``qr_latency`` (0.09 s).

Every other frame follows from its presentation stamp: ``t = anchor time + (pts − anchor pts) ·
time_base``. A clock that is present but unusable (a timecode without ``creation_time``, a QR text
that is not a time) raises :class:`ClockError` with the reason; an absent one returns ``None``.
"""

from __future__ import annotations

import datetime
from dataclasses import dataclass
from fractions import Fraction

import av
import numpy as np

from feltcli.base.defaults import QR_LATENCY_S, QR_SEARCH_S
from feltcli.base.errors import InputError
from feltcli.base.times import TimeTextError, parse_time_text
from feltcli.frames.video import VideoInfo

QR_DETECT_WIDTH = 960
"""Frames are reduced to at most this width before QR detection: a phone-sized code stays readable
and detection costs a fraction of full resolution."""


class ClockError(InputError):
    """A clock the video carries but that cannot time it (the message says why)."""


@dataclass(frozen=True)
class VideoClock:
    """Capture time ``anchor_time_s`` (host clock, epoch s) of the frame stamped ``anchor_pts``."""

    kind: str  # "timecode" | "qr"
    anchor_pts: int
    anchor_time_s: float
    detail: str  # what was read, for the report and the store's provenance

    def frame_times(self, info: VideoInfo) -> np.ndarray:
        """Capture time of every frame of ``info`` (presentation order)."""
        offset = (info.pts - self.anchor_pts).astype(np.float64) * float(info.time_base)
        return self.anchor_time_s + offset


def timecode_to_seconds(timecode: str, frame_rate: Fraction | float) -> float:
    """Seconds since midnight of a non-drop-frame ``HH:MM:SS:FF`` timecode at ``frame_rate``.

    Frames are counted at the rounded rate (29.97 → 30, 59.94 → 60) and divided by the real rate,
    as UMI does.
    """
    if ";" in timecode or "." in timecode:
        raise ClockError(f"timecode {timecode!r} is drop-frame, which felt does not read")
    try:
        hours, minutes, seconds, frames = (int(part) for part in timecode.split(":"))
    except ValueError:
        raise ClockError(f"timecode {timecode!r} is not HH:MM:SS:FF") from None
    rate = Fraction(frame_rate)
    count = (3600 * hours + 60 * minutes + seconds) * round(rate) + frames
    return float(count / rate)


HALF_DAY_S = 43200.0


@dataclass(frozen=True)
class TimecodeStart:
    """The camera-clock time of a timecode's first frame, and how its day was chosen."""

    time_s: float  # epoch seconds on the camera clock (no camera clock offset yet)
    day: datetime.date  # the timecode's day, in ``creation_time``'s zone
    note: str  # "" when the day is creation_time's and its zone is UTC; else what was decided


def timecode_start(timecode: str, frame_rate: Fraction | float, creation_time: str) -> TimecodeStart:
    """When the first frame of a ``timecode`` video dated by ``creation_time`` was captured.

    UMI (``stream_get_start_datetime``) adds the timecode's seconds since midnight to
    ``creation_time``'s date. A camera writes ``creation_time`` near the first frame (GoPro's own
    samples: 0.01 s and 1.1 s before it), so a take that starts at 23:59:59 can be dated the next
    day, and one that starts at 00:00:00.5 the day before: the day taken is the one of
    ``creation_time``'s date ± 1 that puts the first frame nearest to ``creation_time`` (within
    12 h of it), noted when it is not ``creation_time``'s own date.

    Zones: the timecode is the camera clock's time of day, and so is ``creation_time``.

    - ``Z`` (what every MP4 reader gives: the file stores seconds since 1904 with no zone) or
      ``+00:00``: the camera clock is read as UTC, as UMI does (a GoPro set to local time writes
      its local time with a ``Z``: ``camera_clock_offset_s`` is the correction).
    - No zone: the same, and the note says it (``creation_time has no zone: read as UTC``).
    - An offset (``+02:00``): the timecode is that zone's time of day, on that zone's date; the
      start is converted to UTC with the offset, and the note names it.
    """
    try:
        stamp = datetime.datetime.fromisoformat(creation_time.strip())
    except ValueError:
        raise ClockError(f"creation_time {creation_time!r} is not an ISO-8601 time") from None
    notes = []
    if stamp.tzinfo is None:
        stamp = stamp.replace(tzinfo=datetime.UTC)
        notes.append("creation_time has no zone: read as UTC")
    elif stamp.utcoffset():
        zone = stamp.strftime("%z")  # +0200
        notes.append(f"timecode read in creation_time's zone UTC{zone[:3]}:{zone[3:5]}")
    seconds = timecode_to_seconds(timecode, frame_rate)
    midnight = stamp.replace(hour=0, minute=0, second=0, microsecond=0)
    written_s = (stamp - midnight).total_seconds()
    days, written = 0, creation_time.strip()
    if seconds - written_s > HALF_DAY_S:
        days = -1
        notes.append(f"the day before creation_time {written}: the take started before midnight")
    elif written_s - seconds > HALF_DAY_S:
        days = 1
        notes.append(f"the day after creation_time {written}: the take started after midnight")
    midnight += datetime.timedelta(days=days)
    return TimecodeStart(midnight.timestamp() + seconds, midnight.date(), "; ".join(notes))


def timecode_clock(info: VideoInfo, *, camera_clock_offset_s: float = 0.0) -> VideoClock | None:
    """The timecode clock of ``info``'s video, ``None`` when it has no ``timecode`` tag.

    The tags are read from the video stream, else the ``tmcd`` data track, else the container (a
    GoPro file has them on all three; UMI reads the video stream's only).
    """
    with av.open(str(info.path)) as container:
        stream = container.streams.video[0]
        data_tracks = [s.metadata for s in container.streams if s.type == "data"]  # the tmcd track
        tags = [stream.metadata, *data_tracks, container.metadata]
        timecode = next((t["timecode"] for t in tags if t.get("timecode")), None)
        creation = next((t["creation_time"] for t in tags if t.get("creation_time")), None)
        rate = stream.average_rate
    if timecode is None:
        return None
    if creation is None:
        raise ClockError(
            f"the video has timecode {timecode} but no creation_time: its date is unknown", path=info.path
        )
    if not rate:
        raise ClockError("the video stream has no average frame rate to count its timecode", path=info.path)
    try:
        start = timecode_start(timecode, rate, creation)
    except ClockError as exc:
        raise ClockError(exc.problem, path=info.path) from None
    offset = f", camera clock offset {camera_clock_offset_s:+.3f} s" if camera_clock_offset_s else ""
    note = f" ({start.note})" if start.note else ""
    detail = f"timecode {timecode} at {float(rate):.3f} fps on {start.day.isoformat()}{note}{offset}"
    return VideoClock("timecode", int(info.pts[0]), start.time_s + camera_clock_offset_s, detail)


def qr_clock(
    info: VideoInfo, *, search_s: float = QR_SEARCH_S, latency_s: float = QR_LATENCY_S
) -> VideoClock | None:
    """The QR clock of ``info``'s video: the first QR code read in its first ``search_s`` seconds.

    Decodes frames only up to the first readable code (reduced grey, :data:`QR_DETECT_WIDTH`);
    ``None`` when there is none in the window. The first code read decides: one whose text is not
    a time is an error, not skipped (a wrong code on screen means a wrong set-up, not a clock).
    """
    import cv2

    detector = cv2.QRCodeDetector()
    first_pts = int(info.pts[0])
    horizon = first_pts + search_s / float(info.time_base)
    reduce = max(1, -(-info.width // QR_DETECT_WIDTH))
    width, height = info.width // reduce, info.height // reduce
    with av.open(str(info.path)) as container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        for frame in container.decode(stream):
            if frame.pts is None:
                continue
            if frame.pts > horizon:
                break
            grey = frame.to_ndarray(format="gray", width=width, height=height)
            text, _, _ = detector.detectAndDecode(grey)
            if not text:
                continue
            seconds = (frame.pts - first_pts) * float(info.time_base)
            try:
                shown = parse_time_text(text)
            except TimeTextError as exc:
                problem = f"the QR code read at {seconds:.2f} s is not a time: {exc}"
                raise ClockError(problem, path=info.path) from None
            detail = f"QR {text!r} at {seconds:.2f} s, latency {latency_s:.3f} s"
            return VideoClock("qr", int(frame.pts), shown + latency_s, detail)
    return None
