"""What happens to a decoded camera frame before the model (:class:`FramePrep`): as ``felt sync`` does
it, a square crop (``--crop``, :func:`parse_crop`) then an area resize, then RGB (:class:`FrameConverter`)."""

from __future__ import annotations

from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import av
import numpy as np

from feltcli.base.errors import ConfigError, InputError
from feltcli.frames.cleanup import CropBox
from feltcli.frames.video import crop_resize_graph


@dataclass(frozen=True)
class FramePrep:
    """What happens to a decoded camera frame before the model: as ``felt sync`` does it, a square
    crop then an area resize to ``size`` (in swscale, on the decoded YUV frame), then RGB.

    ``crop`` None: the centred square of :meth:`CropBox.centered` (sync's geometry). ``size`` None:
    no resize. ``passthrough``: the frame as decoded (RGB), untouched.
    """

    size: int | None = None
    crop: CropBox | None = None
    passthrough: bool = False

    def box(self, width: int, height: int) -> CropBox:
        return self.crop if self.crop is not None else CropBox.centered(width, height)

    def output_hw(self, width: int, height: int) -> tuple[int, int]:
        if self.passthrough:
            return height, width
        side = self.size or self.box(width, height).side
        return side, side


def parse_crop(text: str) -> CropBox | None:
    """``--crop center`` (None: sync's centred square) or ``X0,Y0,SIDE`` in full-frame pixels."""
    if text in ("center", "centre"):
        return None
    try:
        x0, y0, side = (int(v) for v in text.split(","))
    except ValueError as exc:
        raise ConfigError(
            f"--crop {text!r} is not 'center' or X0,Y0,SIDE", hint="e.g. --crop 420,0,1080"
        ) from exc
    if x0 < 0 or y0 < 0 or side < 1:
        raise ConfigError(f"--crop {text!r}: offsets must be >= 0 and the side >= 1")
    return CropBox(x0=x0, y0=y0, side=side)


class FrameConverter:
    """Decoded frames → uint8 RGB arrays by :class:`FramePrep` (one filter graph per frame format)."""

    def __init__(self, prep: FramePrep, path: Path | None = None):
        self.prep = prep
        self.path = path
        self._graph: av.filter.Graph | None = None
        self._key: tuple[int, int, str] | None = None

    def __call__(self, frame: av.VideoFrame) -> np.ndarray:
        prep = self.prep
        box = prep.box(frame.width, frame.height)
        whole = box.x0 == 0 and box.y0 == 0 and box.side == frame.width == frame.height
        if prep.passthrough or (whole and prep.size in (None, frame.width)):
            return frame.to_ndarray(format="rgb24")
        if box.x0 + box.side > frame.width or box.y0 + box.side > frame.height:
            raise InputError(
                f"crop {box.x0},{box.y0},{box.side} does not fit {frame.width}×{frame.height} frames",
                path=self.path,
            )
        key = (frame.width, frame.height, frame.format.name)
        if self._graph is None or self._key != key:
            self._graph = crop_resize_graph(frame, box, prep.size or box.side, Fraction(1, 1000))
            self._key = key
        self._graph.push(frame)
        return self._graph.pull().to_ndarray()


__all__ = ["FrameConverter", "FramePrep", "parse_crop"]
