"""A store's root made or found for a :class:`~feltcli.store.replay_buffer.ReplayBuffer`: a new store
built in ``<path>.partial``, the one an interrupted run was building, an existing one; and the move
of a new store to its path.

A new store only ever reaches its path whole, in one rename: when its first episode is committed, or
when the buffer is closed (always for a zip, which is written then from the folder, and for a store
that replaces another). A store it replaces stays as it is until then.
"""

from __future__ import annotations

import os
import shutil
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

import zarr

from feltcli.base.contained_paths import check_folders_writable
from feltcli.base.errors import StoreError
from feltcli.base.outputs import check_replaceable, remove_ours, replace_path
from feltcli.store.compressors import IMAGE_CODECS, make_compressor
from feltcli.store.container import (
    create_layout,
    is_felt_store,
    is_unfinished_store,
    is_zip,
    open_root,
    ours_or_empty,
    partial_folder,
    remove_stale_temporaries,
    zip_folder_store,
)
from feltcli.store.layout import EPISODE_ENDS, STAGING_GROUP, STORE_FORMAT, STORE_FORMAT_ATTR

Publish = Literal["first_episode", "close"]


@dataclass(frozen=True)
class StoreRoot:
    """A store's root group, where it is on disk, and for a new store when it moves to its path."""

    root: zarr.Group
    folder: Path | None  # None for a zip read in place
    image_codec: str
    publish: Publish | None = None  # a new store not yet at its path: when it moves there


def new_store(
    target: Path, *, overwrite: bool, attrs: Mapping[str, Any] | None, image_codec: str, visible: Publish
) -> StoreRoot:
    """An empty store built in ``<target>.partial`` (see :meth:`ReplayBuffer.create`)."""
    make_compressor(image_codec)  # validate early
    replacing = check_replaceable(target, allowed=overwrite, is_ours=is_felt_store, kind="store")
    folder = partial_folder(target)
    remove_ours(folder, ours_or_empty)
    from feltcli.base.version import __version__

    root_attrs = {
        "feltcli_version": __version__,
        STORE_FORMAT_ATTR: STORE_FORMAT,
        "feltcli_image_codec": image_codec,
        "episode_names": [],
        **(attrs or {}),
    }
    root = create_layout(folder, root_attrs)
    publish = "close" if replacing or is_zip(target) else visible
    return StoreRoot(root, folder, image_codec, publish)


def unfinished_store(target: Path) -> StoreRoot | None:
    """The new store an interrupted run was building for ``target`` (``<target>.partial``), or None."""
    folder = partial_folder(target)
    if not is_unfinished_store(folder) or not (folder / EPISODE_ENDS / ".zarray").is_file():
        return None  # none, or killed while its empty layout was made: nothing to continue
    root = zarr.open_group(zarr.storage.LocalStore(folder), mode="r+")
    remove_stale_temporaries(folder)
    replacing = target.exists() or target.is_symlink()
    publish = "close" if replacing or is_zip(target) else "first_episode"
    return StoreRoot(root, folder, stored_image_codec(root), publish)


def existing_store(target: Path, mode: Literal["r", "a"]) -> StoreRoot:
    """The existing store at ``target``, opened read-only (``"r"``) or for appending (``"a"``)."""
    if not target.exists():
        raise StoreError("no such store", path=target)
    if mode not in ("r", "a"):
        raise StoreError(f"unknown mode {mode!r}", path=target, hint="use 'r' or 'a'")
    if mode == "a" and target.is_dir():  # before anything in it is touched
        check_writable_folders(target)
    root, folder = open_root(target, mode)
    return StoreRoot(root, folder, stored_image_codec(root))


def check_writable_folders(folder: Path) -> None:
    """A store opened for writing whose groups or arrays are symlinks out of it is refused: felt's
    writes would land in a folder that is not the store's (reading through them is fine)."""
    groups = ["data", "meta", STAGING_GROUP]
    arrays = [
        f"{group}/{entry.name}"
        for group in groups
        if (folder / group).is_dir()
        for entry in os.scandir(folder / group)
    ]
    check_folders_writable(folder, [*groups, *arrays], within="the store")


def stored_image_codec(root: zarr.Group) -> str:
    """The image codec the store records (the default where it records none felt knows)."""
    image_codec = str(root.attrs.get("feltcli_image_codec", "jpegxl"))
    return image_codec if image_codec in IMAGE_CODECS else "jpegxl"


def move_to_path(folder: Path, target: Path) -> Path | None:
    """Move a new store from ``folder`` to ``target``; returns its folder now (None for a zip)."""
    if is_zip(target):
        zip_folder_store(folder, target)  # replaces an older zip in one rename
        shutil.rmtree(folder)
        return None
    # The store it replaces is moved aside, not deleted, until the new one is in place: a crash in
    # between leaves both (``--resume`` finishes the move).
    replace_path(folder, target, ours_or_empty)
    return target


__all__ = [
    "Publish",
    "StoreRoot",
    "existing_store",
    "move_to_path",
    "new_store",
    "stored_image_codec",
    "unfinished_store",
]
