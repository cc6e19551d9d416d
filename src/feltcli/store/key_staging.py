"""Keys added to an existing store (``felt augment``, ``felt baseline``): built in
``feltcli_staging/<key>`` and moved into ``data/`` when complete.

A key being added carries :data:`~feltcli.store.layout.KEY_STATE_ATTR`, ``{"complete": false,
"rows_done": N}``, committed after every block; :meth:`KeyWriter.finish` marks it complete and
moves it into ``data/`` in one rename (a key it replaces stays readable until then). Keys written
with the episodes carry no such attribute: that is how an added key is told from recorded data.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, NoReturn, Protocol

import numpy as np
import zarr

from feltcli.base.errors import StoreError
from feltcli.store.layout import KEY_STATE_ATTR, STAGING_GROUP, staged_key_folder

REPLACED_PREFIX = ".replaced-"
"""A published key being replaced is moved to ``feltcli_staging/.replaced-<key>`` for one rename."""


@dataclass(frozen=True)
class KeyState:
    """Completion state of a key added with :meth:`ReplayBuffer.add_key`."""

    complete: bool
    rows_done: int


def is_added(attrs: Mapping[str, Any]) -> bool:
    """Whether a key with these attributes was added after the episodes (not recorded with them)."""
    return KEY_STATE_ATTR in attrs


def is_complete(attrs: Mapping[str, Any]) -> bool:
    """Whether a key with these attributes is completely written (a recorded key always is)."""
    return bool(attrs.get(KEY_STATE_ATTR, {}).get("complete", True))


def recorded_state(attrs: Mapping[str, Any]) -> dict[str, Any] | None:
    """The completion state as the attributes hold it (None for a recorded key, or one not a dict)."""
    state = attrs.get(KEY_STATE_ATTR)
    return state if isinstance(state, dict) else None


def without_state(attrs: Mapping[str, Any]) -> dict[str, Any]:
    """A key's own attributes: all but felt's completion state."""
    return {k: v for k, v in attrs.items() if k != KEY_STATE_ATTR}


def key_state(attrs: Mapping[str, Any], n_steps: int) -> KeyState:
    state = attrs.get(KEY_STATE_ATTR)
    if state is None:
        return KeyState(complete=True, rows_done=n_steps)
    return KeyState(complete=bool(state["complete"]), rows_done=int(state["rows_done"]))


def refuse_recorded_key(key: str, *, overwrite: bool, store: Path) -> NoReturn:
    """Keys written with the episodes are never replaced by an added key."""
    if not overwrite:
        raise StoreError(f"key {key!r} already exists (recorded with the episodes)", path=store)
    raise StoreError(
        f"key {key!r} was written with the episodes; refusing to replace recorded data",
        path=store,
        hint="write the new data under another key",
    )


def check_resumable(
    staged: zarr.Array,
    key: str,
    row_shape: tuple[int, ...],
    dtype: np.dtype,
    chunk_rows: int | None,
    n_steps: int,
    store: Path,
) -> None:
    """A partly written key is continued only with the shape, dtype and chunking it was started with."""
    if (
        tuple(staged.shape[1:]) != row_shape
        or np.dtype(staged.dtype) != dtype
        or (chunk_rows is not None and staged.chunks[0] != chunk_rows)
        or staged.shape[0] != n_steps
    ):
        raise StoreError(
            f"cannot resume key {key!r}: it was started with shape {staged.shape[1:]}, "
            f"dtype {staged.dtype}, {staged.chunks[0]} rows per chunk",
            path=store,
            hint="pass --overwrite to start it again",
        )


def publish_staged_key(folder: Path, key: str) -> None:
    """Move the complete staged key into ``data/``; a key it replaces is moved out first."""
    staged = staged_key_folder(folder, key)
    published = folder / "data" / key
    if published.exists():
        replaced = staged.with_name(f"{REPLACED_PREFIX}{key}")
        os.rename(published, replaced)
        os.rename(staged, published)
        shutil.rmtree(replaced)
    else:
        os.rename(staged, published)
    # the staging group goes with its last key: an augmented store holds only what it added
    staging = folder / STAGING_GROUP
    if not any(p.is_dir() for p in staging.iterdir()):  # only the group's own metadata files
        shutil.rmtree(staging)


def remove_replaced_leftovers(folder: Path) -> None:
    """Drop what a replacement interrupted between its renames left in the staging group."""
    staging = folder / STAGING_GROUP
    if staging.is_dir():
        for leftover in staging.glob(f"{REPLACED_PREFIX}*"):
            shutil.rmtree(leftover, ignore_errors=True)


class KeyOwner(Protocol):
    """What a :class:`KeyWriter` needs of the replay buffer it writes into."""

    path: Path

    @property
    def folder(self) -> Path | None: ...

    def _publish_key(self, key: str) -> None: ...


class KeyWriter:
    """Writes a key added with :meth:`ReplayBuffer.add_key`, in order, chunk-aligned blocks."""

    def __init__(self, buffer: KeyOwner, key: str, array: zarr.Array, rows_done: int):
        self._buffer = buffer
        self.key = key
        self._array = array
        self.rows_done = rows_done
        self.chunk_rows = int(array.chunks[0])
        self.n_rows = int(array.shape[0])

    @property
    def folder(self) -> Path:
        """The folder the key is built in (``feltcli_staging/<key>``)."""
        assert self._buffer.folder is not None
        return staged_key_folder(self._buffer.folder, self.key)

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

    def discard(self) -> None:
        """Remove the partly written key (a writer with no ``--resume``: what it wrote is no use)."""
        shutil.rmtree(self.folder, ignore_errors=True)

    def finish(self) -> None:
        """Mark the key complete and move it into ``data/``; every row must have been written."""
        if self.rows_done != self.n_rows:
            raise StoreError(
                f"{self.key}: finish() after {self.rows_done} of {self.n_rows} rows", path=self._buffer.path
            )
        self._array.attrs[KEY_STATE_ATTR] = {"complete": True, "rows_done": self.rows_done}
        self._buffer._publish_key(self.key)


__all__ = [
    "REPLACED_PREFIX",
    "KeyOwner",
    "KeyState",
    "KeyWriter",
    "check_resumable",
    "is_added",
    "is_complete",
    "key_state",
    "publish_staged_key",
    "recorded_state",
    "refuse_recorded_key",
    "remove_replaced_leftovers",
    "without_state",
]
