"""The files `felt view` writes: an H.264 MP4 (PyAV) or a PNG contact sheet.

Each is marked as felt's (the MP4's ``comment`` tag, a PNG text chunk), written next to its target
under a temporary name and moved into place when complete, so an interrupted view leaves no half
file and ``--overwrite`` replaces only a file felt wrote (felt's output rules,
:mod:`feltcli.base.outputs`).
"""

from __future__ import annotations

import os
from collections.abc import Sequence
from fractions import Fraction
from pathlib import Path
from types import TracebackType

import av
import cv2
import numpy as np
from PIL import Image, PngImagePlugin

from feltcli.base.errors import ConfigError
from feltcli.base.outputs import check_replaceable, replace_path

MARKER = "felt view"
"""The MP4 ``comment`` tag and the PNG ``Software`` text of every file `felt view` writes."""
H264_PRESET = "ultrafast"
"""x264 speed preset, with x264's own threads: encoding was most of a `felt view` run with
``superfast`` on one thread; ``ultrafast`` with frame threads costs much less (a larger file: a
viewing copy, not an archive), so rendering keeps up with decoding the store's frames
(bench/view_bench.py measures both against the decode)."""
H264_CRF = 18
H264_THREADS = 0
"""x264 threads, the default of :class:`Mp4Writer`'s ``threads``: 0 lets x264 choose (frame threads,
1.5 a core). One thread takes less CPU a frame but the drawing then waits for each encode; on the
shared 2-core machine, rounds alternating in one process gave 0.48 (x264's choice) against 0.44
(one thread) for the MP4 write ÷ the store's decode.
The decoded pictures are the same either way (only x264's option text in the stream differs);
``bench/view_bench.py --x264-threads 1`` measures the other choice."""

Box = tuple[int, int, int, int]
"""``(top, left, bottom, right)`` of a region of a picture, in pixels (bottom and right excluded)."""


def is_felt_view_file(path: Path) -> bool:
    """An MP4 or PNG that `felt view` wrote (it carries :data:`MARKER`)."""
    # by content, not by name: a file set aside while it is replaced ends in ".replaced"
    if not path.is_file():
        return False
    try:
        with Image.open(path) as image:
            return image.info.get("Software") == MARKER
    except Exception:  # not a picture PIL reads: perhaps a video
        pass
    try:
        with av.open(str(path)) as container:
            return container.metadata.get("comment") == MARKER
    except Exception:  # not a readable picture or video: not ours
        return False


def check_output(path: Path, *, overwrite: bool) -> None:
    """Before any work: refuse an existing ``path`` unless ``--overwrite`` and felt wrote it."""
    check_replaceable(path, allowed=overwrite, is_ours=is_felt_view_file, kind="felt view file")


def _temporary(path: Path) -> Path:
    return path.with_name(f".{path.stem}.{os.getpid()}.partial{path.suffix}")


class I420Frame:
    """One ``yuv420p`` :class:`av.VideoFrame` kept for the whole video, its planes updated in place
    from regions of an RGB picture (no frame allocated, nothing converted that did not change).

    OpenCV's BT.601 RGB → I420 of a region whose corners are even is, byte for byte, that region of
    the whole picture's conversion (chroma comes from 2 × 2 blocks), so a region is widened to even
    corners and converted alone. x264 copies the planes when it takes a frame (``encode`` returns),
    so the same frame is filled again for the next one.
    """

    def __init__(self, width: int, height: int):
        self.frame = av.VideoFrame(width, height, "yuv420p")
        self.height, self.width = height, width
        self._planes = [
            np.frombuffer(p, dtype=np.uint8).reshape(p.height, p.line_size)[:, : p.width]
            for p in self.frame.planes
        ]

    def update(self, image: np.ndarray, boxes: Sequence[Box] | None = None) -> None:
        """Convert ``boxes`` of ``image`` (``height × width × 3`` RGB; None: all of it) into the planes."""
        for box in [(0, 0, self.height, self.width)] if boxes is None else boxes:
            self._convert(image, *self._even(box))

    def _even(self, box: Box) -> Box:
        top, left, bottom, right = box
        return (max(top & ~1, 0), max(left & ~1, 0), min(bottom + (bottom & 1), self.height),
                min(right + (right & 1), self.width))  # fmt: skip

    def _convert(self, image: np.ndarray, top: int, left: int, bottom: int, right: int) -> None:
        if bottom <= top or right <= left:
            return
        h, w = bottom - top, right - left
        yuv = cv2.cvtColor(image[top:bottom, left:right], cv2.COLOR_RGB2YUV_I420).reshape(-1)
        y, u, v = self._planes
        quarter = h * w // 4  # OpenCV's I420: all of Y, then U, then V, each packed row after row
        y[top:bottom, left:right] = yuv[: h * w].reshape(h, w)
        chroma = np.s_[top // 2 : bottom // 2, left // 2 : right // 2]
        u[chroma] = yuv[h * w : h * w + quarter].reshape(h // 2, w // 2)
        v[chroma] = yuv[h * w + quarter :].reshape(h // 2, w // 2)


class Mp4Writer:
    """RGB frames of one size into an H.264 MP4 at ``fps`` (frame ``i`` at ``i / fps``), encoded by
    ``threads`` x264 threads (0: x264's choice)."""

    def __init__(
        self,
        path: Path,
        *,
        fps: float,
        width: int,
        height: int,
        crf: int = H264_CRF,
        threads: int = H264_THREADS,
    ):
        if width % 2 or height % 2:
            raise ConfigError(f"{width}×{height} frames cannot be encoded as yuv420p (sides must be even)")
        if not fps > 0:
            raise ConfigError(f"--fps must be > 0, got {fps}")
        self.path = path
        self.frames = 0
        self._tmp = _temporary(path)
        path.parent.mkdir(parents=True, exist_ok=True)
        self._container = av.open(str(self._tmp), "w", format="mp4")
        self._container.metadata["comment"] = MARKER
        rate = Fraction(fps).limit_denominator(1001)  # 59.94 stays 60000/1001
        self._stream = self._container.add_stream(
            "libx264",
            rate=rate,
            options={"crf": str(crf), "preset": H264_PRESET, "bf": "0", "threads": str(threads)},
        )
        self._stream.width, self._stream.height = width, height
        self._stream.pix_fmt = "yuv420p"
        self._stream.thread_type = "AUTO"  # frame threads, when ``threads`` allows more than one
        self._frame = I420Frame(width, height)

    def write(self, image: np.ndarray, changed: Sequence[Box] | None = None) -> None:
        """The next frame, ``image`` (RGB); ``changed``: the only regions that differ from the
        previous frame's picture (None: any may), which alone are converted.
        """
        # OpenCV's BT.601 RGB → I420 costs less than PyAV's swscale inside encode()
        # (an encoding thread of our own was tried too: slower on 2 cores, beside x264's threads)
        self._frame.update(image, None if self.frames == 0 else changed)
        self.write_frame(self._frame.frame)

    def write_frame(self, frame: av.VideoFrame) -> None:
        """The next frame, already a ``yuv420p`` frame of the writer's size (x264 copies it)."""
        frame.pts = self.frames
        self.frames += 1
        for packet in self._stream.encode(frame):
            self._container.mux(packet)

    def finish(self) -> None:
        """Flush the encoder and move the file into place."""
        for packet in self._stream.encode():
            self._container.mux(packet)
        self._container.close()
        replace_path(self._tmp, self.path, is_felt_view_file)

    def abort(self) -> None:
        try:
            self._container.close()
        finally:
            self._tmp.unlink(missing_ok=True)

    def __enter__(self) -> Mp4Writer:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            self.finish()
        else:
            self.abort()


def write_png(path: Path, image: np.ndarray) -> None:
    """An RGB picture as a PNG marked as felt's, written aside and moved into place."""
    info = PngImagePlugin.PngInfo()
    info.add_text("Software", MARKER)
    tmp = _temporary(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        Image.fromarray(np.ascontiguousarray(image)).save(tmp, format="PNG", pnginfo=info)
        replace_path(tmp, path, is_felt_view_file)
    finally:
        tmp.unlink(missing_ok=True)


__all__ = [
    "H264_THREADS",
    "MARKER",
    "Box",
    "I420Frame",
    "Mp4Writer",
    "check_output",
    "is_felt_view_file",
    "write_png",
]
