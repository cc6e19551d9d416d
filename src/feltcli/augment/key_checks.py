"""What ``felt augment`` does with the key it writes — new, resumed, complete or replaced — and every
refusal about it, naming the key and the flag that changes the decision."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Literal

from feltcli.augment.config import AUGMENT_ATTR, AugmentConfig
from feltcli.base.errors import ConfigError, StoreError
from feltcli.store.replay_buffer import ReplayBuffer


def is_added_key(rb: ReplayBuffer, key: str) -> bool:
    """Kept for scripts of feltcli 0.1: :meth:`ReplayBuffer.is_added_key`."""
    return rb.is_added_key(key)


def check_target_key(
    rb: ReplayBuffer, config: AugmentConfig
) -> Literal["new", "resume", "complete", "replace"]:
    """What to do with the output key; refusals name the key and the flag that changes the decision."""
    key = config.output_key
    if key == config.rgb_key:
        raise ConfigError(f"--key {key!r} is the RGB key; choose another name")
    if key not in rb:
        return "new"
    recorded = not rb.is_added_key(key)
    state = rb.key_state(key)
    if recorded:
        raise StoreError(
            f"already has recorded data under {key!r}; felt augment never modifies existing keys",
            path=rb.path,
            hint=f"write next to it with --key {key}_generated",
        )
    if config.overwrite:
        return "replace"
    if config.resume:
        return "complete" if state.complete else "resume"
    if state.complete:
        raise StoreError(
            f"key {key!r} already exists (written by an earlier felt augment)",
            path=rb.path,
            hint="pass --overwrite to replace it, or --key NAME to write another",
        )
    raise StoreError(
        f"key {key!r} is partly written ({state.rows_done}/{rb.n_steps} rows)",
        path=rb.path,
        hint="pass --resume to continue it or --overwrite to start again",
    )


def check_resumable(rb: ReplayBuffer, key: str, settings: dict[str, Any]) -> dict[str, Any]:
    """A key is continued only with the checkpoint and settings it was started with."""
    staged = rb.staged_key_attrs(key)  # a key being written, else the finished one
    recorded = (rb.key_attrs(key) if staged is None else staged).get(AUGMENT_ATTR)
    return check_recorded(recorded, key, settings, rb.path)


def check_recorded(recorded: Any, key: str, settings: dict[str, Any], path: Path) -> dict[str, Any]:
    if not isinstance(recorded, dict):
        raise StoreError(f"key {key!r} was not written by felt augment; cannot resume it", path=path)
    for name in ("checkpoint_sha256", "mode", "latent_pool", "precision", "rgb_key", "crop"):
        if recorded.get(name) != settings.get(name):
            raise StoreError(
                f"key {key!r} was started with {name}={recorded.get(name)!r}, "
                f"this run has {settings.get(name)!r}",
                path=path,
                hint="resume with the original settings, or pass --overwrite to start again",
            )
    return recorded
