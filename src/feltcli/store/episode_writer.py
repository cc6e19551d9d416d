"""One or more episodes appended to a replay buffer, written in blocks and made visible by one commit.

Every row goes into a chunk file past the arrays' shapes, where no reader looks; the commit
(:func:`~feltcli.store.episode_commit.commit_episodes`) grows the shapes and then
``meta/episode_ends``. The journal records what a crash could leave past the shapes
(:mod:`feltcli.store.journal`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, Protocol

import numpy as np
import zarr

from feltcli.base.errors import StoreError
from feltcli.store.chunk_writer import EncodedRows, RowChunkWriter, write_chunk
from feltcli.store.chunk_writer import supports as supports_row_chunks
from feltcli.store.journal import Journal


class EpisodeStore(Protocol):
    """What an :class:`EpisodeWriter` needs of the replay buffer it appends to (which has it all)."""

    path: Path

    @property
    def n_steps(self) -> int: ...

    @property
    def n_episodes(self) -> int: ...

    def _episode_arrays_for(
        self, arrays: Mapping[str, np.ndarray | EncodedRows]
    ) -> tuple[dict[str, zarr.Array], dict[str, np.ndarray]]: ...

    def _write_journal(self, journal: Journal | None) -> None: ...

    def _row_chunk_writer(self) -> RowChunkWriter: ...

    def _commit_episode(
        self,
        start: int,
        ends: Sequence[int],
        names: Sequence[str | None],
        arrays: Mapping[str, zarr.Array],
        attrs: Mapping[str, Any] | None,
        tails: dict[str, np.ndarray],
    ) -> None: ...

    def _abort_episode(
        self, start: int, high_water: int, arrays: Mapping[str, zarr.Array], *, in_commit: bool
    ) -> None: ...


class EpisodeWriter:
    """Writes one episode in blocks (bounded memory); use as a context manager or call commit().

    Every row goes into a chunk file past the arrays' shapes, so nothing of the episode is visible
    until :meth:`commit` grows them. Image keys (one row per chunk) are written block by block.
    Rows of the other keys are held until they fill their chunk and written chunk by chunk (the
    rest at :meth:`commit`): a low-dim chunk is ~1 MiB, and the chunk the episode starts in also
    holds the previous episodes' last rows (kept from the last commit, or read once). What is held
    stays below one chunk plus one block per key.
    """

    def __init__(self, buffer: EpisodeStore, name: str | None, *, write_in_caller: bool = False):
        self._buffer = buffer
        self._name = name
        self._write_in_caller = write_in_caller
        self._start = buffer.n_steps
        self._rows = 0
        self._keys: list[str] | None = None
        self._arrays: dict[str, zarr.Array] = {}
        self._held: dict[str, list[np.ndarray]] = {}  # low-dim rows from _held_from[key] on, not on disk
        self._held_from: dict[str, int] = {}
        self._ends: list[tuple[int, str | None]] = []  # episodes ended so far: (rows, name)
        self.bytes_stored = 0  # image chunk bytes written (one row per chunk)
        self._committing = False
        self._done = False

    @property
    def rows_written(self) -> int:
        return self._rows

    def _open_arrays(self, arrays: Mapping[str, np.ndarray | EncodedRows]) -> None:
        self._arrays, tails = self._buffer._episode_arrays_for(arrays)
        for key, arr in self._arrays.items():
            chunk = int(arr.chunks[0])
            if chunk > 1:  # the chunk the episode starts in: its committed rows come first
                first = self._start // chunk * chunk
                tail = tails.get(key)
                if tail is None or len(tail) != self._start - first:
                    tail = np.asarray(arr[first : self._start])
                self._held_from[key] = first
                self._held[key] = [tail] if len(tail) else []
        self._keys = sorted(arrays)

    def append(self, block: Mapping[str, np.ndarray | EncodedRows]) -> None:
        """Append rows for every key (all arrays the same length, same keys every block).

        An image key may come as :class:`~feltcli.store.chunk_writer.EncodedRows` (rows as their encoded
        chunks); the chunks are stored as they are when they match the store's codec.
        """
        buf = self._buffer
        if self._done:
            raise StoreError("episode already committed", path=buf.path)
        if not block:
            raise StoreError("an episode block needs at least one key", path=buf.path)
        arrays = {k: v if isinstance(v, EncodedRows) else np.asarray(v) for k, v in block.items()}
        lengths = {k: a.shape[0] if a.ndim else -1 for k, a in arrays.items()}
        if len(set(lengths.values())) != 1 or -1 in lengths.values():
            raise StoreError(f"episode arrays differ in length: {lengths}", path=buf.path)
        if self._keys is None:
            self._open_arrays(arrays)
        elif sorted(arrays) != self._keys:
            raise StoreError(
                f"block keys {sorted(arrays)} differ from earlier blocks {self._keys}", path=buf.path
            )
        for key, value in arrays.items():
            arr = self._arrays[key]
            if tuple(arr.shape[1:]) != tuple(value.shape[1:]):
                raise StoreError(
                    f"{key}: rows of shape {value.shape[1:]} do not match the store's {tuple(arr.shape[1:])}",
                    path=buf.path,
                )
        n = next(iter(lengths.values()))
        lo = self._start + self._rows
        self._rows += n
        # Recorded before any chunk of the block is written: what a crash may leave past the shapes.
        buf._write_journal(Journal("append", self._start, self._start + self._rows, episode=self._name))
        for key, value in arrays.items():
            arr = self._arrays[key]
            if supports_row_chunks(arr):  # image keys: encoded in a pool, past zarr's per-chunk overhead
                # EncodedRows: stored as they are
                self.bytes_stored += buf._row_chunk_writer().write(
                    arr, lo, value, in_caller=self._write_in_caller
                )
            else:
                rows = value.decode() if isinstance(value, EncodedRows) else value
                self._held[key].append(rows.astype(arr.dtype, copy=True))
                self._write_held(key)

    def _held_rows(self, key: str) -> np.ndarray:
        held = self._held[key]
        if not held:
            return np.empty((0, *self._arrays[key].shape[1:]), dtype=self._arrays[key].dtype)
        return held[0] if len(held) == 1 else np.concatenate(held)

    def _write_held(self, key: str) -> None:
        """Write the chunks the held rows of ``key`` fill; keep the rest (less than one chunk)."""
        arr = self._arrays[key]
        chunk = int(arr.chunks[0])
        rows = self._held_rows(key)
        n_out = len(rows) // chunk * chunk
        if not n_out:
            return
        first = self._held_from[key] // chunk
        for i, lo in enumerate(range(0, n_out, chunk)):
            write_chunk(arr, first + i, rows[lo : lo + chunk])
        self._held[key] = [rows[n_out:]] if n_out < len(rows) else []
        self._held_from[key] += n_out

    def end_episode(self, name: str | None) -> None:
        """End an episode here and start the next in the same writer; :meth:`commit` makes all the
        episodes ended so far visible at once (``felt merge``: one commit's metadata writes for
        several short episodes). Each is still whole or absent in the store."""
        if self._rows == (self._ends[-1][0] if self._ends else 0):
            raise StoreError("refusing to end an empty episode", path=self._buffer.path)
        self._ends.append((self._rows, name))

    def commit(self, attrs: Mapping[str, Any] | None = None) -> int:
        """Make the episode (or every episode ended with :meth:`end_episode`) visible; returns the
        index of the last one.

        ``attrs`` are root attributes written with the episodes' names, before they appear.
        """
        buf = self._buffer
        if self._done:
            raise StoreError("episode already committed", path=buf.path)
        if self._rows == 0:
            raise StoreError("refusing to commit an empty episode", path=buf.path)
        if self._ends and self._ends[-1][0] != self._rows:
            raise StoreError("rows after the last end_episode() belong to no episode", path=buf.path)
        ends = self._ends or [(self._rows, self._name)]
        self._committing = True
        tails = {}
        for key in self._held:  # less than a chunk is held: the episode's last, partly filled chunk
            tails[key] = self._held_rows(key)
            arr = self._arrays[key]
            if len(tails[key]):
                write_chunk(arr, self._held_from[key] // int(arr.chunks[0]), tails[key])
        buf._commit_episode(
            self._start,
            [self._start + rows for rows, _ in ends],
            [name for _, name in ends],
            self._arrays,
            attrs,
            tails,  # kept for the next episode
        )
        self._done = True
        return buf.n_episodes - 1

    def abort(self) -> None:
        """Drop the rows written so far (the store is as before the episode)."""
        if not self._done:
            self._done = True
            if self._rows:
                end = self._start + self._rows
                self._buffer._abort_episode(self._start, end, self._arrays, in_commit=self._committing)

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is not None:
            self.abort()
        elif not self._done:  # committed here unless the block did (with its own attributes)
            self.commit()


__all__ = ["EpisodeStore", "EpisodeWriter"]
