"""The store side of a sync run: episodes committed in order, the statistics attributes and the
progress counters (:class:`StoreWriter`); the progress total read from the videos' headers beside
the run (:class:`FrameEstimates`)."""

from __future__ import annotations

import threading
from typing import Any

from feltcli.frames.video import estimate_frame_count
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


class FrameEstimates:
    """The progress total from the videos' headers, read in a thread beside the run: one container
    open per video (slower still on a network share) would otherwise delay the first frame by one
    open per episode."""

    def __init__(self, out: StoreWriter, raws: list[RawEpisode]):
        self._out, self._raws = out, raws
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="felt-sync-estimate", daemon=True)

    def __enter__(self) -> FrameEstimates:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join()

    def _run(self) -> None:
        for raw in self._raws:
            if self._stop.is_set():
                return
            self._out.estimated(raw.name, estimate_frame_count(raw.video))


__all__ = ["FrameEstimates", "StoreWriter"]
