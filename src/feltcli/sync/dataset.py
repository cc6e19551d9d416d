"""`felt sync`: raw demonstrations → a synchronized replay buffer (paper supplement, "Timestamp Alignment
and Sensor Synchronization").

The work of one episode (read, align, decode, clean, hand out blocks) is :mod:`feltcli.sync.episode`;
this module runs a dataset (:func:`sync_dataset`): every runner calls
:func:`~feltcli.sync.episode.sync_episode` per episode and differs only in where the blocks go.


- **One writer, sorted order.** Only the calling process writes the store, in sorted raw order. With
  ``workers=1`` everything runs in that process: one thread decodes, a pool of threads crops,
  cleans and JPEG-XL-encodes each frame, a writer thread stores the chunks and commits (so the
  decoder goes on with the next block, and the next episode, meanwhile) and another reads and
  aligns the next episode while one is decoded. With more, worker processes (spawned) prepare and
  process whole episodes and send their blocks through one bounded queue; the writer streams the
  episode that is next in order straight into the store and *spills* blocks of episodes that are
  ahead of it to a temporary folder next to the output (raw pickled blocks, replayed when their
  turn comes). Memory is bounded by the queue (``2 × workers`` blocks) and one block per worker,
  whatever the episode lengths; the spill holds at most the episodes the workers are ahead by.
- **Atomic episodes.** Blocks go through :meth:`ReplayBuffer.episode_writer`; an episode becomes
  visible at ``commit()`` only, and a rejection after some blocks were written rolls them back.
- **Resume.** With ``resume=True`` an existing store written with the same settings is continued:
  episodes it already holds are skipped; rows of an episode cut off by a crash are discarded by the
  replay buffer when it is opened for appending.
- **Report.** Each episode is kept, rejected (with the reason) or skipped (already in the store);
  per-episode statistics and the resolved settings go into the store's attributes.
"""

from __future__ import annotations

import dataclasses
import json
import multiprocessing
import os
import pickle
import queue
import shutil
import tempfile
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable, Collection, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import numpy as np

from feltcli.base.cores import usable_cores
from feltcli.base.defaults import BLOCK_FRAMES
from feltcli.base.errors import ConfigError, StoreError
from feltcli.base.outputs import check_no_overlap
from feltcli.frames.cleanup import single_threaded_opencv
from feltcli.frames.video import estimate_frame_count
from feltcli.raw.episode import RawEpisode, find_episodes
from feltcli.store.replay_buffer import ReplayBuffer
from feltcli.sync.episode import (
    LATENCY_FLAGS,
    OUTPUT_KEYS,
    EpisodeReport,
    EpisodeSink,
    PreparedEpisode,
    RunOptions,
    SyncSettings,
    episode_blocks,
    prepare_episode,
    prepare_or_reject,
    rejected_report,
    sync_episode,
)
from feltcli.sync.sharding import assign_shards

# ---------------------------------------------------------------------------------------- reports
Status = Literal["kept", "rejected", "skipped"]


@dataclass
class SyncReport:
    """The result of :func:`sync_dataset`."""

    raw_dir: str
    output: str
    settings: dict[str, Any]
    workers: int
    episodes: list[EpisodeReport]
    seconds: float
    store_episodes: int  # episodes in the store after the run (written now or before)
    shard: tuple[int, int] | None = None  # (i, n): this run synced the i-th of n shares

    @property
    def kept(self) -> list[EpisodeReport]:
        return [e for e in self.episodes if e.status == "kept"]

    @property
    def rejected(self) -> list[EpisodeReport]:
        return [e for e in self.episodes if e.status == "rejected"]

    @property
    def skipped(self) -> list[EpisodeReport]:
        return [e for e in self.episodes if e.status == "skipped"]

    @property
    def frames_written(self) -> int:
        return sum(e.frames_kept for e in self.kept)

    @property
    def fps(self) -> float | None:
        return self.frames_written / self.seconds if self.seconds > 0 and self.frames_written else None

    @property
    def exit_code(self) -> int:
        """0 when the store holds at least one episode (or a shard had no episode to sync), 1 when
        nothing usable was produced."""
        return 0 if self.store_episodes > 0 or (self.shard is not None and not self.episodes) else 1

    def to_dict(self) -> dict[str, Any]:
        return {
            "raw_dir": self.raw_dir,
            "output": self.output,
            "settings": self.settings,
            "workers": self.workers,
            "seconds": self.seconds,
            "frames_written": self.frames_written,
            "fps": self.fps,
            "store_episodes": self.store_episodes,
            "kept": len(self.kept),
            "rejected": len(self.rejected),
            "skipped": len(self.skipped),
            "exit_code": self.exit_code,
            "shard": None if self.shard is None else f"{self.shard[0]}/{self.shard[1]}",
            "episodes": [e.to_dict() for e in self.episodes],
        }


@dataclass(frozen=True)
class SyncProgress:
    """One progress event. ``frames_done`` counts frames processed in this run over all episodes."""

    event: Literal["start", "episode_started", "frames", "episode_done"]
    episodes_total: int
    episodes_done: int
    frames_done: int
    frames_total: int  # from the video headers as they are read beside the run; exact once aligned
    episode: str | None = None
    report: EpisodeReport | None = None


ProgressCallback = Callable[[SyncProgress], None]


# ---------------------------------------------------------------------------------------- one episode
# ---------------------------------------------------------------------------------------- workers
@single_threaded_opencv()
def _worker_main(
    tasks: Any,
    results: Any,
    settings: dict[str, Any],
    options: RunOptions,
    parent_pid: int,
) -> None:
    """A worker process: prepare and process whole episodes, send their blocks to the writer in order."""
    sync_settings = SyncSettings(**settings)

    def send(message: tuple[Any, ...]) -> None:
        while True:
            try:
                results.put(message, timeout=1.0)
                return
            except queue.Full:
                if os.getppid() != parent_pid:  # the writer was killed: stop quietly
                    os._exit(0)

    while True:
        try:
            task = tasks.get(timeout=1.0)
        except queue.Empty:
            if os.getppid() != parent_pid:
                os._exit(0)
            continue
        if task is None:
            return
        index, name, folder = task
        try:
            sync_episode(RawEpisode(name, Path(folder)), sync_settings, options, _MessageSink(send, index))
        except BaseException:  # a bug (or the store's error): the writer re-raises it with this traceback
            send(("crash", index, traceback.format_exc()))
            return


class _MessageSink:
    """A worker process's :class:`~feltcli.sync.episode.EpisodeSink`: messages to the writer."""

    def __init__(self, send: Callable[[tuple[Any, ...]], None], index: int):
        self._send, self._index = send, index

    def plan(self, name: str, kept: int) -> None:
        self._send(("plan", self._index, kept))

    def block(self, name: str, block: dict[str, Any]) -> None:
        self._send(("block", self._index, block))

    def done(self, report: EpisodeReport) -> None:
        self._send(("done", self._index, report.to_dict()))

    def rejected(self, report: EpisodeReport) -> None:
        self._send(("rejected", self._index, report.to_dict()))


class _Spill:
    """Blocks of an episode that is ahead of the writer, appended to a file and replayed in order."""

    def __init__(self, path: Path):
        self.path = path
        self._file = path.open("wb")
        self.blocks = 0

    def append(self, block: dict[str, np.ndarray]) -> None:
        pickle.dump(block, self._file, protocol=pickle.HIGHEST_PROTOCOL)
        self.blocks += 1

    def replay(self) -> Iterator[dict[str, np.ndarray]]:
        self._file.close()
        with self.path.open("rb") as f:
            for _ in range(self.blocks):
                yield pickle.load(f)
        self.path.unlink()

    def discard(self) -> None:
        self._file.close()
        self.path.unlink(missing_ok=True)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


def _spill_prefix(output: Path) -> str:
    return f".{output.name}.sync-spill-"


def _remove_stale_spills(output: Path) -> None:
    prefix = _spill_prefix(output)
    for folder in output.parent.glob(prefix + "*"):
        pid = folder.name[len(prefix) :].split("-")[0]
        if pid.isdigit() and not _pid_alive(int(pid)):
            shutil.rmtree(folder, ignore_errors=True)


# ---------------------------------------------------------------------------------------- the writer
class _StoreWriter:
    """Writes episodes into the store in order; keeps the per-episode statistics attributes current.

    Its progress counters are also updated from the thread that reads the videos' frame estimates
    (:func:`_estimate_frames`), hence the lock; progress callbacks are made with it held, one at a time.
    """

    def __init__(
        self, rb: ReplayBuffer, on_progress: ProgressCallback | None, expected: dict[str, int], episodes: int
    ):
        self.rb = rb
        self.on_progress = on_progress
        self.expected = dict(expected)  # frames each episode is expected to give (header estimate, then kept)
        self.exact: set[str] = set()  # episodes whose expected count is final (aligned or finished)
        self.seen: dict[str, int] = {}
        self.totals = {"episodes": episodes, "frames": sum(expected.values())}
        attrs = rb.attrs
        self.stats: dict[str, Any] = dict(attrs.get("sync_episodes", {}))
        self.rejected: dict[str, str] = dict(attrs.get("sync_rejected", {}))
        self.frames_done = 0
        self.episodes_done = 0
        self._lock = threading.Lock()

    def emit(self, event: str, episode: str | None = None, report: EpisodeReport | None = None) -> None:
        with self._lock:
            self._emit(event, episode, report)

    def _emit(self, event: str, episode: str | None = None, report: EpisodeReport | None = None) -> None:
        if self.on_progress is not None:
            self.on_progress(
                SyncProgress(
                    event=event,  # type: ignore[arg-type]
                    episodes_total=self.totals["episodes"],
                    episodes_done=self.episodes_done,
                    frames_done=self.frames_done,
                    frames_total=self.totals["frames"],
                    episode=episode,
                    report=report,
                )
            )

    def _expect(self, name: str, frames: int, *, exact: bool) -> None:
        if name in self.exact:
            return
        self.totals["frames"] += frames - self.expected.get(name, 0)
        self.expected[name] = frames
        if exact:
            self.exact.add(name)

    def estimated(self, name: str, frames: int) -> None:
        """The frame count a video's header announces (the total grows without an event)."""
        with self._lock:
            self._expect(name, frames, exact=False)

    def planned(self, name: str, kept: int) -> None:
        """The episode is aligned: its frame count replaces the header's estimate in the total."""
        with self._lock:
            self._expect(name, kept, exact=True)
            self._emit("episode_started", name)

    def frames(self, name: str, n: int) -> None:
        with self._lock:
            self.frames_done += n
            self.seen[name] = self.seen.get(name, 0) + n
            self._emit("frames", name)

    def commit(self, writer: Any, report: EpisodeReport) -> None:
        # The statistics are written with the episode's name, before the episode appears: a crash in
        # between leaves an entry for an episode that is not in the store, which the resumed run
        # overwrites (entries are read for stored names only).
        self.stats[report.name] = report.to_dict()
        self.rejected.pop(report.name, None)
        writer.commit(attrs={"sync_episodes": self.stats, "sync_rejected": self.rejected})
        self.finished(report)

    def reject(self, report: EpisodeReport) -> None:
        self.rejected[report.name] = report.reason
        self.rb.update_attrs({"sync_rejected": self.rejected})
        self.finished(report)

    def finished(self, report: EpisodeReport) -> None:
        # A rejected episode never gets its expected frames: the total becomes what was processed.
        with self._lock:
            self.exact.discard(report.name)
            self._expect(report.name, self.seen.get(report.name, 0), exact=True)
            self.episodes_done += 1
            self._emit("episode_done", report.name, report)


def _estimate_frames(out: _StoreWriter, raws: list[RawEpisode], stop: threading.Event) -> None:
    """The progress total from the videos' headers, read beside the run: one container open per
    video (≈ 9 ms each on a local disk, far more on a network share) would otherwise delay the
    first frame (≈ 9 s for 1,000 episodes)."""
    for raw in raws:
        if stop.is_set():
            return
        out.estimated(raw.name, estimate_frame_count(raw.video))


class _WriterThread:
    """The store's only writer in a one-process run, and the decoding thread's
    :class:`~feltcli.sync.episode.EpisodeSink`: takes each episode's plan, blocks and commit or
    rejection, in order.

    The decoding thread only hands over: it goes on decoding the next episode while this thread
    writes the last block of one and commits it (≈ 50 ms of zarr metadata per episode) or rolls it
    back. At most one block waits in the queue (and one is being written), so memory stays bounded
    by the block size; plans, commits and rejections never wait for a slot. An error here (the
    store failing) rolls back the episode in progress and is re-raised on the decoding thread at its
    next hand-over or at :meth:`close`.
    """

    def __init__(self, out: _StoreWriter):
        self._out = out
        self._ops: queue.SimpleQueue[tuple[Any, ...] | None] = queue.SimpleQueue()
        self._block_slot = threading.Semaphore(1)
        self._writer: Any = None  # the EpisodeWriter of the episode in progress
        self._error: BaseException | None = None
        self._thread = threading.Thread(target=self._run, name="felt-sync-writer", daemon=True)
        self._thread.start()

    # -- the decoding thread
    def _put(self, op: tuple[Any, ...]) -> None:
        if self._error is not None:
            raise self._error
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
            try:
                self._do(op)
            except BaseException as exc:  # handed to the decoding thread
                self._error = exc
                self._roll_back()

    def _do(self, op: tuple[Any, ...]) -> None:
        out = self._out
        if op[0] == "plan":
            _, name, kept = op
            out.planned(name, kept)
            self._writer = out.rb.episode_writer(name)
        elif op[0] == "block":
            _, name, block = op
            self._writer.append(block)
            out.frames(name, len(block["timestamp"]))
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


def _prepared_one_ahead(
    todo: list[tuple[int, RawEpisode]], settings: SyncSettings, pool: ThreadPoolExecutor
) -> Iterator[tuple[int, RawEpisode, PreparedEpisode | EpisodeReport]]:
    """Each episode prepared (or its rejection), the next one being prepared in ``pool`` meanwhile."""
    pending: deque[tuple[int, RawEpisode, Future[PreparedEpisode | EpisodeReport]]] = deque()
    for index, raw in todo:
        pending.append((index, raw, pool.submit(prepare_or_reject, raw, settings)))
        if len(pending) == 2:
            index, raw, future = pending.popleft()
            yield index, raw, future.result()
    while pending:
        index, raw, future = pending.popleft()
        yield index, raw, future.result()


@single_threaded_opencv()
def _run_in_process(
    todo: list[tuple[int, RawEpisode]], settings: SyncSettings, out: _StoreWriter, options: RunOptions
) -> dict[int, EpisodeReport]:
    """Episodes one after the other in this process: this thread decodes, a writer thread writes, and
    the next episode is read and aligned in a third thread while this one is decoded, so that the
    decoder goes from one episode's last frame to the next one's first without waiting."""
    reports: dict[int, EpisodeReport] = {}
    writer = _WriterThread(out)
    ahead = ThreadPoolExecutor(1, thread_name_prefix="felt-sync-prepare")
    try:
        for index, raw, prepared in _prepared_one_ahead(todo, settings, ahead):
            reports[index] = sync_episode(raw, settings, options, writer, prepared=prepared)
        writer.close()
    except BaseException:
        writer.abort()
        raise
    finally:
        ahead.shutdown(wait=True, cancel_futures=True)
    return reports


def _run_workers(
    todo: list[tuple[int, RawEpisode]],
    settings: SyncSettings,
    out: _StoreWriter,
    options: RunOptions,
    spill_dir: Path,
) -> dict[int, EpisodeReport]:
    workers = options.workers
    ctx = multiprocessing.get_context("spawn")
    tasks = ctx.Queue()
    results = ctx.Queue(maxsize=2 * workers)
    for index, raw in todo:
        tasks.put((index, raw.name, str(raw.folder)))
    n_workers = min(workers, len(todo))
    for _ in range(n_workers):
        tasks.put(None)
    procs = [
        ctx.Process(
            target=_worker_main,
            args=(tasks, results, settings.to_dict(), options, os.getpid()),
            daemon=True,
        )
        for _ in range(n_workers)
    ]
    for p in procs:
        p.start()

    ordered = _InOrderWriter(out, [(index, raw.name) for index, raw in todo], spill_dir)
    try:
        while not ordered.done:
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
        for p in procs:
            p.join(timeout=10)
    except BaseException:
        ordered.abort()
        for p in procs:
            if p.is_alive():
                p.terminate()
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


class _InOrderWriter:
    """Feeds worker messages into the store in sorted episode order.

    Messages per episode, in the order one worker sends them: ``("plan", i, n_frames)``, any number
    of ``("block", i, block)``, then ``("done", i, report)`` or ``("rejected", i, report)``; a
    ``("crash", i, traceback)`` is a bug and raises. Episodes of different workers interleave. The
    episode next in order is streamed into the store; blocks of later episodes are spilled to disk
    and replayed when their turn comes, so nothing piles up in memory.
    """

    def __init__(self, out: _StoreWriter, episodes: list[tuple[int, str]], spill_dir: Path):
        self.out = out
        self.order = [index for index, _ in episodes]
        self.names = dict(episodes)
        self.spill_dir = spill_dir
        self.position = 0  # order[position] is the episode the store takes next
        self.writer: Any = None  # its EpisodeWriter, once it has blocks
        self.spills: dict[int, _Spill] = {}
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
                    self.spills[index] = _Spill(self.spill_dir / f"episode_{index:06d}.pkl")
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
            report = EpisodeReport.from_dict(payload)
            if kind == "done" and self.writer is not None:
                self.out.commit(self.writer, report)
            else:
                if self.writer is not None:
                    self.writer.abort()
                if kind == "done":  # cannot happen: an aligned episode keeps at least one frame
                    report = dataclasses.replace(report, status="rejected", reason="no frames were produced")
                self.out.reject(report)
            self.reports[index] = report
            self.writer = None
            self.position += 1

    def abort(self) -> None:
        if self.writer is not None:
            self.writer.abort()
            self.writer = None

    def discard_spills(self) -> None:
        for spill in self.spills.values():
            spill.discard()
        self.spills.clear()


# ---------------------------------------------------------------------------------------- the dataset
def _settings_mismatch(stored: dict[str, Any], wanted: dict[str, Any]) -> list[str]:
    keys = sorted(set(stored) | set(wanted))
    norm = json.loads(json.dumps(wanted))
    return [
        f"{k}: stored {stored.get(k)!r}, now {norm.get(k)!r}" for k in keys if stored.get(k) != norm.get(k)
    ]


def default_workers() -> int:
    """One worker per core this process may use."""
    return usable_cores()


def sync_dataset(
    raw_dir: str | Path,
    output: str | Path,
    settings: SyncSettings = SyncSettings(),
    *,
    workers: int = 1,
    resume: bool = False,
    overwrite: bool = False,
    block_frames: int = BLOCK_FRAMES,
    decode_threads: int | None = None,
    on_progress: ProgressCallback | None = None,
    shard: tuple[int, int] | None = None,
    skip_names: Collection[str] = (),
) -> SyncReport:
    """Synchronize every episode folder of ``raw_dir`` into the replay buffer ``output``.

    ``workers`` processes decode and process episodes in parallel (1: all in this process);
    ``decode_threads`` per decoder (default: the cores shared out among the workers). Without
    ``resume`` or ``overwrite`` an existing ``output`` is refused. ``shard=(i, n)`` syncs only the
    i-th of n shares of the episodes (:mod:`feltcli.sync.sharding`: balanced by frames, stable as
    episodes are added); ``skip_names`` leaves out episodes that are already elsewhere. Returns the
    :class:`SyncReport`; user errors (bad folder, refused output, mismatching settings on resume)
    raise :class:`FeltError`.
    """
    started = time.perf_counter()
    settings = settings.validate()
    if settings.mask is not None:
        settings = dataclasses.replace(settings, mask=str(Path(settings.mask).resolve()))
    options = RunOptions(
        workers=workers,
        block_frames=block_frames,
        decode_threads=max(1, default_workers() // max(workers, 1))
        if decode_threads is None
        else decode_threads,
    ).validate()
    if resume and overwrite:
        raise ConfigError("--resume and --overwrite exclude each other", hint="pick one")
    raw_dir, output = Path(raw_dir), Path(output)
    check_no_overlap(output, [raw_dir, settings.mask], what="output store")
    episodes = find_episodes(raw_dir)
    if shard is not None:
        episodes = shard_of(episodes, *shard)
    episodes = [raw for raw in episodes if raw.name not in skip_names]
    wanted = settings.to_dict()
    if not episodes and not (output.exists() or output.is_symlink()):  # nothing of this share is left
        return SyncReport(
            str(raw_dir), str(output), wanted, workers, [], time.perf_counter() - started, 0, shard
        )

    exists = output.exists() or output.is_symlink()
    if exists and not (resume or overwrite):
        raise StoreError(
            "output already exists",
            path=output,
            hint="pass --resume to continue it or --overwrite to replace it",
        )
    # --resume continues what an interrupted run was writing: a new store (or a replacement, or a
    # zip) still being built beside the output, else the output itself
    unfinished = ReplayBuffer.open_unfinished(output) if resume else None
    if unfinished is not None or (exists and resume):
        rb = unfinished if unfinished is not None else ReplayBuffer.open(output, "a")
        stored = rb.attrs.get("sync_settings")
        if not isinstance(stored, dict):
            raise StoreError(
                "is not a store written by felt sync (it has no sync_settings)",
                path=output,
                hint="use --overwrite",
            )
        diff = _settings_mismatch(stored, wanted)
        if diff:
            raise StoreError(
                "cannot resume: the store was synced with other settings (" + "; ".join(diff) + ")",
                path=output,
                hint="re-run with the stored settings, or pass --overwrite to start again",
            )
    else:
        rb = ReplayBuffer.create(
            output,
            overwrite=overwrite,
            attrs={"sync_settings": wanted, "feltcli_image_codec": settings.image_codec, "sync_episodes": {}},
            image_codec=settings.image_codec,
        )

    done_names = set(rb.episode_names)
    stored_stats = rb.attrs.get("sync_episodes", {})
    skipped = {
        i: EpisodeReport.from_dict(
            {
                **stored_stats.get(raw.name, {"name": raw.name}),
                "status": "skipped",
                "reason": "already in the store",
            }
        )
        for i, raw in enumerate(episodes)
        if raw.name in done_names
    }
    todo = [(i, raw) for i, raw in enumerate(episodes) if raw.name not in done_names]
    out = _StoreWriter(rb, on_progress, {}, len(episodes))
    out.episodes_done = len(skipped)
    out.emit("start")
    stop_estimates = threading.Event()
    estimator = threading.Thread(
        target=_estimate_frames,
        args=(out, [raw for _, raw in todo], stop_estimates),
        name="felt-sync-estimate",
        daemon=True,
    )
    estimator.start()
    spill_dir: Path | None = None
    try:
        if workers == 1 or len(todo) <= 1:
            reports = _run_in_process(todo, settings, out, options)
        else:
            _remove_stale_spills(output)
            spill_dir = Path(
                tempfile.mkdtemp(prefix=f"{_spill_prefix(output)}{os.getpid()}-", dir=output.parent)
            )
            reports = _run_workers(todo, settings, out, options, spill_dir)
        n_stored = rb.n_episodes
        if n_stored == 0 and not rb.published:
            rb.discard()  # every episode rejected: no empty store is left behind
        else:
            rb.close()
    finally:
        stop_estimates.set()
        estimator.join()
        if spill_dir is not None:
            shutil.rmtree(spill_dir, ignore_errors=True)
    all_reports = {**skipped, **reports}
    return SyncReport(
        raw_dir=str(raw_dir),
        output=str(output),
        settings=wanted,
        workers=workers,
        episodes=[all_reports[i] for i in sorted(all_reports)],
        seconds=time.perf_counter() - started,
        store_episodes=n_stored,
        shard=shard,
    )


def shard_of(episodes: list[RawEpisode], index: int, count: int) -> list[RawEpisode]:
    """The episodes of shard ``index`` of ``count`` (each video's header gives its frame count)."""
    shards = assign_shards([estimate_frame_count(raw.video) for raw in episodes], count)
    return [raw for raw, s in zip(episodes, shards, strict=True) if s == index]


__all__ = [  # the per-episode names stay importable from here (feltcli.sync.dataset was their home)
    "LATENCY_FLAGS",
    "OUTPUT_KEYS",
    "EpisodeReport",
    "EpisodeSink",
    "PreparedEpisode",
    "ProgressCallback",
    "RunOptions",
    "SyncProgress",
    "SyncReport",
    "SyncSettings",
    "default_workers",
    "episode_blocks",
    "prepare_episode",
    "rejected_report",
    "shard_of",
    "sync_dataset",
]
