"""`felt augment` on a replay buffer (Zarr): its frame source and its key target.

The frames are the store's RGB key (``--rgb-key``, default ``camera0_rgb``); the key is added to the
store itself (a folder) or to a copy of it at ``--output`` (required for a ``.zarr.zip``), built in
``feltcli_staging/<key>`` and moved into ``data/`` when complete (:meth:`ReplayBuffer.add_key`).
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from feltcli.augment.config import COPY_ATTR, AugmentConfig, AugmentProgress, ProgressCallback
from feltcli.augment.key_checks import check_target_key
from feltcli.base.errors import ConfigError, InputError, StoreError
from feltcli.base.outputs import check_no_overlap
from feltcli.store.replay_buffer import KeyWriter, ReplayBuffer


def recognises(path: Path) -> bool:
    """Anything that is not another format's is taken for a replay buffer (its own errors say why not)."""
    return True


def open_format(path: Path, config: AugmentConfig) -> tuple[AugmentConfig, ZarrFrames, ZarrTarget]:
    source = ReplayBuffer.open(path, "r")
    frames = ZarrFrames(source, config.rgb_key)
    target = ZarrTarget(source, config)
    return config, frames, target


@dataclass
class ZarrFrames:
    """The RGB key of a store, as the pipeline reads it: whole blocks of rows."""

    rb: ReplayBuffer
    key: str
    max_readers = 8  # zarr reads blocks independently: as many threads as --read-workers asks

    def __post_init__(self) -> None:
        rb, key = self.rb, self.key
        if key not in rb:
            raise InputError(
                f"has no RGB key {key!r}",
                path=rb.path,
                hint=f"keys: {', '.join(rb.keys()) or 'none'}; choose one with --rgb-key",
            )
        if not rb.key_state(key).complete:
            raise InputError(f"RGB key {key!r} is only partly written", path=rb.path)
        shape, dtype = rb.row_shape(key), rb.dtype(key)
        if len(shape) != 3 or shape[-1] != 3 or dtype != np.uint8:
            raise InputError(
                f"{key!r} holds {dtype} rows of shape {shape}, not uint8 RGB images (H, W, 3)",
                path=rb.path,
                hint="pass the camera key with --rgb-key",
            )
        if rb.n_steps == 0:
            raise InputError("the store has no steps to augment", path=rb.path)

    @property
    def path(self) -> Path:
        return self.rb.path

    @property
    def n_rows(self) -> int:
        return self.rb.n_steps

    @property
    def frame_hw(self) -> tuple[int, int]:
        shape = self.rb.row_shape(self.key)
        return int(shape[0]), int(shape[1])

    @property
    def synced(self) -> bool:
        # Square frames are a synced store's: the model sees them exactly as train did. Other frames
        # are centre-cropped and resized to the synced size first, like camera frames in the online API.
        height, width = self.frame_hw
        return height == width

    def settings(self) -> dict[str, Any]:
        return {}

    def set_frame_size(self, size: int) -> None:
        """Stored frames go to the model as they are (non-square ones: see :attr:`synced`)."""

    def read(self, start: int, stop: int) -> np.ndarray:
        return self.rb.read(self.key, start, stop)

    def close(self) -> None:
        self.rb.close()


class ZarrTarget:
    """The store (a folder) or a copy of it at ``--output``, holding the key while it is built."""

    format = "zarr"

    def __init__(self, source: ReplayBuffer, config: AugmentConfig):
        self.source = source
        self.config = config
        self.path = Path(config.output) if config.output is not None else source.path

    def check(self, config: AugmentConfig) -> None:
        """Refusals about the key before anything is written (e.g. recorded data under it)."""
        if config.output is None or config.output_key in self.source:
            check_target_key(self.source, config)

    def open(self, config: AugmentConfig, progress: ProgressCallback | None) -> tuple[ReplayBuffer, int]:
        return _open_output(self.source, config, config.output_key if config.overwrite else None, progress)

    def recorded(self) -> dict[str, Any]:  # pragma: no cover - open() never returns None here
        return {}

    def finish(self, rb: ReplayBuffer, writer: KeyWriter) -> None:
        writer.finish()

    def close(self, rb: ReplayBuffer | None, key: str) -> dict[str, Any]:
        assert rb is not None
        attrs = rb.key_attrs(key)
        rb.close()  # a .zarr.zip output is zipped now
        return attrs


def _same_path(a: Path, b: Path) -> bool:
    return os.path.abspath(a) == os.path.abspath(b)


def _open_output(
    source: ReplayBuffer, config: AugmentConfig, skip_key: str | None, progress: ProgressCallback | None
) -> tuple[ReplayBuffer, int]:
    """The store to add the key to: the source itself (a folder), or a copy of it at ``config.output``.

    A copy takes every complete key of the source through :meth:`ReplayBuffer.copy_to`, block by
    block, built beside the output (``OUTPUT.partial``) and moved there once complete (an output it
    replaces goes only then), so an existing output folder is always a finished copy and
    ``--resume`` can continue its key. A ``.zarr.zip`` output is zipped when the run finishes; it
    cannot be resumed (a zip cannot be changed in place), so an interrupted zip output starts again.
    """
    if config.output is None:
        if source.path.name.endswith(".zip"):
            raise StoreError(
                "a .zarr.zip store cannot be changed in place (a zip cannot rewrite its entries)",
                path=source.path,
                hint="pass --output NEW.zarr (or .zarr.zip): a copy of the store plus the new key goes there",
            )
        return ReplayBuffer.open(source.path, "a"), 0
    out = Path(config.output)
    if _same_path(out, source.path):
        raise ConfigError("--output is the input store; drop --output to write in place", path=out)
    check_no_overlap(out, [source.path], what="--output store")
    is_zip = out.name.endswith(".zip")
    if is_zip and config.resume:
        raise ConfigError(
            "a .zarr.zip output cannot be resumed (it is zipped once, at the end)",
            path=out,
            hint="write a .zarr folder output to be able to --resume, or re-run without --resume",
        )
    if out.exists():
        if config.resume and not is_zip:
            rb = ReplayBuffer.open(out, "a")
            copied = rb.attrs.get(COPY_ATTR, {})
            if not isinstance(copied, dict) or copied.get("n_steps") != source.n_steps:
                raise StoreError(
                    "--output exists but is not a copy of this store made by felt augment",
                    path=out,
                    hint="pass --overwrite to replace it, or choose another --output",
                )
            return rb, 0
        if not config.overwrite:
            raise StoreError(
                "output store already exists",
                path=out,
                hint="pass --resume to continue its key, --overwrite to replace it, or another --output",
            )
    episode_keys = [k for k in source.keys() if not source.is_added_key(k) and k != skip_key]
    added_keys = [k for k in source.keys() if source.is_added_key(k) and k != skip_key]
    if progress:
        progress(AugmentProgress("copy", 0, source.n_episodes + len(added_keys), 0))
    rb = source.copy_to(out, keys=episode_keys, overwrite=config.overwrite)
    for i, key in enumerate(added_keys):
        _copy_added_key(source, rb, key)
        if progress:
            progress(
                AugmentProgress("copy", source.n_episodes + i + 1, source.n_episodes + len(added_keys), 0)
            )
    rb.update_attrs({COPY_ATTR: {"source": str(source.path), "n_steps": source.n_steps, "complete": True}})
    if is_zip:  # zipped once, when the run ends: the key is added before
        return rb, source.n_episodes
    rb.close()
    return ReplayBuffer.open(out, "a"), source.n_episodes


def _copy_added_key(source: ReplayBuffer, dest: ReplayBuffer, key: str) -> None:
    """Copy a key written by add_key (an earlier augment) with its attributes and completion marker."""
    attrs = source.public_key_attrs(key)
    chunk = source.chunk_rows(key)
    writer = dest.add_key(
        key, row_shape=source.row_shape(key), dtype=source.dtype(key), chunk_rows=chunk, attrs=attrs
    )
    block = chunk * max(1, 256 // chunk)
    for _, rows in source.iter_blocks(key, block):
        writer.append(rows)
    writer.finish()
