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

``auto`` (the default) takes the first clock of that table that the episode has. A clock read from
the video itself gives *capture* times, so the RGB latency (0.315 s is a streaming latency) is not
subtracted for ``timecode`` and ``qr`` unless the episode's ``meta.json`` sets ``rgb_latency_s``.
An episode with no usable clock is rejected with everything that was looked for.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from feltcli.base.defaults import QR_LATENCY_S, QR_SEARCH_S
from feltcli.base.errors import InputError
from feltcli.frames.video import VideoInfo, frame_times
from feltcli.frames.video_clock import qr_clock, timecode_clock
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

    def for_episode(self, meta: EpisodeMeta) -> ClockOptions:
        """These options with the episode's ``meta.json`` ``clock``, ``camera_clock_offset_s`` and
        ``qr_latency_s`` where it sets them."""
        return ClockOptions(
            clock=meta.clock or self.clock,
            camera_clock_offset_s=_given(meta.camera_clock_offset_s, self.camera_clock_offset_s),
            qr_latency_s=_given(meta.qr_latency_s, self.qr_latency_s),
            qr_search_s=self.qr_search_s,
        )


def _given(value: float | None, default: float) -> float:
    return default if value is None else value


def read_frame_clock(
    raw: RawEpisode, meta: EpisodeMeta, video: VideoInfo, options: ClockOptions
) -> FrameClock:
    """The episode's frame times by ``options.clock`` (``auto``: the first clock that exists)."""
    reader = _ClockReader(raw, meta, video, options)
    names = CLOCK_ORDER if options.clock == "auto" else (options.clock,)
    for name in names:
        found = getattr(reader, name)()
        if found is not None:
            return found
    looked = ", ".join(reader.absent(name) for name in names)
    forced = "" if options.clock == "auto" else f"--clock {options.clock}: "
    raise InputError(f"{forced}no frame clock: {looked}", path=raw.folder)


CLOCK_ORDER = ("timestamps", "meta", "timecode", "qr")
"""``auto`` takes the first of these clocks that an episode has."""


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
        clock = qr_clock(self.video, search_s=self.options.qr_search_s, latency_s=self.options.qr_latency_s)
        if clock is None:
            return None
        return FrameClock("qr", clock.frame_times(self.video), self.raw.video, clock.detail)

    def absent(self, name: str) -> str:
        return {
            "timestamps": "no rgb_timestamps.npy",
            "meta": "no video_start_time",
            "timecode": "no timecode tag",
            "qr": f"no QR code in the first {self.options.qr_search_s:g} s",
        }[name]
