"""`felt sync`'s core entry point: the settings from a ``--config`` file and the flags, then one
process (all episodes, or ``--shard I/N`` of them) or, under ``torchrun``, this rank's share and
rank 0's merge (:mod:`feltcli.sync.sharded`).

The command line only parses, calls :func:`run_sync` and prints; a Python user can call the same.
"""

from __future__ import annotations

import json
import os
from collections.abc import Mapping
from pathlib import Path
from typing import TYPE_CHECKING, Any

from feltcli.base.defaults import BLOCK_FRAMES
from feltcli.base.errors import ConfigError, InputError
from feltcli.base.settings import field_names, reject_unknown
from feltcli.sync.dataset import default_workers, sync_dataset
from feltcli.sync.episode import SyncSettings
from feltcli.sync.report import ProgressCallback, SyncReport
from feltcli.sync.sharding import parse_shard

if TYPE_CHECKING:
    from feltcli.base.distributed import DistContext
    from feltcli.base.stop_signals import StopRequest


def settings_from(
    config: Path | None, flags: Mapping[str, Any], *, latencies: Mapping[str, float] | None = None
) -> SyncSettings:
    """Defaults ← the ``config`` JSON file ← ``latencies`` (a `felt latency` report's pooled
    estimates) ← ``flags`` (those given, i.e. not None). A per-episode ``meta.json`` still wins."""
    values: dict[str, Any] = {}
    if config is not None:
        try:
            values = json.loads(config.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise InputError(f"not a readable JSON settings file ({exc})", path=config) from exc
        if not isinstance(values, dict):
            raise ConfigError("the settings file must hold a JSON object", path=config)
        reject_unknown(values, field_names(SyncSettings), what="settings", path=config)
    values.update(latencies or {})
    values.update({k: v for k, v in flags.items() if v is not None})
    try:
        return SyncSettings(**values)
    except TypeError as exc:
        raise ConfigError(f"bad settings: {exc}", path=config) from exc


def launched_by_torchrun() -> bool:
    """Whether this process is one of several started by torchrun (each then syncs one share)."""
    return os.environ.get("WORLD_SIZE", "1") not in ("", "1")


def run_sync(
    raw_dir: str | os.PathLike[str],
    output: str | os.PathLike[str],
    settings: SyncSettings,
    *,
    workers: int | None = None,
    resume: bool = False,
    overwrite: bool = False,
    block_frames: int = BLOCK_FRAMES,
    decode_threads: int | None = None,
    shard: str | None = None,
    dist: DistContext | None = None,
    on_progress: ProgressCallback | None = None,
    stop: StopRequest | None = None,
) -> SyncReport | None:
    """`felt sync`: every episode (or ``shard`` ``"I/N"`` of them) in this process; with a torchrun
    ``dist`` of several ranks, this rank's share and rank 0's merge, reported on rank 0 (None on the
    others, which report nothing). ``workers`` None: one per core. ``stop``: one process only (see
    :func:`~feltcli.sync.dataset.sync_dataset`); under torchrun a signal stops every rank at once."""
    options: dict[str, Any] = {
        "workers": workers if workers is not None else default_workers(),
        "resume": resume,
        "overwrite": overwrite,
        "block_frames": block_frames,
        "decode_threads": decode_threads,
    }
    if dist is not None and dist.is_distributed:
        if shard is not None:
            raise ConfigError("--shard and torchrun exclude each other: each rank takes its share itself")
        from feltcli.sync.sharded import sync_across_ranks  # torch.distributed: only under torchrun

        report = sync_across_ranks(
            raw_dir, output, settings, dist=dist, **options, on_progress=on_progress if dist.is_main else None
        )
        return report if dist.is_main else None
    return sync_dataset(
        raw_dir,
        output,
        settings,
        **options,
        on_progress=on_progress,
        shard=None if shard is None else parse_shard(shard),
        stop=stop,
    )


__all__ = ["launched_by_torchrun", "run_sync", "settings_from"]
