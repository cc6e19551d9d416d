"""A run that writes one added key in row ranges on several processes: rank 0's plan, every rank's
writers, the progress of all ranks, and rank 0's wait and completion of the key.

The ranges, their markers and their writers are :mod:`feltcli.store.key_ranges`; this module
sequences them. Rank 0 creates the key (:meth:`ReplayBuffer.add_key`) and calls
:func:`plan_ranges`, which rewrites the markers for this run and cuts the missing rows into one
share per rank; every rank writes its share through :func:`share_writers`; rank 0 follows all
ranks through the markers (:class:`RangeProgress`), waits for them (:func:`wait_for_ranges`) and
marks the key complete (:func:`finish_ranges`). Nothing here knows what computes the rows.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import zarr

from feltcli.base.errors import StoreError
from feltcli.store.key_ranges import (
    RangeMarker,
    RangeWriter,
    RowRange,
    done_intervals,
    marker_path,
    missing_intervals,
    plan_shares,
    ranges_folder,
    read_marker,
    read_markers,
    remove_markers,
    share_step,
    write_marker,
)
from feltcli.store.key_staging import KeyWriter

RowsCallback = Callable[[int, int], None]
"""Called with (rows written by every rank so far, rows of the key)."""


@dataclass(frozen=True)
class RangePlan:
    """Rank 0's plan, sent to every rank: where to write, and each rank's row ranges."""

    output_store: str
    key: str
    batch_size: int  # rows computed together: share boundaries are multiples of it where affordable
    n_rows: int
    shares: list[list[RowRange]]  # shares[rank]
    rows_before: int  # rows already written when this run started
    already_complete: bool

    @property
    def folder(self) -> Path:
        """Where the ranges' markers are."""
        return ranges_folder(Path(self.output_store), self.key)


def plan_ranges(store: Path, writer: KeyWriter, batch_size: int, world_size: int) -> RangePlan:
    """Rank 0, before any rank writes: the rows of ``writer``'s key still missing, one share per rank.

    The markers are rewritten first (what is done, merged, then each new range with nothing done),
    then the old ones removed, so a crash at any point leaves markers that still tell the truth.
    """
    folder = ranges_folder(store, writer.key)
    old = read_markers(folder)
    done = done_intervals(old, writer.rows_done)
    missing = missing_intervals(done, writer.n_rows)
    step = share_step(writer.chunk_rows, batch_size, sum(len(r) for r in missing), world_size)
    shares = plan_shares(missing, world_size, step)
    folder.mkdir(exist_ok=True)
    new = [RangeMarker(r.lo, r.hi, r.hi) for r in done]
    new += [RangeMarker(r.lo, r.hi, r.lo, rank=rank) for rank, share in enumerate(shares) for r in share]
    for marker in new:
        write_marker(folder, marker)
    keep = {marker_path(folder, m.range).name for m in new}
    for marker in old:
        path = marker_path(folder, marker.range)
        if path.name not in keep:
            path.unlink(missing_ok=True)
    rows_before = sum(len(r) for r in done)
    return RangePlan(
        str(store), writer.key, batch_size, writer.n_rows, shares, rows_before, already_complete=False
    )


def share_writers(array: zarr.Array, plan: RangePlan, rank: int) -> Iterator[RangeWriter]:
    """A writer for each range of ``rank``'s share in turn, continuing where its marker says."""
    folder = plan.folder
    for row_range in plan.shares[rank]:
        marker = read_marker(marker_path(folder, row_range))
        yield RangeWriter(array, folder, row_range, done_to=marker.done_to, rank=rank)


class RangeProgress:
    """Rank 0's view of the whole run: its own writer live, the other ranks' markers about once a second."""

    def __init__(self, plan: RangePlan, on_rows: RowsCallback | None):
        self._plan, self._on_rows = plan, on_rows
        self._folder = plan.folder
        self._ranges = [r for share in plan.shares for r in share]
        self._done = {r: 0 for r in self._ranges}
        self._polled = 0.0

    def poll(self) -> list[RangeMarker]:
        markers = [read_marker(marker_path(self._folder, r)) for r in self._ranges]
        for marker in markers:
            self._done[marker.range] = marker.done_to - marker.lo
        self._polled = time.monotonic()
        return markers

    def rows_done(self) -> int:
        return self._plan.rows_before + sum(self._done.values())

    def update(self, writer: RangeWriter | None = None) -> None:
        if writer is not None:
            self._done[writer.range] = writer.rows_done - writer.range.lo
        if time.monotonic() - self._polled > 1.0:
            self.poll()
        if self._on_rows:
            self._on_rows(self.rows_done(), self._plan.n_rows)


def wait_for_ranges(plan: RangePlan, progress: RangeProgress, timeout_s: float) -> list[RangeMarker]:
    """Rank 0 waits (reading the markers) until every rank has written its ranges.

    No collective is needed: torchrun stops rank 0 if another rank dies, and a rank that stops
    writing without dying is an error after ``timeout_s`` (the collective timeout) without a new row.
    """
    last_rows, last_change = -1, time.monotonic()
    while True:
        markers = progress.poll()
        progress.update()
        if all(m.complete for m in markers):
            return markers
        rows = progress.rows_done()
        if rows != last_rows:
            last_rows, last_change = rows, time.monotonic()
        elif time.monotonic() - last_change > timeout_s:
            late = sorted({m.rank for m in markers if not m.complete})
            raise StoreError(
                f"rank(s) {', '.join(map(str, late))} wrote nothing for {timeout_s:.0f} s "
                f"({rows:,}/{plan.n_rows:,} rows written)",
                path=plan.folder,
                hint="check those ranks; --resume later finishes only the missing rows",
            )
        time.sleep(0.2)


def finish_ranges(writer: KeyWriter, plan: RangePlan) -> None:
    """Once the markers cover every row: record the key's rows as done and drop the markers.

    The key's own counter says so before the markers go (a crash in between leaves a key that a
    resumed run finishes without computing a row), and the markers go before the key moves into
    ``data/`` (they are no part of the published key): the caller finishes the key after this.
    """
    folder = plan.folder
    missing = missing_intervals(done_intervals(read_markers(folder), writer.rows_done), writer.n_rows)
    if missing:
        raise StoreError(
            f"rows {', '.join(r.name for r in missing[:5])} of {writer.key!r} are not written",
            path=folder,
            hint="re-run with --resume",
        )
    writer.record_rows_done(writer.n_rows)
    remove_markers(folder)


@dataclass(frozen=True)
class RankTotal:
    """What one rank wrote in this run, summed over its ranges' markers."""

    rank: int
    rows_written: int
    seconds: float


def rank_totals(markers: list[RangeMarker]) -> list[RankTotal]:
    """Rows and time per rank (ascending rank) from the markers of a finished run."""
    per_rank: dict[int, dict[str, float]] = {}
    for marker in markers:
        entry = per_rank.setdefault(marker.rank, {"rows": 0, "seconds": 0.0})
        entry["rows"] += marker.rows_written
        entry["seconds"] += marker.seconds
    return [RankTotal(rank, int(v["rows"]), v["seconds"]) for rank, v in sorted(per_rank.items())]


__all__ = [
    "RangePlan",
    "RangeProgress",
    "RankTotal",
    "RowsCallback",
    "finish_ranges",
    "plan_ranges",
    "rank_totals",
    "share_writers",
    "wait_for_ranges",
]
