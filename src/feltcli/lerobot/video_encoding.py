"""Episode videos as LeRobot encodes them (:class:`VideoEncoder`: its codecs, ``crf``, ``g``, yuv420p,
B-frames off) and joined into its concatenated files by remuxing (:func:`join_videos`)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from fractions import Fraction
from pathlib import Path
from typing import Any

import av
import numpy as np
from av.video.reformatter import VideoReformatter

from feltcli.base.errors import ConfigError

VIDEO_CODECS: dict[str, str] = {"h264": "libx264", "hevc": "libx265", "libsvtav1": "libsvtav1"}
"""``--vcodec`` (LeRobot's names) → the FFmpeg encoder PyAV opens."""
DEFAULT_VCODEC = "libsvtav1"  # LeRobot's own default
DEFAULT_CRF = 30
DEFAULT_GOP = 2
"""LeRobot's encoder settings (``g=2``: a key frame every 2 frames, so any frame decodes after at most
one other; ``crf=30``; yuv420p)."""
X265_PARAMS = "bframes=0:log-level=error"
HEVC_MIN_SIDE_PX = 64
"""libx265 (the build PyAV ships) corrupts its heap on frames smaller than its 64-px coding tree unit
(measured: 48×48 gradients abort the process, with ``ctu=32`` and ``ctu=16`` too); such frames are refused."""


def check_vcodec(vcodec: str) -> str:
    """The FFmpeg encoder for ``--vcodec`` (LeRobot's names), if this PyAV build has it."""
    encoder = VIDEO_CODECS.get(vcodec)
    if encoder is None:
        raise ConfigError(f"unknown --vcodec {vcodec!r}", hint=f"choose one of {', '.join(VIDEO_CODECS)}")
    try:
        av.codec.Codec(encoder, "w")
    except Exception as exc:  # PyAV raises UnknownCodecError or ValueError by version
        raise ConfigError(
            f"this PyAV/FFmpeg build has no {encoder} encoder for --vcodec {vcodec}",
            hint="try --vcodec h264",
        ) from exc
    return encoder


def check_frame_size(vcodec: str, width: int, height: int) -> None:
    """Refuse frames an encoder cannot take (before anything is written)."""
    if vcodec == "hevc" and min(width, height) < HEVC_MIN_SIDE_PX:
        raise ConfigError(
            f"--vcodec hevc cannot encode {width}×{height} frames (libx265 needs at least "
            f"{HEVC_MIN_SIDE_PX} px a side)",
            hint="use --vcodec h264 or libsvtav1",
        )
    if min(width, height) < 2 or width % 2 or height % 2:
        raise ConfigError(f"{width}×{height} frames cannot be encoded as yuv420p (sides must be even)")


def encoder_options(vcodec: str, crf: int, gop: int) -> dict[str, str]:
    """LeRobot's options (``g``, ``crf``, svtav1 ``preset 12``) with B-frames off, so that every
    packet's decode time equals its presentation time and episodes can be joined by shifting both."""
    options = {"g": str(gop), "crf": str(crf)}
    if vcodec == "h264":
        options["bf"] = "0"
    elif vcodec == "hevc":
        options["x265-params"] = X265_PARAMS
    elif vcodec == "libsvtav1":
        options["preset"] = "12"
    return options


class VideoEncoder:
    """Encodes RGB frames at a constant frame rate into an mp4 (frame ``i`` at ``i / fps``)."""

    def __init__(self, path: Path, *, fps: int, width: int, height: int, vcodec: str, crf: int, gop: int):
        check_frame_size(vcodec, width, height)
        os.environ.setdefault("SVT_LOG", "1")  # SVT-AV1 prints its whole configuration otherwise
        self.path = path
        self.frames = 0
        path.parent.mkdir(parents=True, exist_ok=True)
        self._container = av.open(str(path), "w")
        self._stream = self._container.add_stream(
            check_vcodec(vcodec), rate=fps, options=encoder_options(vcodec, crf, gop)
        )
        self._stream.width, self._stream.height = width, height
        self._stream.pix_fmt = "yuv420p"
        self._to_yuv = VideoReformatter()

    def encode(self, frames: np.ndarray) -> None:
        for image in frames:
            rgb = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
            # One thread: swscale's slice threads (PyAV's default for the stream's own conversion)
            # race on small frames, so the same frames came out as different bytes from run to
            # run under load, and a resumed export differed from an uninterrupted one.
            frame = self._to_yuv.reformat(rgb, format="yuv420p", threads=1)
            frame.pts = self.frames
            self.frames += 1
            for packet in self._stream.encode(frame):
                self._container.mux(packet)

    def close(self) -> None:
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()


def join_videos(parts: Sequence[Path], out: Path, fps: int) -> list[tuple[float, float]]:
    """Join episode videos into one mp4 by remuxing (no re-encode): part ``k`` starts where the
    frames before it end. Returns each part's ``(from_timestamp, to_timestamp)`` in the joined file.

    The parts come from :class:`VideoEncoder` (same codec, size and rate, no B-frames): their packets
    are copied with times shifted by the frames before them.
    """
    out.parent.mkdir(parents=True, exist_ok=True)
    tmp = out.with_name(f".{out.name}.{os.getpid()}.tmp.mp4")
    spans = []
    frames_before = 0
    with av.open(str(tmp), "w", format="mp4") as output:
        stream_out = None
        for part in parts:
            with av.open(str(part)) as source:
                stream_in = source.streams.video[0]
                if stream_out is None:
                    stream_out = output.add_stream_from_template(stream_in, opaque=True)
                tb = Fraction(stream_in.time_base)
                shift = int(round(Fraction(frames_before, fps) / tb))
                n = 0
                for packet in source.demux(stream_in):
                    if packet.size == 0 or packet.pts is None:
                        continue
                    packet.pts += shift
                    packet.dts = packet.pts if packet.dts is None else packet.dts + shift
                    packet.stream = stream_out
                    output.mux(packet)
                    n += 1
            spans.append((frames_before / fps, (frames_before + n) / fps))
            frames_before += n
    os.replace(tmp, out)
    return spans


def video_info(path: Path) -> dict[str, Any]:
    """The ``info`` entry of a video feature (LeRobot's ``get_video_info``)."""
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        return {
            "video.height": stream.height,
            "video.width": stream.width,
            "video.codec": stream.codec.canonical_name,
            "video.pix_fmt": stream.pix_fmt,
            "video.is_depth_map": False,
            "video.fps": int(stream.base_rate),
            "video.channels": 3,
            "has_audio": bool(container.streams.audio),
        }


__all__ = [
    "DEFAULT_CRF",
    "DEFAULT_GOP",
    "DEFAULT_VCODEC",
    "VIDEO_CODECS",
    "VideoEncoder",
    "check_frame_size",
    "check_vcodec",
    "encoder_options",
    "join_videos",
    "video_info",
]
