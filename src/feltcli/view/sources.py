"""What `felt view` looks at: one episode of a replay buffer, a LeRobot v3 dataset, or a raw episode
folder synced in memory.

Each is an :class:`EpisodeSource`: the episode's name, its frame times and its rows handed out in
blocks (bounded memory). A store's episode is read through
:func:`feltcli.lerobot.readers.open_readable` (both formats read alike); a raw folder is read and
aligned by :func:`feltcli.sync.episode.prepare_episode` and its frames decoded and cleaned by
:func:`~feltcli.sync.episode.episode_blocks` with the given :class:`~feltcli.sync.episode.SyncSettings`,
exactly as `felt sync` stores them, so what the viewer shows is what a sync with the same flags writes.
"""

from __future__ import annotations

import os
import tempfile
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Protocol

import numpy as np

from feltcli.base.defaults import DEFAULT_TACTILE_KEY, OUTPUT_SIZE, TIMESTAMP_KEY
from feltcli.base.errors import ConfigError, InputError
from feltcli.base.plurals import counted
from feltcli.base.prefetch import Prefetch
from feltcli.lerobot.readers import Readable, open_readable
from feltcli.raw.episode import RawEpisode
from feltcli.raw.session import SharedStreams, needs_shared_streams
from feltcli.sync.episode import PreparedEpisode, SyncSettings, episode_blocks, prepare_episode

DEFAULT_FPS = 60.0
"""Frame rate assumed for a store without a ``timestamp`` key (the paper's GoPro records at 60 fps)."""


class EpisodeSource(Protocol):
    """One episode to look at; rows come block by block, every block holding the asked keys."""

    name: str
    n_frames: int

    @property
    def frame_times(self) -> np.ndarray: ...  # (N,) seconds

    def has(self, key: str) -> bool: ...

    def blocks(self, keys: Sequence[str], block_rows: int) -> Iterator[dict[str, np.ndarray]]: ...

    def close(self) -> None: ...


def frame_rate(times: np.ndarray, default: float = DEFAULT_FPS) -> float:
    """Frames per second from frame times: one over the median step (``default`` when unknown)."""
    steps = np.diff(np.asarray(times, dtype=np.float64))
    steps = steps[steps > 0]
    return float(1.0 / np.median(steps)) if steps.size else default


class _BlockRead:
    """Rows ``lo:hi`` of ``keys`` (what the look-ahead thread runs)."""

    def __init__(self, store: Readable, keys: Sequence[str]):
        self.store, self.keys = store, list(keys)

    def __call__(self, rows: tuple[int, int]) -> dict[str, np.ndarray]:
        return {key: self.store.read(key, *rows) for key in self.keys}


class StoreEpisode:
    """Episode ``index`` of a replay buffer or LeRobot dataset (opened read-only)."""

    def __init__(self, store: Readable, index: int):
        n = store.n_episodes
        if not -n <= index < n:
            raise ConfigError(
                f"--episode {index} is out of range: the store has {counted(n, 'episode')}",
                path=store.path,
                hint=f"choose 0..{n - 1}, or -1 for the last" if n else "the store is empty",
            )
        self.store = store
        self.index = index % store.n_episodes
        self.slice = store.episode_slice(self.index)
        self.name = store.episode_names[self.index]
        self.n_frames = self.slice.stop - self.slice.start

    @property
    def frame_times(self) -> np.ndarray:
        if TIMESTAMP_KEY in self.store:
            return self.store.read(TIMESTAMP_KEY, self.slice.start, self.slice.stop).astype(np.float64)
        fps = float(getattr(getattr(self.store, "dataset", None), "fps", DEFAULT_FPS))
        return np.arange(self.n_frames, dtype=np.float64) / fps

    def has(self, key: str) -> bool:
        return key in self.store

    def blocks(self, keys: Sequence[str], block_rows: int) -> Iterator[dict[str, np.ndarray]]:
        """Blocks read one ahead in a thread (a JPEG-XL decode releases the GIL), so reading the
        next block overlaps whatever the caller does with this one."""
        start, stop = self.slice.start, self.slice.stop
        ranges = [(lo, min(lo + block_rows, stop)) for lo in range(start, stop, block_rows)]
        yield from Prefetch(_BlockRead(self.store, keys), ranges, workers=1, depth=2, name="felt-view-read")

    def close(self) -> None:
        self.store.close()


class RawEpisodeSource:
    """One raw episode folder, synced in memory with ``settings`` (nothing is written); a bimanual
    take's ``camera{i}/`` sub-folders give ``camera{i}_rgb`` / ``camera{i}_tactile`` as a store does."""

    def __init__(self, folder: Path, settings: SyncSettings, *, decode_threads: int = 1):
        self.prepared: PreparedEpisode = _prepare(folder, settings.validate())
        self.name = folder.name
        self.n_frames = self.prepared.alignment.n_frames
        self.decode_threads = decode_threads

    @property
    def frame_times(self) -> np.ndarray:
        return self.prepared.alignment.frame_times.astype(np.float64)

    def _rows(self, lo: int, hi: int) -> dict[str, np.ndarray]:
        """Every key but the frames for rows ``lo:hi``, as :func:`episode_blocks` builds them (each
        further camera's ``camera{i}_tactile`` too)."""
        al, ep = self.prepared.alignment, self.prepared
        tactile = np.concatenate(
            [ep.left_values[al.left_index[lo:hi]], ep.right_values[al.right_index[lo:hi]]], axis=2
        )
        rows = {DEFAULT_TACTILE_KEY: tactile.astype(np.float32, copy=False)}
        for i, camera in enumerate(ep.cameras, 1):
            if (pads := camera.tactile(lo, hi)) is not None:
                rows[f"camera{i}_tactile"] = pads
        return rows | {key: value[lo:hi] for key, value in ep.lowdim.items()}

    def _frame_keys(self) -> list[str]:
        """The frame keys of every camera: camera0's and each ``camera{i}/`` sub-folder's."""
        return ["camera0_rgb", *(f"camera{i}_rgb" for i in range(1, len(self.prepared.cameras) + 1))]

    def has(self, key: str) -> bool:
        pads = [
            f"camera{i}_tactile"
            for i, c in enumerate(self.prepared.cameras, 1)
            if c.rows.left_index is not None
        ]
        return key in (*self._frame_keys(), DEFAULT_TACTILE_KEY, *pads, *self.prepared.lowdim)

    def blocks(self, keys: Sequence[str], block_rows: int) -> Iterator[dict[str, np.ndarray]]:
        if not set(keys) & set(self._frame_keys()):  # no frames asked: nothing to decode
            for lo in range(0, self.n_frames, block_rows):
                rows = self._rows(lo, min(lo + block_rows, self.n_frames))
                yield {key: rows[key] for key in keys}
            return
        blocks = episode_blocks(self.prepared, block_frames=block_rows, decode_threads=self.decode_threads)
        for block in blocks:  # frames decoded and cleaned in the decoder's own threads
            yield {key: block[key] for key in keys}

    def close(self) -> None:
        pass


def _prepare(folder: Path, settings: SyncSettings) -> PreparedEpisode:
    """The episode aligned as `felt sync` aligns it; one without its own tactile / robot file reads
    the session's at the raw folder's root, parsed into a temporary folder (never into raw/)."""
    raw = RawEpisode(folder.name, folder)
    if not needs_shared_streams(folder.parent, [folder]):
        return prepare_episode(raw, settings)
    with tempfile.TemporaryDirectory(prefix="felt-view-session-") as cache:
        shared = SharedStreams.prepare(folder.parent, cache)
        return prepare_episode(raw, settings, shared)


def is_raw_episode(path: Path) -> bool:
    """A raw episode folder: it holds ``rgb.mp4`` (docs/raw-format.md)."""
    return path.is_dir() and (path / "rgb.mp4").is_file()


def open_source(
    data: str | os.PathLike[str],
    episode: int = 0,
    *,
    settings: SyncSettings | None = None,
    frame_size: int = OUTPUT_SIZE,
) -> EpisodeSource:
    """Episode ``episode`` of a store / dataset, or the raw episode folder ``data`` (synced with
    ``settings``, the defaults of `felt sync` when None)."""
    path = Path(data)
    if not path.exists():
        raise InputError("does not exist", path=path)
    if is_raw_episode(path):
        return RawEpisodeSource(path, settings or SyncSettings())
    if path.is_dir() and any(is_raw_episode(p) for p in path.iterdir() if p.is_dir()):
        raise ConfigError(
            "is a folder of raw episodes; felt view shows one episode",
            path=path,
            hint="give one episode folder, e.g. felt view raw/ep_003",
        )
    return StoreEpisode(open_readable(path, frame_size=frame_size), episode)


__all__ = [
    "DEFAULT_FPS",
    "EpisodeSource",
    "RawEpisodeSource",
    "StoreEpisode",
    "frame_rate",
    "is_raw_episode",
    "open_source",
]
