"""`felt sync`: raw demonstrations → a synchronized replay buffer (paper supplement, "Timestamp Alignment
and Sensor Synchronization").

The work of one episode (read, align, decode, clean, hand out blocks) is :mod:`feltcli.sync.episode`;
this module runs a dataset (:func:`sync_dataset`): every runner calls
:func:`~feltcli.sync.episode.sync_episode` per episode and differs only in where the blocks go —
:mod:`feltcli.sync.in_process` (one process) or :mod:`feltcli.sync.workers` (worker processes,
:mod:`feltcli.sync.spill`), both through :mod:`feltcli.sync.store_writer`; which store is written
(new, continued, replaced) is :mod:`feltcli.sync.output`; the report is :mod:`feltcli.sync.report`.

- **One writer, sorted order.** Only the calling process writes the store, in sorted raw order (it
  holds the output's write lock, :mod:`feltcli.base.write_lock`: a second sync is refused). With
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
import shutil
import time
from collections.abc import Collection
from pathlib import Path

from feltcli.base.cores import usable_cores
from feltcli.base.defaults import BLOCK_FRAMES
from feltcli.base.disk_space import check_free_space
from feltcli.base.outputs import check_no_overlap
from feltcli.base.stop_signals import StopRequest
from feltcli.base.write_lock import WriteLock
from feltcli.frames.video import estimate_frame_count
from feltcli.lerobot.input_kind import require_kind
from feltcli.raw.episode import RawEpisode, find_episodes
from feltcli.raw.session import SharedStreams, needs_shared_streams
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
    rejected_report,
    stored_keys,
)
from feltcli.sync.in_process import run_in_process
from feltcli.sync.output import check_output_flags, open_output_store, output_exists
from feltcli.sync.report import ProgressCallback, Status, SyncProgress, SyncReport
from feltcli.sync.sharding import assign_shards
from feltcli.sync.spill import new_spill_folder
from feltcli.sync.store_writer import FrameEstimates, StoreWriter, stored_bytes_per_frame
from feltcli.sync.workers import run_workers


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
    stop: StopRequest | None = None,
) -> SyncReport:
    """Synchronize every episode folder of ``raw_dir`` into the replay buffer ``output``.

    ``workers`` processes decode and process episodes in parallel (1: all in this process);
    ``decode_threads`` per decoder (default: the cores shared out among the workers). Without
    ``resume`` or ``overwrite`` an existing ``output`` is refused. ``shard=(i, n)`` syncs only the
    i-th of n shares of the episodes (:mod:`feltcli.sync.sharding`: balanced by frames, stable as
    episodes are added); ``skip_names`` leaves out episodes that are already elsewhere. Returns the
    :class:`SyncReport`; user errors (bad folder, refused output, mismatching settings on resume)
    raise :class:`FeltError`. A ``stop`` asked for (a signal) ends the run after the episode being
    written, with :class:`~feltcli.base.stop_signals.Interrupted`: the store keeps every committed
    episode and ``resume`` continues it.
    """
    started = time.perf_counter()
    settings = _resolved(settings)
    options = _run_options(workers, block_frames, decode_threads)
    check_output_flags(resume=resume, overwrite=overwrite)
    raw_dir, output = Path(raw_dir), Path(output)
    require_kind(raw_dir, ("raw",), "a raw-data folder")  # a store's data/ and meta/ are no episodes
    check_no_overlap(output, [raw_dir, settings.mask], what="output store")
    with WriteLock(output, "felt sync"):  # one writer per output, before anything is touched
        episodes = _episodes_to_sync(raw_dir, shard, skip_names)
        if not episodes and not output_exists(output):  # nothing of this share is left
            seconds = time.perf_counter() - started
            return SyncReport(str(raw_dir), str(output), settings.to_dict(), workers, [], seconds, 0, shard)
        rb = open_output_store(output, settings, resume=resume, overwrite=overwrite)
        skipped, todo = _skipped_and_todo(rb, episodes)
        out = StoreWriter(rb, on_progress, {}, len(episodes))
        out.episodes_done = len(skipped)
        out.emit("start")
        reports, n_stored = _write_episodes(rb, raw_dir, output, todo, settings, out, options, stop)
        all_reports = {**skipped, **reports}
        return SyncReport(
            raw_dir=str(raw_dir),
            output=str(output),
            settings=settings.to_dict(),
            workers=workers,
            episodes=[all_reports[i] for i in sorted(all_reports)],
            seconds=time.perf_counter() - started,
            store_episodes=n_stored,
            shard=shard,
        )


def _resolved(settings: SyncSettings) -> SyncSettings:
    """The settings checked, the mask as an absolute path (it is recorded in the store)."""
    settings = settings.validate()
    if settings.mask is not None:
        settings = dataclasses.replace(settings, mask=str(Path(settings.mask).resolve()))
    return settings


def _run_options(workers: int, block_frames: int, decode_threads: int | None) -> RunOptions:
    return RunOptions(
        workers=workers,
        block_frames=block_frames,
        decode_threads=max(1, default_workers() // max(workers, 1))
        if decode_threads is None
        else decode_threads,
    ).validate()


def _episodes_to_sync(
    raw_dir: Path, shard: tuple[int, int] | None, skip_names: Collection[str]
) -> list[RawEpisode]:
    episodes = find_episodes(raw_dir)
    if shard is not None:
        episodes = shard_of(episodes, *shard)
    return [raw for raw in episodes if raw.name not in skip_names]


def _skipped_and_todo(
    rb: ReplayBuffer, episodes: list[RawEpisode]
) -> tuple[dict[int, EpisodeReport], list[tuple[int, RawEpisode]]]:
    """The reports of the episodes the store already holds (by position), and the others to sync."""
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
    return skipped, todo


def _write_episodes(
    rb: ReplayBuffer,
    raw_dir: Path,
    output: Path,
    todo: list[tuple[int, RawEpisode]],
    settings: SyncSettings,
    out: StoreWriter,
    options: RunOptions,
    stop: StopRequest | None = None,
) -> tuple[dict[int, EpisodeReport], int]:
    """Sync ``todo`` into ``rb`` (in this process or by workers), then close the store — or discard
    it when it is new and every episode was rejected, so that no empty store is left behind.
    Returns the episodes' reports and the number of episodes the store holds."""
    spill_dir: Path | None = None
    shared_dir: Path | None = None
    try:
        if needs_shared_streams(raw_dir, [raw.folder for _, raw in todo]):
            shared_dir = new_spill_folder(output)  # parsed session streams: beside the output, never in raw/
            options = dataclasses.replace(options, shared=SharedStreams.prepare(raw_dir, shared_dir))
        per_frame = stored_bytes_per_frame(settings.size, settings.image_codec)

        def check_space(frames: int) -> None:
            check_free_space(output, frames * per_frame, what=f"syncing {frames} frames")

        todo, refused = _with_the_stores_cameras(rb, todo, out)
        with FrameEstimates(out, [raw for _, raw in todo], check_space):
            if options.workers == 1 or len(todo) <= 1:
                reports = run_in_process(todo, settings, out, options, stop)
            else:
                spill_dir = new_spill_folder(output)
                reports = run_workers(todo, settings, out, options, spill_dir, stop)
            reports.update(refused)
            n_stored = rb.n_episodes
            if n_stored == 0 and not rb.published:
                rb.discard()
            else:
                rb.close()
    finally:
        for folder in (spill_dir, shared_dir):
            if folder is not None:
                shutil.rmtree(folder, ignore_errors=True)
    return reports, n_stored


def _with_the_stores_cameras(
    rb: ReplayBuffer, todo: list[tuple[int, RawEpisode]], out: StoreWriter
) -> tuple[list[tuple[int, RawEpisode]], dict[int, EpisodeReport]]:
    """The episodes whose cameras (and pads) give the keys the store's episodes have (a new store:
    the first episode's), and the others rejected with the difference: one store holds one set of keys."""
    recorded = [key for key in rb.keys() if not rb.is_added_key(key)]  # added keys: the store refuses
    expected = tuple(sorted(recorded)) if rb.n_episodes else None
    keep, refused = [], {}
    for index, raw in todo:
        keys = stored_keys(raw)
        if expected is None:
            expected = keys
        if keys is None or keys == expected:
            keep.append((index, raw))
            continue
        extra, missing = sorted(set(keys) - set(expected)), sorted(set(expected) - set(keys))
        what = "; ".join(
            part
            for part in (
                f"it adds {', '.join(extra)}" if extra else "",
                f"it lacks {', '.join(missing)}" if missing else "",
            )
            if part
        )
        report = EpisodeReport(
            name=raw.name,
            status="rejected",
            reason=f"{raw.folder}: its cameras do not give the store's keys ({what}): one store holds "
            "episodes of one camera set (sync the others into a store of their own)",
        )
        out.reject(report)
        refused[index] = report
    return keep, refused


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
    "Status",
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
