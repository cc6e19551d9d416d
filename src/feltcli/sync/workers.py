"""A sync run with worker processes: each prepares and processes whole episodes and sends their
blocks through one bounded queue; the calling process writes them into the store in sorted order
(:class:`InOrderWriter`), spilling blocks of episodes that are ahead of it to disk
(:mod:`feltcli.sync.spill`)."""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
import queue
import traceback
from pathlib import Path
from typing import Any

import numpy as np

from feltcli.base.stop_signals import StopRequest, ignore_stop_signals, signals_held
from feltcli.frames.cleanup import single_threaded_opencv
from feltcli.raw.episode import RawEpisode
from feltcli.sync.episode import EpisodeReport, RunOptions, SyncSettings, sync_episode
from feltcli.sync.spill import Spill
from feltcli.sync.store_writer import StoreWriter


# ---------------------------------------------------------------------------------------- a worker
class _ToWriter:
    """A worker's end of the results queue: a message waits for room, unless the writer is gone."""

    def __init__(self, results: Any, parent_pid: int):
        self._results, self._parent_pid = results, parent_pid

    def writer_gone(self) -> bool:
        return os.getppid() != self._parent_pid

    def send(self, message: tuple[Any, ...]) -> None:
        while True:
            try:
                self._results.put(message, timeout=1.0)
                return
            except queue.Full:
                if self.writer_gone():  # the writer was killed: stop quietly
                    os._exit(0)


class _MessageSink:
    """A worker process's :class:`~feltcli.sync.episode.EpisodeSink`: messages to the writer."""

    def __init__(self, to_writer: _ToWriter, index: int):
        self._send, self._index = to_writer.send, index

    def plan(self, name: str, kept: int) -> None:
        self._send(("plan", self._index, kept))

    def block(self, name: str, block: dict[str, Any]) -> None:
        self._send(("block", self._index, block))

    def done(self, report: EpisodeReport) -> None:
        self._send(("done", self._index, report.to_dict()))

    def rejected(self, report: EpisodeReport) -> None:
        self._send(("rejected", self._index, report.to_dict()))


@single_threaded_opencv()
def worker_main(
    tasks: Any,
    results: Any,
    settings: dict[str, Any],
    options: RunOptions,
    parent_pid: int,
) -> None:
    """A worker process: prepare and process whole episodes, send their blocks to the writer in order.

    Stop signals are the writer's to handle (it finishes the episode in order and ends the workers)."""
    ignore_stop_signals()
    sync_settings = SyncSettings(**settings)
    to_writer = _ToWriter(results, parent_pid)
    while True:
        try:
            task = tasks.get(timeout=1.0)
        except queue.Empty:
            if to_writer.writer_gone():
                os._exit(0)
            continue
        if task is None:
            return
        index, name, folder = task
        sink = _MessageSink(to_writer, index)
        try:
            sync_episode(RawEpisode(name, Path(folder)), sync_settings, options, sink)
        except BaseException:  # a bug (or the store's error): the writer re-raises it with this traceback
            to_writer.send(("crash", index, traceback.format_exc()))
            return


# ---------------------------------------------------------------------------------------- the writer
class InOrderWriter:
    """Feeds worker messages into the store in sorted episode order.

    Messages per episode, in the order one worker sends them: ``("plan", i, n_frames)``, any number
    of ``("block", i, block)``, then ``("done", i, report)`` or ``("rejected", i, report)``; a
    ``("crash", i, traceback)`` is a bug and raises. Episodes of different workers interleave. The
    episode next in order is streamed into the store; blocks of later episodes are spilled to disk
    and replayed when their turn comes, so nothing piles up in memory.
    """

    def __init__(self, out: StoreWriter, episodes: list[tuple[int, str]], spill_dir: Path):
        self.out = out
        self.order = [index for index, _ in episodes]
        self.names = dict(episodes)
        self.spill_dir = spill_dir
        self.position = 0  # order[position] is the episode the store takes next
        self.writer: Any = None  # its EpisodeWriter, once it has blocks
        self.spills: dict[int, Spill] = {}
        self.finished: dict[int, tuple[str, dict[str, Any]]] = {}
        self.reports: dict[int, EpisodeReport] = {}
        self.spilled_blocks = 0

    @property
    def done(self) -> bool:
        return self.position >= len(self.order)

    def handle(self, message: tuple[Any, ...]) -> None:
        kind, index = message[0], message[1]
        name = self.names[index]
        if kind == "crash":
            raise RuntimeError(f"sync worker failed on episode {name}:\n{message[2]}")
        if kind == "plan":
            self.out.planned(name, int(message[2]))
        elif kind == "block":
            block = message[2]
            if self.order[self.position] == index:
                self._write(index, block)
            else:
                if index not in self.spills:
                    self.spills[index] = Spill(self.spill_dir / f"episode_{index:06d}.pkl")
                self.spills[index].append(block)
                self.spilled_blocks += 1
            self.out.frames(name, len(block["timestamp"]))
        elif kind in ("done", "rejected"):
            self.finished[index] = (kind, message[2])
            self._advance()
        else:
            raise RuntimeError(f"unknown worker message {kind!r}")

    def _write(self, index: int, block: dict[str, np.ndarray]) -> None:
        if self.writer is None:
            self.writer = self.out.rb.episode_writer(self.names[index])
        self.writer.append(block)

    def _advance(self) -> None:
        """Bring the episodes next in order up to date from their spills and finished messages."""
        while not self.done:
            index = self.order[self.position]
            spill = self.spills.pop(index, None)
            rejected = self.finished.get(index, ("",))[0] == "rejected"
            if spill is not None and rejected:
                spill.discard()
            elif spill is not None:
                for block in spill.replay():
                    self._write(index, block)
            if index not in self.finished:
                return
            kind, payload = self.finished.pop(index)
            self.reports[index] = self._finish(kind, EpisodeReport.from_dict(payload))
            self.writer = None
            self.position += 1

    def _finish(self, kind: str, report: EpisodeReport) -> EpisodeReport:
        """Commit the episode next in order, or roll back what it wrote and record its rejection."""
        if kind == "done" and self.writer is not None:
            self.out.commit(self.writer, report)
            return report
        if self.writer is not None:
            self.writer.abort()
        if kind == "done":  # cannot happen: an aligned episode keeps at least one frame
            report = dataclasses.replace(report, status="rejected", reason="no frames were produced")
        self.out.reject(report)
        return report

    def abort(self) -> None:
        if self.writer is not None:
            self.writer.abort()
            self.writer = None

    def discard_spills(self) -> None:
        for spill in self.spills.values():
            spill.discard()
        self.spills.clear()


# ---------------------------------------------------------------------------------------- the run
def run_workers(
    todo: list[tuple[int, RawEpisode]],
    settings: SyncSettings,
    out: StoreWriter,
    options: RunOptions,
    spill_dir: Path,
    stop: StopRequest | None = None,
) -> dict[int, EpisodeReport]:
    """The episodes ``todo`` processed by ``options.workers`` spawned processes, written in order.

    A ``stop`` asked for ends the run once the episode being written is committed (at once when
    none is), with :class:`~feltcli.base.stop_signals.Interrupted`; the workers are ended."""
    ctx = multiprocessing.get_context("spawn")
    # the workers, and multiprocessing's resource tracker that the queues start, begin with the stop
    # signals blocked (the tracker ignores SIGINT and SIGTERM only; SIGUSR1 would end it noisily)
    with signals_held():
        tasks = ctx.Queue()
        results = ctx.Queue(maxsize=2 * options.workers)
        procs = _start_workers(ctx, tasks, results, todo, settings, options)
    ordered = InOrderWriter(out, [(index, raw.name) for index, raw in todo], spill_dir)
    try:
        _receive(ordered, results, procs, stop)
        for p in procs:
            p.join(timeout=10)
    except BaseException:
        ordered.abort()
        for p in procs:
            if p.is_alive():
                p.kill()  # a worker ignores SIGTERM (a scheduler's signal is the writer's)
        for p in procs:
            p.join(timeout=5)
        raise
    finally:
        ordered.discard_spills()
        tasks.close()
        results.close()
        tasks.cancel_join_thread()
        results.cancel_join_thread()
    return ordered.reports


def _start_workers(
    ctx: Any,
    tasks: Any,
    results: Any,
    todo: list[tuple[int, RawEpisode]],
    settings: SyncSettings,
    options: RunOptions,
) -> list[Any]:
    """Queue every episode (and one stop per worker), then start the workers."""
    for index, raw in todo:
        tasks.put((index, raw.name, str(raw.folder)))
    n_workers = min(options.workers, len(todo))
    for _ in range(n_workers):
        tasks.put(None)
    procs = [
        ctx.Process(
            target=worker_main,
            args=(tasks, results, settings.to_dict(), options, os.getpid()),
            daemon=True,
        )
        for _ in range(n_workers)
    ]
    for p in procs:
        p.start()  # with the stop signals blocked (run_workers), until the worker ignores them
    return procs


def _receive(ordered: InOrderWriter, results: Any, procs: list[Any], stop: StopRequest | None) -> None:
    """Hand every worker message to ``ordered`` until every episode is in; a dead worker stops it,
    and so does a ``stop`` once the episode being written (if any) is committed."""
    stop_at: int | None = None  # the position in order at which a requested stop ends the run
    while not ordered.done:
        if stop is not None and stop.requested:
            if stop_at is None:
                stop_at = ordered.position + (1 if ordered.writer is not None else 0)
            if ordered.position >= stop_at:
                stop.check(resumable=True, step=ordered.out.rb.n_episodes)
        try:
            message = results.get(timeout=0.5)
        except queue.Empty:
            dead = [p for p in procs if p.exitcode not in (None, 0)]
            if dead or all(p.exitcode is not None for p in procs):
                raise RuntimeError(
                    f"a sync worker died (exit codes {[p.exitcode for p in procs]}) before every episode "
                    "was processed; the store holds the episodes committed so far (re-run with --resume)"
                ) from None
            continue
        ordered.handle(message)


__all__ = ["InOrderWriter", "run_workers", "worker_main"]
