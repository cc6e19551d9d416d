"""Rows of one zarr array as felt keeps them: its row count set by metadata alone, chunk files past a
row deleted, and chunks read as stored.

felt's arrays are chunked along rows only, so the chunks of a row range are known without listing
the array (zarr's own ``resize`` lists every chunk, and rewrites ``.zattrs`` too).
"""

from __future__ import annotations

import asyncio
import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np
import zarr
from zarr.core.buffer import default_buffer_prototype
from zarr.core.common import ZARRAY_JSON
from zarr.core.sync import sync as zarr_sync

from feltcli.store.chunk_writer import EncodedRows, encode_row, row_chunk_keys, writes_whole_chunks


def _chunk_keys(arr: zarr.Array, first_chunk: int, stop_chunk: int) -> list[str]:
    tail = (0,) * (arr.ndim - 1)
    encode = arr._async_array.metadata.encode_chunk_key
    return [encode((i, *tail)) for i in range(first_chunk, stop_chunk)]


def delete_rows_past(arr: zarr.Array, rows: int, high_water: int) -> None:
    """Delete the chunk files that hold only rows in ``[rows, high_water)`` (never a row below ``rows``).

    Our arrays are chunked along rows only, so the chunks are known from the row range: zarr's
    own ``resize`` lists every chunk of the array instead (time and memory that grow with the array,
    not with the rows dropped: a million-frame array of one-frame chunks is a million files).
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


def set_rows(arrays: zarr.Array | Sequence[zarr.Array], rows: int) -> None:
    """Set the arrays' row count: metadata only, no chunk listed, read or deleted.

    For format 2 only each ``.zarray`` is written (all at once): zarr's own ``resize`` also rewrites
    ``.zattrs`` from the array object's copy of the attributes, which costs a second file per key
    in a commit's window and would put back attributes another writer has changed since.
    """
    arrays = [arrays] if isinstance(arrays, zarr.Array) else list(arrays)
    prototype = default_buffer_prototype()

    async def set_one(arr: zarr.Array) -> None:
        async_array = arr._async_array
        shape = (rows, *arr.shape[1:])
        if async_array.metadata.zarr_format != 2:
            await async_array.resize(shape, delete_outside_chunks=False)
            return
        metadata = async_array.metadata.update_shape(shape)
        await (async_array.store_path / ZARRAY_JSON).set(metadata.to_buffer_dict(prototype)[ZARRAY_JSON])
        object.__setattr__(async_array, "metadata", metadata)

    async def set_all() -> None:
        await asyncio.gather(*(set_one(arr) for arr in arrays))

    zarr_sync(set_all())


def _read_file(path: Path) -> bytes | None:
    try:
        return path.read_bytes()
    except FileNotFoundError:
        return None


def read_chunk(arr: zarr.Array, index: int) -> np.ndarray:
    """Chunk ``index`` of ``arr``, every row of it (rows past the shape included), decoded.

    For a format-2 folder store the chunk file is read and decoded here: zarr's per-read
    pipeline costs several ms for one ~1 MiB chunk on this 2-core machine (``felt merge``
    reads each low-dim chunk of every input once).
    """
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


def stored_rows(arr: zarr.Array, start: int, stop: int) -> EncodedRows:
    """Rows ``start:stop`` of a one-row-per-chunk format-2 array as their stored chunks, not decoded.

    A folder store's rows are named by file (copied file to file by a writer, a missing file is the
    fill value); a zip's are read, and a chunk that was never written (the fill value) is encoded.
    """
    compressor = arr.metadata.compressor
    names = row_chunk_keys(arr, start, stop)
    store = arr.store_path.store
    row_shape = tuple(int(n) for n in arr.shape[1:])
    if isinstance(store, zarr.storage.LocalStore):
        base = f"{store.root}{os.sep}"
        files = tuple(base + name for name in names)
        return EncodedRows.in_files(files, compressor, row_shape, arr.dtype)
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


__all__ = ["delete_rows_past", "read_chunk", "set_rows", "stored_rows"]
