"""Committing appended episodes: the arrays an episode is written to, the commit that makes its rows
visible, and the abort that drops them.

An :class:`~feltcli.store.episode_writer.EpisodeWriter` writes an episode's rows as chunk files
*past* the arrays' current shapes, where no reader looks. Its commit then grows each array's shape
(one metadata write per key), and last writes the new ``episode_ends`` entry into its chunk (past
the shape) and grows ``episode_ends`` (one metadata write: the moment the episode appears). The
window in which the shapes and ``episode_ends`` disagree is those K + 1 metadata writes (K keys),
and the journal covers it (:mod:`feltcli.store.journal`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np
import zarr

from feltcli.base.errors import StoreError
from feltcli.store.array_rows import delete_rows_past, set_rows
from feltcli.store.chunk_writer import EncodedRows, write_chunk, writes_whole_chunks
from feltcli.store.compressors import LOW_DIM_CODEC, make_compressor
from feltcli.store.journal import Journal, write_journal
from feltcli.store.key_arrays import KeyArrays
from feltcli.store.layout import EPISODE_ENDS, default_chunk_rows, is_image_array


def episode_arrays(
    keys: KeyArrays,
    arrays: Mapping[str, np.ndarray | EncodedRows],
    *,
    n_episodes: int,
    n_steps: int,
    image_codec: str,
) -> dict[str, zarr.Array]:
    """The arrays an episode of these keys is written to (created in a store without episodes).

    Refused: a store with keys added after its episodes (a new episode would leave them short),
    other keys than the store's episodes have, and arrays whose layout felt does not write.
    """
    episode_keys = sorted(arrays)
    existing = keys.episode_key_arrays()
    added = sorted(set(keys.array_keys()) - set(existing)) + keys.staged_keys()
    if added and n_episodes:
        raise StoreError(
            f"has keys added after its episodes ({', '.join(added)}); a new episode would "
            "leave them shorter than the others",
            path=keys.path,
            hint="append episodes to a store before adding keys, or write a new store",
        )
    if n_episodes and sorted(existing) != episode_keys:
        raise StoreError(
            f"episode keys {episode_keys} differ from the store's {sorted(existing)}", path=keys.path
        )
    opened: dict[str, zarr.Array] = {}
    for key, value in arrays.items():
        if key in existing:
            arr = existing[key]
        else:
            arr = create_episode_array(keys.data(), key, value.shape[1:], value.dtype, n_steps, image_codec)
        if not writes_whole_chunks(arr):
            raise StoreError(
                f"cannot append to data/{key}: its layout (zarr format, filters or chunking) is "
                "not one felt writes",
                path=keys.path,
                hint="write a new store",
            )
        opened[key] = arr
    return opened


def create_episode_array(
    data: zarr.Group, key: str, row_shape: tuple[int, ...], dtype: np.dtype, n_steps: int, image_codec: str
) -> zarr.Array:
    """A new episode key's array: ``image_codec`` for image rows, the low-dim codec for the rest."""
    compressor = make_compressor(image_codec if is_image_array(row_shape, dtype) else LOW_DIM_CODEC)
    return data.create_array(
        key,
        shape=(n_steps, *row_shape),
        chunks=(default_chunk_rows(row_shape, dtype), *row_shape),
        dtype=dtype,
        compressors=compressor,
        fill_value=0,
    )


def commit_episodes(
    root: zarr.Group,
    folder: Path | None,
    episode_ends: np.ndarray,
    episode_names: Sequence[str],
    *,
    start: int,
    ends: Sequence[int],
    names: Sequence[str | None],
    arrays: Mapping[str, zarr.Array],
    attrs: Mapping[str, Any] | None,
) -> np.ndarray:
    """Make rows ``start:ends[-1]`` (already on disk past the shapes) the next episodes; returns the
    new ``episode_ends``. The journal's commit entry stays for the caller to clear.

    Order: the root attributes (the episodes' names, the caller's statistics: invisible while
    ``episode_ends`` is short), the journal's commit entry, each key's shape, then
    ``episode_ends``: its new entries are written into their chunks past the shape first, so
    growing the shape is the single write that makes the episodes visible, all at once.
    """
    n, end = len(episode_ends), int(ends[-1])
    given = [name if name is not None else f"episode_{n + i}" for i, name in enumerate(names)]
    root.update_attributes({"episode_names": [*episode_names, *given], **(attrs or {})})
    write_journal(folder, Journal("commit", start, end, rows_to=end, episode=given[-1]))
    set_rows(list(arrays.values()), end)
    ends_arr = root[EPISODE_ENDS]
    chunk = int(ends_arr.chunks[0])
    new_ends = np.append(episode_ends, np.asarray(ends, dtype=np.int64))
    for c in range(n // chunk, (len(new_ends) - 1) // chunk + 1):
        write_chunk(ends_arr, c, new_ends[c * chunk : (c + 1) * chunk])
    set_rows(ends_arr, len(new_ends))
    return new_ends


def drop_episode_rows(
    folder: Path | None, start: int, high_water: int, arrays: Mapping[str, zarr.Array], *, in_commit: bool
) -> None:
    """Delete an uncommitted episode's chunk files (past the shapes: no reader saw them); after a
    commit that failed before ``episode_ends`` grew, also set the shapes back."""
    if in_commit:
        for arr in arrays.values():
            if arr.shape[0] > start:
                set_rows(arr, start)
    for arr in arrays.values():
        delete_rows_past(arr, start, high_water)
    write_journal(folder, None)


__all__ = ["commit_episodes", "create_episode_array", "drop_episode_rows", "episode_arrays"]
