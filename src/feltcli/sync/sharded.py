"""`felt sync` on many machines: under ``torchrun``, each rank syncs its share, then rank 0 merges.

``torchrun --nnodes M --nproc-per-node K -m feltcli sync raw/ out.zarr`` starts ``W = M·K`` copies.
Rank ``r`` syncs shard ``r/W`` of the episodes (:mod:`feltcli.sync.sharding`) into its own part store,
``out.zarr.parts/part-r-of-W.zarr`` (on a filesystem every node sees), with its ``--workers``
processes. When every rank is done, rank 0 merges the parts into ``out.zarr`` with the episodes
in name order, frames copied byte for byte (:func:`feltcli.store.merge.merge_stores`), which is the store
one process would have written; then the parts are deleted.

A rank that fails with a user error stops every rank with one message naming its share (rank 0
prints it); a rank that crashes is stopped by torchrun with the others. Either way the parts keep
what each rank had committed (every part is a valid store at every moment), and ``--resume`` syncs
only what is missing: each rank continues its part, skipping the episodes already merged into the
output, and rank 0 appends the new episodes to it.
"""

from __future__ import annotations

import shutil
import time
from dataclasses import replace
from functools import partial
from pathlib import Path
from typing import Any

from feltcli.base.distributed import DistContext, all_gather_object, run_everywhere, run_on_main
from feltcli.base.errors import StoreError
from feltcli.base.outputs import check_no_overlap, check_replaceable
from feltcli.base.write_lock import LOCK_SUFFIX, write_lock
from feltcli.store.merge import merge_stores
from feltcli.store.replay_buffer import ReplayBuffer, is_felt_store
from feltcli.sync.dataset import sync_dataset
from feltcli.sync.episode import EpisodeReport, SyncSettings
from feltcli.sync.report import ProgressCallback, SyncReport


def parts_folder(output: Path) -> Path:
    """Where the ranks' part stores are while a sharded sync runs."""
    return output.with_name(output.name + ".parts")


def part_path(output: Path, rank: int, world_size: int) -> Path:
    return parts_folder(output) / f"part-{rank:05d}-of-{world_size:05d}.zarr"


def _is_parts_folder(folder: Path) -> bool:
    return folder.is_dir() and all(
        is_felt_store(p, layout=False) or p.name.endswith(LOCK_SUFFIX) for p in folder.iterdir()
    )  # a part's lock file is left there when its rank was killed


def sync_across_ranks(
    raw_dir: str | Path,
    output: str | Path,
    settings: SyncSettings,
    *,
    dist: DistContext,
    workers: int = 1,
    resume: bool = False,
    overwrite: bool = False,
    block_frames: int | None = None,
    decode_threads: int | None = None,
    on_progress: ProgressCallback | None = None,
) -> SyncReport:
    """This rank's share of a sharded sync; rank 0 also merges. Rank 0's report covers every rank."""
    with write_lock(output, "felt sync", dist):  # the job's lock: rank 0 holds it, the others wait for it
        started = time.perf_counter()
        run = _ShardedSync(Path(raw_dir), Path(output), settings, dist, resume=resume, overwrite=overwrite)
        merged = run_on_main(dist, run.prepare)
        options = {"workers": workers, "decode_threads": decode_threads, "on_progress": on_progress}
        if block_frames is not None:
            options["block_frames"] = block_frames
        own = run_everywhere(dist, partial(run.sync_share, set(merged), options))
        every = all_gather_object(dist, [e.to_dict() for e in own.episodes], patient=True)
        n_stored = run_on_main(dist, run.merge)
        episodes = sorted((EpisodeReport.from_dict(e) for rank in every for e in rank), key=lambda e: e.name)
        skipped = [EpisodeReport(name=n, status="skipped", reason="already in the store") for n in merged]
        return replace(
            own,
            output=str(run.output),
            episodes=sorted([*episodes, *skipped], key=lambda e: e.name),
            seconds=time.perf_counter() - started,
            store_episodes=n_stored,
            shard=None,
        )


class _ShardedSync:
    """The three steps of a sharded sync: rank 0 prepares, every rank syncs its share, rank 0 merges."""

    def __init__(
        self,
        raw_dir: Path,
        output: Path,
        settings: SyncSettings,
        dist: DistContext,
        *,
        resume: bool,
        overwrite: bool,
    ):
        self.raw_dir, self.output, self.settings, self.dist = raw_dir, output, settings, dist
        self.resume, self.overwrite = resume, overwrite
        self.parts = parts_folder(output)

    def prepare(self) -> list[str]:
        """Rank 0, before any rank writes: the refusals, and the episodes the output already holds."""
        output, parts = self.output, self.parts
        check_no_overlap(output, [self.raw_dir, self.settings.mask], what="output store")
        exists = check_replaceable(
            output,
            allowed=self.resume or self.overwrite,
            is_ours=is_felt_store,
            kind="store",
            flag="--resume or --overwrite",
        )
        if parts.exists() and not _is_parts_folder(parts):
            raise StoreError(
                "is in the way of the part stores and was not made by felt", path=parts, hint="move it away"
            )
        if not self.resume and parts.exists():
            shutil.rmtree(parts)  # an earlier run's parts: this one starts again
        parts.mkdir(exist_ok=True)
        return ReplayBuffer.open(output).episode_names if exists and self.resume else []

    def sync_share(self, merged: set[str], options: dict[str, Any]) -> SyncReport:
        """Rank r syncs shard r/W into its part (a failure is reported as "rank r/W: …")."""
        dist = self.dist
        return sync_dataset(
            self.raw_dir,
            part_path(self.output, dist.rank, dist.world_size),
            self.settings,
            resume=True,  # a part is this rank's own: continued when an earlier run left it
            shard=(dist.rank, dist.world_size),
            skip_names=merged,
            **options,
        )

    def merge(self) -> int:
        """Rank 0: the parts merged into the output in name order, then deleted; the output's episodes."""
        parts, output = self.parts, self.output
        found = sorted(p for p in parts.iterdir() if p.name.endswith(".zarr") and (p / ".zgroup").is_file())
        if found:
            merge_stores(
                found,
                output,
                order="name",
                append=self.resume,
                overwrite=self.overwrite and not self.resume,
                record_sources=False,
            )
        shutil.rmtree(parts)
        return ReplayBuffer.open(output).n_episodes if output.exists() else 0


__all__ = ["part_path", "parts_folder", "sync_across_ranks"]
