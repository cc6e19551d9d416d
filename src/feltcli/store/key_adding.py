"""Adding a key to a store open for appending: its staged array started, resumed or started again
(:meth:`~feltcli.store.replay_buffer.ReplayBuffer.add_key`), and, when the store is opened,
what a crash left of added keys put right.

A key added to an existing store is built in ``feltcli_staging/<key>`` with a ``complete: false``
marker and moved into ``data/`` (one rename) once every row is written; a key it replaces stays in
place until then (:mod:`feltcli.store.key_staging`).
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
import zarr

from feltcli.base.errors import StoreError
from feltcli.store import key_staging
from feltcli.store.compressors import LOW_DIM_CODEC, make_compressor
from feltcli.store.key_arrays import KeyArrays
from feltcli.store.key_staging import publish_staged_key, remove_replaced_leftovers
from feltcli.store.layout import (
    KEY_STATE_ATTR,
    STAGING_GROUP,
    default_chunk_rows,
    is_image_array,
    staged_key_folder,
)


def stage_key(
    keys: KeyArrays,
    folder: Path,
    key: str,
    *,
    row_shape: tuple[int, ...],
    dtype: np.dtype,
    chunk_rows: int | None,
    compressor: str | None,
    image_codec: str,
    attrs: Mapping[str, Any] | None,
    overwrite: bool,
    resume: bool,
    n_steps: int,
) -> tuple[zarr.Array, int]:
    """The staged array a new key's rows go to, and the rows it already holds (0 unless resumed).

    A key recorded with the episodes is never replaced; a complete added key only with
    ``overwrite``; a partly written one is resumed with ``resume`` (its shape, dtype and chunking
    must match) or started again with ``overwrite``.
    """
    data = keys.data()
    if key in data.array_keys() and not key_staging.is_added(data[key].attrs):
        key_staging.refuse_recorded_key(key, overwrite=overwrite, store=keys.path)
    staged = keys.staged_array(key)
    if staged is not None:
        state = keys.key_state(key, n_steps)
        if resume and not overwrite:
            key_staging.check_resumable(staged, key, row_shape, dtype, chunk_rows, n_steps, keys.path)
            return staged, state.rows_done
        if not overwrite:
            raise StoreError(
                f"key {key!r} is partly written ({state.rows_done} rows)",
                path=keys.path,
                hint="pass --overwrite to replace it or --resume to continue",
            )
        shutil.rmtree(staged_key_folder(folder, key))
    elif key in data.array_keys() and not overwrite:
        raise StoreError(f"key {key!r} already exists", path=keys.path, hint="pass --overwrite to replace it")
    if compressor is None:
        compressor = image_codec if is_image_array(row_shape, dtype) else LOW_DIM_CODEC
    arr = keys.ensure_staging().create_array(
        key,
        shape=(n_steps, *row_shape),
        chunks=(chunk_rows or default_chunk_rows(row_shape, dtype), *row_shape),
        dtype=dtype,
        compressors=make_compressor(compressor),
        fill_value=0,
    )
    arr.update_attributes({**(attrs or {}), KEY_STATE_ATTR: {"complete": False, "rows_done": 0}})
    return arr, 0


def recover_added_keys(keys: KeyArrays, folder: Path) -> None:
    """Move complete staged keys into ``data/`` (a kill between marking and moving) and partly
    written keys of feltcli 0.1.0 out of it; drop the leftovers of an interrupted replacement, and a
    staged key cut between its array and its ``complete: false`` marker (it holds no rows; read
    without the marker it would pass for a key recorded with the episodes)."""
    remove_replaced_leftovers(folder)
    for key in keys.staged_keys():
        attrs = keys.root[f"{STAGING_GROUP}/{key}"].attrs
        if KEY_STATE_ATTR not in attrs:
            shutil.rmtree(staged_key_folder(folder, key))
            continue
        if attrs[KEY_STATE_ATTR].get("complete"):
            publish_staged_key(folder, key)
    data = keys.data()
    for key in keys.array_keys():
        state = data[key].attrs.get(KEY_STATE_ATTR)
        if state is not None and not state.get("complete") and key not in keys.staged_keys():
            keys.ensure_staging()
            os.rename(folder / "data" / key, staged_key_folder(folder, key))


__all__ = ["recover_added_keys", "stage_key"]
