"""Writing whole one-row chunks of a Zarr format-2 array from a thread pool.

Image keys are stored one frame per chunk (the UMI layout). For such a chunk, zarr-python's
``array[lo:hi] = rows`` runs a per-chunk asyncio pipeline whose Python overhead holds the GIL,
costing more CPU per frame than the encode itself. In `felt sync` that overhead competes with the
decoding thread for the GIL and slows decoding. Encoding each frame in a pool (the codecs release
the GIL) and putting the bytes into the array's own store leaves the GIL to the decoder.

On a local folder store (zarr's ``LocalStore``) each pool thread also writes its chunk file, past
the array's shape where no reader looks (so in place: a torn file is never read and the replay
buffer's journal deletes it after a crash), without zarr's per-file asyncio round trip, directory
creation and ``uuid4``: in `felt sync` that round trip's CPU went to thread hand-offs (``strace
-f -c``: a rename and a ``mkdir`` per frame, and most of the ``futex`` calls). Other stores get the
bytes through ``store.set``.

The bytes are exactly the ones zarr writes for format 2: the array's compressor applied to the
C-order chunk, under the key of the array's chunk-key encoding, so every zarr reader (2.x or 3.x)
decodes them unchanged. Arrays this cannot serve (format 3, filters, chunks of several rows,
non-native byte order) are written by zarr itself: see :func:`supports`.

Rows can also arrive already encoded (:class:`EncodedRows`): `felt sync`'s frame threads encode
each frame as it comes, so a block crosses from a worker process to the writer at about a third of
its raw size, and the writer only stores the bytes.
"""

from __future__ import annotations

import asyncio
import errno
import itertools
import json
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numcodecs
import numpy as np
import zarr
from numcodecs.compat import ensure_bytes, ensure_ndarray
from zarr.core.buffer import default_buffer_prototype
from zarr.core.sync import sync

from feltcli.base.cores import usable_cores
from feltcli.base.errors import StoreError


def writes_whole_chunks(array: zarr.Array) -> bool:
    """Whether chunks of ``array`` can be stored as whole files here: format 2, chunked along rows only,
    no filters, C order, native byte order (the arrays a replay buffer creates)."""
    meta = array.metadata
    return (
        meta.zarr_format == 2
        and array.ndim >= 1
        and tuple(array.chunks[1:]) == tuple(array.shape[1:])
        and not meta.filters
        and meta.order == "C"
        and array.dtype.isnative
    )


def supports(array: zarr.Array) -> bool:
    """Whether :meth:`RowChunkWriter.write` may write ``array``: whole chunks of one row each."""
    return writes_whole_chunks(array) and array.chunks[0] == 1


@dataclass(frozen=True)
class EncodedRows:
    """Rows given as their one-row chunks, already encoded by the compressor whose config is ``codec``.

    Carries no pixels: a 128-frame 224² block is ≈ 6 MB of lossless JPEG-XL instead of 19 MB of
    RGB (plus the encoded copy), which is what crosses from a `felt sync` worker process to the
    writer and what a spill file holds. The replay buffer stores ``chunks`` as they are when
    ``codec`` is its array's compressor and decodes them (:meth:`decode`) to write them its own
    way otherwise, so a mismatch costs time, never correctness.
    """

    chunks: tuple[bytes, ...]
    codec: dict[str, Any]
    row_shape: tuple[int, ...]
    dtype_str: str
    files: tuple[str, ...] | None = None
    """Instead of ``chunks``: the chunk files of another folder store (``felt merge``), copied file to
    file by the kernel (``copy_file_range``) without passing through Python."""

    @classmethod
    def of(
        cls, chunks: tuple[bytes, ...], compressor: Any, row_shape: tuple[int, ...], dtype: Any
    ) -> EncodedRows:
        return cls(
            tuple(chunks), compressor.get_config(), tuple(int(n) for n in row_shape), np.dtype(dtype).str
        )

    @property
    def dtype(self) -> np.dtype:
        return np.dtype(self.dtype_str)

    @classmethod
    def in_files(
        cls, files: tuple[str, ...], compressor: Any, row_shape: tuple[int, ...], dtype: Any
    ) -> EncodedRows:
        return cls((), compressor.get_config(), tuple(int(n) for n in row_shape), np.dtype(dtype).str, files)

    @property
    def shape(self) -> tuple[int, ...]:
        return (len(self), *self.row_shape)

    @property
    def ndim(self) -> int:
        return 1 + len(self.row_shape)

    def __len__(self) -> int:
        return len(self.chunks) if self.files is None else len(self.files)

    def chunk_bytes(self) -> tuple[bytes, ...]:
        """The encoded chunks (read from their files when they are given as files)."""
        if self.files is None:
            return self.chunks
        return tuple(Path(f).read_bytes() for f in self.files)

    def matches(self, array: zarr.Array) -> bool:
        """Whether the chunks are what ``array``'s compressor writes for rows of its shape and dtype."""
        compressor = array.metadata.compressor
        config = None if compressor is None else compressor.get_config()
        return (
            _normalized(config) == _normalized(self.codec)
            and tuple(array.shape[1:]) == self.row_shape
            and np.dtype(array.dtype) == self.dtype
        )

    def decode(self) -> np.ndarray:
        """The rows, decoded from the chunks: (n, *row_shape)."""
        codec = numcodecs.get_codec(dict(self.codec))
        rows = np.empty(self.shape, dtype=self.dtype)
        for i, chunk in enumerate(self.chunk_bytes()):
            rows[i] = ensure_ndarray(codec.decode(chunk)).view(self.dtype).reshape(self.row_shape)
        return rows


def row_chunk_keys(array: zarr.Array, start: int, stop: int) -> list[str]:
    """The store keys of the one-row chunks of rows ``start:stop`` (format 2: ``data/x/7.0.0.0``).

    What zarr's ``encode_chunk_key`` gives, built as plain strings (cheaper per row, and a merge of
    a million frames asks for two million of them).
    """
    prefix = f"{array.path}/" if array.path else ""
    separator = array.metadata.dimension_separator
    tail = f"{separator}0" * (array.ndim - 1)
    return [f"{prefix}{i}{tail}" for i in range(start, stop)]


def encode_row(compressor: Any, row: np.ndarray) -> bytes:
    """The bytes of a one-row chunk holding ``row``, as zarr format 2 stores it with ``compressor``."""
    return encode_chunk(compressor, np.ascontiguousarray(row)[None])


def encode_chunk(compressor: Any, chunk: np.ndarray) -> bytes:
    """The bytes of a whole chunk (C order), as zarr format 2 stores it with ``compressor``."""
    chunk = np.ascontiguousarray(chunk)
    if compressor is None:
        return chunk.tobytes()
    return ensure_bytes(compressor.encode(chunk))


def _normalized(config: dict[str, Any] | None) -> str:
    return json.dumps(config, sort_keys=True, default=str)


def default_threads() -> int:
    """Encoder threads: the cores this process may use, at most 4 (a frame's encode is short)."""
    return min(4, usable_cores())


class RowChunkWriter:
    """Encodes rows in a thread pool and stores them as whole chunks of a format-2 array.

    >>> writer = RowChunkWriter()                              # doctest: +SKIP
    >>> array.resize((lo + len(rows), *array.shape[1:]))
    >>> writer.write(array, lo, rows)                          # same result as array[lo:] = rows
    """

    def __init__(self, threads: int | None = None):
        self.threads = threads or default_threads()
        self._pool: ThreadPoolExecutor | None = None

    def write(
        self, array: zarr.Array, start: int, rows: np.ndarray | EncodedRows, *, in_caller: bool = False
    ) -> int:
        """Store ``rows`` as rows ``start:start + len(rows)`` of ``array``, past the array's shape.

        The rows stay invisible to every reader until the shape grows over them (how a replay buffer
        keeps an uncommitted episode hidden), so their files are written in place, not through a
        temporary file: a torn one is never read, and the replay buffer's journal deletes it after
        a crash. :class:`EncodedRows` whose codec is the array's are stored as they are (from the
        calling thread with ``in_caller``: faster when there is nothing to encode and no other
        thread to keep busy, as in ``felt merge``); others are decoded and encoded with the
        array's compressor. Returns the bytes stored.
        """
        if not supports(array):
            raise ValueError(f"{array.path!r} is not a format-2 array with one-row chunks and no filters")
        if tuple(rows.shape[1:]) != tuple(array.shape[1:]):
            raise ValueError(f"rows of shape {rows.shape[1:]} do not fit rows {tuple(array.shape[1:])}")
        if start < 0:
            raise ValueError(f"rows start at {start}")
        chunks: tuple[bytes, ...] | None = None
        files: tuple[str, ...] | None = None
        if isinstance(rows, EncodedRows):
            if not rows.matches(array):
                rows = rows.decode()
            elif rows.files is not None and isinstance(array.store_path.store, zarr.storage.LocalStore):
                files = rows.files
            else:
                chunks = rows.chunk_bytes()
        compressor = array.metadata.compressor
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix="felt-chunk-encode")
        keys = row_chunk_keys(array, start, start + len(rows))
        raw = (
            None if chunks is not None or files is not None else np.ascontiguousarray(rows, dtype=array.dtype)
        )
        store = array.store_path.store
        if isinstance(store, zarr.storage.LocalStore) and not store.read_only:
            root = Path(store.root)
            for folder in {os.path.dirname(key) for key in keys}:
                (root / folder).mkdir(parents=True, exist_ok=True)
            if files is not None:  # file to file, in the kernel (plain strings: pathlib costs per row)
                stored, base = 0, f"{store.root}{os.sep}"
                for key, source in zip(keys, files, strict=True):
                    try:
                        stored += _copy_file(source, base + key)
                    except FileNotFoundError:  # never written in the source: the fill value
                        blank = encode_row(compressor, np.zeros(array.shape[1:], dtype=array.dtype))
                        stored += _write_file(root / key, blank, atomic=False)
                return stored
            if chunks is not None and in_caller:
                return sum(
                    _write_file(root / key, data, atomic=False)
                    for key, data in zip(keys, chunks, strict=True)
                )
            if chunks is not None:
                return sum(
                    self._pool.map(
                        lambda key, data: _write_file(root / key, data, atomic=False), keys, chunks
                    )
                )
            return sum(  # encode and write in one task per row
                self._pool.map(
                    lambda key, row: _write_file(root / key, encode_row(compressor, row), atomic=False),
                    keys,
                    raw,
                )
            )
        encoded = (
            chunks
            if chunks is not None
            else tuple(self._pool.map(lambda row: encode_row(compressor, row), raw))
        )
        buffer = default_buffer_prototype().buffer

        async def put_all() -> None:
            await asyncio.gather(
                *(store.set(k, buffer.from_bytes(b)) for k, b in zip(keys, encoded, strict=True))
            )

        sync(put_all())
        return sum(len(b) for b in encoded)

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None


def write_chunk(array: zarr.Array, chunk_index: int, rows: np.ndarray) -> None:
    """Store ``rows`` as the whole chunk ``chunk_index`` of ``array`` (rows past them: fill value).

    Like :meth:`RowChunkWriter.write`, for arrays of several rows per chunk: the chunk may lie past the
    array's shape, and the file is replaced atomically, so a reader sees the old chunk or the new one.
    A chunk that also holds rows a reader may see must be given with those rows unchanged.
    """
    if not writes_whole_chunks(array):
        raise ValueError(f"{array.path!r} is not a format-2 array chunked along its rows without filters")
    chunk_rows = int(array.chunks[0])
    if len(rows) > chunk_rows or tuple(rows.shape[1:]) != tuple(array.shape[1:]) or chunk_index < 0:
        raise ValueError(f"{len(rows)} rows of shape {rows.shape[1:]} do not fit chunk {chunk_index}")
    chunk = np.full((chunk_rows, *array.shape[1:]), array.metadata.fill_value or 0, dtype=array.dtype)
    chunk[: len(rows)] = rows
    prefix = f"{array.path}/" if array.path else ""
    key = prefix + array.metadata.encode_chunk_key((chunk_index, *(0,) * (array.ndim - 1)))
    data = encode_chunk(array.metadata.compressor, chunk)
    store = array.store_path.store
    if isinstance(store, zarr.storage.LocalStore) and not store.read_only:
        path = Path(store.root) / key
        path.parent.mkdir(parents=True, exist_ok=True)
        _write_file(path, data)
    else:
        sync(store.set(key, default_buffer_prototype().buffer.from_bytes(data)))


_TEMPORARY_COUNTER = itertools.count()


def _open_in_place(path: str | Path) -> int:
    """A chunk file opened to be written in place; a symlink there (a store is untrusted input) is
    refused rather than written through to the file it points at."""
    try:
        return os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC | os.O_NOFOLLOW, 0o644)
    except OSError as exc:
        if exc.errno != errno.ELOOP:
            raise
        raise StoreError(
            "is a symlink where felt writes a chunk; felt does not write through it", path=path
        ) from None


def _copy_file(source: str, target: str) -> int:
    """Copy a chunk file with ``copy_file_range`` (in the kernel: cheaper than reading and writing it
    from Python); in place, like the writes past the shape."""
    fd_in = os.open(source, os.O_RDONLY)
    try:
        fd_out = _open_in_place(target)
        try:
            size = left = os.fstat(fd_in).st_size
            while left > 0:
                try:
                    done = os.copy_file_range(fd_in, fd_out, left)
                except OSError:  # another filesystem, or no copy_file_range: plain copy
                    os.lseek(fd_in, 0, os.SEEK_SET)
                    os.ftruncate(fd_out, 0)
                    os.write(fd_out, os.read(fd_in, size))
                    return size
                if done == 0:
                    raise OSError(f"{source} became shorter while it was copied")
                left -= done
        finally:
            os.close(fd_out)
    finally:
        os.close(fd_in)
    return size


def _write_file(path: Path, data: bytes, *, atomic: bool = True) -> int:
    """Write ``data`` under ``path``: atomically, as zarr's ``LocalStore`` does (same temporary name
    pattern, so :func:`feltcli.store.replay_buffer` removes leftovers of a killed write), or in place for
    a chunk no reader can see yet (one rename less per file, a good part of a chunk copy's cost)."""
    if not atomic:
        with open(_open_in_place(path), "wb") as f:
            f.write(data)
        return len(data)
    unique = f"{os.getpid():08x}{threading.get_ident() & 0xFFFFFFFFFFFF:012x}{next(_TEMPORARY_COUNTER):012x}"
    temporary = path.with_name(f"{path.name}.{unique[-32:]}.partial")
    try:
        with open(temporary, "wb") as f:
            f.write(data)
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise
    return len(data)
