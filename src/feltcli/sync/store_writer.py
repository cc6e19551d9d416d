"""The store side of a sync run: episodes committed in order, the statistics attributes and the
progress counters (:class:`StoreWriter`); the progress total read from the videos' headers beside
the run (:class:`FrameEstimates`).

The progress and the free-space check count the frames of **every** camera: a row of a bimanual
episode stores two frames (``camera0_rgb`` and ``camera1_rgb``), each with its pads and robot state."""

from __future__ import annotations

import threading
from collections.abc import Callable
from typing import Any

from feltcli.base.cameras import cameras_with
from feltcli.base.defaults import TACTILE_SHAPE
from feltcli.frames.video import estimate_frame_count
from feltcli.raw.cameras import camera_videos
from feltcli.raw.episode import RawEpisode
from feltcli.store.replay_buffer import ReplayBuffer
from feltcli.sync.episode import EpisodeReport
from feltcli.sync.report import ProgressCallback, SyncProgress


class StoreWriter:
    """Writes episodes into the store in order; keeps the per-episode statistics attributes current.

    Its progress counters are also updated from the thread that reads the videos' frame estimates
    (:class:`FrameEstimates`), hence the lock; progress callbacks are made with it held, one at a time.
    """

    def __init__(
        self, rb: ReplayBuffer, on_progress: ProgressCallback | None, expected: dict[str, int], episodes: int
    ):
        self.rb = rb
        self.on_progress = on_progress
        self.expected = dict(expected)  # frames each episode is expected to give (header estimate, then kept)
        self.exact: set[str] = set()  # episodes whose expected count is final (aligned or finished)
        self.seen: dict[str, int] = {}
        self.totals = {"episodes": episodes, "frames": sum(expected.values())}
        attrs = rb.attrs
        self.stats: dict[str, Any] = dict(attrs.get("sync_episodes", {}))
        self.rejected: dict[str, str] = dict(attrs.get("sync_rejected", {}))
        self.frames_done = 0
        self.episodes_done = 0
        self._lock = threading.Lock()

    def emit(self, event: str, episode: str | None = None, report: EpisodeReport | None = None) -> None:
        with self._lock:
            self._emit(event, episode, report)

    def _emit(self, event: str, episode: str | None = None, report: EpisodeReport | None = None) -> None:
        if self.on_progress is not None:
            self.on_progress(
                SyncProgress(
                    event=event,  # type: ignore[arg-type]
                    episodes_total=self.totals["episodes"],
                    episodes_done=self.episodes_done,
                    frames_done=self.frames_done,
                    frames_total=self.totals["frames"],
                    episode=episode,
                    report=report,
                )
            )

    def _expect(self, name: str, frames: int, *, exact: bool) -> None:
        if name in self.exact:
            return
        self.totals["frames"] += frames - self.expected.get(name, 0)
        self.expected[name] = frames
        if exact:
            self.exact.add(name)

    def estimated(self, name: str, frames: int) -> None:
        """The frame count a video's header announces (the total grows without an event)."""
        with self._lock:
            self._expect(name, frames, exact=False)

    def planned(self, name: str, kept: int) -> None:
        """The episode is aligned: its frame count replaces the header's estimate in the total."""
        with self._lock:
            self._expect(name, kept, exact=True)
            self._emit("episode_started", name)

    def frames(self, name: str, n: int) -> None:
        """``n`` frames stored (every camera's: :func:`block_frames`)."""
        with self._lock:
            self.frames_done += n
            self.seen[name] = self.seen.get(name, 0) + n
            self._emit("frames", name)

    def commit(self, writer: Any, report: EpisodeReport) -> None:
        # The statistics are written with the episode's name, before the episode appears: a crash in
        # between leaves an entry for an episode that is not in the store, which the resumed run
        # overwrites (entries are read for stored names only).
        self.stats[report.name] = report.provenance()
        self.rejected.pop(report.name, None)
        writer.commit(attrs={"sync_episodes": self.stats, "sync_rejected": self.rejected})
        self.finished(report)

    def reject(self, report: EpisodeReport) -> None:
        self.rejected[report.name] = report.reason
        self.rb.update_attrs({"sync_rejected": self.rejected})
        self.finished(report)

    def finished(self, report: EpisodeReport) -> None:
        # A rejected episode never gets its expected frames: the total becomes what was processed.
        with self._lock:
            self.exact.discard(report.name)
            self._expect(report.name, self.seen.get(report.name, 0), exact=True)
            self.episodes_done += 1
            self._emit("episode_done", report.name, report)


RGB_STORED_FRACTION = {"jpegxl": 0.25, "jpegxl-lossy": 0.1, "blosc-zstd": 1.0}
"""Roughly the stored bytes of an RGB frame per byte of its pixels, by image codec, for the
free-space check: lossless JPEG-XL kept 0.20 of the pixels' bytes at 224 px on the example data
(0.52 at 32 px, where the frame is small); a lossy frame is smaller, Blosc barely shrinks a frame."""
LOW_DIM_BYTES_PER_FRAME = 256
"""The robot state and times of a frame, with room for chunk and attribute overhead."""


def stored_bytes_per_frame(size: int, image_codec: str) -> int:
    """Roughly the bytes one synced frame takes in the store: its RGB frame (``size``², by
    :data:`RGB_STORED_FRACTION`), its tactile image (float32, barely compressed) and the low-dim rows."""
    rgb = size * size * 3 * RGB_STORED_FRACTION.get(image_codec, 1.0)
    tactile = TACTILE_SHAPE[0] * TACTILE_SHAPE[1] * 4
    return int(rgb + tactile + LOW_DIM_BYTES_PER_FRAME)


def block_frames(block: dict[str, Any]) -> int:
    """The frames a block of rows stores: its rows times its cameras (its ``camera{i}_rgb`` keys)."""
    return len(block["timestamp"]) * max(len(cameras_with(block, "rgb")), 1)


class FrameEstimates:
    """The progress total from the videos' headers, read in a thread beside the run: one container
    open per video (slower still on a network share) would otherwise delay the first frame by one
    open per episode. An episode's estimate is the frames of all its cameras' videos. ``on_total``
    gets the frames of all of them once they are read (the free-space check)."""

    def __init__(
        self, out: StoreWriter, raws: list[RawEpisode], on_total: Callable[[int], object] | None = None
    ):
        self._out, self._raws, self._on_total = out, raws, on_total
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="felt-sync-estimate", daemon=True)

    def __enter__(self) -> FrameEstimates:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()

    def _run(self) -> None:
        total = 0
        for raw in self._raws:
            if self._stop.is_set():
                return
            frames = sum(estimate_frame_count(video) for video in camera_videos(raw))
            total += frames
            self._out.estimated(raw.name, frames)
        if self._on_total is not None:
            self._on_total(total)


__all__ = ["FrameEstimates", "StoreWriter", "block_frames", "stored_bytes_per_frame"]
