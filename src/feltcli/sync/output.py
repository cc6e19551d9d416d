"""Which store a sync writes into: a new one, the one an interrupted run was writing, or the output
itself continued (``--resume``) or replaced (``--overwrite``).

- no output: a new store (its ``sync_settings`` and codec recorded);
- an existing output without ``--resume`` or ``--overwrite``: refused;
- ``--overwrite``: a new store that replaces the output once it is there (:meth:`ReplayBuffer.create`);
- ``--resume``: what an interrupted run was still building beside the output (a new store, a
  replacement, a zip), else the output itself, opened for appending; refused when its settings are
  not the ones asked for now, since a store must hold one synchronization.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from feltcli.base.errors import ConfigError, StoreError
from feltcli.store.container import refuse_a_plain_file
from feltcli.store.replay_buffer import ReplayBuffer
from feltcli.sync.episode import SyncSettings


def output_exists(output: Path) -> bool:
    return output.exists() or output.is_symlink()


def check_output_flags(*, resume: bool, overwrite: bool) -> None:
    if resume and overwrite:
        raise ConfigError("--resume and --overwrite exclude each other", hint="pick one")


def open_output_store(output: Path, settings: SyncSettings, *, resume: bool, overwrite: bool) -> ReplayBuffer:
    """The store this run writes into, by the policy of the module docstring."""
    exists = output_exists(output)
    if exists:
        refuse_a_plain_file(output)  # with any flag: neither would take it
    if exists and not (resume or overwrite):
        raise StoreError(
            "output already exists",
            path=output,
            hint="pass --resume to continue it or --overwrite to replace it",
        )
    unfinished = ReplayBuffer.open_unfinished(output) if resume else None
    if unfinished is None and not (exists and resume):
        return ReplayBuffer.create(
            output,
            overwrite=overwrite,
            attrs={
                "sync_settings": settings.to_dict(),
                "feltcli_image_codec": settings.image_codec,
                "sync_episodes": {},
            },
            image_codec=settings.image_codec,
        )
    rb = unfinished if unfinished is not None else ReplayBuffer.open(output, "a")
    _check_same_settings(rb, output, settings.to_dict())
    return rb


def _check_same_settings(rb: ReplayBuffer, output: Path, wanted: dict[str, Any]) -> None:
    stored = rb.attrs.get("sync_settings")
    if not isinstance(stored, dict):
        raise StoreError(
            "is not a store written by felt sync (it has no sync_settings)",
            path=output,
            hint="use --overwrite",
        )
    diff = settings_mismatch(stored, wanted)
    if diff:
        raise StoreError(
            "cannot resume: the store was synced with other settings (" + "; ".join(diff) + ")",
            path=output,
            hint="re-run with the stored settings, or pass --overwrite to start again",
        )


def settings_mismatch(stored: dict[str, Any], wanted: dict[str, Any]) -> list[str]:
    """One ``"key: stored …, now …"`` line per setting that differs (``wanted`` as JSON would store it)."""
    keys = sorted(set(stored) | set(wanted))
    norm = json.loads(json.dumps(wanted))
    return [
        f"{k}: stored {stored.get(k)!r}, now {norm.get(k)!r}" for k in keys if stored.get(k) != norm.get(k)
    ]


__all__ = ["check_output_flags", "open_output_store", "output_exists", "settings_mismatch"]
