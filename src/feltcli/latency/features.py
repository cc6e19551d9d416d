"""Small frames for the RGB latency fit, streamed from the video with bounded memory.

Each decoded frame becomes one short feature vector built from the decoder's own planes, with no
colour conversion or FFmpeg filter: the luma plane halved (area average) to at most ``luma_width``
pixels wide, and the two chroma planes halved to half that width. Colour matters: a finger can
have the grey level of the table behind it. Powers of two because halving with area averaging is
OpenCV's fast path (cheaper than the crop + area resize filter graph this replaced). The whole
frame is kept, not the centre square `felt sync` stores: a wrist camera's fingers may sit outside
it. Memory is the vectors only (≈ 1–2 kB a frame).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import av
import numpy as np

from feltcli.frames.cleanup import detection_factor, halve
from feltcli.frames.video import FrameReader, VideoInfo, luma_plane

LUMA_WIDTH = 48
"""The reduced luma is at most this wide (the chroma half of it): 40×22 px at 720p, 40×30 at 160×120."""
PLANAR_420 = ("yuv420p", "yuvj420p")
"""Decoder formats whose planes are used as they are; anything else is converted to yuv420p first."""


@dataclass(frozen=True)
class FeatureSettings:
    luma_width: int = LUMA_WIDTH
    decode_threads: int = 0


def _plane(frame: av.VideoFrame, i: int, height: int, width: int) -> np.ndarray:
    plane = frame.planes[i]
    return np.frombuffer(plane, dtype=np.uint8).reshape(height, plane.line_size)[:, :width]


def frame_vector(frame: av.VideoFrame, halvings: int) -> np.ndarray:
    """One decoded frame as (reduced Y, reduced U, reduced V) flattened, uint8.

    ``halvings`` applies to the luma; the 4:2:0 chroma planes are already half size, so they are
    halved as often and come out half as wide.
    """
    if frame.format.name not in PLANAR_420:
        frame = frame.reformat(format="yuv420p")
    luma = halve(luma_plane(frame), halvings)
    h, w = (frame.height + 1) // 2, (frame.width + 1) // 2
    u = halve(_plane(frame, 1, h, w), halvings)
    v = halve(_plane(frame, 2, h, w), halvings)
    return np.concatenate([luma.reshape(-1), u.reshape(-1), v.reshape(-1)])


def frame_features(
    video: VideoInfo,
    n_frames: int,
    settings: FeatureSettings = FeatureSettings(),
    on_frames: Callable[[int], None] | None = None,
) -> np.ndarray:
    """(n_frames, p) float32 features of the first ``n_frames`` frames, values in [0, 1].

    ``on_frames(k)`` is called every 64 frames with the frames done so far.
    """
    halvings = detection_factor(video.width, settings.luma_width).bit_length() - 1
    out: np.ndarray | None = None
    # no output size: decoded() hands out the decoder's planes, no filter graph runs
    with FrameReader(video, threads=settings.decode_threads) as reader:
        for index, frame in reader.decoded(0, n_frames):
            vector = frame_vector(frame, halvings)
            if out is None:
                out = np.empty((n_frames, vector.size), dtype=np.uint8)
            out[index] = vector
            if on_frames is not None and (index + 1) % 64 == 0:
                on_frames(index + 1)
    if on_frames is not None:
        on_frames(n_frames)
    if out is None:
        return np.zeros((0, 0), dtype=np.float32)
    return out.astype(np.float32) / 255.0
