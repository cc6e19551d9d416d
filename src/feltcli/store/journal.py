"""The journal of an episode append, and what opening a store does with a write left unfinished.

While an episode is being appended, ``feltcli_journal.json`` at the store's root records the rows
it may have written past the arrays' shapes and, during a commit, the rows it commits. Opening the
store for appending finishes or undoes what the journal describes: a commit whose
``episode_ends`` entry is on disk is kept; otherwise the shapes go back and the episode's chunk
files are deleted. Without a journal, arrays longer than ``episode_ends`` are an error, except in
a store of feltcli 0.1.0, which wrote rows before their commit and knew no journal.
"""

from __future__ import annotations

import json
from collections.abc import Iterable, Mapping
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Literal

import numpy as np
import zarr

from feltcli.base.atomic_file import write_json_atomically
from feltcli.base.errors import StoreError
from feltcli.store.array_rows import delete_rows_past, set_rows
from feltcli.store.layout import JOURNAL_FILE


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


def read_journal(folder: Path | None, store: Path) -> Journal | None:
    """The journal of the folder store in ``folder`` (None: none, or a zip read in place)."""
    if folder is None:
        return None
    path = folder / JOURNAL_FILE
    if not path.is_file():
        return None
    try:
        return Journal(**json.loads(path.read_text()))
    except (OSError, ValueError, TypeError) as exc:
        raise StoreError(
            f"unreadable {JOURNAL_FILE} ({type(exc).__name__}: {exc})",
            path=store,
            hint="the store was being written when this file was damaged; sync it again",
        ) from exc


def write_journal(folder: Path | None, journal: Journal | None) -> None:
    """Record ``journal`` (atomically), or remove the journal when ``None``."""
    if folder is None:
        return
    path = folder / JOURNAL_FILE
    if journal is None:
        path.unlink(missing_ok=True)
    else:
        write_json_atomically(path, asdict(journal))


def committed_episode_ends(
    ends_array: zarr.Array, *, legacy: bool, writable: bool, store: Path
) -> np.ndarray:
    """``meta/episode_ends`` as committed, checked strictly increasing.

    feltcli 0.1.0 grew episode_ends before writing its entry: a crash in between reads as the fill
    value 0. Only that, and only in a store of that version, is an uncommitted episode (dropped, and
    cut from the array when the store is ``writable``).
    """
    if ends_array.ndim != 1 or not np.issubdtype(ends_array.dtype, np.integer):
        raise StoreError(
            f"meta/episode_ends is {ends_array.dtype} of shape {ends_array.shape}, not a 1-D integer array",
            path=store,
        )
    ends = np.asarray(ends_array[:], dtype=np.int64)
    if legacy and len(ends) and ends[-1] == 0 and (len(ends) == 1 or ends[-2] > 0):
        ends = ends[:-1]
        if writable:
            set_rows(ends_array, len(ends))
    bad = np.flatnonzero(np.diff(ends) <= 0)
    if len(bad) or (len(ends) and ends[0] <= 0):
        at = int(bad[0]) + 1 if len(bad) else 0
        raise StoreError(
            f"meta/episode_ends is not strictly increasing (entry {at} is {int(ends[at])}"
            + (f" after {int(ends[at - 1])})" if at else ")"),
            path=store,
            hint="the store is damaged; felt never repairs episode boundaries it did not write",
        )
    return ends.copy()


def check_lengths(
    lengths: Iterable[tuple[str, int]], n_steps: int, journal: Journal | None, *, legacy: bool, store: Path
) -> None:
    """Every ``data/`` key has ``n_steps`` rows, save one being committed right now (or 0.1.0's rows)."""
    in_flight = None if journal is None else max(journal.rows_to or 0, journal.rows_high_water)
    for key, length in lengths:
        if length == n_steps:
            continue
        if length < n_steps:
            raise StoreError(
                f"data/{key} has {length} rows but meta/episode_ends says {n_steps} steps",
                path=store,
                hint="the store is inconsistent; it was not written by a complete run",
            )
        if in_flight is not None and length <= in_flight:
            continue  # an episode being committed right now (a reader looking mid-commit)
        if legacy:
            continue  # feltcli 0.1.0's uncommitted rows; cut when opened for appending
        raise StoreError(
            f"data/{key} has {length} rows but meta/episode_ends says {n_steps} steps",
            path=store,
            hint="rows past the last episode end were not left by an interrupted felt write; "
            "the store is inconsistent",
        )


def finish_or_undo(
    journal: Journal, n_steps: int, episode_arrays: Mapping[str, zarr.Array], folder: Path, store: Path
) -> None:
    """Keep the journal's episode if its commit reached ``episode_ends``; otherwise set the shapes
    back and delete its chunk files. The journal goes last."""
    committed = journal.op == "commit" and n_steps == journal.rows_to
    if not committed:
        if n_steps != journal.rows_from:
            raise StoreError(
                f"{JOURNAL_FILE} describes an episode from row {journal.rows_from}, but "
                f"meta/episode_ends ends at row {n_steps}",
                path=store,
                hint="the store was changed by something other than felt; it cannot be repaired",
            )
        for arr in episode_arrays.values():
            if arr.shape[0] > n_steps:
                set_rows(arr, n_steps)
            delete_rows_past(arr, n_steps, journal.rows_high_water)
    write_journal(folder, None)


def cut_legacy_rows(episode_arrays: Mapping[str, zarr.Array], n_steps: int) -> None:
    """feltcli 0.1.0 left an interrupted episode's rows inside the shapes: delete them, then cut."""
    for arr in episode_arrays.values():
        if arr.shape[0] > n_steps:
            delete_rows_past(arr, n_steps, arr.shape[0])
            set_rows(arr, n_steps)


__all__ = [
    "Journal",
    "check_lengths",
    "committed_episode_ends",
    "cut_legacy_rows",
    "finish_or_undo",
    "read_journal",
    "write_journal",
]
