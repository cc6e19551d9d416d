"""Video decoding for `felt sync` with PyAV: frame times, threaded decoding, crop + resize in swscale.

Decoding is the floor of the sync work, so everything per frame stays inside FFmpeg where it can:
the centre crop and the area resize to the stored size run in one filter graph
(``crop → scale(flags=area) → rgb24``, far cheaper than converting the full frame to RGB and
``cv2.resize(INTER_AREA)``-ing it; ``bench/sync_bench.py`` times the stages), and the reduced grey
image for tag detection comes from swscale too.

Broken files (no video stream, truncated, undecodable) raise :class:`~feltcli.base.errors.InputError`.
"""

from __future__ import annotations

import threading
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from fractions import Fraction
from pathlib import Path
from typing import TypeVar

import av
import numpy as np

from feltcli.base.errors import InputError
from feltcli.base.prefetch import Prefetch
from feltcli.frames.cleanup import CropBox, TagSearch

T = TypeVar("T")


@dataclass(frozen=True)
class VideoInfo:
    """What a demux pass (no decoding) tells about a video."""

    path: Path
    width: int
    height: int
    codec: str
    pix_fmt: str
    time_base: Fraction
    pts: np.ndarray  # (n_frames,) int64 presentation stamps in stream time_base, presentation order
    keyframes: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    """Indices (into ``pts``) of the frames a decoder can start at (the container's sync samples)."""

    @property
    def n_frames(self) -> int:
        return len(self.pts)

    def pts_seconds(self) -> np.ndarray:
        return self.pts.astype(np.float64) * float(self.time_base)


def _open(path: Path) -> av.container.InputContainer:
    if not path.is_file():
        raise InputError("missing video file", path=path)
    if path.stat().st_size == 0:
        raise InputError("video file is empty (0 bytes): the recording did not finish writing?", path=path)
    try:
        container = av.open(str(path), mode="r")
    except av.error.FFmpegError as exc:
        raise InputError(
            f"not a readable video ({exc.strerror or exc}); truncated or not an MP4?", path=path
        ) from exc
    if not container.streams.video:
        container.close()
        raise InputError("has no video stream", path=path)
    return container


def probe_video(path: str | Path) -> VideoInfo:
    """Size, codec and every frame's presentation stamp, from one demux pass (no decoding)."""
    path = Path(path)
    container = _open(path)
    try:
        stream = container.streams.video[0]
        ctx = stream.codec_context
        if not ctx.width or not ctx.height:
            raise InputError("video stream has no frame size", path=path)
        stamps, keyframe_stamps = [], []
        try:
            for packet in container.demux(stream):
                if packet.size == 0:
                    continue  # the demuxer's final flush packet
                if packet.pts is None:
                    raise InputError("a video packet has no presentation time stamp", path=path)
                stamps.append(packet.pts)
                if packet.is_keyframe:
                    keyframe_stamps.append(packet.pts)
        except av.error.FFmpegError as exc:
            raise InputError(f"video is truncated or corrupt ({exc.strerror or exc})", path=path) from exc
        if not stamps:
            raise InputError("video has no frames", path=path)
        pts = np.sort(np.asarray(stamps, dtype=np.int64))
        return VideoInfo(
            path=path,
            width=int(ctx.width),
            height=int(ctx.height),
            codec=str(ctx.name),
            pix_fmt=str(ctx.format.name) if ctx.format is not None else "?",
            time_base=Fraction(stream.time_base),
            pts=pts,
            keyframes=np.searchsorted(pts, np.asarray(keyframe_stamps, dtype=np.int64)),
        )
    finally:
        container.close()


def frame_times(
    info: VideoInfo, *, rgb_timestamps: np.ndarray | None, video_start_time: float | None
) -> np.ndarray:
    """Received time of each frame: ``rgb_timestamps.npy``, else ``video_start_time + pts·time_base``."""
    if rgb_timestamps is not None:
        stamps_file = info.path.with_name("rgb_timestamps.npy").name
        if len(rgb_timestamps) > info.n_frames:  # the recorder saw frames the file no longer holds
            raise InputError(
                f"{info.path.name} looks truncated: {info.n_frames} decodable frames, "
                f"{stamps_file} has {len(rgb_timestamps)}",
                path=info.path,
            )
        if len(rgb_timestamps) < info.n_frames:
            raise InputError(
                f"{stamps_file} has {len(rgb_timestamps)} times for the {info.n_frames} frames of "
                f"{info.path.name} (one time per frame expected)",
                path=info.path.with_name(stamps_file),
            )
        return np.asarray(rgb_timestamps, dtype=np.float64)
    if video_start_time is None:
        raise InputError(
            "no frame times: neither rgb_timestamps.npy nor meta.json video_start_time exists",
            path=info.path.parent,
        )
    return float(video_start_time) + info.pts_seconds()


EIGHT_BIT_LUMA_FIRST = {
    "yuv420p",
    "yuvj420p",
    "yuv422p",
    "yuvj422p",
    "yuv444p",
    "yuvj444p",
    "nv12",
    "nv21",
    "gray",
}


def crop_resize_graph(frame: av.VideoFrame, crop: CropBox, size: int, time_base: Fraction) -> av.filter.Graph:
    """The FFmpeg filter graph felt prepares frames with: a square crop, an area resize to ``size``,
    RGB out (for frames of ``frame``'s size and format). One definition for `felt sync` and for
    LeRobot frames, so both give the same pixels."""
    graph = av.filter.Graph()
    # One thread: felt runs one graph per conversion thread already, and FFmpeg's slice threads on
    # top (one per core by default) only add hand-overs (same pixels).
    graph.threads = 1
    chain = [
        graph.add_buffer(
            width=frame.width, height=frame.height, format=frame.format.name, time_base=time_base
        ),
        graph.add("crop", f"{crop.side}:{crop.side}:{crop.x0}:{crop.y0}:exact=1"),
        graph.add("scale", f"{size}:{size}:flags=area"),
        graph.add("format", "rgb24"),
        graph.add("buffersink"),
    ]
    for a, b in zip(chain[:-1], chain[1:], strict=True):
        a.link_to(b)
    graph.configure()
    return graph


def luma_plane(frame: av.VideoFrame) -> np.ndarray:
    """The 8-bit luma of a frame, (H, W): a view of plane 0 where that is 8-bit luma, else via swscale."""
    if frame.format.name in EIGHT_BIT_LUMA_FIRST:
        plane = frame.planes[0]
        return np.frombuffer(plane, dtype=np.uint8).reshape(frame.height, plane.line_size)[:, : frame.width]
    return frame.to_ndarray(format="gray")


class _StampsUnusable(Exception):
    """After a seek, the decoder's first frame carries a stamp the demuxer did not list."""


@dataclass
class DecodedFrame:
    """One decoded frame, cropped and resized to the output size, with its reduced luma for tag detection."""

    index: int
    image: np.ndarray  # (size, size, 3) uint8 RGB
    luma: np.ndarray | None  # the reduced luma of the tag search box, or None


class _FrameConverter:
    """Crop + area resize (one FFmpeg filter graph) and the reduced luma, for one thread at a time."""

    def __init__(self, info: VideoInfo, size: int, time_base: Fraction, luma_search: TagSearch | None):
        self.info = info
        self.size = size
        self.crop = CropBox.centered(info.width, info.height)
        self.luma_search = luma_search
        self.time_base = time_base
        self._graph: av.filter.Graph | None = None
        self._graph_format: tuple[int, int, str] | None = None

    def _resizer(self, frame: av.VideoFrame) -> av.filter.Graph:
        key = (frame.width, frame.height, frame.format.name)
        if self._graph is None or self._graph_format != key:
            if (frame.width, frame.height) != (self.info.width, self.info.height):
                raise InputError(
                    f"frame size changes mid-stream ({frame.width}×{frame.height}, "
                    f"started {self.info.width}×{self.info.height})",
                    path=self.info.path,
                )
            self._graph = crop_resize_graph(frame, self.crop, self.size, self.time_base)
            self._graph_format = key
        return self._graph

    def __call__(self, index: int, frame: av.VideoFrame) -> DecodedFrame:
        graph = self._resizer(frame)
        graph.push(frame)
        image = graph.pull().to_ndarray()
        luma = None
        if self.luma_search is not None:
            luma = self.luma_search.reduce(luma_plane(frame))
        return DecodedFrame(index=index, image=image, luma=luma)


class FrameReader:
    """Decode ``frame_start:frame_stop`` of a video into output-size RGB frames (threaded decoding).

    >>> with FrameReader(info, size=224) as reader:                 # doctest: +SKIP
    ...     for frame in reader.frames(0, info.n_frames): ...

    :meth:`map_frames` also runs the conversion and a per-frame function in worker threads. A reader
    opened without a ``size`` hands out the decoder's own frames only (:meth:`decoded`, native size
    and planes, no filter graph).
    """

    def __init__(
        self,
        info: VideoInfo,
        *,
        size: int | None = None,
        luma_search: TagSearch | None = None,
        threads: int = 0,
    ):
        """``size``: the side of :meth:`frames`' square RGB output (None: :meth:`decoded` only);
        ``luma_search``: also hand out the reduced luma of that box (tag detection)."""
        self.info = info
        self.size = size
        self.luma_search = luma_search
        self.threads = threads
        self._container: av.container.InputContainer | None = None
        self._reopen()
        self._converter = None if size is None else self._new_converter()
        self.skipped = 0

    def _reopen(self) -> None:
        """(Re)open the video at its start, with this reader's decoder threads."""
        if self._container is not None:
            self._container.close()
        self._container = _open(self.info.path)
        self._stream = self._container.streams.video[0]
        self._stream.thread_type = "AUTO"
        self._stream.thread_count = self.threads

    def _new_converter(self) -> _FrameConverter:
        if self.size is None:
            raise ValueError("this FrameReader has no output size: it hands out decoded() frames only")
        return _FrameConverter(self.info, self.size, self._stream.time_base, self.luma_search)

    def close(self) -> None:
        self._container.close()

    def __enter__(self) -> FrameReader:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def decoded(self, frame_start: int, frame_stop: int) -> Iterator[tuple[int, av.VideoFrame]]:
        """The decoded frames ``frame_start`` to ``frame_stop - 1`` with their indices, as
        the decoder hands them out (no conversion): for readers that want the planes themselves.

        Decoding starts at the last keyframe before ``frame_start`` (frames before the kept span are
        not decoded only to be dropped); after such a seek each frame's index is found from its
        stamp (and where the decoder's stamps are not the demuxer's, from the start by counting).
        :attr:`skipped` counts the frames decoded and not handed out.
        """
        first = self._seek_start(frame_start)
        if first:
            try:
                yield from self._decode(frame_start, frame_stop, first)
                return
            except _StampsUnusable:
                self._reopen()
        yield from self._decode(frame_start, frame_stop, 0)

    def _seek_start(self, frame_start: int) -> int:
        """Seek to the last keyframe at or before ``frame_start``; returns its index (0: no seek)."""
        keyframes = self.info.keyframes
        before = keyframes[keyframes <= frame_start]
        if frame_start <= 0 or not len(before) or before[-1] == 0:
            return 0
        start = int(before[-1])
        self._container.seek(int(self.info.pts[start]), stream=self._stream, backward=True, any_frame=False)
        return start

    def _decode(
        self, frame_start: int, frame_stop: int, seeked_to: int
    ) -> Iterator[tuple[int, av.VideoFrame]]:
        index = 0
        try:
            for frame in self._container.decode(self._stream) if frame_stop > 0 else ():
                if seeked_to:
                    index = self._index_of(frame, first=index == 0)
                if index >= frame_start:
                    yield index, frame
                else:
                    self.skipped += 1
                index += 1
                if index >= frame_stop:
                    break
        except av.error.FFmpegError as exc:
            raise InputError(
                f"decoding failed at frame {index} ({exc.strerror or exc}); truncated or corrupt video",
                path=self.info.path,
            ) from exc
        if index < frame_stop:
            raise InputError(
                f"video ended after {index} decoded frames, expected {self.info.n_frames} (truncated?)",
                path=self.info.path,
            )

    def _index_of(self, frame: av.VideoFrame, *, first: bool) -> int:
        """A decoded frame's index, from its presentation stamp (after a seek)."""
        index = int(np.searchsorted(self.info.pts, frame.pts)) if frame.pts is not None else -1
        if 0 <= index < self.info.n_frames and self.info.pts[index] == frame.pts:
            return index
        if first:
            raise _StampsUnusable
        raise InputError(
            f"a decoded frame's time stamp ({frame.pts}) is not one the demuxer listed", path=self.info.path
        )

    def frames(self, frame_start: int, frame_stop: int) -> Iterator[DecodedFrame]:
        """Decoded frames ``frame_start`` to ``frame_stop - 1`` (earlier frames are decoded and skipped)."""
        converter = self._converter or self._new_converter()
        for index, frame in self.decoded(frame_start, frame_stop):
            yield converter(index, frame)

    def map_frames(
        self, frame_start: int, frame_stop: int, fn: Callable[[DecodedFrame], T], *, workers: int = 1
    ) -> Iterator[T]:
        """``fn(frame)`` for the frames of :meth:`frames`, in order.

        With ``workers`` > 1 this thread only decodes; the crop + resize, the luma reduction and
        ``fn`` run in a pool of ``workers`` threads (FFmpeg's filters, OpenCV and the codecs release
        the GIL), each with its own filter graph. ``fn`` must be safe to call from several threads.
        At most ``2 × workers`` frames are in flight.
        """
        if workers <= 1:
            for frame in self.frames(frame_start, frame_stop):
                yield fn(frame)
            return
        local = threading.local()

        def work(index: int, frame: av.VideoFrame) -> T:
            converter = getattr(local, "converter", None)
            if converter is None:
                converter = local.converter = self._new_converter()
            return fn(converter(index, frame))

        decoded = self.decoded(frame_start, frame_stop)
        yield from Prefetch(
            lambda pair: work(*pair), decoded, workers=workers, depth=2 * workers, name="felt-frame"
        )


def estimate_frame_count(path: str | Path) -> int:
    """The frame count a video's header announces (0 when unknown or unreadable); for progress bars only."""
    try:
        with av.open(str(path), mode="r") as container:
            return int(container.streams.video[0].frames) if container.streams.video else 0
    except (av.error.FFmpegError, OSError):
        return 0
