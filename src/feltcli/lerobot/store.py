"""A LeRobot v3.0 dataset read like a replay buffer, for ``felt train``, ``felt metrics`` and the report.

:func:`feltcli.lerobot.readers.open_readable` opens it as :class:`LeRobotStore`,
the reading half of :class:`~feltcli.store.replay_buffer.ReplayBuffer`'s interface (episodes, keys, rows,
blocks, rows in any order), so training and scoring code reads both alike. Its keys are the
dataset's features, and the replay-buffer names felt uses by default work too: ``camera0_rgb`` is
``observation.images.camera0``, ``camera0_tactile`` is ``observation.tactile.camera0``
(:func:`feltcli.lerobot.names.lerobot_name`). Video frames are decoded by timestamp as LeRobot
reads them; square frames are returned as decoded, others centre-cropped and area-resized to the
synced size as ``felt sync`` does (``frame_size``).
"""

from __future__ import annotations

import re
from collections.abc import Iterator, Sequence
from types import TracebackType
from typing import Any

import numpy as np

from feltcli.base.defaults import OUTPUT_SIZE
from feltcli.base.errors import StoreError
from feltcli.lerobot.arrow import row_shape
from feltcli.lerobot.frame_prep import FramePrep
from feltcli.lerobot.layout import DEFAULT_FEATURES, LeRobotDir
from feltcli.lerobot.names import lerobot_name
from feltcli.lerobot.video_decoding import VideoFrameReader
from feltcli.store.replay_buffer import KeyState

VIDEO_BLOCK_ROWS = 64


def felt_name(feature: str) -> str:
    """The replay-buffer key of a LeRobot feature (the inverse of :func:`lerobot_name`)."""
    if feature.startswith("observation.images."):
        camera = feature.removeprefix("observation.images.")
        return f"{camera}_rgb" if re.fullmatch(r"camera\d+", camera) else feature
    if match := re.fullmatch(r"observation\.tactile\.(camera\d+)(_.+)?", feature):
        return f"{match.group(1)}_tactile{match.group(2) or ''}"
    return feature


class LeRobotStore:
    """A LeRobot dataset read like a replay buffer (read-only)."""

    mode = "r"

    def __init__(self, dataset: LeRobotDir, *, frame_size: int = OUTPUT_SIZE):
        self.dataset = dataset
        self.path = dataset.root
        self.frame_size = frame_size
        self._readers: dict[str, VideoFrameReader] = {}

    # ------------------------------------------------------------------ episodes
    @property
    def episode_ends(self) -> np.ndarray:
        return self.dataset.episode_ends

    @property
    def n_episodes(self) -> int:
        return self.dataset.n_episodes

    @property
    def n_steps(self) -> int:
        return self.dataset.n_frames

    @property
    def episode_lengths(self) -> np.ndarray:
        return np.diff(self.episode_ends, prepend=0)

    @property
    def episode_names(self) -> list[str]:
        return self.dataset.episode_names

    @property
    def attrs(self) -> dict[str, Any]:
        return {}

    def episode_slice(self, index: int) -> slice:
        if not -self.n_episodes <= index < self.n_episodes:
            raise IndexError(f"episode {index} out of range (dataset has {self.n_episodes})")
        episode = self.dataset.episodes[index % self.n_episodes]
        return slice(episode.from_index, episode.to_index)

    def episode_of_row(self, rows: np.ndarray | int) -> np.ndarray:
        return self.dataset.episode_of_row(rows)

    # ------------------------------------------------------------------ keys
    def _feature(self, key: str) -> str:
        features = self.dataset.features
        if key in features:
            return key
        name = lerobot_name(key)
        if name in features:
            return name
        raise StoreError(f"has no feature {key!r}", path=self.path, hint=f"features: {', '.join(features)}")

    def keys(self) -> list[str]:
        """The dataset's features (LeRobot's bookkeeping columns but ``timestamp`` left out), then the
        replay-buffer names of those that have one (``camera0_rgb`` …)."""
        names = [k for k in self.dataset.features if k not in DEFAULT_FEATURES or k == "timestamp"]
        return names + [alias for k in names if (alias := felt_name(k)) != k]

    def __contains__(self, key: object) -> bool:
        if not isinstance(key, str):
            return False
        try:
            self._feature(key)
        except StoreError:
            return False
        return True

    def key_state(self, key: str) -> KeyState:
        self._feature(key)
        return KeyState(complete=True, rows_done=self.n_steps)

    def key_attrs(self, key: str) -> dict[str, Any]:
        return dict(self.dataset.features[self._feature(key)])

    def _is_video(self, name: str) -> bool:
        return self.dataset.features[name]["dtype"] == "video"

    def _reader(self, name: str) -> VideoFrameReader:
        reader = self._readers.get(name)
        if reader is None:
            height, width = (int(s) for s in self.dataset.features[name]["shape"][:2])
            prep = FramePrep(passthrough=True) if height == width else FramePrep(size=self.frame_size)
            reader = self._readers[name] = VideoFrameReader(self.dataset, name, prep)
        return reader

    def row_shape(self, key: str) -> tuple[int, ...]:
        name = self._feature(key)
        if self._is_video(name):
            return (*self._reader(name).frame_hw(), 3)
        return row_shape(self.dataset.features[name])

    def dtype(self, key: str) -> np.dtype:
        name = self._feature(key)
        return np.dtype(np.uint8) if self._is_video(name) else np.dtype(self.dataset.features[name]["dtype"])

    def chunk_rows(self, key: str) -> int:
        return 1 if self._is_video(self._feature(key)) else 4096

    # ------------------------------------------------------------------ reading
    def read(self, key: str, start: int = 0, stop: int | None = None) -> np.ndarray:
        name = self._feature(key)
        stop = self.n_steps if stop is None else min(stop, self.n_steps)
        if self._is_video(name):
            return self._reader(name).read(start, stop)
        return self.dataset.read(name, start, stop)

    def read_rows(self, key: str, rows: Sequence[int] | np.ndarray) -> np.ndarray:
        """Rows in any order (frames decoded by timestamp; columns read from their files)."""
        rows = np.asarray(rows, dtype=np.int64)
        if rows.size and (rows.min() < 0 or rows.max() >= self.n_steps):
            raise StoreError(f"rows outside 0..{self.n_steps - 1} requested from {key!r}", path=self.path)
        name = self._feature(key)
        if self._is_video(name):
            return self._reader(name).read_rows(rows)
        if not rows.size:
            return self.dataset.read(name, 0, 0)
        lo, hi = int(rows.min()), int(rows.max()) + 1
        return self.dataset.read(name, lo, hi)[rows - lo]

    def iter_blocks(
        self, key: str, block_rows: int | None = None, start: int = 0, stop: int | None = None
    ) -> Iterator[tuple[int, np.ndarray]]:
        stop = self.n_steps if stop is None else min(stop, self.n_steps)
        block_rows = block_rows or VIDEO_BLOCK_ROWS
        for lo in range(start, stop, block_rows):
            yield lo, self.read(key, lo, min(lo + block_rows, stop))

    def close(self) -> None:
        for reader in self._readers.values():
            reader.close()
        self._readers.clear()

    def __enter__(self) -> LeRobotStore:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()


__all__ = ["LeRobotStore", "felt_name"]
