"""A sync run in one process (``workers=1``): one thread decodes, a writer thread writes the store,
and the next episode is read and aligned in a third thread while one is decoded."""

from __future__ import annotations

import queue
import threading
from collections import deque
from collections.abc import Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from typing import Any

from feltcli.base.stop_signals import StopRequest
from feltcli.frames.cleanup import single_threaded_opencv
from feltcli.raw.episode import RawEpisode
from feltcli.raw.session import SharedStreams
from feltcli.sync.episode import (
    EpisodeReport,
    PreparedEpisode,
    RunOptions,
    SyncSettings,
    prepare_or_reject,
    sync_episode,
)
from feltcli.sync.store_writer import StoreWriter, block_frames


class WriterThread:
    """The store's only writer in a one-process run, and the decoding thread's
    :class:`~feltcli.sync.episode.EpisodeSink`: takes each episode's plan, blocks and commit or
    rejection, in order.

    The decoding thread only hands over: it goes on decoding the next episode while this thread
    writes the last block of one and commits it (zarr metadata, written once per episode) or rolls it
    back. At most one block waits in the queue (and one is being written), so memory stays bounded
    by the block size; plans, commits and rejections never wait for a slot. An error here (the
    store failing) rolls back the episode in progress and is re-raised on the decoding thread at its
    next hand-over or at :meth:`close`.

    A ``stop`` asked for is met here, where episodes are written, not where they are decoded: the
    episode being written is finished and committed, and nothing after it is begun (every later
    hand-over is dropped and the decoding thread's next one raises :class:`WriterStopped`). The
    decoding thread may be a whole episode ahead of this one (a commit never waits for a slot), so a
    stop it checked for itself could let a signal that came while one episode was written cost the
    time of the next, or let the run end as if no signal had come.
    """

    def __init__(self, out: StoreWriter, stop: StopRequest | None = None):
        self._out = out
        self._stop = stop
        self._ops: queue.SimpleQueue[tuple[Any, ...] | None] = queue.SimpleQueue()
        self._block_slot = threading.Semaphore(1)
        self._writer: Any = None  # the EpisodeWriter of the episode in progress
        self._error: BaseException | None = None
        self.stopped = False
        """Whether a stop was met between two episodes, with hand-overs left (dropped)."""
        self._thread = threading.Thread(target=self._run, name="felt-sync-writer", daemon=True)
        self._thread.start()

    # -- the decoding thread
    def _put(self, op: tuple[Any, ...]) -> None:
        if self._error is not None:
            raise self._error
        if self.stopped:
            raise WriterStopped
        self._ops.put(op)

    def plan(self, name: str, kept: int) -> None:
        self._put(("plan", name, kept))

    def block(self, name: str, block: dict[str, Any]) -> None:
        while not self._block_slot.acquire(timeout=0.5):
            if self._error is not None or not self._thread.is_alive():
                break
        self._put(("block", name, block))

    def done(self, report: EpisodeReport) -> None:
        self._put(("commit", report))

    def rejected(self, report: EpisodeReport) -> None:
        self._put(("reject", report))

    def close(self) -> None:
        """Wait until everything handed over is in the store; re-raise this thread's error."""
        self._ops.put(None)
        self._thread.join()
        if self._error is not None:
            raise self._error

    def abort(self) -> None:
        """Stop: finish what was handed over (at most one block and the commits), then roll back the
        episode in progress."""
        self._ops.put(("reject", None))
        self._ops.put(None)
        self._thread.join()

    # -- this thread
    def _run(self) -> None:
        while (op := self._ops.get()) is not None:
            if op[0] == "block":
                self._block_slot.release()
            if self._error is not None:
                continue
            if self.stopped or self._meets_stop(op):
                self.stopped = True  # dropped: the resumed run does it
                continue
            try:
                self._do(op)
            except BaseException as exc:  # handed to the decoding thread
                self._error = exc
                self._roll_back()

    def _meets_stop(self, op: tuple[Any, ...]) -> bool:
        """Whether ``op`` would begin an episode (or record a rejected one) after a stop was asked for."""
        between_episodes = self._writer is None and op[1] is not None  # (not abort's roll-back)
        return between_episodes and self._stop is not None and self._stop.requested

    def _do(self, op: tuple[Any, ...]) -> None:
        out = self._out
        if op[0] == "plan":
            _, name, kept = op
            out.planned(name, kept)
            self._writer = out.rb.episode_writer(name)
        elif op[0] == "block":
            _, name, block = op
            self._writer.append(block)
            out.frames(name, block_frames(block))
        elif op[0] == "commit":
            writer, self._writer = self._writer, None
            out.commit(writer, op[1])
        else:  # "reject": roll back what the episode wrote; None: stop without a report
            self._roll_back()
            if op[1] is not None:
                out.reject(op[1])

    def _roll_back(self) -> None:
        writer, self._writer = self._writer, None
        if writer is not None:
            writer.abort()


class WriterStopped(Exception):
    """Raised at a hand-over once :class:`WriterThread` met a stop (the run ends resumably)."""


def prepared_one_ahead(
    todo: list[tuple[int, RawEpisode]],
    settings: SyncSettings,
    pool: ThreadPoolExecutor,
    shared: SharedStreams | None = None,
) -> Iterator[tuple[int, RawEpisode, PreparedEpisode | EpisodeReport]]:
    """Each episode prepared (or its rejection), the next one being prepared in ``pool`` meanwhile."""
    pending: deque[tuple[int, RawEpisode, Future[PreparedEpisode | EpisodeReport]]] = deque()
    for index, raw in todo:
        pending.append((index, raw, pool.submit(prepare_or_reject, raw, settings, shared)))
        if len(pending) == 2:
            index, raw, future = pending.popleft()
            yield index, raw, future.result()
    while pending:
        index, raw, future = pending.popleft()
        yield index, raw, future.result()


@single_threaded_opencv()
def run_in_process(
    todo: list[tuple[int, RawEpisode]],
    settings: SyncSettings,
    out: StoreWriter,
    options: RunOptions,
    stop: StopRequest | None = None,
) -> dict[int, EpisodeReport]:
    """Episodes one after the other in this process: this thread decodes, a writer thread writes, and
    the next episode is read and aligned in a third thread while this one is decoded, so that the
    decoder goes from one episode's last frame to the next one's first without waiting.

    A ``stop`` asked for ends the run once the episode being written is committed (see
    :class:`WriterThread`; at once when none is), then
    :class:`~feltcli.base.stop_signals.Interrupted` is raised (the store is resumable). A stop that
    comes while the last episode is written lets the run finish: nothing is left to resume."""
    reports: dict[int, EpisodeReport] = {}
    writer = WriterThread(out, stop)
    ahead = ThreadPoolExecutor(1, thread_name_prefix="felt-sync-prepare")
    left = False  # a stop seen here before an episode was begun
    try:
        for index, raw, prepared in prepared_one_ahead(todo, settings, ahead, options.shared):
            if stop is not None and stop.requested:
                left = True
                break
            try:
                reports[index] = sync_episode(raw, settings, options, writer, prepared=prepared)
            except WriterStopped:  # writer.stopped says so
                break
        writer.close()  # what was handed over before the stop is in the store
    except BaseException:
        writer.abort()
        raise
    finally:
        ahead.shutdown(wait=True, cancel_futures=True)
    if stop is not None and (left or writer.stopped):
        stop.check(resumable=True, step=out.rb.n_episodes)
    return reports


__all__ = ["WriterStopped", "WriterThread", "prepared_one_ahead", "run_in_process"]
