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
import itertools
from collections.abc import Iterator
from dataclasses import dataclass
from fractions import Fraction
from typing import Any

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


QR_PROBE_INTERVAL_S = 0.2
"""When a QR code is only probed for (`felt sync --clock auto` on a video that has a timecode too),
detection runs on one frame in this many seconds until a code is read (every k-th frame, at least
every frame): a code filmed for longer (Touch-in-the-Wild films it for about a second) is never
missed, and a video without one costs the decode of the window plus one detection in 12 frames at
60 fps (a detection costs several decodes). The first readable frame is then found among the frames
skipped before the hit. Where the QR is the only clock, every frame is tried."""

BLACK_LUMA = 10.0
"""A frame whose mean luma (full range 0..255) is under this is black: the covered lens that marks
the end of Touch-in-the-Wild's lead-in (``02_cut_and_match.py``'s ``--black_threshold``)."""

LEAD_IN_GAP_S = 1.0
"""The lead-in's black stretch must start within this of the last frame that showed a code: a dark
frame later is the demonstration's. With no black frame by then, the lead-in ends at the last code."""


@dataclass(frozen=True)
class LeadIn:
    """The frames before the demonstration in a QR-timed video: the QR clock and the black stretch
    after it. ``frames`` is the index of the first demonstration frame (how many to drop)."""

    frames: int
    last_code_frame: int  # the last frame showing a readable code (before the black stretch)
    black_frames: int  # the black stretch right after it (0: none)

    @property
    def detail(self) -> str:
        black = f" and {self.black_frames} black" if self.black_frames else ", no black stretch"
        return f"lead-in {self.frames} frames (QR up to frame {self.last_code_frame}{black})"


@dataclass(frozen=True)
class QrReading:
    """A video's QR clock and, when it was looked for, its lead-in."""

    clock: VideoClock
    lead_in: LeadIn | None


def qr_clock(
    info: VideoInfo, *, search_s: float = QR_SEARCH_S, latency_s: float = QR_LATENCY_S
) -> VideoClock | None:
    """The QR clock of ``info``'s video: the first QR code read in its first ``search_s`` seconds.

    Decodes frames only up to the first readable code (reduced grey, :data:`QR_DETECT_WIDTH`; one
    frame in :data:`QR_PROBE_INTERVAL_S` probed, then the first readable among those skipped);
    ``None`` when there is none in the window. The first code read decides: one whose text is not a
    time is an error, not skipped (a wrong code on screen means a wrong set-up, not a clock).
    """
    reading = read_qr(info, search_s=search_s, latency_s=latency_s, lead_in=False)
    return None if reading is None else reading.clock


def read_qr(
    info: VideoInfo,
    *,
    search_s: float = QR_SEARCH_S,
    latency_s: float = QR_LATENCY_S,
    lead_in: bool = True,
    probe_interval_s: float = 0.0,
) -> QrReading | None:
    """:func:`qr_clock`, and with ``lead_in`` the frames before the demonstration (:class:`LeadIn`).

    ``probe_interval_s`` (e.g. :data:`QR_PROBE_INTERVAL_S`): look for the first code on one frame in
    that many seconds, then refine to the exact frame (0: every frame).

    The lead-in is every frame up to the last one showing a readable code, and the black stretch
    (mean luma under :data:`BLACK_LUMA`) that starts within :data:`LEAD_IN_GAP_S` of it. A video
    black from there to its end has no demonstration: a :class:`ClockError` says so.
    """
    import cv2

    with av.open(str(info.path)) as container:
        stream = container.streams.video[0]
        stream.thread_type = "AUTO"
        scan = _QrScan(info, cv2.QRCodeDetector(), probe_interval_s)
        frames = scan.indexed(container.decode(stream))
        found = scan.first_code(frames, search_s)
        if found is None:
            return None
        index, text = found
        seconds = (int(info.pts[index]) - int(info.pts[0])) * float(info.time_base)
        try:
            shown = parse_time_text(text)
        except TimeTextError as exc:
            problem = f"the QR code read at {seconds:.2f} s is not a time: {exc}"
            raise ClockError(problem, path=info.path) from None
        detail = f"QR {text!r} at {seconds:.2f} s, latency {latency_s:.3f} s"
        clock = VideoClock("qr", int(info.pts[index]), shown + latency_s, detail)
        return QrReading(clock, scan.lead_in(frames, index) if lead_in else None)


class _QrScan:
    """One pass over a video's frames in order: QR codes probed every k-th frame, then refined to
    the exact frame among the k-1 skipped (kept undecoded-to-grey in a short buffer)."""

    def __init__(self, info: VideoInfo, detector: Any, probe_interval_s: float):
        self.info = info
        self.detector = detector
        reduce = max(1, -(-info.width // QR_DETECT_WIDTH))
        self.size = (info.width // reduce, info.height // reduce)
        frame_s = float(np.median(np.diff(info.pts))) * float(info.time_base) if info.n_frames > 1 else 1.0
        self.rate = 1.0 / frame_s  # frames per second
        self.step = max(1, int(probe_interval_s * self.rate))
        self.skipped: list[tuple[int, av.VideoFrame]] = []  # frames since the last probe, in order

    def indexed(self, decoded: Iterator[av.VideoFrame]) -> Iterator[tuple[int, av.VideoFrame]]:
        for frame in decoded:
            if frame.pts is not None:
                yield int(np.searchsorted(self.info.pts, frame.pts)), frame

    def grey(self, frame: av.VideoFrame) -> np.ndarray:
        width, height = self.size
        return frame.to_ndarray(format="gray", width=width, height=height)

    def code(self, frame: av.VideoFrame) -> str:
        """The text of the code ``frame`` shows, '' for none. OpenCV raises on a candidate whose
        corners are degenerate ("Invalid QR code source points": contour area 0), which some
        frames of a take without a filmed clock give: such a frame shows no readable code."""
        import cv2

        try:
            text, _, _ = self.detector.detectAndDecode(self.grey(frame))
        except cv2.error:
            return ""
        return text

    def first_code(
        self, frames: Iterator[tuple[int, av.VideoFrame]], search_s: float
    ) -> tuple[int, str] | None:
        """The first frame (index, text) showing a readable code in the first ``search_s`` s."""
        horizon = int(self.info.pts[0]) + search_s / float(self.info.time_base)
        self.skipped = []
        for index, frame in frames:
            if frame.pts > horizon:
                break
            if index % self.step and index < self.info.n_frames - 1:
                self.skipped.append((index, frame))
                continue
            text = self.code(frame)
            if text:
                earlier = self._first_among(self.skipped)
                self.skipped.append((index, frame))  # the lead-in goes on from the first code
                return earlier or (index, text)
            self.skipped = []
        return self._first_among(self.skipped)

    def _first_among(self, frames: list[tuple[int, av.VideoFrame]]) -> tuple[int, str] | None:
        for index, frame in frames:
            text = self.code(frame)
            if text:
                return index, text
        return None

    def lead_in(self, frames: Iterator[tuple[int, av.VideoFrame]], anchor: int) -> LeadIn:
        """The lead-in after the first code (frame ``anchor``): codes probed every k-th frame, black
        measured on every frame; the frames already decoded past the anchor come first."""
        gap = max(1, int(round(LEAD_IN_GAP_S * self.rate)))
        last_code, black_start, unprobed = anchor, None, []
        pending = [(i, f) for i, f in self.skipped if i > anchor]
        for index, frame in itertools.chain(pending, frames):
            dark = float(self.grey(frame).mean()) < BLACK_LUMA
            if black_start is not None:
                if not dark:
                    return LeadIn(index, last_code, index - black_start)
                continue
            if dark:
                last_code = self._last_code(unprobed, last_code)
                black_start = index
                continue
            if index - last_code > gap:
                return self._ended_without_black(unprobed, last_code)
            probe = (index - last_code) % self.step == 0
            if probe and self.code(frame):
                last_code, unprobed = index, []
            elif len(unprobed) < self.step:  # only the frames just after a hit can refine it
                unprobed.append((index, frame))
        if black_start is not None:
            start_s = (int(self.info.pts[black_start]) - int(self.info.pts[0])) * float(self.info.time_base)
            raise ClockError(
                f"the QR lead-in never ends: the video is black (mean luma < {BLACK_LUMA:g}) from "
                f"{start_s:.2f} s (frame {black_start}) to its end, after the last QR code at frame "
                f"{last_code}",
                path=self.info.path,
                hint="a take with no demonstration after its cut marker; --keep-lead-in keeps it",
            )
        return self._ended_without_black(unprobed, last_code)

    def _last_code(self, unprobed: list[tuple[int, av.VideoFrame]], last_code: int) -> int:
        """The last frame showing a code: the last probed hit, or one of the frames just after it
        that were skipped before the next probe."""
        for index, frame in reversed(unprobed[: self.step - 1]):
            if index < last_code + self.step and self.code(frame):
                return index
        return last_code

    def _ended_without_black(self, unprobed: list[tuple[int, av.VideoFrame]], last_code: int) -> LeadIn:
        last = self._last_code(unprobed, last_code)
        return LeadIn(last + 1, last, 0)
