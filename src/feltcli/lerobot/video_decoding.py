"""Frames of a LeRobot dataset's videos by timestamp, as LeRobot's loader finds them: the frame nearest
each queried time within ``TIMESTAMP_TOLERANCE_S`` (:class:`TimestampDecoder`), by dataset row and
prepared for the model (:class:`VideoFrameReader`)."""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from fractions import Fraction
from pathlib import Path

import av
import numpy as np

from feltcli.base.errors import InputError
from feltcli.lerobot.frame_prep import FrameConverter, FramePrep
from feltcli.lerobot.layout import TIMESTAMP_TOLERANCE_S, LeRobotDir

FORWARD_SEEK_S = 2.0
"""A query this far past the last decoded frame seeks instead of decoding every frame in between."""


class TimestampDecoder:
    """Frames of one mp4 at given times, the nearest within ``tolerance_s`` (LeRobot's rule).

    Reading forward (the usual case: blocks of an episode, episodes in order) decodes each frame
    once; a time before the last one decoded seeks back to the key frame before it, as LeRobot's
    pyav backend does.
    """

    def __init__(self, path: Path, tolerance_s: float = TIMESTAMP_TOLERANCE_S):
        if not path.is_file():
            raise InputError("missing video file", path=path)
        self.path = path
        self.tolerance_s = tolerance_s
        try:
            self._container = av.open(str(path))
        except av.error.FFmpegError as exc:
            raise InputError(f"not a readable video ({exc})", path=path) from exc
        if not self._container.streams.video:
            raise InputError("has no video stream", path=path)
        self._stream = self._container.streams.video[0]
        self._stream.thread_type = "AUTO"
        self._time_base = Fraction(self._stream.time_base)
        self._frames: Iterator[av.VideoFrame] | None = None
        self._last: av.VideoFrame | None = None  # the last decoded frame (not yet consumed)
        self._last_time = -np.inf

    def close(self) -> None:
        self._container.close()

    def _seek(self, seconds: float) -> None:
        target = int(max(0.0, seconds) / self._time_base)
        self._container.seek(target, stream=self._stream, backward=True, any_frame=False)
        self._frames = self._container.decode(self._stream)
        self._last, self._last_time = None, -np.inf

    def _next(self) -> av.VideoFrame | None:
        assert self._frames is not None
        try:
            frame = next(self._frames)
        except StopIteration:
            return None
        except av.error.FFmpegError as exc:
            raise InputError(f"decoding failed ({exc}); truncated or corrupt video", path=self.path) from exc
        return frame

    def _time(self, frame: av.VideoFrame) -> float:
        return float(frame.pts * self._time_base)

    def frames_at(self, times: Sequence[float]) -> list[av.VideoFrame]:
        """One decoded frame per query time (ascending times decode in one pass)."""
        out = []
        for t in times:
            behind = t < self._last_time - self.tolerance_s
            if self._frames is None or behind or t > self._last_time + FORWARD_SEEK_S:
                self._seek(t - self.tolerance_s)  # the key frame at or before t
            out.append(self._frame_near(float(t)))
        return out

    def _frame_near(self, t: float) -> av.VideoFrame:
        best: av.VideoFrame | None = None
        best_dist = np.inf
        if self._last is not None:
            best, best_dist = self._last, abs(self._last_time - t)
        while self._last is None or self._last_time < t + self.tolerance_s:
            frame = self._next()
            if frame is None:
                break
            self._last, self._last_time = frame, self._time(frame)
            dist = abs(self._last_time - t)
            if dist < best_dist:
                best, best_dist = frame, dist
            if self._last_time > t:
                break
        if best is None or not best_dist < self.tolerance_s:
            nearest = "no frame" if best is None else f"the nearest frame is {best_dist:.6f} s away"
            raise InputError(
                f"no frame within {self.tolerance_s} s of t = {t:.6f} s ({nearest})",
                path=self.path,
                hint="the episode's from_timestamp / timestamps do not match the video",
            )
        return best


class VideoFrameReader:
    """Frames of one camera of a dataset by row, decoded by timestamp and prepared (:class:`FramePrep`).

    One decoder per video file is kept open; rows are read in any order (forward is fastest).
    """

    def __init__(self, dataset: LeRobotDir, key: str, prep: FramePrep = FramePrep(passthrough=True)):
        if key not in dataset.video_keys:
            raise InputError(
                f"has no video feature {key!r}",
                path=dataset.root,
                hint=f"video features: {', '.join(dataset.video_keys) or 'none'}",
            )
        self.dataset, self.key, self.prep = dataset, key, prep
        self._decoders: dict[Path, TimestampDecoder] = {}
        self._converter = FrameConverter(prep)

    def close(self) -> None:
        for decoder in self._decoders.values():
            decoder.close()
        self._decoders.clear()

    def frame_hw(self) -> tuple[int, int]:
        """(height, width) of the frames this reader returns."""
        shape = self.dataset.features[self.key]["shape"]
        return self.prep.output_hw(int(shape[1]), int(shape[0]))

    def read(self, start: int, stop: int) -> np.ndarray:
        """Frames of rows ``start:stop`` as (n, H, W, 3) uint8."""
        return self.read_rows(np.arange(start, stop))

    def read_rows(self, rows: np.ndarray) -> np.ndarray:
        rows = np.asarray(rows, dtype=np.int64)
        height, width = self.frame_hw()
        out = np.empty((len(rows), height, width, 3), dtype=np.uint8)
        if not len(rows):
            return out
        ds = self.dataset
        episodes = ds.episode_of_row(rows)
        order = np.argsort(rows, kind="stable")
        lo, hi = int(rows.min()), int(rows.max()) + 1
        stamps = ds.timestamps(lo, hi)
        for ep in np.unique(episodes[order]):
            sel = order[episodes[order] == ep]
            span = ds.episodes[int(ep)].videos[self.key]
            path = ds.video_path(self.key, span)
            decoder = self._decoders.get(path)
            if decoder is None:
                decoder = self._decoders[path] = TimestampDecoder(path)
            self._converter.path = path
            times = [span.from_timestamp + float(stamps[r - lo]) for r in rows[sel]]
            for i, frame in zip(sel, decoder.frames_at(times), strict=True):
                out[i] = self._converter(frame)
        return out


__all__ = ["FORWARD_SEEK_S", "TimestampDecoder", "VideoFrameReader"]
