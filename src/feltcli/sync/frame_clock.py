"""Which clock times an episode's frames: the first that exists, in a fixed order, or a forced one.

=============  ==========================================================  ==========================
clock          frame time                                                  kind
=============  ==========================================================  ==========================
``timestamps`` ``rgb_timestamps.npy``, one host time per frame             receive time
``meta``       ``meta.json["video_start_time"]`` + PTS                     receive time
``timecode``   MP4 timecode + ``creation_time`` (+ camera clock offset)    capture time
               + PTS (:func:`feltcli.frames.video_clock.timecode_clock`)
``qr``         the first QR clock in the first ``qr_search_s`` s           capture time
               + ``qr_latency_s``, + PTS (:func:`~feltcli.frames.video_clock.qr_clock`)
=============  ==========================================================  ==========================

``auto`` (the default) takes the host's own times first (``timestamps``, then ``meta``); then it
probes the first ``qr_search_s`` seconds for a QR code *before* taking the timecode
(:data:`AUTO_ORDER`): every GoPro file carries a timecode, and a QR clock is filmed precisely
because the camera clock is not the host's, so a filmed host clock beats the camera's own. When both
exist the QR times the frames and the camera clock's distance from it is reported
(``camera_clock_offset_s``, what ``--camera-clock-offset`` would need). A clock read from the video
itself gives *capture* times, so the RGB latency (0.315 s is a streaming latency) is not subtracted
for ``timecode`` and ``qr`` unless the episode's ``meta.json`` sets ``rgb_latency_s``. With the QR
clock the lead-in (the QR frames and the black stretch after them,
:class:`~feltcli.frames.video_clock.LeadIn`) is not stored unless ``keep_lead_in``. An episode with
no usable clock is rejected with everything that was looked for.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from feltcli.base.defaults import QR_LATENCY_S, QR_SEARCH_S
from feltcli.base.errors import InputError
from feltcli.frames.video import VideoInfo, frame_times
from feltcli.frames.video_clock import QR_PROBE_INTERVAL_S, ClockError, VideoClock, read_qr, timecode_clock
from feltcli.raw.episode import EpisodeMeta, RawEpisode, read_rgb_timestamps

CAPTURE_CLOCKS = ("timecode", "qr")
"""Clocks that give capture times: the RGB latency is not subtracted unless meta.json sets one."""


@dataclass(frozen=True)
class FrameClock:
    """An episode's frame times and where they came from."""

    name: str  # "timestamps" | "meta" | "timecode" | "qr"
    times: np.ndarray  # (n_frames,) float64 host seconds: receive times, or capture times
    source: Path  # the file a timeline rejection names
    detail: str = ""
    lead_in_frames: int = 0  # frames before the demonstration, not stored (QR clock)
    camera_clock_offset_s: float | None = None  # QR clock: its host time − the camera's timecode

    @property
    def gives_capture_times(self) -> bool:
        return self.name in CAPTURE_CLOCKS


@dataclass(frozen=True)
class ClockOptions:
    """The clock settings that apply to one episode (its meta.json's over the run's)."""

    clock: str = "auto"
    camera_clock_offset_s: float = 0.0
    qr_latency_s: float = QR_LATENCY_S
    qr_search_s: float = QR_SEARCH_S
    keep_lead_in: bool = False

    def for_episode(self, meta: EpisodeMeta) -> ClockOptions:
        """These options with the episode's ``meta.json`` ``clock``, ``camera_clock_offset_s`` and
        ``qr_latency_s`` where it sets them."""
        return ClockOptions(
            clock=meta.clock or self.clock,
            camera_clock_offset_s=_given(meta.camera_clock_offset_s, self.camera_clock_offset_s),
            qr_latency_s=_given(meta.qr_latency_s, self.qr_latency_s),
            qr_search_s=self.qr_search_s,
            keep_lead_in=self.keep_lead_in,
        )


def applied_latencies(
    meta: EpisodeMeta, rgb_s: float, tactile_s: float, robot_s: float, *, capture_times: bool = False
) -> dict[str, float]:
    """The latencies a camera's streams are corrected by: its ``meta.json``'s where it gives them,
    else the run's (``rgb_s``, ``tactile_s``, ``robot_s``).

    A frame clock of capture times (timecode, QR) has no RGB streaming latency to remove: 0 unless
    ``meta.json`` sets ``rgb_latency_s``.
    """
    rgb_default = 0.0 if capture_times else rgb_s
    return {
        "rgb": rgb_default if meta.rgb_latency_s is None else meta.rgb_latency_s,
        "tactile": tactile_s if meta.tactile_latency_s is None else meta.tactile_latency_s,
        "robot": robot_s if meta.robot_latency_s is None else meta.robot_latency_s,
    }


def _given(value: float | None, default: float) -> float:
    return default if value is None else value


def read_frame_clock(
    raw: RawEpisode, meta: EpisodeMeta, video: VideoInfo, options: ClockOptions
) -> FrameClock:
    """The episode's frame times by ``options.clock`` (``auto``: the first clock that exists)."""
    reader = _ClockReader(raw, meta, video, options)
    names = AUTO_ORDER if options.clock == "auto" else (options.clock,)
    for name in names:
        found = getattr(reader, name)()
        if found is not None:
            return found
    looked = ", ".join(reader.absent(name) for name in CLOCK_ORDER if name in names)
    forced = "" if options.clock == "auto" else f"--clock {options.clock}: "
    raise InputError(f"{forced}no frame clock: {looked}", path=raw.folder)


CLOCK_ORDER = ("timestamps", "meta", "timecode", "qr")
"""The clocks as the docs' table lists them (and a rejection names what was looked for)."""

AUTO_ORDER = ("timestamps", "meta", "qr", "timecode")
"""``auto`` takes the first of these clocks that an episode has: the host's own per-frame times,
then a filmed host clock, then the camera's."""


@dataclass(frozen=True)
class _ClockReader:
    """Each clock of one episode: its :class:`FrameClock`, or ``None`` when the episode lacks it."""

    raw: RawEpisode
    episode_meta: EpisodeMeta
    video: VideoInfo
    options: ClockOptions

    def timestamps(self) -> FrameClock | None:
        if not self.raw.rgb_timestamps.exists():
            return None
        stamps = read_rgb_timestamps(self.raw.rgb_timestamps)
        times = frame_times(self.video, rgb_timestamps=stamps, video_start_time=None)
        return FrameClock("timestamps", times, self.raw.rgb_timestamps)

    def meta(self) -> FrameClock | None:
        start = self.episode_meta.video_start_time
        if start is None:
            return None
        times = frame_times(self.video, rgb_timestamps=None, video_start_time=start)
        return FrameClock("meta", times, self.raw.video, f"video_start_time {start:.6f}")

    def timecode(self) -> FrameClock | None:
        clock = timecode_clock(self.video, camera_clock_offset_s=self.options.camera_clock_offset_s)
        if clock is None:
            return None
        return FrameClock("timecode", clock.frame_times(self.video), self.raw.video, clock.detail)

    def qr(self) -> FrameClock | None:
        """The QR clock. In ``auto`` over a video with a timecode it is only probed for (one frame in
        :data:`~feltcli.frames.video_clock.QR_PROBE_INTERVAL_S`), as every GoPro file has one."""
        options = self.options
        camera, camera_problem = self._camera_clock()
        probing = options.clock == "auto" and (camera is not None or camera_problem)
        reading = read_qr(
            self.video,
            search_s=options.qr_search_s,
            latency_s=options.qr_latency_s,
            lead_in=not options.keep_lead_in,
            probe_interval_s=QR_PROBE_INTERVAL_S if probing else 0.0,
        )
        if reading is None:
            return None
        times = reading.clock.frame_times(self.video)
        details = [reading.clock.detail]
        if reading.lead_in is not None:
            details.append(reading.lead_in.detail)
        offset = None
        if camera is not None:
            # the camera_clock_offset_s that would make the timecode agree with the QR's host time
            offset = float(times[0] - camera.frame_times(self.video)[0])
            details.append(f"camera clock offset {offset:+.3f} s (timecode + it = QR host time)")
        elif camera_problem:
            details.append(f"timecode unusable: {camera_problem}")
        lead_in = 0 if reading.lead_in is None else reading.lead_in.frames
        return FrameClock("qr", times, self.raw.video, "; ".join(details), lead_in, offset)

    def _camera_clock(self) -> tuple[VideoClock | None, str]:
        """The camera's own clock (its timecode, no offset applied), or why it cannot time the video."""
        try:
            return timecode_clock(self.video), ""
        except ClockError as exc:
            return None, exc.problem

    def absent(self, name: str) -> str:
        return {
            "timestamps": "no rgb_timestamps.npy",
            "meta": "no video_start_time",
            "timecode": "no timecode tag",
            "qr": f"no QR code in the first {self.options.qr_search_s:g} s",
        }[name]
