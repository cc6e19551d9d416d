"""What `felt sync` tells its caller: the run's :class:`SyncReport` and :class:`SyncProgress` events."""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from feltcli.base.defaults import RGB_LATENCY_S
from feltcli.sync.episode import EpisodeReport, Status
from feltcli.sync.frame_clock import CAPTURE_CLOCKS


def unapplied_rgb_latency_notes(settings: Mapping[str, Any], episodes: Sequence[EpisodeReport]) -> list[str]:
    """One line when the run's RGB latency (given: not the default) was not applied to some of
    ``episodes``, naming them and their clock: a capture clock's frames are capture times, so no
    RGB latency is subtracted from them (unless their meta.json sets one), and the flag would be
    silently without effect there otherwise."""
    given = settings.get("rgb_latency_s")
    if given is None or given == RGB_LATENCY_S:
        return []
    unapplied: dict[str, list[str]] = {}
    for e in episodes:
        applied = e.latencies_s.get("rgb")
        if e.clock in CAPTURE_CLOCKS and applied is not None and applied != given:
            unapplied.setdefault(e.clock, []).append(e.name)
    if not unapplied:
        return []
    where = "; ".join(f"{clock} clock: {', '.join(names)}" for clock, names in unapplied.items())
    return [
        f"--rgb-latency {given:g} was not applied to {sum(map(len, unapplied.values()))} of "
        f"{len(episodes)} episodes ({where}): their frames are capture times "
        "(no RGB latency subtracted; meta.json rgb_latency_s sets one)"
    ]


@dataclass
class SyncReport:
    """The result of :func:`~feltcli.sync.dataset.sync_dataset`."""

    raw_dir: str
    output: str
    settings: dict[str, Any]
    workers: int
    episodes: list[EpisodeReport]
    seconds: float
    store_episodes: int  # episodes in the store after the run (written now or before)
    shard: tuple[int, int] | None = None  # (i, n): this run synced the i-th of n shares

    @property
    def kept(self) -> list[EpisodeReport]:
        return [e for e in self.episodes if e.status == "kept"]

    @property
    def rejected(self) -> list[EpisodeReport]:
        return [e for e in self.episodes if e.status == "rejected"]

    @property
    def skipped(self) -> list[EpisodeReport]:
        return [e for e in self.episodes if e.status == "skipped"]

    @property
    def frames_written(self) -> int:
        return sum(e.frames_kept for e in self.kept)

    @property
    def fps(self) -> float | None:
        return self.frames_written / self.seconds if self.seconds > 0 and self.frames_written else None

    @property
    def exit_code(self) -> int:
        """0 when the store holds at least one episode (or a shard had no episode to sync), 1 when
        nothing usable was produced."""
        return 0 if self.store_episodes > 0 or (self.shard is not None and not self.episodes) else 1

    def latency_notes(self) -> list[str]:
        """:func:`unapplied_rgb_latency_notes` of the run's kept episodes."""
        return unapplied_rgb_latency_notes(self.settings, self.kept)

    def to_dict(self) -> dict[str, Any]:
        return {
            "raw_dir": self.raw_dir,
            "output": self.output,
            "settings": self.settings,
            "workers": self.workers,
            "seconds": self.seconds,
            "frames_written": self.frames_written,
            "fps": self.fps,
            "store_episodes": self.store_episodes,
            "kept": len(self.kept),
            "rejected": len(self.rejected),
            "skipped": len(self.skipped),
            "exit_code": self.exit_code,
            "shard": None if self.shard is None else f"{self.shard[0]}/{self.shard[1]}",
            "episodes": [e.to_dict() for e in self.episodes],
            "notes": self.latency_notes(),
        }


@dataclass(frozen=True)
class SyncProgress:
    """One progress event. ``frames_done`` counts frames processed in this run over all episodes."""

    event: Literal["start", "episode_started", "frames", "episode_done"]
    episodes_total: int
    episodes_done: int
    frames_done: int
    frames_total: int  # from the video headers as they are read beside the run; exact once aligned
    episode: str | None = None
    report: EpisodeReport | None = None


ProgressCallback = Callable[[SyncProgress], None]


__all__ = ["ProgressCallback", "Status", "SyncProgress", "SyncReport"]
