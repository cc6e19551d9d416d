"""Phases 4 and 5 of ``felt augment`` (:mod:`feltcli.augment.run`): stream blocks through the model,
write and mark. Reader threads → the model (this thread) → a writer thread, memory bounded by a few
blocks, for one writer's rows (the key's, or one row range of it).

Batches always start at multiples of the batch size from row 0, whatever row a resumed run or a
rank's range starts at, so every frame goes through the model in the same batch as in one
uninterrupted run (a resumed key equals an uninterrupted one bit for bit on the same device).
"""

from __future__ import annotations

import queue
import threading
import time
from collections.abc import Callable, Generator
from typing import Any

import numpy as np

from feltcli.augment.config import AugmentConfig, AugmentReport
from feltcli.augment.inputs import Inputs
from feltcli.augment.protocols import FrameSource
from feltcli.base.prefetch import Prefetch
from feltcli.model.inference import TactileGenerator
from feltcli.store.key_ranges import RangeWriter
from feltcli.store.replay_buffer import KeyWriter

MIN_READ_ROWS = 32
"""Frames per read call at least (whole batches): per-call overhead of a zarr read is ~ms, so tiny
batches are read several at a time; images are stored one frame per chunk, so any block is aligned."""


class BlockReader:
    """Decodes RGB blocks ahead of the model in worker threads; yields them in row order.

    At most ``depth`` blocks are in flight or waiting, so memory is bounded by a few blocks.
    """

    def __init__(self, source: FrameSource, ranges: list[tuple[int, int]], workers: int, depth: int):
        self._source, self._ranges = source, ranges
        self._workers, self._depth = workers, depth
        self.wait_seconds = 0.0

    def __iter__(self) -> Generator[tuple[int, np.ndarray], None, None]:
        blocks = Prefetch(
            lambda r: (r[0], self._source.read(*r)),
            self._ranges,
            workers=self._workers,
            depth=self._depth,
            name="felt-augment-read",
        )
        try:
            yield from blocks
        finally:
            self.wait_seconds += blocks.wait_seconds


class ChunkWriter:
    """Writes model outputs in row order, in whole chunks, on its own thread.

    Rows before the key's ``rows_done`` (recomputed when a resumed run starts mid-batch) are
    dropped; rows are held back until a whole chunk (or the key's last rows) is ready. ``writer``
    is the key's :class:`KeyWriter`, or the :class:`~feltcli.store.key_ranges.RangeWriter` of one row range
    of a multi-process run (rows past its end belong to another range and are dropped too).
    """

    _STOP = object()

    def __init__(self, writer: KeyWriter | RangeWriter, depth: int):
        self._writer = writer
        self._queue: queue.Queue[Any] = queue.Queue(maxsize=depth)
        self._error: BaseException | None = None
        self.wait_seconds = 0.0
        self._thread = threading.Thread(target=self._run, name="felt-augment-write", daemon=True)
        self._thread.start()

    @property
    def rows_committed(self) -> int:
        return self._writer.rows_done

    def submit(self, first_row: int, rows: np.ndarray) -> None:
        self._raise_if_failed()
        started = time.perf_counter()
        while True:
            try:
                self._queue.put((first_row, rows), timeout=0.1)
                break
            except queue.Full:
                self._raise_if_failed()
        self.wait_seconds += time.perf_counter() - started

    def close(self) -> None:
        """Write everything submitted (whole chunks; the tail only at the key's end) and stop."""
        self._queue.put(self._STOP)
        self._thread.join()
        self._raise_if_failed()

    def _raise_if_failed(self) -> None:
        if self._error is not None:
            raise self._error

    def _run(self) -> None:
        writer = self._writer
        parts: list[np.ndarray] = []
        held = 0
        try:
            while True:
                item = self._queue.get()
                if item is self._STOP:
                    return
                if self._error is not None:
                    continue
                first_row, rows = item
                start = writer.rows_done + held
                if first_row + len(rows) <= start or first_row >= writer.n_rows:
                    continue
                if first_row != start:
                    if first_row > start:
                        raise RuntimeError(f"augment writer got rows from {first_row}, expected {start}")
                    rows = rows[start - first_row :]
                rows = rows[: writer.n_rows - start]  # a batch past a range's end: those rows are another's
                parts.append(rows)
                held += len(rows)
                at_end = writer.rows_done + held == writer.n_rows
                ready = held if at_end else held - held % writer.chunk_rows
                if ready:
                    block = np.concatenate(parts) if len(parts) > 1 else parts[0]
                    writer.append(block[:ready])
                    rest = block[ready:]
                    parts, held = ([rest] if len(rest) else []), len(rest)
        except BaseException as exc:  # handed to the main thread
            self._error = exc
            while True:  # keep draining so a blocked submit() wakes up and sees the error
                if self._queue.get() is self._STOP:
                    return


def read_blocks(start_row: int, stop_row: int, batch_size: int, n_steps: int) -> list[tuple[int, int]]:
    """Read blocks of whole batches (≥ MIN_READ_ROWS rows) covering ``[start_row, stop_row)``.

    Batches always start at multiples of ``batch_size`` from row 0, whatever row a resumed run or a
    rank's range starts or stops at (the batch holding ``stop_row`` is read whole, up to ``n_steps``),
    so every frame goes through the model in the same batch as in one uninterrupted run.
    """
    first = (start_row // batch_size) * batch_size
    end = min(-(-stop_row // batch_size) * batch_size, n_steps)
    block = batch_size * max(1, -(-MIN_READ_ROWS // batch_size))
    return [(lo, min(lo + block, end)) for lo in range(first, end, block)]


Batches = Generator[tuple[int, np.ndarray], None, None]
"""The model's rows of one writer's range, batch by batch: ``(first row, rows)`` in row order."""

BatchCallback = Callable[[int, int], None]
"""Called after each batch with (its end row, rows committed by the writer so far)."""


def stream_blocks(
    inputs: Inputs, writer: KeyWriter | RangeWriter, batch_size: int, report: AugmentReport
) -> Batches:
    """4. Reader threads → the model (this thread), for rows ``writer.rows_done:writer.n_rows``.

    Yields the model's rows batch by batch, as the key's dtype; adds the model's time, the rows
    computed and the wait for frames to the report. Closing it cancels the reads not started.
    """
    return _batches(inputs.source, inputs.config, inputs.generator, writer, batch_size, inputs.dtype, report)


def _batches(
    source: FrameSource,
    config: AugmentConfig,
    generator: TactileGenerator,
    writer: KeyWriter | RangeWriter,
    batch_size: int,
    dtype: np.dtype,
    report: AugmentReport,
) -> Batches:
    ranges = read_blocks(writer.rows_done, writer.n_rows, batch_size, source.n_rows)
    reader = BlockReader(source, ranges, min(config.read_workers, source.max_readers), config.queue_blocks)
    kind, synced = config.output_kind, source.synced
    blocks = iter(reader)
    try:
        for block_lo, block in blocks:
            for offset in range(0, len(block), batch_size):
                t0 = time.perf_counter()
                rows = generator.infer(block[offset : offset + batch_size], (kind,), synced=synced)[kind]
                report.model_seconds += time.perf_counter() - t0
                report.rows_computed += len(rows)
                yield block_lo + offset, rows.astype(dtype, copy=False)
    finally:
        blocks.close()  # cancels the reads not started, waits for those running
        report.read_wait_seconds += reader.wait_seconds


def write_and_mark(
    batches: Batches,
    writer: KeyWriter | RangeWriter,
    queue_blocks: int,
    report: AugmentReport,
    on_batch: BatchCallback | None,
) -> float:
    """5. The batches into ``writer`` on a writer thread, whole chunks at a time; returns the wall time.

    Every chunk written is committed: the key's ``rows_done`` (:class:`KeyWriter`), or the range's
    marker (:class:`RangeWriter`, marked once more at the end with this run's rows and time, even
    when it wrote none). Finished rows are still written on Ctrl-C: whole chunks, or the key's last
    rows. Adds the wait for the writer to the report.
    """
    started = time.perf_counter()
    chunk_writer = ChunkWriter(writer, depth=2 * queue_blocks)
    try:
        for first_row, rows in batches:
            chunk_writer.submit(first_row, rows)
            if on_batch:
                on_batch(first_row + len(rows), chunk_writer.rows_committed)
    finally:
        batches.close()  # the reads first, then the rows already computed are written
        chunk_writer.close()
        report.write_wait_seconds += chunk_writer.wait_seconds
    seconds = time.perf_counter() - started
    if isinstance(writer, RangeWriter):
        writer.mark()
    return seconds


def run_pipeline(
    source: FrameSource,
    config: AugmentConfig,
    generator: TactileGenerator,
    writer: KeyWriter | RangeWriter,
    batch_size: int,
    dtype: np.dtype,
    report: AugmentReport,
    on_batch: BatchCallback | None,
) -> float:
    """:func:`stream_blocks` into :func:`write_and_mark` (kept for scripts of feltcli 0.2): the rows
    ``writer.rows_done:writer.n_rows`` through the model into ``writer``; returns the wall time."""
    batches = _batches(source, config, generator, writer, batch_size, dtype, report)
    return write_and_mark(batches, writer, config.queue_blocks, report, on_batch)


__all__ = [
    "MIN_READ_ROWS",
    "BatchCallback",
    "Batches",
    "BlockReader",
    "ChunkWriter",
    "read_blocks",
    "run_pipeline",
    "stream_blocks",
    "write_and_mark",
]
