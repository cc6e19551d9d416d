"""The replay-buffer store: the single owner of the on-disk layout.

Layout (Diffusion Policy / UMI / Touch-in-the-Wild compatible)::

    store.zarr/
      data/<key>            (N, ...) arrays, concatenated over episodes
      meta/episode_ends     (E,) int64, exclusive end row of each episode

Stores are written in **Zarr format 2** so zarr-python 2.x based loaders open them unchanged;
stores of either format are read. Nothing outside this module indexes ``meta/episode_ends``.

Crash safety
    An episode's rows are written first and ``episode_ends`` grows last (a single atomic chunk
    write), so a crash mid-episode leaves trailing rows beyond ``episode_ends[-1]``: readers ignore
    them and a store opened for append truncates them. A torn ``episode_ends`` append (resized but
    not yet written, which reads as the fill value 0) is detected and ignored the same way.
    Keys added to an existing store with :meth:`ReplayBuffer.add_key` carry an explicit
    completion marker, so a half-written key is never mistaken for a complete one.

``.zarr.zip`` stores are read in place. A new zip store is staged as a folder next to the target
and zipped when the buffer is closed (a zip cannot rewrite entries, see zarr's ``ZipStore``);
changing an existing zip in place is refused.
"""

from __future__ import annotations

import asyncio
import math
import os
import re
import shutil
import zipfile
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import TracebackType
from typing import Any, Literal

import numcodecs
import numpy as np
import zarr
from imagecodecs.numcodecs import Jpegxl
from imagecodecs.numcodecs import register_codecs as _register_imagecodecs
from zarr.core.sync import sync as zarr_sync

from feltcli.chunk_writer import EncodedRows, RowChunkWriter
from feltcli.chunk_writer import supports as supports_row_chunks
from feltcli.errors import StoreError

# every imagecodecs codec, for Python users; quietly: through feltcli's numcodecs.codecs entry point
# the JPEG-XL codec is found already, which imagecodecs would report as a warning on every import
_register_imagecodecs(verbose=False)

EPISODE_ENDS = "meta/episode_ends"
KEY_STATE_ATTR = "feltcli_key"
LOW_DIM_CHUNK_BYTES = 1 << 20
DEFAULT_IMAGE_BLOCK_ROWS = 64

ImageCodecName = Literal["jpegxl", "jpegxl-lossy", "blosc-zstd"]
IMAGE_CODECS: tuple[str, ...] = ("jpegxl", "jpegxl-lossy", "blosc-zstd")


def make_compressor(name: str) -> numcodecs.abc.Codec:
    """The codec for a compressor name.

    ``jpegxl`` (the image default) is lossless JPEG-XL at effort 1: measured on this project's
    2-core machine at ~2,300 encodes/s and ~560 decodes/s for a 224×224 RGB frame at ~2.8×
    compression, where UMI's lossy level-99 setting encodes only ~100 frames/s and would dominate
    ``felt sync``. ``jpegxl-lossy`` (level 90, effort 1: ~660 enc/s, ~27×, mean abs error ~1.8/255)
    is for storage-bound users. ``blosc-zstd`` is lossless and generic (the low-dim default).
    ``lossless=`` is always passed explicitly: its default changed between imagecodecs releases.
    """
    if name == "jpegxl":
        return Jpegxl(lossless=True, effort=1)
    if name == "jpegxl-lossy":
        return Jpegxl(lossless=False, level=90, effort=1)
    if name == "blosc-zstd":
        return numcodecs.Blosc(cname="zstd", clevel=3, shuffle=numcodecs.Blosc.SHUFFLE)
    raise StoreError(f"unknown compressor {name!r}", hint=f"choose one of {', '.join(IMAGE_CODECS)}")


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


def _is_zip(path: Path) -> bool:
    return path.name.endswith(".zip")


def _staging_dir(zip_path: Path) -> Path:
    return zip_path.with_name(zip_path.name + ".partial")


def _remove(path: Path) -> None:
    if path.is_dir() and not path.is_symlink():
        shutil.rmtree(path)
    elif path.exists() or path.is_symlink():
        path.unlink()


_ZARR_TEMPORARY = re.compile(r"\.[0-9a-f]{32}\.partial$")


def _remove_stale_temporaries(folder: Path) -> None:
    """Delete the temporary files zarr's atomic writes leave behind when a process is killed."""
    for file in folder.rglob("*.partial"):
        if file.is_file() and _ZARR_TEMPORARY.search(file.name):
            file.unlink(missing_ok=True)


def _shrink_rows(arr: zarr.Array, rows: int) -> None:
    """Cut ``arr`` to its first ``rows`` rows, deleting only the chunks wholly past the new end.

    zarr's own ``resize`` lists every chunk of the old and the new shape to find the ones to delete:
    for one-frame image chunks that is O(all frames) (measured: 11 s and 269 MiB to drop 10 rows of
    a 1,000,000-frame array). Our arrays are chunked along rows only, so the chunks to delete are
    known from the row range.
    """
    if tuple(arr.chunks[1:]) != tuple(arr.shape[1:]):
        arr.resize((rows, *arr.shape[1:]))
        return
    chunk_rows = int(arr.chunks[0])
    first_gone = -(-rows // chunk_rows)  # chunks from here on hold no row below ``rows``
    n_chunks = -(-int(arr.shape[0]) // chunk_rows)
    tail = (0,) * (arr.ndim - 1)
    async_array = arr._async_array
    keys = [async_array.metadata.encode_chunk_key((i, *tail)) for i in range(first_gone, n_chunks)]

    async def shrink() -> None:
        await asyncio.gather(*((async_array.store_path / key).delete() for key in keys))
        await async_array.resize((rows, *arr.shape[1:]), delete_outside_chunks=False)

    zarr_sync(shrink())


def zip_folder_store(folder: Path, zip_path: Path) -> None:
    """Zip a folder store into ``zip_path`` atomically (write a temporary file, then rename)."""
    tmp = zip_path.with_name(zip_path.name + ".tmp")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for file in sorted(folder.rglob("*")):
            if file.is_file():
                zf.write(file, file.relative_to(folder).as_posix())
    os.replace(tmp, zip_path)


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
        zip_target: Path | None = None,
    ):
        self._root = root
        self.path = path
        self.mode = mode
        self.image_codec = image_codec
        self._zip_target = zip_target
        self._closed = False
        self._chunk_writer: RowChunkWriter | None = None
        # The episode keys' arrays as the last committed episode left them, for the next episode:
        # listing and opening them costs ≈ 40 ms of zarr metadata reads per episode. Only this
        # object changes them while it is open for appending; a rollback or a new key drops it.
        self._episode_arrays: dict[str, zarr.Array] | None = None
        self._episode_ends = self._read_episode_ends()
        if mode == "a":
            self._truncate_uncommitted_rows()
        self._check_lengths()

    # ------------------------------------------------------------------ opening
    @classmethod
    def create(
        cls,
        path: str | os.PathLike[str],
        *,
        overwrite: bool = False,
        attrs: Mapping[str, Any] | None = None,
        image_codec: str = "jpegxl",
    ) -> ReplayBuffer:
        """Create an empty store at ``path`` (a ``.zarr`` folder or a ``.zarr.zip`` file).

        Refuses an existing path unless ``overwrite`` is true.
        """
        make_compressor(image_codec)  # validate early
        target = Path(path)
        if target.exists() or target.is_symlink():
            if not overwrite:
                raise StoreError("output already exists", path=target, hint="pass --overwrite to replace it")
            _remove(target)
        zip_target = None
        folder = target
        if _is_zip(target):
            zip_target = target
            folder = _staging_dir(target)
            if folder.exists():
                _remove(folder)
        root = zarr.open_group(zarr.storage.LocalStore(folder), mode="w", zarr_format=2)
        root.require_group("data")
        meta = root.require_group("meta")
        meta.create_array(
            "episode_ends", shape=(0,), chunks=(4096,), dtype="int64", fill_value=0, compressors=None
        )
        from feltcli import __version__

        root.attrs.update(
            {
                "feltcli_version": __version__,
                "feltcli_image_codec": image_codec,
                "episode_names": [],
                **(attrs or {}),
            }
        )
        return cls(root, target, "a", image_codec=image_codec, zip_target=zip_target)

    @classmethod
    def open(cls, path: str | os.PathLike[str], mode: Literal["r", "a"] = "r") -> ReplayBuffer:
        """Open an existing store read-only (``"r"``) or for appending episodes / adding keys (``"a"``)."""
        target = Path(path)
        if not target.exists():
            raise StoreError("no such store", path=target)
        if mode not in ("r", "a"):
            raise StoreError(f"unknown mode {mode!r}", path=target, hint="use 'r' or 'a'")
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
                store = zarr.storage.LocalStore(target, read_only=(mode == "r"))
                if mode == "a":
                    _remove_stale_temporaries(target)
            root = zarr.open_group(store, mode="r" if mode == "r" else "r+")
        except StoreError:
            raise
        except Exception as exc:  # zarr raises a zoo of types for "not a store"
            raise StoreError(f"not a readable Zarr store ({type(exc).__name__}: {exc})", path=target) from exc
        image_codec = str(root.attrs.get("feltcli_image_codec", "jpegxl"))
        return cls(root, target, mode, image_codec=image_codec if image_codec in IMAGE_CODECS else "jpegxl")

    def close(self) -> None:
        """Finish the store. For a new ``.zarr.zip`` this zips the staged folder into place."""
        if self._closed:
            return
        self._closed = True
        if self._chunk_writer is not None:
            self._chunk_writer.close()
        if self._zip_target is not None:
            folder = _staging_dir(self._zip_target)
            zip_folder_store(folder, self._zip_target)
            shutil.rmtree(folder)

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
        ends = np.asarray(self._root[EPISODE_ENDS][:], dtype=np.int64)
        # A torn append (resized, value not yet written) reads as the fill value 0: not committed.
        n_valid = len(ends)
        if n_valid and ends[-1] <= (ends[-2] if n_valid > 1 else 0):
            n_valid -= 1
        if np.any(np.diff(ends[:n_valid]) <= 0) or (n_valid and ends[0] <= 0):
            raise StoreError("meta/episode_ends is not strictly increasing", path=self.path)
        if n_valid < len(ends) and self.mode == "a":
            self._root[EPISODE_ENDS].resize((n_valid,))
        return ends[:n_valid].copy()

    def _data(self) -> zarr.Group:
        if "data" not in self._root:
            raise StoreError("not a replay buffer: it has no data group", path=self.path)
        return self._root["data"]

    def _array_keys(self) -> list[str]:
        return sorted(self._data().array_keys())

    def _check_lengths(self) -> None:
        n = self.n_steps
        for key in self._array_keys():
            length = self._data()[key].shape[0]
            if length < n:
                raise StoreError(
                    f"data/{key} has {length} rows but meta/episode_ends says {n} steps",
                    path=self.path,
                    hint="the store is inconsistent; it was not written by a complete run",
                )

    def _truncate_uncommitted_rows(self) -> None:
        n = self.n_steps
        for key in self._array_keys():
            arr = self._data()[key]
            if KEY_STATE_ATTR in arr.attrs:
                continue  # keys added for all steps are sized to n_steps at creation
            if arr.shape[0] > n:
                _shrink_rows(arr, n)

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
        self._root.attrs.update(dict(values))

    @property
    def episode_names(self) -> list[str]:
        """Names of the committed episodes (``episode_<i>`` where the store records none)."""
        names = list(self._root.attrs.get("episode_names", []))[: self.n_episodes]
        return names + [f"episode_{i}" for i in range(len(names), self.n_episodes)]

    def keys(self) -> list[str]:
        """Data keys that are complete (keys partly written by :meth:`add_key` are left out)."""
        return [k for k in self._array_keys() if self.key_state(k).complete]

    def incomplete_keys(self) -> list[str]:
        return [k for k in self._array_keys() if not self.key_state(k).complete]

    def __contains__(self, key: object) -> bool:
        return isinstance(key, str) and key in self._array_keys()

    def key_state(self, key: str) -> KeyState:
        arr = self._array(key)
        state = arr.attrs.get(KEY_STATE_ATTR)
        if state is None:
            return KeyState(complete=True, rows_done=self.n_steps)
        return KeyState(complete=bool(state["complete"]), rows_done=int(state["rows_done"]))

    def key_attrs(self, key: str) -> dict[str, Any]:
        return dict(self._array(key).attrs)

    def row_shape(self, key: str) -> tuple[int, ...]:
        return tuple(self._array(key).shape[1:])

    def dtype(self, key: str) -> np.dtype:
        return np.dtype(self._array(key).dtype)

    def chunk_rows(self, key: str) -> int:
        return int(self._array(key).chunks[0])

    # ------------------------------------------------------------------ reading
    def _array(self, key: str) -> zarr.Array:
        data = self._data()
        if key not in data.array_keys():
            raise StoreError(
                f"has no key {key!r}", path=self.path, hint=f"keys: {', '.join(self._array_keys())}"
            )
        return data[key]

    def _readable(self, key: str) -> zarr.Array:
        state = self.key_state(key)
        if not state.complete:
            raise StoreError(
                f"key {key!r} is only partly written ({state.rows_done}/{self.n_steps} rows)",
                path=self.path,
                hint="re-run the command that writes it with --resume",
            )
        return self._array(key)

    def read(self, key: str, start: int = 0, stop: int | None = None) -> np.ndarray:
        """Rows ``start:stop`` of a key (committed rows only)."""
        stop = self.n_steps if stop is None else min(stop, self.n_steps)
        return np.asarray(self._readable(key)[start:stop])

    def get_episode(self, index: int, keys: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        sl = self.episode_slice(index)
        return {k: self.read(k, sl.start, sl.stop) for k in (keys or self.keys())}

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
        append. Images are re-encoded losslessly when the source is lossy, so a copy never loses
        quality. Used to make a vision-only copy of a store or to turn a ``.zarr.zip`` into a
        writable folder store.
        """
        keys = list(keys) if keys is not None else self.keys()
        for key in keys:
            self._readable(key)
        image_codec = "jpegxl" if self.image_codec == "jpegxl-lossy" else self.image_codec
        out = ReplayBuffer.create(dest, overwrite=overwrite, image_codec=image_codec)
        skip = ("episode_names", "feltcli_version", "feltcli_image_codec")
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
                out._array(key).attrs.update(key_attrs)
        return out

    # ------------------------------------------------------------------ writing episodes
    def _require_writable(self) -> None:
        if self.mode != "a":
            raise StoreError("store is open read-only", path=self.path)
        if self._closed:
            raise StoreError("store is closed", path=self.path)

    def episode_writer(self, name: str | None = None) -> EpisodeWriter:
        """Start an episode written in blocks; nothing is visible until :meth:`EpisodeWriter.commit`."""
        self._require_writable()
        return EpisodeWriter(self, name)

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
        compressor = make_compressor(self.image_codec if is_image_array(row_shape, dtype) else "blosc-zstd")
        return self._data().create_array(
            key,
            shape=(self.n_steps, *row_shape),
            chunks=(default_chunk_rows(row_shape, dtype), *row_shape),
            dtype=dtype,
            compressors=compressor,
            fill_value=0,
        )

    def _commit_episode(self, end: int, name: str | None) -> None:
        names = self.episode_names
        names.append(name if name is not None else f"episode_{self.n_episodes}")
        self._root.attrs["episode_names"] = names
        ends_arr = self._root[EPISODE_ENDS]
        n = self.n_episodes
        ends_arr.resize((n + 1,))
        ends_arr[n] = end
        self._episode_ends = np.append(self._episode_ends, np.int64(end))

    def _rollback_to(self, rows: int) -> None:
        self._episode_arrays = None
        for key in self._array_keys():
            arr = self._data()[key]
            if arr.shape[0] > rows and KEY_STATE_ATTR not in arr.attrs:
                _shrink_rows(arr, rows)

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
        """Add a key covering every step of the store, written block by block.

        The key is created full length with an explicit ``complete: false`` marker and a count
        of rows written, committed after each block; :meth:`KeyWriter.finish` marks it complete.
        An existing complete key is refused unless ``overwrite``; a partly written one is resumed
        with ``resume`` (its shape, dtype and chunking must match) or replaced with ``overwrite``.
        """
        self._require_writable()
        self._episode_arrays = None
        row_shape = tuple(int(s) for s in row_shape)
        dtype = np.dtype(dtype)
        chunk_rows = chunk_rows or default_chunk_rows(row_shape, dtype)
        if key in self:
            state = self.key_state(key)
            arr = self._array(key)
            if resume and not state.complete and not overwrite:
                if (
                    tuple(arr.shape[1:]) != row_shape
                    or np.dtype(arr.dtype) != dtype
                    or arr.chunks[0] != chunk_rows
                ):
                    raise StoreError(
                        f"cannot resume key {key!r}: it was started with shape {arr.shape[1:]}, "
                        f"dtype {arr.dtype}, {arr.chunks[0]} rows per chunk",
                        path=self.path,
                        hint="pass --overwrite to start it again",
                    )
                return KeyWriter(self, key, arr, state.rows_done)
            if not overwrite:
                what = "already exists" if state.complete else f"is partly written ({state.rows_done} rows)"
                raise StoreError(
                    f"key {key!r} {what}",
                    path=self.path,
                    hint="pass --overwrite to replace it"
                    + ("" if state.complete else " or --resume to continue"),
                )
            if KEY_STATE_ATTR not in arr.attrs:
                raise StoreError(
                    f"key {key!r} was written with the episodes; refusing to replace recorded data",
                    path=self.path,
                    hint="write the new data under another key",
                )
            del self._data()[key]
        if compressor is None:
            compressor = self.image_codec if is_image_array(row_shape, dtype) else "blosc-zstd"
        arr = self._data().create_array(
            key,
            shape=(self.n_steps, *row_shape),
            chunks=(chunk_rows, *row_shape),
            dtype=dtype,
            compressors=make_compressor(compressor),
            fill_value=0,
        )
        arr.attrs.update({**(attrs or {}), KEY_STATE_ATTR: {"complete": False, "rows_done": 0}})
        return KeyWriter(self, key, arr, 0)


class EpisodeWriter:
    """Writes one episode in blocks (bounded memory); use as a context manager or call commit().

    Image keys (one row per chunk) are written block by block. Rows of the other keys are held
    until they fill their chunks and written chunk by chunk (the rest at :meth:`commit`): writing
    each block straight into a ~1 MiB low-dim chunk made zarr read, update and re-compress that
    whole chunk for every block (≈ 70 ms per 128-row block of `felt sync`, more than the block's
    images cost to encode). What is held stays below one chunk plus one block per key.
    """

    def __init__(self, buffer: ReplayBuffer, name: str | None):
        self._buffer = buffer
        self._name = name
        self._start = buffer.n_steps
        self._rows = 0
        self._keys: list[str] | None = None
        self._arrays: dict[str, zarr.Array] = {}
        self._held: dict[str, list[np.ndarray]] = {}  # low-dim rows not yet on disk, per key
        self._stored: dict[str, int] = {}  # rows of this episode on disk, per key
        self._done = False

    @property
    def rows_written(self) -> int:
        return self._rows

    def _open_arrays(self, arrays: Mapping[str, np.ndarray | EncodedRows]) -> None:
        buf = self._buffer
        episode_keys = sorted(arrays)
        cached = buf._episode_arrays
        if cached is not None and sorted(cached) == episode_keys:
            self._arrays = dict(cached)
        else:
            data = buf._data()
            existing = {key: data[key] for key in buf._array_keys()}
            stored_keys = sorted(k for k, arr in existing.items() if KEY_STATE_ATTR not in arr.attrs)
            if buf.n_episodes and stored_keys != episode_keys:
                raise StoreError(
                    f"episode keys {episode_keys} differ from the store's {sorted(existing)}", path=buf.path
                )
            for key, value in arrays.items():
                if key not in existing:
                    self._arrays[key] = buf._create_episode_key(key, value.shape[1:], value.dtype)
                else:
                    self._arrays[key] = existing[key]
        for key in arrays:
            self._held[key] = []
            self._stored[key] = 0
        self._keys = episode_keys

    def append(self, block: Mapping[str, np.ndarray | EncodedRows]) -> None:
        """Append rows for every key (all arrays the same length, same keys every block).

        An image key may come as :class:`~feltcli.chunk_writer.EncodedRows` (rows as their encoded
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
        for key, value in arrays.items():
            arr = self._arrays[key]
            if supports_row_chunks(arr):  # image keys: encoded in a pool, past zarr's per-chunk overhead
                lo = self._start + self._stored[key]
                arr.resize((lo + n, *arr.shape[1:]))
                buf._row_chunk_writer().write(arr, lo, value)  # EncodedRows: stored as they are
                self._stored[key] += n
            else:
                rows = value.decode() if isinstance(value, EncodedRows) else value
                self._held[key].append(rows.astype(arr.dtype, copy=True))
                self._write_held(key, whole_chunks_only=True)
        self._rows += n

    def _write_held(self, key: str, *, whole_chunks_only: bool) -> None:
        """Write the held rows of ``key``: up to the last chunk boundary they reach, or all of them."""
        held = self._held[key]
        if not held:
            return
        arr = self._arrays[key]
        lo = self._start + self._stored[key]
        n_held = sum(len(h) for h in held)
        hi = lo + n_held
        if whole_chunks_only:
            chunk = int(arr.chunks[0])
            hi = hi // chunk * chunk
            if hi <= lo:
                return
        rows = held[0] if len(held) == 1 else np.concatenate(held)
        if arr.shape[0] < hi:
            arr.resize((hi, *arr.shape[1:]))
        arr[lo:hi] = rows[: hi - lo]
        self._held[key] = [rows[hi - lo :]] if hi - lo < n_held else []
        self._stored[key] += hi - lo

    def commit(self) -> int:
        """Make the episode visible (grows ``episode_ends``); returns the episode index."""
        buf = self._buffer
        if self._rows == 0:
            raise StoreError("refusing to commit an empty episode", path=buf.path)
        for key in self._held:
            self._write_held(key, whole_chunks_only=False)
        buf._commit_episode(self._start + self._rows, self._name)
        buf._episode_arrays = dict(self._arrays)
        self._done = True
        return buf.n_episodes - 1

    def abort(self) -> None:
        """Drop the rows written so far (the store is as before the episode)."""
        if not self._done:
            self._buffer._rollback_to(self._start)
            self._done = True

    def __enter__(self) -> EpisodeWriter:
        return self

    def __exit__(
        self, exc_type: type[BaseException] | None, exc: BaseException | None, tb: TracebackType | None
    ) -> None:
        if exc_type is None:
            self.commit()
        else:
            self.abort()


class KeyWriter:
    """Writes a key added with :meth:`ReplayBuffer.add_key`, in order, chunk-aligned blocks."""

    def __init__(self, buffer: ReplayBuffer, key: str, array: zarr.Array, rows_done: int):
        self._buffer = buffer
        self.key = key
        self._array = array
        self.rows_done = rows_done
        self.chunk_rows = int(array.chunks[0])
        self.n_rows = int(array.shape[0])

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
        self.rows_done = lo + n
        self._array.attrs[KEY_STATE_ATTR] = {"complete": False, "rows_done": self.rows_done}

    def update_attrs(self, values: Mapping[str, Any]) -> None:
        self._array.attrs.update(dict(values))

    def finish(self) -> None:
        """Mark the key complete; every row must have been written."""
        if self.rows_done != self.n_rows:
            raise StoreError(
                f"{self.key}: finish() after {self.rows_done} of {self.n_rows} rows", path=self._buffer.path
            )
        self._array.attrs[KEY_STATE_ATTR] = {"complete": True, "rows_done": self.rows_done}
