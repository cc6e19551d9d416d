"""The replay-buffer store: the single owner of the on-disk layout.

Layout (Diffusion Policy / UMI / Touch-in-the-Wild compatible)::

    store.zarr/
      data/<key>                (N, ...) arrays, concatenated over episodes
      meta/episode_ends         (E,) int64, exclusive end row of each episode
      feltcli_staging/<key>     keys being added (felt augment, baselines), moved into data/ when complete
      feltcli_journal.json      only while an episode is being appended (see below)

Stores are written in **Zarr format 2** so zarr-python 2.x based loaders open them unchanged;
stores of either format are read. Nothing outside the store package indexes ``meta/episode_ends``,
and :class:`ReplayBuffer` is the one class through which the layout is read and written; it hands
its parts to modules named for them: :mod:`~feltcli.store.layout` (the names),
:mod:`~feltcli.store.opening` (a store made, found, and moved to its path),
:mod:`~feltcli.store.container` (a folder or a zip, built beside its path),
:mod:`~feltcli.store.key_arrays` (where a key's array is), :mod:`~feltcli.store.journal` (the
journal and crash recovery), :mod:`~feltcli.store.array_rows` (row counts and chunks of one array),
:mod:`~feltcli.store.episode_writer` and :mod:`~feltcli.store.episode_commit` (appending episodes),
:mod:`~feltcli.store.key_adding` and :mod:`~feltcli.store.key_staging` (adding keys).

Consistent at every moment
    Other loaders (UMI's and Diffusion Policy's ``ReplayBuffer``) require every ``data/*`` array to
    have exactly ``episode_ends[-1]`` rows and know no completion markers, so a store must be a
    valid replay buffer between any two writes, and after ``kill -9`` at any point: an episode's
    rows are written past the arrays' shapes, where no reader looks, and appear with one growth of
    ``episode_ends`` (:mod:`~feltcli.store.episode_commit`); ``feltcli_journal.json`` records an
    append in flight, and opening the store for appending finishes or undoes it (arrays longer than
    ``episode_ends`` without it are an error, never silently cut: :mod:`~feltcli.store.journal`);
    a key added to an existing store (:meth:`ReplayBuffer.add_key`) is built in
    ``feltcli_staging/<key>`` with a ``complete: false`` marker and moved into ``data/`` (one
    rename) once every row is written, a key it replaces staying in place until then.

    Stores written by feltcli 0.1.0 (no ``feltcli_store_format`` attribute) still open: there a crash
    left rows past ``episode_ends`` or a torn ``episode_ends`` entry (the fill value 0), and
    partly written added keys under ``data/``; those are recognised as that version's own
    interrupted writes.

``.zarr.zip`` stores are read in place. A new zip store is staged as a folder next to the target
and zipped when the buffer is closed (a zip cannot rewrite entries, see zarr's ``ZipStore``);
changing an existing zip in place is refused.
"""

from __future__ import annotations

import math
import os
import shutil
from collections.abc import Iterator, Mapping, Sequence
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import numpy as np
import zarr

from feltcli.base.disk_space import check_free_space
from feltcli.base.errors import StoreError
from feltcli.store import array_rows, episode_commit, journal, key_adding, key_staging, opening
from feltcli.store.chunk_writer import EncodedRows, RowChunkWriter
from feltcli.store.chunk_writer import supports as supports_row_chunks
from feltcli.store.compressors import IMAGE_CODECS, LOW_DIM_CODEC, make_compressor
from feltcli.store.container import is_felt_store, zip_folder_store
from feltcli.store.episode_writer import EpisodeWriter
from feltcli.store.journal import Journal
from feltcli.store.key_arrays import KeyArrays
from feltcli.store.key_staging import KeyState, KeyWriter, is_complete
from feltcli.store.layout import (
    DEFAULT_IMAGE_BLOCK_ROWS,
    EPISODE_ENDS,
    JOURNAL_FILE,
    KEY_STATE_ATTR,
    LOW_DIM_CHUNK_BYTES,
    STAGING_GROUP,
    STORE_FORMAT,
    STORE_FORMAT_ATTR,
    ImageCodecName,
    default_chunk_rows,
    is_image_array,
    staged_key_folder,
)
from feltcli.store.opening import Publish, StoreRoot


class ReplayBuffer:
    """A replay-buffer store on disk. Create with :meth:`create`, open with :meth:`open`.

    >>> rb = ReplayBuffer.create("out.zarr")                                   # doctest: +SKIP
    >>> rb.add_episode({"camera0_rgb": frames, "timestamp": t}, name="ep0")    # doctest: +SKIP
    >>> ReplayBuffer.open("out.zarr").get_episode(0)["timestamp"]             # doctest: +SKIP
    """

    def __init__(
        self,
        root: zarr.Group,
        path: Path,
        mode: Literal["r", "a"],
        *,
        image_codec: str = "jpegxl",
        folder: Path | None = None,
        publish: Publish | None = None,
    ):
        self._root = root
        self._key_arrays = KeyArrays(root, path, read_only=mode == "r")
        self.path = path
        self.mode = mode
        self.image_codec = image_codec
        self._folder = folder  # where the store is on disk now (None for a zip read in place)
        self._publish = publish  # a new store not yet at ``path``: when it moves there
        self._closed = False
        self._chunk_writer: RowChunkWriter | None = None
        # The episode keys' arrays as the last committed episode left them, for the next episode:
        # listing and opening them is a zarr metadata read per key, each episode. Only this object
        # changes them while it is open for appending; a new key drops them. With them, the rows
        # the last episode left in each low-dim key's partly filled last chunk.
        self._episode_arrays: dict[str, zarr.Array] | None = None
        self._episode_tails: dict[str, np.ndarray] = {}
        attrs = dict(root.attrs)
        self._legacy = "feltcli_version" in attrs and STORE_FORMAT_ATTR not in attrs
        self._episode_ends = self._read_episode_ends()
        in_flight = journal.read_journal(folder, path)
        if mode == "a":
            self._recover(in_flight)
            in_flight = None
        self._check_lengths(in_flight)

    # ------------------------------------------------------------------ opening
    @classmethod
    def _from_root(cls, opened: StoreRoot, path: Path, mode: Literal["r", "a"]) -> ReplayBuffer:
        return cls(
            opened.root,
            path,
            mode,
            image_codec=opened.image_codec,
            folder=opened.folder,
            publish=opened.publish,
        )

    @classmethod
    def create(
        cls,
        path: str | os.PathLike[str],
        *,
        overwrite: bool = False,
        attrs: Mapping[str, Any] | None = None,
        image_codec: str = "jpegxl",
        visible: Publish = "first_episode",
    ) -> ReplayBuffer:
        """Create a new store at ``path`` (a ``.zarr`` folder or a ``.zarr.zip`` file).

        The store is built in ``<path>.partial`` beside the target and moved to ``path`` in one
        rename, so ``path`` only ever holds a valid replay buffer: when its first episode is
        committed (``visible="first_episode"``, for a folder that nothing is at yet), or when the
        buffer is closed (``"close"``; always for a zip, which is written then, and for a replacement).
        With ``overwrite`` an existing ``path`` stays as it is until the new store replaces it, so a
        crash never leaves neither. :meth:`discard` drops a new store that should not appear.
        """
        target = Path(path)
        opened = opening.new_store(
            target, overwrite=overwrite, attrs=attrs, image_codec=image_codec, visible=visible
        )
        return cls._from_root(opened, target, "a")

    @classmethod
    def open_unfinished(cls, path: str | os.PathLike[str]) -> ReplayBuffer | None:
        """The new store an interrupted run was building for ``path`` (``<path>.partial``), opened
        for appending, or None. It moves to ``path`` as :meth:`create` would have done it."""
        target = Path(path)
        opened = opening.unfinished_store(target)
        return None if opened is None else cls._from_root(opened, target, "a")

    @classmethod
    def open(cls, path: str | os.PathLike[str], mode: Literal["r", "a"] = "r") -> ReplayBuffer:
        """Open an existing store read-only (``"r"``) or for appending episodes / adding keys (``"a"``).

        A store opened read-only is never written to. Opening for appending first finishes or undoes
        a write feltcli itself left unfinished (see the module docstring).
        """
        target = Path(path)
        return cls._from_root(opening.existing_store(target, mode), target, mode)

    @property
    def folder(self) -> Path | None:
        """Where the store is on disk now: ``path``, or ``<path>.partial`` while a new store is built."""
        return self._folder

    @property
    def published(self) -> bool:
        """Whether the store is at :attr:`path` (a new one is there from its first episode or its close)."""
        return self._publish is None

    def _publish_store(self) -> None:
        """Move the new store from ``<path>.partial`` to ``path`` (a store it replaces goes only then)."""
        assert self._folder is not None and self._publish is not None
        if self._chunk_writer is not None:
            self._chunk_writer.close()
        self._folder = opening.move_to_path(self._folder, self.path)
        if self._folder is not None:  # a folder store: open it where it is now
            self._root = zarr.open_group(zarr.storage.LocalStore(self._folder), mode="r+")
            self._key_arrays = KeyArrays(self._root, self.path, read_only=False)
            if self._episode_arrays is not None:  # they point into the old folder
                self._episode_arrays = {key: self._data()[key] for key in self._episode_arrays}
        self._publish = None

    def close(self) -> None:
        """Finish the store: a new store moves to its path now if it is not there yet (a zip is written)."""
        if self._closed:
            return
        if self._chunk_writer is not None:
            self._chunk_writer.close()
        if self._publish is not None:
            self._publish_store()
        self._closed = True

    def discard(self) -> None:
        """Drop a new store that has not reached its path (e.g. every episode was rejected)."""
        if self._publish is None:
            raise StoreError("refusing to discard a store that is already at its path", path=self.path)
        if self._chunk_writer is not None:
            self._chunk_writer.close()
        assert self._folder is not None
        shutil.rmtree(self._folder)
        self._closed = True

    def __enter__(self) -> ReplayBuffer:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            self.close()

    # ------------------------------------------------------------------ metadata
    def _read_episode_ends(self) -> np.ndarray:
        if "meta" not in self._root or "episode_ends" not in self._root["meta"]:
            raise StoreError(
                "not a replay buffer: it has no meta/episode_ends",
                path=self.path,
                hint="felt reads Diffusion-Policy/UMI style stores (data/<key>, meta/episode_ends)",
            )
        return journal.committed_episode_ends(
            self._root[EPISODE_ENDS], legacy=self._legacy, writable=self.mode == "a", store=self.path
        )

    def _write_journal(self, entry: Journal | None) -> None:
        journal.write_journal(self._folder, entry)

    def _check_lengths(self, in_flight: Journal | None) -> None:
        # a read-only store keeps each array it opens here
        lengths = ((key, self._array(key).shape[0]) for key in self._key_arrays.array_keys())
        journal.check_lengths(lengths, self.n_steps, in_flight, legacy=self._legacy, store=self.path)

    def _recover(self, in_flight: Journal | None) -> None:
        """Finish or undo the write that feltcli left unfinished here (opening for appending)."""
        n = self.n_steps
        episode_arrays = self._key_arrays.episode_key_arrays()
        if in_flight is not None:
            assert self._folder is not None
            journal.finish_or_undo(in_flight, n, episode_arrays, self._folder, self.path)
        elif self._legacy:
            journal.cut_legacy_rows(episode_arrays, n)
        if self._folder is not None:
            key_adding.recover_added_keys(self._key_arrays, self._folder)
        if self._legacy:  # consistent now; from here on written as every store of this version
            self._root.attrs[STORE_FORMAT_ATTR] = STORE_FORMAT
            self._legacy = False

    @property
    def episode_ends(self) -> np.ndarray:
        return self._episode_ends.copy()

    @property
    def n_episodes(self) -> int:
        return len(self._episode_ends)

    @property
    def n_steps(self) -> int:
        return int(self._episode_ends[-1]) if len(self._episode_ends) else 0

    @property
    def episode_lengths(self) -> np.ndarray:
        return np.diff(self._episode_ends, prepend=0)

    def episode_slice(self, index: int) -> slice:
        if not -self.n_episodes <= index < self.n_episodes:
            raise IndexError(f"episode {index} out of range (store has {self.n_episodes})")
        index %= self.n_episodes
        start = int(self._episode_ends[index - 1]) if index > 0 else 0
        return slice(start, int(self._episode_ends[index]))

    def episode_of_row(self, rows: np.ndarray | int) -> np.ndarray:
        """Episode index of each global row."""
        return np.searchsorted(self._episode_ends, np.asarray(rows), side="right")

    @property
    def attrs(self) -> dict[str, Any]:
        """A copy of the store's root attributes."""
        return dict(self._root.attrs)

    def update_attrs(self, values: Mapping[str, Any]) -> None:
        self._require_writable()
        self._root.update_attributes(dict(values))

    @property
    def episode_names(self) -> list[str]:
        """Names of the committed episodes (``episode_<i>`` where the store records none)."""
        names = list(self._root.attrs.get("episode_names", []))[: self.n_episodes]
        return names + [f"episode_{i}" for i in range(len(names), self.n_episodes)]

    def keys(self) -> list[str]:
        """Data keys that are complete (keys still being added are left out)."""
        keys = self._key_arrays.array_keys()
        return [k for k in keys if is_complete(self._array(k).attrs)]

    def incomplete_keys(self) -> list[str]:
        """Keys being added (partly written, in ``feltcli_staging/``), and 0.1.0's partly written keys."""
        data = self._data()
        legacy = [k for k in self._key_arrays.array_keys() if not is_complete(data[k].attrs)]
        return sorted(set(self._key_arrays.staged_keys()) | set(legacy))

    def __contains__(self, key: object) -> bool:
        arrays = self._key_arrays
        return isinstance(key, str) and (key in arrays.array_keys() or key in arrays.staged_keys())

    def key_state(self, key: str) -> KeyState:
        """How far the key is written: a key being added (staged) first, else the one in ``data/``."""
        return self._key_arrays.key_state(key, self.n_steps)

    def staged_key_attrs(self, key: str) -> dict[str, Any] | None:
        """The attributes of the key being added under ``key`` (None when there is none)."""
        arr = self._key_arrays.staged_array(key)
        return None if arr is None else dict(arr.attrs)

    def key_attrs(self, key: str) -> dict[str, Any]:
        return dict(self._array(key).attrs)

    def is_added_key(self, key: str) -> bool:
        """Whether ``key`` was added to the store after its episodes (:meth:`add_key`: felt augment,
        felt baseline) rather than recorded with them; recorded keys are never replaced."""
        return key_staging.is_added(self._array(key).attrs)

    def public_key_attrs(self, key: str) -> dict[str, Any]:
        """The key's own attributes: :meth:`key_attrs` without felt's completion state
        (:data:`KEY_STATE_ATTR`), what a copy of the key carries."""
        return key_staging.without_state(self.key_attrs(key))

    def row_shape(self, key: str) -> tuple[int, ...]:
        return tuple(self._array(key).shape[1:])

    def dtype(self, key: str) -> np.dtype:
        return np.dtype(self._array(key).dtype)

    def chunk_rows(self, key: str) -> int:
        return int(self._array(key).chunks[0])

    def compressor_config(self, key: str) -> dict[str, Any] | None:
        """The compressor config stored for ``key`` (format 2; None without a compressor)."""
        meta = self._array(key).metadata
        compressor = getattr(meta, "compressor", None)
        return None if compressor is None else dict(compressor.get_config())

    # ------------------------------------------------------------------ reading
    def _data(self) -> zarr.Group:
        return self._key_arrays.data()

    def _array(self, key: str) -> zarr.Array:
        """The key's array: the one in ``data/``, else the one being added."""
        return self._key_arrays.array(key)

    def _readable(self, key: str) -> zarr.Array:
        """The array of a complete key (a key being added is refused)."""
        return self._key_arrays.readable(key, self.n_steps)

    def read(self, key: str, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Rows ``start:stop`` of a key (committed rows only)."""
        stop = self.n_steps if stop is None else min(stop, self.n_steps)
        return np.asarray(self._readable(key)[start:stop])

    def get_episode(self, index: int, keys: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        sl = self.episode_slice(index)
        return {k: self.read(k, sl.start, sl.stop) for k in (keys or self.keys())}

    def read_chunk(self, key: str, index: int) -> np.ndarray:
        """Chunk ``index`` of a key, every row of it (rows past the shape included), decoded
        (read as a file where it can be: :func:`~feltcli.store.array_rows.read_chunk`)."""
        return array_rows.read_chunk(self._readable(key), index)

    def read_encoded_rows(self, key: str, start: int, stop: int) -> EncodedRows:
        """Rows ``start:stop`` of a one-row-per-chunk key as their stored chunks, not decoded.

        What ``felt merge`` copies byte for byte: handed to another store's :class:`EpisodeWriter`,
        the chunks are stored as they are when that store's codec is the same. A chunk that was
        never written (the fill value) is encoded.
        """
        arr = self._readable(key)
        if arr.metadata.zarr_format != 2 or not supports_row_chunks(arr):
            raise StoreError(f"data/{key} is not stored one row per chunk (zarr format 2)", path=self.path)
        return array_rows.stored_rows(arr, start, min(stop, self.n_steps))

    def iter_blocks(
        self, key: str, block_rows: int | None = None, start: int = 0, stop: int | None = None
    ) -> Iterator[tuple[int, np.ndarray]]:
        """Yield ``(first_row, rows)`` blocks of a key; memory is bounded by ``block_rows``.

        The default block is a whole number of chunks (at least 64 rows for one-frame image chunks).
        """
        arr = self._readable(key)
        stop = self.n_steps if stop is None else min(stop, self.n_steps)
        chunk = int(arr.chunks[0])
        if block_rows is None:
            block_rows = chunk * max(1, math.ceil(DEFAULT_IMAGE_BLOCK_ROWS / chunk))
        for lo in range(start, stop, block_rows):
            hi = min(lo + block_rows, stop)
            yield lo, np.asarray(arr[lo:hi])

    def copy_to(
        self,
        dest: str | os.PathLike[str],
        *,
        keys: Sequence[str] | None = None,
        overwrite: bool = False,
        block_rows: int = 256,
    ) -> ReplayBuffer:
        """Copy episodes (all, or only ``keys``) into a new store, block by block (bounded memory).

        Root attributes and each key's attributes are copied; the result is returned open for
        append, and reaches ``dest`` when it is closed (until then it is ``<dest>.partial``, so
        ``dest`` is only ever a complete copy). Images are re-encoded losslessly when the source is
        lossy, so a copy never loses quality. Used to make a vision-only copy of a store or to turn a
        ``.zarr.zip`` into a writable folder store.
        """
        keys = list(keys) if keys is not None else self.keys()
        for key in keys:
            self._readable(key)
        image_codec = "jpegxl" if self.image_codec == "jpegxl-lossy" else self.image_codec
        out = ReplayBuffer.create(dest, overwrite=overwrite, image_codec=image_codec, visible="close")
        skip = ("episode_names", "feltcli_version", "feltcli_image_codec", STORE_FORMAT_ATTR)
        out.update_attrs({k: v for k, v in self.attrs.items() if k not in skip})
        names = self.episode_names
        for index in range(self.n_episodes):
            sl = self.episode_slice(index)
            with out.episode_writer(names[index]) as writer:
                for lo in range(sl.start, sl.stop, block_rows):
                    hi = min(lo + block_rows, sl.stop)
                    writer.append({k: self.read(k, lo, hi) for k in keys})
        for key in keys:
            key_attrs = self.public_key_attrs(key)
            if key_attrs and key in out:
                out._array(key).update_attributes(key_attrs)
        return out

    # ------------------------------------------------------------------ writing episodes
    def _require_writable(self) -> None:
        if self.mode != "a":
            raise StoreError("store is open read-only", path=self.path)
        if self._closed:
            raise StoreError("store is closed", path=self.path)

    def episode_writer(self, name: str | None = None, *, write_in_caller: bool = False) -> EpisodeWriter:
        """Start an episode written in blocks; nothing is visible until :meth:`EpisodeWriter.commit`.

        ``write_in_caller``: encoded image rows are stored from the calling thread, not a pool (see
        :meth:`~feltcli.store.chunk_writer.RowChunkWriter.write`).
        """
        self._require_writable()
        return EpisodeWriter(self, name, write_in_caller=write_in_caller)

    def add_episode(self, data: Mapping[str, np.ndarray], *, name: str | None = None) -> int:
        """Append one whole episode atomically; returns its index."""
        with self.episode_writer(name) as writer:
            writer.append(data)
        return self.n_episodes - 1

    def _row_chunk_writer(self) -> RowChunkWriter:
        if self._chunk_writer is None:
            self._chunk_writer = RowChunkWriter()
        return self._chunk_writer

    def _episode_arrays_for(
        self, arrays: Mapping[str, np.ndarray | EncodedRows]
    ) -> tuple[dict[str, zarr.Array], dict[str, np.ndarray]]:
        """The arrays an episode of these keys is written to (created in a store without episodes),
        and the rows the last episode left in their partly filled last chunks when this object
        committed it (else none: the writer reads them)."""
        cached = self._episode_arrays
        if cached is not None and sorted(cached) == sorted(arrays):
            return dict(cached), self._episode_tails
        opened = episode_commit.episode_arrays(
            self._key_arrays,
            arrays,
            n_episodes=self.n_episodes,
            n_steps=self.n_steps,
            image_codec=self.image_codec,
        )
        return opened, {}

    def _commit_episode(
        self,
        start: int,
        ends: Sequence[int],
        names: Sequence[str | None],
        arrays: Mapping[str, zarr.Array],
        attrs: Mapping[str, Any] | None,
        tails: dict[str, np.ndarray],
    ) -> None:
        """Make rows ``start:ends[-1]`` (already on disk past the shapes) the next episodes
        (:func:`~feltcli.store.episode_commit.commit_episodes`). ``arrays`` and ``tails`` (each
        low-dim key's rows in its last, partly filled chunk) are kept for the next episode.
        """
        # kept before the commit: a new store moves to its path at its first commit, which points
        # them into the folder it moved to
        self._episode_arrays, self._episode_tails = dict(arrays), tails
        self._episode_ends = episode_commit.commit_episodes(
            self._root,
            self._folder,
            self._episode_ends,
            self.episode_names,
            start=start,
            ends=ends,
            names=names,
            arrays=arrays,
            attrs=attrs,
        )
        self._write_journal(None)
        if self._publish == "first_episode":
            self._publish_store()

    def _abort_episode(
        self, start: int, high_water: int, arrays: Mapping[str, zarr.Array], *, in_commit: bool
    ) -> None:
        """Delete an uncommitted episode's chunk files (past the shapes: no reader saw them); after a
        commit that failed part way, also set the shapes back."""
        if self.n_steps > start:  # the commit got as far as episode_ends: the episode is in the store
            return
        if in_commit:
            self._episode_arrays = None
        episode_commit.drop_episode_rows(self._folder, start, high_water, arrays, in_commit=in_commit)

    # ------------------------------------------------------------------ adding keys
    def add_key(
        self,
        key: str,
        *,
        row_shape: Sequence[int],
        dtype: np.dtype | str,
        chunk_rows: int | None = None,
        compressor: str | None = None,
        attrs: Mapping[str, Any] | None = None,
        overwrite: bool = False,
        resume: bool = False,
    ) -> KeyWriter:
        """Add a key covering every step of the store, written block by block (``chunk_rows`` per chunk:
        by default about 1 MiB, or what a resumed key was started with).

        The key is built in ``feltcli_staging/<key>`` with an explicit ``complete: false`` marker and a
        count of rows written, committed after each block; :meth:`KeyWriter.finish` marks it complete
        and moves it into ``data/`` (replacing the key there, which stays readable until then). An
        existing complete key is refused unless ``overwrite``; a partly written one is resumed with
        ``resume`` (its shape, dtype and chunking must match) or started again with ``overwrite``.
        Keys written with the episodes are never replaced.
        """
        self._require_writable()
        if self._folder is None:
            raise StoreError("keys can only be added to a folder store", path=self.path)
        self._episode_arrays = None
        arr, rows_done = key_adding.stage_key(
            self._key_arrays,
            self._folder,
            key,
            row_shape=tuple(int(s) for s in row_shape),
            dtype=np.dtype(dtype),
            chunk_rows=chunk_rows,
            compressor=compressor,
            image_codec=self.image_codec,
            attrs=attrs,
            overwrite=overwrite,
            resume=resume,
            n_steps=self.n_steps,
        )
        self._check_space_for_key(key, arr.shape[1:], arr.dtype, rows_done)
        return KeyWriter(self, key, arr, rows_done)

    def stored_bytes(self, keys: Sequence[str]) -> int:
        """The bytes ``keys`` take on disk, compressed as stored (a zipped store: its whole file): what
        a command copying or re-encoding them estimates its output from (the free-space check)."""
        if self.folder is None:
            return os.path.getsize(self.path)
        stored = 0
        for key in keys:
            for folder, _, files in os.walk(self.folder / "data" / key):
                stored += sum(os.path.getsize(os.path.join(folder, name)) for name in files)
        return stored

    def _check_space_for_key(
        self, key: str, row_shape: tuple[int, ...], dtype: np.dtype, rows_done: int
    ) -> None:
        """Warn when the rows still to write, uncompressed (a latent or tactile key barely
        compresses), need more than the store's disk has free."""
        row_bytes = int(np.prod(row_shape, dtype=np.int64)) * dtype.itemsize
        rows = self.n_steps - rows_done
        check_free_space(self.path, rows * row_bytes, what=f"writing key {key!r} ({rows} rows)")

    def _publish_key(self, key: str) -> None:
        """Move the complete staged key into ``data/``; a key it replaces is moved out first."""
        assert self._folder is not None
        key_staging.publish_staged_key(self._folder, key)


__all__ = [  # with the names the store's other modules define, re-exported from here
    "DEFAULT_IMAGE_BLOCK_ROWS",
    "EPISODE_ENDS",
    "IMAGE_CODECS",
    "JOURNAL_FILE",
    "KEY_STATE_ATTR",
    "LOW_DIM_CHUNK_BYTES",
    "LOW_DIM_CODEC",
    "STAGING_GROUP",
    "STORE_FORMAT",
    "STORE_FORMAT_ATTR",
    "EncodedRows",
    "EpisodeWriter",
    "ImageCodecName",
    "Journal",
    "KeyState",
    "KeyWriter",
    "ReplayBuffer",
    "RowChunkWriter",
    "default_chunk_rows",
    "is_felt_store",
    "is_image_array",
    "make_compressor",
    "staged_key_folder",
    "zip_folder_store",
]
