"""Small frames for the RGB latency fit, streamed from the video with bounded memory.

Each decoded frame becomes one short feature vector: the centre square (the part `felt sync`
keeps) area-resized to ``crop_size``² RGB in FFmpeg, plus the whole frame's luma reduced by a power
of two to at most ``luma_width`` pixels wide (a wrist camera's fingers may sit outside the centre
square). Colour matters: a finger can have the grey level of the table behind it. Memory is the
vectors only (≈ 1 kB a frame), never a decoded frame more than the reader holds.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from feltcli.frames.cleanup import detection_factor
from feltcli.frames.video import FrameReader, VideoInfo

CROP_SIZE = 24
LUMA_WIDTH = 24


@dataclass(frozen=True)
class FeatureSettings:
    crop_size: int = CROP_SIZE
    luma_width: int = LUMA_WIDTH
    decode_threads: int = 0


def frame_features(
    video: VideoInfo,
    n_frames: int,
    settings: FeatureSettings = FeatureSettings(),
    on_frames: Callable[[int], None] | None = None,
) -> np.ndarray:
    """(n_frames, p) float32 features of the first ``n_frames`` frames, values in [0, 1].

    ``on_frames(k)`` is called every 64 frames with the frames done so far.
    """
    factor = detection_factor(video.width, settings.luma_width)
    out: np.ndarray | None = None
    with FrameReader(
        video, size=settings.crop_size, luma_factor=factor, threads=settings.decode_threads
    ) as reader:
        for frame in reader.frames(0, n_frames):
            vector = np.concatenate([frame.image.reshape(-1), frame.luma.reshape(-1)])
            if out is None:
                out = np.empty((n_frames, vector.size), dtype=np.uint8)
            out[frame.index] = vector
            if on_frames is not None and (frame.index + 1) % 64 == 0:
                on_frames(frame.index + 1)
    if on_frames is not None:
        on_frames(n_frames)
    if out is None:
        return np.zeros((0, 0), dtype=np.float32)
    return out.astype(np.float32) / 255.0
