"""One added key written by several processes: chunk-aligned row ranges, one writer each, with markers.

Zarr writes a chunk as a whole file: two processes writing rows of the same chunk each read,
modify and write it back, and one of them loses its rows without any error. So when ``felt
augment`` runs on N ranks, the rows still to write are cut into contiguous **ranges whose ends are
chunk boundaries** (or the key's last row); each range has exactly one writer, and no chunk is
shared between two ranges.

Every range has a **marker file** ``<lo>-<hi>.json`` recording ``done_to``: rows ``[lo, done_to)``
of the range are written. Its writer rewrites it atomically (temporary file, then rename) after
every chunk it writes, and nobody else touches it, so after any rank dies the markers say exactly
which chunks are on disk, whatever the number of ranks of the next run. The markers live in
``feltcli_staging/<key>/.feltcli_ranges/`` (next to the chunks of the key being built, so they
travel and are deleted with it; zarr ignores the folder) and are removed before the finished key
moves into ``data/``.

The key itself (full length, ``complete: false``) is created beforehand by rank 0 with
:meth:`ReplayBuffer.add_key`; the key's own ``rows_done`` counter is not advanced by range writers
(it is a single-writer counter); it stays a valid prefix of what is written, and rank 0 marks the
key complete once every range is done.

:func:`open_key_array` and :class:`RangeWriter` are the one place outside
:class:`~feltcli.store.replay_buffer.ReplayBuffer` that opens a key's array for writing: the other
ranks do not open the store (opening it for appending recovers unfinished writes, which only rank 0
may do). :mod:`feltcli.store.range_run` sequences a run: rank 0's plan, every rank's writers, the
wait and the completion.
"""

from __future__ import annotations

import json
import math
import time
from dataclasses import asdict, dataclass
from pathlib import Path

import numpy as np
import zarr

from feltcli.base.atomic_file import write_json_atomically
from feltcli.base.errors import StoreError
from feltcli.store.layout import staged_key_folder

RANGES_FOLDER = ".feltcli_ranges"
MAX_SHARE_STEP_FRACTION = 0.25
"""A share boundary is a multiple of lcm(chunk rows, batch size) (no batch computed by two ranks)
only when that step is at most this fraction of a rank's share; otherwise of the chunk rows alone."""


@dataclass(frozen=True)
class RowRange:
    """Rows ``lo`` (inclusive) to ``hi`` (exclusive) of a key."""

    lo: int
    hi: int

    def __len__(self) -> int:
        return self.hi - self.lo

    @property
    def name(self) -> str:
        return f"{self.lo}-{self.hi}"


@dataclass(frozen=True)
class RangeMarker:
    """What a range's marker file says: rows ``[lo, done_to)`` are written."""

    lo: int
    hi: int
    done_to: int
    rank: int = 0
    rows_written: int = 0  # rows of the range written by the run that wrote the marker
    seconds: float = 0.0  # that run's time on the range so far
    updated_unix: float = 0.0

    @property
    def range(self) -> RowRange:
        return RowRange(self.lo, self.hi)

    @property
    def complete(self) -> bool:
        return self.done_to >= self.hi


def ranges_folder(store: Path, key: str) -> Path:
    """The markers of a key being added: inside its staging folder, so they go with it."""
    return staged_key_folder(store, key) / RANGES_FOLDER


def open_key_array(store: Path, key: str) -> zarr.Array:
    """The zarr array of a key being added, writable (for :class:`RangeWriter`; see the module docstring)."""
    path = Path(store)
    folder = staged_key_folder(path, key).relative_to(path).as_posix()
    try:
        return zarr.open_array(zarr.storage.LocalStore(path), path=folder, mode="r+", zarr_format=2)
    except Exception as exc:  # zarr raises several types for a missing array
        raise StoreError(
            f"cannot open key {key!r} for writing ({type(exc).__name__}: {exc})", path=path
        ) from exc


# ---------------------------------------------------------------------- markers
def marker_path(folder: Path, row_range: RowRange) -> Path:
    return folder / f"{row_range.name}.json"


def write_marker(folder: Path, marker: RangeMarker) -> None:
    """Atomically replace the range's marker (a reader sees the old or the new one, never half)."""
    write_json_atomically(marker_path(folder, marker.range), asdict(marker))


def read_marker(path: Path) -> RangeMarker:
    try:
        values = json.loads(path.read_text())
        return RangeMarker(**values)
    except (OSError, ValueError, TypeError) as exc:
        raise StoreError(
            f"unreadable range marker ({type(exc).__name__}: {exc})",
            path=path,
            hint="pass --overwrite to write the key again from the start",
        ) from exc


def read_markers(folder: Path) -> list[RangeMarker]:
    """Every marker in ``folder`` (none if the folder does not exist); temporaries are ignored."""
    if not folder.is_dir():
        return []
    return [read_marker(p) for p in sorted(folder.glob("*.json")) if not p.name.startswith(".")]


def remove_markers(folder: Path) -> None:
    if folder.is_dir():
        for file in folder.iterdir():
            file.unlink(missing_ok=True)
        folder.rmdir()


# ---------------------------------------------------------------------- planning (pure)
def done_intervals(markers: list[RangeMarker], prefix_rows: int = 0) -> list[RowRange]:
    """The written rows as sorted, merged ranges: the key's committed prefix plus every marker's part."""
    parts = sorted(
        [(m.lo, min(m.done_to, m.hi)) for m in markers if m.done_to > m.lo]
        + ([(0, prefix_rows)] if prefix_rows > 0 else [])
    )
    merged: list[list[int]] = []
    for lo, hi in parts:
        if merged and lo <= merged[-1][1]:
            merged[-1][1] = max(merged[-1][1], hi)
        else:
            merged.append([lo, hi])
    return [RowRange(lo, hi) for lo, hi in merged]


def missing_intervals(done: list[RowRange], n_rows: int) -> list[RowRange]:
    """The complement of ``done`` (sorted, merged) in ``[0, n_rows)``."""
    missing, at = [], 0
    for part in done:
        if part.lo > at:
            missing.append(RowRange(at, min(part.lo, n_rows)))
        at = max(at, part.hi)
    if at < n_rows:
        missing.append(RowRange(at, n_rows))
    return [r for r in missing if len(r) > 0]


def share_step(chunk_rows: int, batch_size: int, n_rows: int, world_size: int) -> int:
    """Rows a share boundary is a multiple of: whole chunks always, whole batches too when affordable."""
    both = math.lcm(chunk_rows, batch_size)
    if both <= MAX_SHARE_STEP_FRACTION * n_rows / max(world_size, 1):
        return both
    return chunk_rows


def plan_shares(missing: list[RowRange], world_size: int, step: int) -> list[list[RowRange]]:
    """Split the missing rows into ``world_size`` shares of about equal frame count, in row order.

    Rank ``r`` gets the rows between the ``r``-th and ``r+1``-th cut, where the cuts are the rows
    at equal fractions of the missing total moved to the nearest multiple of ``step`` (a chunk
    boundary): one writer per chunk. A share may hold several ranges (a resumed run's gaps) or none
    (fewer chunks than ranks). Every range starts at a chunk boundary because every missing range
    does (written rows end on chunk boundaries) and every cut is one.
    """
    if world_size < 1 or step < 1:
        raise ValueError(f"world_size {world_size} and step {step} must be at least 1")
    total = sum(len(r) for r in missing)
    cuts: list[int] = []
    for k in range(1, world_size):
        target = k * total / world_size  # in missing rows; → a row of the key
        seen = 0
        for part in missing:
            if seen + len(part) >= target:
                row = part.lo + (target - seen)
                rounded = int(round(row / step)) * step
                cuts.append(min(max(rounded, part.lo), part.hi))
                break
            seen += len(part)
        else:
            cuts.append(missing[-1].hi if missing else 0)
    bounds = [-1, *sorted(cuts), math.inf]
    shares: list[list[RowRange]] = []
    for k in range(world_size):
        lo_bound, hi_bound = bounds[k], bounds[k + 1]
        share = []
        for part in missing:
            lo = max(part.lo, lo_bound) if lo_bound >= 0 else part.lo
            hi = min(part.hi, hi_bound)
            if hi > lo:
                share.append(RowRange(int(lo), int(hi)))
        shares.append(share)
    return shares


# ---------------------------------------------------------------------- writing a range
class RangeWriter:
    """Writes one range of an added key in row order, whole chunks at a time, and keeps its marker.

    Same interface as :class:`~feltcli.store.replay_buffer.KeyWriter` for the augment pipeline:
    ``rows_done`` is the next row to write (absolute), ``n_rows`` the end of the range.
    Only the chunks inside the range are written; the key's attributes are never touched.
    """

    def __init__(
        self,
        array: zarr.Array,
        folder: Path,
        row_range: RowRange,
        *,
        done_to: int | None = None,
        rank: int = 0,
    ):
        self._array = array
        self._folder = folder
        self.range = row_range
        self.chunk_rows = int(array.chunks[0])
        self.key_rows = int(array.shape[0])
        if row_range.lo % self.chunk_rows or (
            row_range.hi % self.chunk_rows and row_range.hi != self.key_rows
        ):
            raise StoreError(
                f"range {row_range.name} does not start and end on {self.chunk_rows}-row chunk boundaries",
                path=folder,
            )
        self.rows_done = row_range.lo if done_to is None else done_to
        self.n_rows = row_range.hi
        self.rank = rank
        self._first_row = self.rows_done
        self._started = time.perf_counter()

    def mark(self) -> None:
        """Write the marker now (also done after every block)."""
        write_marker(
            self._folder,
            RangeMarker(
                self.range.lo,
                self.range.hi,
                self.rows_done,
                rank=self.rank,
                rows_written=self.rows_done - self._first_row,
                seconds=time.perf_counter() - self._started,
                updated_unix=time.time(),
            ),
        )

    def append(self, block: np.ndarray) -> None:
        """Write ``block`` at ``rows_done``: whole chunks, or the range's last rows."""
        block = np.asarray(block)
        lo, n = self.rows_done, block.shape[0]
        if tuple(block.shape[1:]) != tuple(self._array.shape[1:]):
            raise StoreError(
                f"block rows of shape {block.shape[1:]} do not match {tuple(self._array.shape[1:])}",
                path=self._folder,
            )
        if lo + n > self.n_rows:
            raise StoreError(f"writing past the end of range {self.range.name} ({lo + n})", path=self._folder)
        if n % self.chunk_rows and lo + n != self.n_rows:
            raise StoreError(
                f"block of {n} rows is not a whole number of {self.chunk_rows}-row chunks", path=self._folder
            )
        self._array[lo : lo + n] = block.astype(self._array.dtype, copy=False)
        self.rows_done = lo + n
        self.mark()


__all__ = [
    "RANGES_FOLDER",
    "RangeMarker",
    "RangeWriter",
    "RowRange",
    "done_intervals",
    "marker_path",
    "missing_intervals",
    "open_key_array",
    "plan_shares",
    "ranges_folder",
    "read_marker",
    "read_markers",
    "remove_markers",
    "share_step",
    "write_marker",
]
