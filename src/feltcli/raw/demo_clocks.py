"""The example dataset's handheld clocks: the MP4 timecode a GoPro writes (the inverse of UMI's
``timecode_to_seconds``) and a filmed QR host clock (Touch-in-the-Wild's), and where an episode's
physical time 0 lies on the host clock.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, replace

import cv2
import numpy as np

from feltcli.base.times import utc_text
from feltcli.raw.demo_config import DemoConfig
from feltcli.raw.demo_scene import PhysicalEpisode, video_rate


@dataclass(frozen=True)
class VideoClockTags:
    """What a GoPro writes into its MP4 for the timecode clock (UMI's timecode_util reads it)."""

    timecode: str  # HH:MM:SS:FF of the first frame, frames counted at the rounded rate
    creation_time: str  # ISO-8601 UTC, at the first frame (or the last: ``creation_time_at``)


def timecode_tags(first_frame_camera_s: float, fps: float) -> tuple[VideoClockTags, float]:
    """The timecode tags of a video whose first frame the camera clock puts at ``first_frame_camera_s``,
    and the camera time they really encode (the frame grid since midnight: at most half a frame off).

    The inverse of UMI's ``timecode_to_seconds``: seconds since midnight = frames / real rate, the
    frames written as HH:MM:SS:FF at the rounded rate (59.94 fps counts 60 a second).
    """
    rate = video_rate(fps)
    midnight = float(np.floor(first_frame_camera_s / 86400.0) * 86400.0)
    frames = int(round((first_frame_camera_s - midnight) * rate))
    per_second = round(rate)
    seconds, frame = divmod(frames, per_second)
    hours, rest = divmod(seconds, 3600)
    timecode = f"{hours:02d}:{rest // 60:02d}:{rest % 60:02d}:{frame:02d}"
    exact = midnight + float(frames / rate)
    created = utc_text(exact)
    return VideoClockTags(timecode, created), exact


QR_FRAMES_S = 0.5
"""How long the QR clock is filmed at the start of a ``clock="qr"`` episode by default
(``DemoConfig.qr_shown_s``)."""

BLACK_LEVEL = 2
"""A covered lens: frames at about this level (0..255, with sensor noise), well under
Touch-in-the-Wild's black threshold of 10."""


def qr_lead_in_frames(config: DemoConfig) -> tuple[int, int]:
    """How many frames show the QR clock, and how many black frames follow them (the lead-in)."""
    return max(3, int(round(config.qr_shown_s * config.fps))), int(round(config.qr_black_s * config.fps))


def with_qr_clock(frames: Iterable[np.ndarray], shown_s: np.ndarray,
                   config: DemoConfig) -> Iterator[np.ndarray]:
    """The frames, the first ``qr_shown_s`` seconds showing a phone with the host time as a QR, then
    ``qr_black_s`` seconds of a covered lens (Touch-in-the-Wild's lead-in and cut marker)."""
    encoder = cv2.QRCodeEncoder.create()
    n_qr, n_black = qr_lead_in_frames(config)
    rng = np.random.default_rng([config.seed, 7])
    for k, frame in enumerate(frames):
        if k < n_qr:
            text = f"{shown_s[k]:.6f}" if config.qr_text == "epoch" else utc_text(float(shown_s[k]))
            code = encoder.encode(text)
            side = int(min(config.width, config.height) * 0.8)
            scale = max(1, side // (code.shape[0] + 4))
            big = cv2.resize(np.pad(code, 2, constant_values=255), None, fx=scale, fy=scale,
                             interpolation=cv2.INTER_NEAREST)
            y0, x0 = (config.height - big.shape[0]) // 2, (config.width - big.shape[1]) // 2
            frame = frame.copy()
            frame[y0:y0 + big.shape[0], x0:x0 + big.shape[1]] = big[..., None]
        elif k < n_qr + n_black:
            noise = rng.integers(0, 2 * BLACK_LEVEL + 1, size=frame.shape, dtype=np.uint8)
            frame = noise
        yield frame


@dataclass(frozen=True)
class HostClock:
    """Where an episode's physical time 0 lies on the host clock, and what the video carries."""

    clock_s: float
    video_tags: VideoClockTags | None = None


def host_clock(episode: PhysicalEpisode, config: DemoConfig) -> HostClock:
    """The host clock of the episode; for a timecode, moved (< half a frame) so that the first frame
    lies on the camera's frame grid, as a real camera's timecode does (also for a QR take whose MP4
    carries a timecode, ``qr_timecode``: every GoPro file does)."""
    clock = episode.plan.clock_s
    if config.frame_clock != "timecode" and not (config.frame_clock == "qr" and config.qr_timecode):
        return HostClock(clock)
    camera_first = clock + float(episode.rgb_t[0]) - config.camera_clock_offset_s
    tags, exact = timecode_tags(camera_first, config.fps)
    if config.creation_time_at == "last_frame":  # a camera that dates the file when it closes it
        last = exact + float(episode.rgb_t[-1] - episode.rgb_t[0])
        tags = replace(tags, creation_time=utc_text(last))
    return HostClock(clock + (exact - camera_first), tags)

