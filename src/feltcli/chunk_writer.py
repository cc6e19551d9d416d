"""Writing whole one-row chunks of a Zarr format-2 array from a thread pool.

Image keys are stored one frame per chunk (the UMI layout). For such a chunk, zarr-python's
``array[lo:hi] = rows`` runs a per-chunk asyncio pipeline whose Python overhead holds the GIL:
measured on this project's 2-core machine for 128 lossless JPEG-XL 224×224 frames, 1.0 ms wall and
1.44 ms CPU per frame, of which the encode is 0.43 ms. In `felt sync` that overhead competes with
the decoding thread for the GIL (1080p: 276 frames/s decoded and cleaned without writing, 167 with
zarr's path). Encoding each frame in a pool (the codecs release the GIL) and putting the bytes
into the array's own store costs ≈ 0.7 ms CPU per frame.

On a local folder store (zarr's ``LocalStore``) each pool thread also writes its chunk file, the
way zarr's own ``LocalStore.set`` does it (a temporary ``<key>.<32 hex>.partial`` renamed over the
key, so a killed process never leaves a torn chunk under a chunk's name) but without zarr's
per-file asyncio round trip, directory creation and ``uuid4``: in `felt sync` that round trip cost
≈ 0.3–0.5 ms of CPU per frame in thread hand-offs (``strace -f -c``: 858 renames and 899 ``mkdir``
calls for 658 frames, most of the 148k ``futex`` calls). Other stores get the bytes through
``store.set``.

The bytes are exactly the ones zarr writes for format 2: the array's compressor applied to the
C-order chunk, under the key of the array's chunk-key encoding, so every zarr reader (2.x or 3.x)
decodes them unchanged. Arrays this cannot serve (format 3, filters, chunks of several rows,
non-native byte order) are written by zarr itself: see :func:`supports`.

Rows can also arrive already encoded (:class:`EncodedRows`): `felt sync`'s worker processes encode
their frames, so a block crosses to the writing process at about a third of its raw size and the
writer only stores the bytes.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import os
import threading
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zarr
from numcodecs.compat import ensure_bytes
from zarr.core.buffer import default_buffer_prototype
from zarr.core.sync import sync

from feltcli.cores import usable_cores


def supports(array: zarr.Array) -> bool:
    """Whether :class:`RowChunkWriter` may write ``array``: format 2, one row per chunk, no filters."""
    meta = array.metadata
    return (
        meta.zarr_format == 2
        and array.ndim >= 1
        and array.chunks[0] == 1
        and tuple(array.chunks[1:]) == tuple(array.shape[1:])
        and not meta.filters
        and meta.order == "C"
        and array.dtype.isnative
    )


@dataclass(frozen=True)
class EncodedRows:
    """Rows with each row's one-row chunk already encoded by the compressor whose config is ``codec``.

    The replay buffer stores ``chunks`` as they are when ``codec`` is its array's compressor and
    encodes ``rows`` itself otherwise, so a mismatch costs time, never correctness.
    """

    rows: np.ndarray
    chunks: tuple[bytes, ...]
    codec: dict[str, Any]

    def __post_init__(self) -> None:
        if len(self.chunks) != len(self.rows):
            raise ValueError(f"{len(self.chunks)} encoded chunks for {len(self.rows)} rows")

    def matches(self, array: zarr.Array) -> bool:
        """Whether the chunks are what ``array``'s compressor writes."""
        compressor = array.metadata.compressor
        config = None if compressor is None else compressor.get_config()
        return _normalized(config) == _normalized(self.codec)


def encode_row(compressor: Any, row: np.ndarray) -> bytes:
    """The bytes of a one-row chunk holding ``row``, as zarr format 2 stores it with ``compressor``."""
    chunk = np.ascontiguousarray(row)[None]
    if compressor is None:
        return chunk.tobytes()
    return ensure_bytes(compressor.encode(chunk))


def _normalized(config: dict[str, Any] | None) -> str:
    return json.dumps(config, sort_keys=True, default=str)


def default_threads() -> int:
    """Encoder threads: the cores this process may use, at most 4 (encoding is ~0.4 ms per frame)."""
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
        self, array: zarr.Array, start: int, rows: np.ndarray, chunks: tuple[bytes, ...] | None = None
    ) -> None:
        """Store ``rows`` as rows ``start:start + len(rows)`` of ``array`` (already sized to hold them).

        ``chunks``: the rows' chunks already encoded with the array's compressor (see
        :class:`EncodedRows`); they are stored as they are.
        """
        if not supports(array):
            raise ValueError(f"{array.path!r} is not a format-2 array with one-row chunks and no filters")
        if rows.shape[1:] != tuple(array.shape[1:]):
            raise ValueError(f"rows of shape {rows.shape[1:]} do not fit rows {tuple(array.shape[1:])}")
        if start < 0 or start + len(rows) > array.shape[0]:
            raise ValueError(f"rows {start}:{start + len(rows)} lie outside the {array.shape[0]} rows")
        if chunks is not None and len(chunks) != len(rows):
            raise ValueError(f"{len(chunks)} encoded chunks for {len(rows)} rows")
        rows = np.ascontiguousarray(rows, dtype=array.dtype)
        compressor = array.metadata.compressor
        if self._pool is None:
            self._pool = ThreadPoolExecutor(self.threads, thread_name_prefix="felt-chunk-encode")
        tail = (0,) * (array.ndim - 1)
        prefix = f"{array.path}/" if array.path else ""
        keys = [prefix + array.metadata.encode_chunk_key((start + i, *tail)) for i in range(len(rows))]
        store = array.store_path.store
        if isinstance(store, zarr.storage.LocalStore) and not store.read_only:
            root = Path(store.root)
            for folder in {(root / key).parent for key in keys}:
                folder.mkdir(parents=True, exist_ok=True)
            if chunks is not None:
                list(self._pool.map(lambda key, data: _write_file(root / key, data), keys, chunks))
                return
            list(
                self._pool.map(
                    lambda key, row: _write_file(root / key, encode_row(compressor, row)), keys, rows
                )
            )
            return
        encoded = (
            list(chunks)
            if chunks is not None
            else list(self._pool.map(lambda row: encode_row(compressor, row), rows))
        )
        buffer = default_buffer_prototype().buffer

        async def put_all() -> None:
            await asyncio.gather(
                *(store.set(k, buffer.from_bytes(b)) for k, b in zip(keys, encoded, strict=True))
            )

        sync(put_all())

    def close(self) -> None:
        if self._pool is not None:
            self._pool.shutdown(wait=True)
            self._pool = None


_TEMPORARY_COUNTER = itertools.count()


def _write_file(path: Path, data: bytes) -> None:
    """Write ``data`` under ``path`` atomically, as zarr's ``LocalStore`` does (same temporary name
    pattern, so :func:`feltcli.replay_buffer` removes leftovers of a killed write)."""
    unique = f"{os.getpid():08x}{threading.get_ident() & 0xFFFFFFFFFFFF:012x}{next(_TEMPORARY_COUNTER):012x}"
    temporary = path.with_name(f"{path.name}.{unique[-32:]}.partial")
    try:
        with open(temporary, "wb") as f:
            f.write(data)
        os.replace(temporary, path)
    except BaseException:
        temporary.unlink(missing_ok=True)
        raise
