"""The replay-buffer store: the single owner of the on-disk layout.

Layout (Diffusion Policy / UMI / Touch-in-the-Wild compatible)::

    store.zarr/
      data/<key>                (N, ...) arrays, concatenated over episodes
      meta/episode_ends         (E,) int64, exclusive end row of each episode
      feltcli_staging/<key>     keys being added (felt augment, baselines), moved into data/ when complete
      feltcli_journal.json      only while an episode is being appended (see below)

Stores are written in **Zarr format 2** so zarr-python 2.x based loaders open them unchanged;
stores of either format are read. Nothing outside this module indexes ``meta/episode_ends``.

Consistent at every moment
    Other loaders (UMI's and Diffusion Policy's ``ReplayBuffer``) require every ``data/*`` array to
    have exactly ``episode_ends[-1]`` rows and know no completion markers, so a store must be a
    valid replay buffer between any two writes, and after ``kill -9`` at any point:

    - An episode's rows are written as chunk files *past* the arrays' current shapes, where no
      reader looks. Its commit then grows each array's shape (one metadata write per key), and
      last writes the new ``episode_ends`` entry into its chunk (past the shape) and grows
      ``episode_ends`` (one metadata write: the moment the episode appears). The window in which
      the shapes and ``episode_ends`` disagree is those K + 1 metadata writes (K keys, ≈ 1 ms).
    - While an episode is being appended, ``feltcli_journal.json`` at the store's root records the
      rows it may have written and, during a commit, the rows it commits. Opening the store for
      appending finishes or undoes what the journal describes (a commit whose ``episode_ends``
      entry is on disk is kept; otherwise the shapes go back and the episode's chunk files are
      deleted). The journal is feltcli's marker: arrays longer than ``episode_ends`` without it are
      an error, never silently cut.
    - A key added to an existing store (:meth:`ReplayBuffer.add_key`) is built in
      ``feltcli_staging/<key>`` with a ``complete: false`` marker and moved into ``data/`` (one
      rename) once every row is written; a key it replaces stays in place until then.

    Stores written by feltcli 0.1.0 (no ``feltcli_store_format`` attribute) still open: there a crash
    left rows past ``episode_ends`` or a torn ``episode_ends`` entry (the fill value 0), and
    partly written added keys under ``data/``; those are recognised as that version's own
    interrupted writes.

``.zarr.zip`` stores are read in place. A new zip store is staged as a folder next to the target
and zipped when the buffer is closed (a zip cannot rewrite entries, see zarr's ``ZipStore``);
changing an existing zip in place is refused.
"""

from __future__ import annotations

import asyncio
import json
import math
import os
import re
import shutil
import zipfile
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import numpy as np
import zarr
from zarr.core.buffer import default_buffer_prototype
from zarr.core.common import ZARRAY_JSON
from zarr.core.sync import sync as zarr_sync

from feltcli.base.errors import StoreError
from feltcli.base.outputs import check_replaceable, remove_ours, replace_path
from feltcli.store.chunk_writer import (
    EncodedRows,
    RowChunkWriter,
    encode_row,
    row_chunk_keys,
    write_chunk,
    writes_whole_chunks,
)
from feltcli.store.chunk_writer import supports as supports_row_chunks
from feltcli.store.compressors import IMAGE_CODECS, LOW_DIM_CODEC, make_compressor

EPISODE_ENDS = "meta/episode_ends"
STAGING_GROUP = "feltcli_staging"
JOURNAL_FILE = "feltcli_journal.json"
STORE_FORMAT_ATTR = "feltcli_store_format"
STORE_FORMAT = 2
"""1: feltcli 0.1.0 (rows visible before their commit); 2: consistent at every moment."""
KEY_STATE_ATTR = "feltcli_key"
LOW_DIM_CHUNK_BYTES = 1 << 20
DEFAULT_IMAGE_BLOCK_ROWS = 64
_REPLACED_PREFIX = ".replaced-"

ImageCodecName = Literal["jpegxl", "jpegxl-lossy", "blosc-zstd"]


def is_image_array(row_shape: Sequence[int], dtype: np.dtype) -> bool:
    """An (H, W, 3) uint8 row is an image: one frame per chunk, image codec."""
    return len(row_shape) == 3 and row_shape[-1] == 3 and np.dtype(dtype) == np.uint8


def default_chunk_rows(row_shape: Sequence[int], dtype: np.dtype) -> int:
    """One frame per chunk for images; about 1 MiB chunks for everything else."""
    if is_image_array(row_shape, dtype):
        return 1
    row_bytes = max(1, int(np.prod(row_shape, dtype=np.int64)) * np.dtype(dtype).itemsize)
    return int(min(65536, max(1, LOW_DIM_CHUNK_BYTES // row_bytes)))


@dataclass(frozen=True)
class KeyState:
    """Completion state of a key added with :meth:`ReplayBuffer.add_key`."""

    complete: bool
    rows_done: int


@dataclass(frozen=True)
class Journal:
    """What ``feltcli_journal.json`` says: an episode append (or its commit) is in flight.

    Rows ``[rows_from, rows_high_water)`` of the episode keys may have chunk files past the arrays'
    shapes. During a commit (``op == "commit"``) the shapes grow to ``rows_to`` and then
    ``episode_ends`` gets its new entry ``rows_to``.
    """

    op: Literal["append", "commit"]
    rows_from: int
    rows_high_water: int
    rows_to: int | None = None
    episode: str | None = None


def _is_zip(path: Path) -> bool:
    return path.name.endswith(".zip")


def _staging_dir(target: Path) -> Path:
    """Where a new store for ``target`` is built before it moves there."""
    return target.with_name(target.name + ".partial")


def is_felt_store(path: str | os.PathLike[str], *, layout: bool = True) -> bool:
    """Whether ``path`` is a replay buffer written by feltcli (a folder or a zip): its root attributes
    carry ``feltcli_version``. What ``--overwrite`` may replace. ``layout=False`` accepts a folder
    whose attributes are written but not yet its group (how a new store starts)."""
    path = Path(path)
    try:
        if path.is_dir():
            if layout and not (path / ".zgroup").is_file():
                return False
            attrs = json.loads((path / ".zattrs").read_text())
        elif path.is_file() and zipfile.is_zipfile(path):
            with zipfile.ZipFile(path) as zf:
                if ".zgroup" not in zf.namelist():
                    return False
                attrs = json.loads(zf.read(".zattrs"))
        else:
            return False
    except (OSError, ValueError, KeyError, zipfile.BadZipFile):
        return False
    return isinstance(attrs, dict) and "feltcli_version" in attrs


def _is_unfinished_store(folder: Path) -> bool:
    """Whether ``folder`` is a store feltcli started building (or one it moved aside)."""
    return folder.is_dir() and not folder.is_symlink() and is_felt_store(folder, layout=False)


def _ours_or_empty(folder: Path) -> bool:
    """An earlier run's unfinished or replaced store, or an empty folder: felt may delete it."""
    return _is_unfinished_store(folder) or (folder.is_dir() and not any(folder.iterdir()))


_ZARR_TEMPORARY = re.compile(r"\.[0-9a-f]{32}\.partial$")


def _remove_stale_temporaries(folder: Path) -> None:
    """Delete the temporary files zarr's atomic writes leave behind when a process is killed."""
    for file in folder.rglob("*.partial"):
        if file.is_file() and _ZARR_TEMPORARY.search(file.name):
            file.unlink(missing_ok=True)


def _chunk_keys(arr: zarr.Array, first_chunk: int, stop_chunk: int) -> list[str]:
    tail = (0,) * (arr.ndim - 1)
    encode = arr._async_array.metadata.encode_chunk_key
    return [encode((i, *tail)) for i in range(first_chunk, stop_chunk)]


def _delete_rows_past(arr: zarr.Array, rows: int, high_water: int) -> None:
    """Delete the chunk files that hold only rows in ``[rows, high_water)`` (never a row below ``rows``).

    Our arrays are chunked along rows only, so the chunks are known from the row range: zarr's
    own ``resize`` lists every chunk of the array instead (measured: 11 s and 269 MiB to drop 10
    rows of a 1,000,000-frame array of one-frame chunks).
    """
    chunk_rows = int(arr.chunks[0])
    first_gone = -(-rows // chunk_rows)
    stop = -(-high_water // chunk_rows)
    if stop <= first_gone:
        return
    store_path = arr._async_array.store_path

    async def delete() -> None:
        await asyncio.gather(*((store_path / key).delete() for key in _chunk_keys(arr, first_gone, stop)))

    zarr_sync(delete())


def _set_rows(arrays: zarr.Array | Sequence[zarr.Array], rows: int) -> None:
    """Set the arrays' row count: metadata only, no chunk listed, read or deleted.

    For format 2 only each ``.zarray`` is written (all at once): zarr's own ``resize`` also rewrites
    ``.zattrs`` from the array object's copy of the attributes, which costs a second file per key
    in a commit's window and would put back attributes another writer has changed since.
    """
    arrays = [arrays] if isinstance(arrays, zarr.Array) else list(arrays)
    prototype = default_buffer_prototype()

    async def set_rows(arr: zarr.Array) -> None:
        async_array = arr._async_array
        shape = (rows, *arr.shape[1:])
        if async_array.metadata.zarr_format != 2:
            await async_array.resize(shape, delete_outside_chunks=False)
            return
        metadata = async_array.metadata.update_shape(shape)
        await (async_array.store_path / ZARRAY_JSON).set(metadata.to_buffer_dict(prototype)[ZARRAY_JSON])
        object.__setattr__(async_array, "metadata", metadata)

    async def set_all() -> None:
        await asyncio.gather(*(set_rows(arr) for arr in arrays))

    zarr_sync(set_all())


def zip_folder_store(folder: Path, zip_path: Path) -> None:
    """Zip a folder store into ``zip_path`` atomically (write a temporary file, then rename)."""
    tmp = zip_path.with_name(zip_path.name + ".tmp")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for file in sorted(folder.rglob("*")):
            if file.is_file():
                zf.write(file, file.relative_to(folder).as_posix())
    os.replace(tmp, zip_path)


def _read_file(path: Path) -> bytes | None:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        return None


def staged_key_folder(store: str | os.PathLike[str], key: str) -> Path:
    """Where a key being added to the folder store ``store`` lives until it is complete."""
    return Path(store) / STAGING_GROUP / key


def _write_json_atomically(path: Path, value: Any) -> None:
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    tmp.write_text(json.dumps(value))
    os.replace(tmp, path)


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
        publish: Literal["first_episode", "close"] | None = None,
    ):
        self._root = root
        self._data_group: zarr.Group | None = None
        self._read_arrays: dict[str, zarr.Array] = {}  # read-only stores: each key's array, opened once
        self._read_keys: list[str] | None = None  # and their list
        self.path = path
        self.mode = mode
        self.image_codec = image_codec
        self._folder = folder  # where the store is on disk now (None for a zip read in place)
        self._publish = publish  # a new store not yet at ``path``: when it moves there
        self._closed = False
        self._chunk_writer: RowChunkWriter | None = None
        # The episode keys' arrays as the last committed episode left them, for the next episode:
        # listing and opening them costs ≈ 40 ms of zarr metadata reads per episode. Only this
        # object changes them while it is open for appending; a new key drops it. With them, the
        # rows the last episode left in each low-dim key's partly filled last chunk.
        self._episode_arrays: dict[str, zarr.Array] | None = None
        self._episode_tails: dict[str, np.ndarray] = {}
        attrs = dict(root.attrs)
        self._legacy = "feltcli_version" in attrs and STORE_FORMAT_ATTR not in attrs
        self._episode_ends = self._read_episode_ends()
        journal = self._read_journal()
        if mode == "a":
            self._recover(journal)
            journal = None
        self._check_lengths(journal)

    # ------------------------------------------------------------------ opening
    @classmethod
    def create(
        cls,
        path: str | os.PathLike[str],
        *,
        overwrite: bool = False,
        attrs: Mapping[str, Any] | None = None,
        image_codec: str = "jpegxl",
        visible: Literal["first_episode", "close"] = "first_episode",
    ) -> ReplayBuffer:
        """Create a new store at ``path`` (a ``.zarr`` folder or a ``.zarr.zip`` file).

        The store is built in ``<path>.partial`` beside the target and moved to ``path`` in one
        rename, so ``path`` only ever holds a valid replay buffer: when its first episode is
        committed (``visible="first_episode"``, for a folder that nothing is at yet), or when the
        buffer is closed (``"close"``; always for a zip, which is written then, and for a replacement).
        With ``overwrite`` an existing ``path`` stays as it is until the new store replaces it, so a
        crash never leaves neither. :meth:`discard` drops a new store that should not appear.
        """
        make_compressor(image_codec)  # validate early
        target = Path(path)
        replacing = check_replaceable(target, allowed=overwrite, is_ours=is_felt_store, kind="store")
        folder = _staging_dir(target)
        remove_ours(folder, _ours_or_empty)
        from feltcli.base.version import __version__

        root_attrs = {
            "feltcli_version": __version__,
            STORE_FORMAT_ATTR: STORE_FORMAT,
            "feltcli_image_codec": image_codec,
            "episode_names": [],
            **(attrs or {}),
        }
        # The attributes go first: a folder killed before the rest is still recognisably felt's own.
        folder.mkdir(parents=True)
        _write_json_atomically(folder / ".zattrs", root_attrs)
        root = zarr.open_group(
            zarr.storage.LocalStore(folder), mode="a", zarr_format=2, attributes=root_attrs
        )
        root.require_group("data")
        meta = root.require_group("meta")
        meta.create_array(
            "episode_ends", shape=(0,), chunks=(4096,), dtype="int64", fill_value=0, compressors=None
        )
        publish = "close" if replacing or _is_zip(target) else visible
        return cls(root, target, "a", image_codec=image_codec, folder=folder, publish=publish)

    @classmethod
    def open_unfinished(cls, path: str | os.PathLike[str]) -> ReplayBuffer | None:
        """The new store an interrupted run was building for ``path`` (``<path>.partial``), opened
        for appending, or None. It moves to ``path`` as :meth:`create` would have done it."""
        target = Path(path)
        folder = _staging_dir(target)
        if not _is_unfinished_store(folder) or not (folder / EPISODE_ENDS / ".zarray").is_file():
            return None  # none, or killed while its empty layout was made: nothing to continue
        root = zarr.open_group(zarr.storage.LocalStore(folder), mode="r+")
        _remove_stale_temporaries(folder)
        replacing = target.exists() or target.is_symlink()
        image_codec = str(root.attrs.get("feltcli_image_codec", "jpegxl"))
        return cls(
            root,
            target,
            "a",
            image_codec=image_codec if image_codec in IMAGE_CODECS else "jpegxl",
            folder=folder,
            publish="close" if replacing or _is_zip(target) else "first_episode",
        )

    @classmethod
    def open(cls, path: str | os.PathLike[str], mode: Literal["r", "a"] = "r") -> ReplayBuffer:
        """Open an existing store read-only (``"r"``) or for appending episodes / adding keys (``"a"``).

        A store opened read-only is never written to. Opening for appending first finishes or undoes
        a write feltcli itself left unfinished (see the module docstring).
        """
        target = Path(path)
        if not target.exists():
            raise StoreError("no such store", path=target)
        if mode not in ("r", "a"):
            raise StoreError(f"unknown mode {mode!r}", path=target, hint="use 'r' or 'a'")
        folder: Path | None = None
        try:
            if _is_zip(target):
                if mode == "a":
                    raise StoreError(
                        "a .zarr.zip store cannot be changed in place (a zip cannot rewrite its entries)",
                        path=target,
                        hint="write to a .zarr folder instead, or unzip this store first",
                    )
                store: zarr.abc.store.Store = zarr.storage.ZipStore(target, mode="r")
            else:
                folder = target
                store = zarr.storage.LocalStore(target, read_only=(mode == "r"))
                if mode == "a":
                    _remove_stale_temporaries(target)
            root = zarr.open_group(store, mode="r" if mode == "r" else "r+")
        except StoreError:
            raise
        except Exception as exc:  # zarr raises a zoo of types for "not a store"
            raise StoreError(f"not a readable Zarr store ({type(exc).__name__}: {exc})", path=target) from exc
        image_codec = str(root.attrs.get("feltcli_image_codec", "jpegxl"))
        return cls(
            root,
            target,
            mode,
            image_codec=image_codec if image_codec in IMAGE_CODECS else "jpegxl",
            folder=folder,
        )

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
        target = self.path
        if self._chunk_writer is not None:
            self._chunk_writer.close()
        if _is_zip(target):
            zip_folder_store(self._folder, target)  # replaces an older zip in one rename
            shutil.rmtree(self._folder)
            self._folder = None
        else:
            # The store it replaces is moved aside, not deleted, until the new one is in place: a
            # crash in between leaves both (``--resume`` finishes the move).
            replace_path(self._folder, target, _ours_or_empty)
            self._folder = target
            self._root = zarr.open_group(zarr.storage.LocalStore(target), mode="r+")
            self._data_group = None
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
        ends_array = self._root[EPISODE_ENDS]
        if ends_array.ndim != 1 or not np.issubdtype(ends_array.dtype, np.integer):
            raise StoreError(
                f"meta/episode_ends is {ends_array.dtype} of shape {ends_array.shape}, "
                "not a 1-D integer array",
                path=self.path,
            )
        ends = np.asarray(ends_array[:], dtype=np.int64)
        # feltcli 0.1.0 grew episode_ends before writing its entry: a crash in between reads as the
        # fill value 0. Only that, and only in a store of that version, is an uncommitted episode.
        if self._legacy and len(ends) and ends[-1] == 0 and (len(ends) == 1 or ends[-2] > 0):
            ends = ends[:-1]
            if self.mode == "a":
                _set_rows(ends_array, len(ends))
        bad = np.flatnonzero(np.diff(ends) <= 0)
        if len(bad) or (len(ends) and ends[0] <= 0):
            at = int(bad[0]) + 1 if len(bad) else 0
            raise StoreError(
                f"meta/episode_ends is not strictly increasing (entry {at} is {int(ends[at])}"
                + (f" after {int(ends[at - 1])})" if at else ")"),
                path=self.path,
                hint="the store is damaged; felt never repairs episode boundaries it did not write",
            )
        return ends.copy()

    def _read_journal(self) -> Journal | None:
        if self._folder is None:
            return None
        path = self._folder / JOURNAL_FILE
        if not path.is_file():
            return None
        try:
            return Journal(**json.loads(path.read_text()))
        except (OSError, ValueError, TypeError) as exc:
            raise StoreError(
                f"unreadable {JOURNAL_FILE} ({type(exc).__name__}: {exc})",
                path=self.path,
                hint="the store was being written when this file was damaged; sync it again",
            ) from exc

    def _write_journal(self, journal: Journal | None) -> None:
        if self._folder is None:
            return
        path = self._folder / JOURNAL_FILE
        if journal is None:
            path.unlink(missing_ok=True)
        else:
            _write_json_atomically(path, asdict(journal))

    def _data(self) -> zarr.Group:
        if self._data_group is None:  # opening a group reads its metadata: ≈ 2 ms each time
            try:
                self._data_group = self._root["data"]
            except KeyError:
                raise StoreError("not a replay buffer: it has no data group", path=self.path) from None
        return self._data_group

    def _array_keys(self) -> list[str]:
        if self.mode == "r" and self._read_keys is not None:
            return list(self._read_keys)
        keys = sorted(self._data().array_keys())  # lists the group: a metadata read per array
        if self.mode == "r":
            self._read_keys = keys
        return list(keys)

    def _staging(self) -> zarr.Group | None:
        # Another process may move the last staged key into data/ (and drop the group) at any time.
        try:
            return self._root[STAGING_GROUP]
        except KeyError:
            return None

    def _staged_keys(self) -> list[str]:
        staging = self._staging()
        try:
            return [] if staging is None else sorted(k for k in staging.array_keys() if not k.startswith("."))
        except FileNotFoundError:  # the group went while it was listed
            return []

    def _episode_key_arrays(self) -> dict[str, zarr.Array]:
        """The arrays written with the episodes (keys added later carry :data:`KEY_STATE_ATTR`)."""
        data = self._data()
        arrays = {key: data[key] for key in self._array_keys()}
        return {key: arr for key, arr in arrays.items() if KEY_STATE_ATTR not in arr.attrs}

    def _check_lengths(self, journal: Journal | None) -> None:
        n = self.n_steps
        in_flight = None if journal is None else max(journal.rows_to or 0, journal.rows_high_water)
        for key in self._array_keys():
            length = self._array(key).shape[0]  # a read-only store keeps the array it opened here
            if length == n:
                continue
            if length < n:
                raise StoreError(
                    f"data/{key} has {length} rows but meta/episode_ends says {n} steps",
                    path=self.path,
                    hint="the store is inconsistent; it was not written by a complete run",
                )
            if in_flight is not None and length <= in_flight:
                continue  # an episode being committed right now (a reader looking mid-commit)
            if self._legacy:
                continue  # feltcli 0.1.0's uncommitted rows; cut when opened for appending
            raise StoreError(
                f"data/{key} has {length} rows but meta/episode_ends says {n} steps",
                path=self.path,
                hint="rows past the last episode end were not left by an interrupted felt write; "
                "the store is inconsistent",
            )

    def _recover(self, journal: Journal | None) -> None:
        """Finish or undo the write that feltcli left unfinished here (opening for appending)."""
        n = self.n_steps
        episode_arrays = self._episode_key_arrays()
        if journal is not None:
            committed = journal.op == "commit" and n == journal.rows_to
            if not committed:
                if n != journal.rows_from:
                    raise StoreError(
                        f"{JOURNAL_FILE} describes an episode from row {journal.rows_from}, but "
                        f"meta/episode_ends ends at row {n}",
                        path=self.path,
                        hint="the store was changed by something other than felt; it cannot be repaired",
                    )
                for arr in episode_arrays.values():
                    if arr.shape[0] > n:
                        _set_rows(arr, n)
                    _delete_rows_past(arr, n, journal.rows_high_water)
            self._write_journal(None)
        elif self._legacy:
            for arr in episode_arrays.values():
                if arr.shape[0] > n:
                    _delete_rows_past(arr, n, arr.shape[0])
                    _set_rows(arr, n)
        self._recover_added_keys()
        if self._legacy:  # consistent now; from here on written as every store of this version
            self._root.attrs[STORE_FORMAT_ATTR] = STORE_FORMAT
            self._legacy = False

    def _recover_added_keys(self) -> None:
        """Move complete staged keys into ``data/`` (a kill between marking and moving) and partly
        written keys of feltcli 0.1.0 out of it; drop the leftovers of an interrupted replacement."""
        if self._folder is None:
            return
        staging = self._folder / STAGING_GROUP
        if staging.is_dir():
            for leftover in staging.glob(f"{_REPLACED_PREFIX}*"):
                shutil.rmtree(leftover, ignore_errors=True)
        for key in self._staged_keys():
            state = self._root[f"{STAGING_GROUP}/{key}"].attrs.get(KEY_STATE_ATTR, {})
            if state.get("complete"):
                self._publish_key(key)
        data = self._data()
        for key in self._array_keys():
            state = data[key].attrs.get(KEY_STATE_ATTR)
            if state is not None and not state.get("complete") and key not in self._staged_keys():
                self._ensure_staging_group()
                os.rename(self._folder / "data" / key, staged_key_folder(self._folder, key))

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
        keys = self._array_keys()
        return [k for k in keys if self._array(k).attrs.get(KEY_STATE_ATTR, {}).get("complete", True)]

    def incomplete_keys(self) -> list[str]:
        """Keys being added (partly written, in ``feltcli_staging/``), and 0.1.0's partly written keys."""
        data = self._data()
        legacy = [
            k for k in self._array_keys() if not data[k].attrs.get(KEY_STATE_ATTR, {}).get("complete", True)
        ]
        return sorted(set(self._staged_keys()) | set(legacy))

    def __contains__(self, key: object) -> bool:
        return isinstance(key, str) and (key in self._array_keys() or key in self._staged_keys())

    def key_state(self, key: str) -> KeyState:
        """How far the key is written: a key being added (staged) first, else the one in ``data/``."""
        staged = self._staged_array(key)
        arr = self._array(key) if staged is None else staged
        state = arr.attrs.get(KEY_STATE_ATTR)
        if state is None:
            return KeyState(complete=True, rows_done=self.n_steps)
        return KeyState(complete=bool(state["complete"]), rows_done=int(state["rows_done"]))

    def staged_key_attrs(self, key: str) -> dict[str, Any] | None:
        """The attributes of the key being added under ``key`` (None when there is none)."""
        arr = self._staged_array(key)
        return None if arr is None else dict(arr.attrs)

    def key_attrs(self, key: str) -> dict[str, Any]:
        return dict(self._array(key).attrs)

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
    def _array(self, key: str) -> zarr.Array:
        """The key's array: the one in ``data/``, else the one being added.

        Looked up twice when needed: a key that another process moves from ``feltcli_staging/``
        into ``data/`` between the two lookups is found in ``data/`` the second time.
        """
        if key in self._read_arrays:
            return self._read_arrays[key]
        for _ in range(2):
            try:
                arr = self._data()[key]
            except KeyError:
                pass
            else:
                if self.mode == "r" and arr.attrs.get(KEY_STATE_ATTR, {}).get("complete", True):
                    self._read_arrays[key] = arr  # a complete key of a store only read: it stays as it is
                return arr
            staged = self._staged_array(key)
            if staged is not None:
                return staged
        raise StoreError(f"has no key {key!r}", path=self.path, hint=f"keys: {', '.join(self._array_keys())}")

    def _staged_array(self, key: str) -> zarr.Array | None:
        try:
            return self._root[f"{STAGING_GROUP}/{key}"]
        except KeyError:
            return None

    def _readable(self, key: str) -> zarr.Array:
        if key in self._read_arrays:
            return self._read_arrays[key]
        data = self._data()
        if key in data.array_keys() and data[key].attrs.get(KEY_STATE_ATTR, {}).get("complete", True):
            arr = data[key]
            if self.mode == "r":  # nothing here changes it: no need to look it up again
                self._read_arrays[key] = arr
            return arr
        state = self.key_state(key)  # raises for an unknown key
        raise StoreError(
            f"key {key!r} is only partly written ({state.rows_done}/{self.n_steps} rows)",
            path=self.path,
            hint="re-run the command that writes it with --resume",
        )

    def read(self, key: str, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Rows ``start:stop`` of a key (committed rows only)."""
        stop = self.n_steps if stop is None else min(stop, self.n_steps)
        return np.asarray(self._readable(key)[start:stop])

    def get_episode(self, index: int, keys: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        sl = self.episode_slice(index)
        return {k: self.read(k, sl.start, sl.stop) for k in (keys or self.keys())}

    def read_chunk(self, key: str, index: int) -> np.ndarray:
        """Chunk ``index`` of a key, every row of it (rows past the shape included), decoded.

        For a format-2 folder store the chunk file is read and decoded here: zarr's per-read
        pipeline costs several ms for one ~1 MiB chunk on this 2-core machine (``felt merge``
        reads each low-dim chunk of every input once).
        """
        arr = self._readable(key)
        chunk_rows = int(arr.chunks[0])
        store = arr.store_path.store
        if (
            arr.metadata.zarr_format == 2
            and writes_whole_chunks(arr)
            and isinstance(store, zarr.storage.LocalStore)
        ):
            prefix = f"{arr.path}/" if arr.path else ""
            name = prefix + arr.metadata.encode_chunk_key((index, *(0,) * (arr.ndim - 1)))
            data = _read_file(Path(store.root) / name)
            shape = (chunk_rows, *arr.shape[1:])
            if data is None:
                return np.full(shape, arr.metadata.fill_value or 0, dtype=arr.dtype)
            compressor = arr.metadata.compressor
            raw = data if compressor is None else compressor.decode(data)
            return np.frombuffer(raw, dtype=arr.dtype).reshape(shape)
        lo = index * chunk_rows
        return np.asarray(arr[lo : min(lo + chunk_rows, arr.shape[0])])

    def read_encoded_rows(self, key: str, start: int, stop: int) -> EncodedRows:
        """Rows ``start:stop`` of a one-row-per-chunk key as their stored chunks, not decoded.

        What ``felt merge`` copies byte for byte: handed to another store's :class:`EpisodeWriter`,
        the chunks are stored as they are when that store's codec is the same. A chunk that was
        never written (the fill value) is encoded.
        """
        arr = self._readable(key)
        if arr.metadata.zarr_format != 2 or not supports_row_chunks(arr):
            raise StoreError(f"data/{key} is not stored one row per chunk (zarr format 2)", path=self.path)
        stop = min(stop, self.n_steps)
        compressor = arr.metadata.compressor
        names = row_chunk_keys(arr, start, stop)
        store = arr.store_path.store
        row_shape = tuple(int(n) for n in arr.shape[1:])
        if isinstance(store, zarr.storage.LocalStore):
            # copied file to file by a folder store's writer (a missing file: the fill value)
            base = f"{store.root}{os.sep}"
            files = tuple(base + name for name in names)
            return EncodedRows.in_files(files, compressor, row_shape, arr.dtype)
        else:
            prototype = default_buffer_prototype()

            async def get_all() -> list[Any]:
                return await asyncio.gather(*(store.get(name, prototype) for name in names))

            chunks = [None if b is None else b.to_bytes() for b in zarr_sync(get_all())]
        blank = None
        for i, chunk in enumerate(chunks):
            if chunk is None:
                blank = blank or encode_row(compressor, np.zeros(row_shape, dtype=arr.dtype))
                chunks[i] = blank
        return EncodedRows.of(tuple(chunks), compressor, row_shape, arr.dtype)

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
            key_attrs = {k: v for k, v in self.key_attrs(key).items() if k != KEY_STATE_ATTR}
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

    def _create_episode_key(self, key: str, row_shape: tuple[int, ...], dtype: np.dtype) -> zarr.Array:
        compressor = make_compressor(self.image_codec if is_image_array(row_shape, dtype) else LOW_DIM_CODEC)
        return self._data().create_array(
            key,
            shape=(self.n_steps, *row_shape),
            chunks=(default_chunk_rows(row_shape, dtype), *row_shape),
            dtype=dtype,
            compressors=compressor,
            fill_value=0,
        )

    def _commit_episode(
        self,
        start: int,
        ends: Sequence[int],
        names: Sequence[str | None],
        arrays: Mapping[str, zarr.Array],
        attrs: Mapping[str, Any] | None,
    ) -> None:
        """Make rows ``start:ends[-1]`` (already on disk past the shapes) the next episodes.

        Order: the root attributes (the episodes' names, the caller's statistics: invisible while
        ``episode_ends`` is short), the journal's commit entry, each key's shape, then
        ``episode_ends``: its new entries are written into their chunks past the shape first, so
        growing the shape is the single write that makes the episodes visible, all at once.
        """
        n, end = self.n_episodes, int(ends[-1])
        given = [name if name is not None else f"episode_{n + i}" for i, name in enumerate(names)]
        all_names = [*self.episode_names, *given]
        self._root.update_attributes({"episode_names": all_names, **(attrs or {})})
        self._write_journal(Journal("commit", start, end, rows_to=end, episode=given[-1]))
        _set_rows(list(arrays.values()), end)
        ends_arr = self._root[EPISODE_ENDS]
        chunk = int(ends_arr.chunks[0])
        new_ends = np.append(self._episode_ends, np.asarray(ends, dtype=np.int64))
        for c in range(n // chunk, (len(new_ends) - 1) // chunk + 1):
            write_chunk(ends_arr, c, new_ends[c * chunk : (c + 1) * chunk])
        _set_rows(ends_arr, len(new_ends))
        self._episode_ends = new_ends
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
            for arr in arrays.values():
                if arr.shape[0] > start:
                    _set_rows(arr, start)
        for arr in arrays.values():
            _delete_rows_past(arr, start, high_water)
        self._write_journal(None)

    # ------------------------------------------------------------------ adding keys
    def _ensure_staging_group(self) -> zarr.Group:
        staging = self._staging()
        return staging if staging is not None else self._root.require_group(STAGING_GROUP)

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
        row_shape = tuple(int(s) for s in row_shape)
        dtype = np.dtype(dtype)
        data = self._data()
        if key in data.array_keys() and KEY_STATE_ATTR not in data[key].attrs:
            if not overwrite:
                raise StoreError(f"key {key!r} already exists (recorded with the episodes)", path=self.path)
            raise StoreError(
                f"key {key!r} was written with the episodes; refusing to replace recorded data",
                path=self.path,
                hint="write the new data under another key",
            )
        staged = self._staged_array(key)
        if staged is not None:
            state = self.key_state(key)
            if resume and not overwrite:
                if (
                    tuple(staged.shape[1:]) != row_shape
                    or np.dtype(staged.dtype) != dtype
                    or (chunk_rows is not None and staged.chunks[0] != chunk_rows)
                    or staged.shape[0] != self.n_steps
                ):
                    raise StoreError(
                        f"cannot resume key {key!r}: it was started with shape {staged.shape[1:]}, "
                        f"dtype {staged.dtype}, {staged.chunks[0]} rows per chunk",
                        path=self.path,
                        hint="pass --overwrite to start it again",
                    )
                return KeyWriter(self, key, staged, state.rows_done)
            if not overwrite:
                raise StoreError(
                    f"key {key!r} is partly written ({state.rows_done} rows)",
                    path=self.path,
                    hint="pass --overwrite to replace it or --resume to continue",
                )
            shutil.rmtree(staged_key_folder(self._folder, key))
        elif key in data.array_keys() and not overwrite:
            raise StoreError(
                f"key {key!r} already exists", path=self.path, hint="pass --overwrite to replace it"
            )
        if compressor is None:
            compressor = self.image_codec if is_image_array(row_shape, dtype) else LOW_DIM_CODEC
        arr = self._ensure_staging_group().create_array(
            key,
            shape=(self.n_steps, *row_shape),
            chunks=(chunk_rows or default_chunk_rows(row_shape, dtype), *row_shape),
            dtype=dtype,
            compressors=make_compressor(compressor),
            fill_value=0,
        )
        arr.update_attributes({**(attrs or {}), KEY_STATE_ATTR: {"complete": False, "rows_done": 0}})
        return KeyWriter(self, key, arr, 0)

    def _publish_key(self, key: str) -> None:
        """Move the complete staged key into ``data/``; a key it replaces is moved out first."""
        assert self._folder is not None
        staged = staged_key_folder(self._folder, key)
        published = self._folder / "data" / key
        if published.exists():
            replaced = staged.with_name(f"{_REPLACED_PREFIX}{key}")
            os.rename(published, replaced)
            os.rename(staged, published)
            shutil.rmtree(replaced)
        else:
            os.rename(staged, published)
        # the staging group goes with its last key: an augmented store holds only what it added
        staging = self._folder / STAGING_GROUP
        if not any(p.is_dir() for p in staging.iterdir()):  # only the group's own metadata files
            shutil.rmtree(staging)


class EpisodeWriter:
    """Writes one episode in blocks (bounded memory); use as a context manager or call commit().

    Every row goes into a chunk file past the arrays' shapes, so nothing of the episode is visible
    until :meth:`commit` grows them. Image keys (one row per chunk) are written block by block.
    Rows of the other keys are held until they fill their chunk and written chunk by chunk (the
    rest at :meth:`commit`): a low-dim chunk is ~1 MiB, and the chunk the episode starts in also
    holds the previous episodes' last rows (kept from the last commit, or read once). What is held
    stays below one chunk plus one block per key.
    """

    def __init__(self, buffer: ReplayBuffer, name: str | None, *, write_in_caller: bool = False):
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
        buf = self._buffer
        episode_keys = sorted(arrays)
        cached = buf._episode_arrays
        tails: dict[str, np.ndarray] = {}
        if cached is not None and sorted(cached) == episode_keys:
            self._arrays = dict(cached)
            tails = buf._episode_tails
        else:
            existing = buf._episode_key_arrays()
            added = sorted(set(buf._array_keys()) - set(existing)) + buf._staged_keys()
            if added and buf.n_episodes:
                raise StoreError(
                    f"has keys added after its episodes ({', '.join(added)}); a new episode would "
                    "leave them shorter than the others",
                    path=buf.path,
                    hint="append episodes to a store before adding keys, or write a new store",
                )
            if buf.n_episodes and sorted(existing) != episode_keys:
                raise StoreError(
                    f"episode keys {episode_keys} differ from the store's {sorted(existing)}", path=buf.path
                )
            for key, value in arrays.items():
                arr = (
                    existing[key]
                    if key in existing
                    else buf._create_episode_key(key, value.shape[1:], value.dtype)
                )
                if not writes_whole_chunks(arr):
                    raise StoreError(
                        f"cannot append to data/{key}: its layout (zarr format, filters or chunking) is "
                        "not one felt writes",
                        path=buf.path,
                        hint="write a new store",
                    )
                self._arrays[key] = arr
        for key, arr in self._arrays.items():
            chunk = int(arr.chunks[0])
            if chunk > 1:  # the chunk the episode starts in: its committed rows come first
                first = self._start // chunk * chunk
                tail = tails.get(key)
                if tail is None or len(tail) != self._start - first:
                    tail = np.asarray(arr[first : self._start])
                self._held_from[key] = first
                self._held[key] = [tail] if len(tail) else []
        self._keys = episode_keys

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
        # kept for the next episode (before the commit: a new store moves to its path at its first
        # commit, which drops them, since they point into the folder it was built in)
        buf._episode_arrays, buf._episode_tails = dict(self._arrays), tails
        buf._commit_episode(
            self._start,
            [self._start + rows for rows, _ in ends],
            [name for _, name in ends],
            self._arrays,
            attrs,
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


class KeyWriter:
    """Writes a key added with :meth:`ReplayBuffer.add_key`, in order, chunk-aligned blocks."""

    def __init__(self, buffer: ReplayBuffer, key: str, array: zarr.Array, rows_done: int):
        self._buffer = buffer
        self.key = key
        self._array = array
        self.rows_done = rows_done
        self.chunk_rows = int(array.chunks[0])
        self.n_rows = int(array.shape[0])

    @property
    def folder(self) -> Path:
        """The folder the key is built in (``feltcli_staging/<key>``)."""
        assert self._buffer._folder is not None
        return staged_key_folder(self._buffer._folder, self.key)

    def append(self, block: np.ndarray) -> None:
        """Write ``block`` at row ``rows_done`` and commit the new count.

        Blocks must be whole chunks except the last, so no chunk is ever written twice.
        """
        block = np.asarray(block)
        lo, n = self.rows_done, block.shape[0]
        if tuple(block.shape[1:]) != tuple(self._array.shape[1:]):
            raise StoreError(
                f"{self.key}: block rows of shape {block.shape[1:]} do not match "
                f"{tuple(self._array.shape[1:])}",
                path=self._buffer.path,
            )
        if lo + n > self.n_rows:
            raise StoreError(
                f"{self.key}: writing past the end ({lo + n} > {self.n_rows})", path=self._buffer.path
            )
        if n % self.chunk_rows and lo + n != self.n_rows:
            raise StoreError(
                f"{self.key}: block of {n} rows is not a whole number of {self.chunk_rows}-row chunks",
                path=self._buffer.path,
            )
        self._array[lo : lo + n] = block.astype(self._array.dtype, copy=False)
        self.record_rows_done(lo + n)

    def record_rows_done(self, rows: int) -> None:
        """Commit the count of rows written (rows ``0:rows`` are on disk)."""
        self.rows_done = rows
        self._array.attrs[KEY_STATE_ATTR] = {"complete": False, "rows_done": rows}

    def update_attrs(self, values: Mapping[str, Any]) -> None:
        self._array.update_attributes(dict(values))

    def finish(self) -> None:
        """Mark the key complete and move it into ``data/``; every row must have been written."""
        if self.rows_done != self.n_rows:
            raise StoreError(
                f"{self.key}: finish() after {self.rows_done} of {self.n_rows} rows", path=self._buffer.path
            )
        self._array.attrs[KEY_STATE_ATTR] = {"complete": True, "rows_done": self.rows_done}
        self._buffer._publish_key(self.key)


__all__ = [
    "DEFAULT_IMAGE_BLOCK_ROWS",
    "EPISODE_ENDS",
    "IMAGE_CODECS",
    "JOURNAL_FILE",
    "KEY_STATE_ATTR",
    "STAGING_GROUP",
    "EpisodeWriter",
    "ImageCodecName",
    "KeyState",
    "KeyWriter",
    "ReplayBuffer",
    "default_chunk_rows",
    "is_felt_store",
    "is_image_array",
    "make_compressor",
    "staged_key_folder",
    "zip_folder_store",
]
