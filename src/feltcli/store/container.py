"""Where a store is on disk: a ``.zarr`` folder or a ``.zarr.zip`` file, a new one built beside its path.

A new store is built in ``<path>.partial`` and moved to ``path`` in one rename (a zip is written
from that folder once, when the buffer is closed: a zip cannot rewrite its entries). Whatever felt
may delete or replace is recognised by the ``feltcli_version`` attribute it writes first.
"""

from __future__ import annotations

import json
import os
import re
import zipfile
from collections.abc import Callable, Iterable
from pathlib import Path
from typing import Any, Literal

import zarr

from feltcli.base.atomic_file import write_json_atomically, write_text_atomically
from feltcli.base.errors import StoreError

_ZARR_TEMPORARY = re.compile(r"\.[0-9a-f]{32}\.partial$")


def is_zip(path: Path) -> bool:
    return path.name.endswith(".zip")


def partial_folder(target: Path) -> Path:
    """Where a new store for ``target`` is built before it moves there."""
    return target.with_name(target.name + ".partial")


def is_felt_store(path: str | os.PathLike[str], *, layout: bool = True) -> bool:
    """Whether ``path`` is a replay buffer written by feltcli (a folder or a zip): its root attributes
    carry ``feltcli_version``. What ``--overwrite`` may replace. ``layout=False`` accepts a folder
    whose attributes are written but not yet its group (how a new store starts)."""
    path = Path(path)
    try:
        if path.is_dir():
            if layout and not (path / ".zgroup").is_file():
                return False
            attrs = json.loads((path / ".zattrs").read_text())
        elif path.is_file() and zipfile.is_zipfile(path):
            with zipfile.ZipFile(path) as zf:
                if ".zgroup" not in zf.namelist():
                    return False
                attrs = json.loads(zf.read(".zattrs"))
        else:
            return False
    except (OSError, ValueError, KeyError, zipfile.BadZipFile):
        return False
    return isinstance(attrs, dict) and "feltcli_version" in attrs


def refuse_a_plain_file(output: Path) -> None:
    """An output that is a file but no store felt wrote (a ``.zarr.zip`` of its own is one): said so,
    since neither ``--resume`` nor ``--overwrite`` would take it."""
    if output.is_file() and not is_felt_store(output):
        raise StoreError(
            "is a file, not a store felt wrote: neither --resume nor --overwrite applies to it",
            path=output,
            hint="choose another output path, or move the file away yourself",
        )


def is_unfinished_store(folder: Path) -> bool:
    """Whether ``folder`` is a store feltcli started building (or one it moved aside)."""
    return folder.is_dir() and not folder.is_symlink() and is_felt_store(folder, layout=False)


def ours_or_empty(folder: Path) -> bool:
    """An earlier run's unfinished or replaced store, or an empty folder: felt may delete it."""
    return is_unfinished_store(folder) or (folder.is_dir() and not any(folder.iterdir()))


def remove_stale_temporaries(folder: Path) -> None:
    """Delete the temporary files zarr's atomic writes leave behind when a process is killed."""
    for file in folder.rglob("*.partial"):
        if file.is_file() and _ZARR_TEMPORARY.search(file.name):
            file.unlink(missing_ok=True)


def zip_folder_store(folder: Path, zip_path: Path) -> None:
    """Zip a folder store into ``zip_path`` atomically (write a temporary file, then rename)."""
    tmp = zip_path.with_name(zip_path.name + ".tmp")
    with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_STORED, allowZip64=True) as zf:
        for file in sorted(folder.rglob("*")):
            if file.is_file():
                zf.write(file, file.relative_to(folder).as_posix())
    os.replace(tmp, zip_path)


def create_layout(folder: Path, root_attrs: dict[str, Any]) -> zarr.Group:
    """Make a new store's empty layout in ``folder``: root attributes, ``data/``, ``meta/episode_ends``."""
    # The attributes go first: a folder killed before the rest is still recognisably felt's own.
    folder.mkdir(parents=True)
    write_json_atomically(folder / ".zattrs", root_attrs)
    root = zarr.open_group(zarr.storage.LocalStore(folder), mode="a", zarr_format=2, attributes=root_attrs)
    root.require_group("data")
    meta = root.require_group("meta")
    meta.create_array(
        "episode_ends", shape=(0,), chunks=(4096,), dtype="int64", fill_value=0, compressors=None
    )
    return root


def open_root(target: Path, mode: Literal["r", "a"]) -> tuple[zarr.Group, Path | None]:
    """The root group of the existing store ``target``, and its folder (None for a zip, read in place)."""
    folder: Path | None = None
    try:
        if is_zip(target):
            if mode == "a":
                raise StoreError(
                    "a .zarr.zip store cannot be changed in place (a zip cannot rewrite its entries)",
                    path=target,
                    hint="write to a .zarr folder instead, or unzip this store first",
                )
            store: zarr.abc.store.Store = zarr.storage.ZipStore(target, mode="r")
        else:
            folder = target
            store = zarr.storage.LocalStore(target, read_only=(mode == "r"))
            if mode == "a":
                remove_stale_temporaries(target)
        root = zarr.open_group(store, mode="r" if mode == "r" else "r+")
    except StoreError:
        raise
    except Exception as exc:  # zarr raises a zoo of types for "not a store"; their words help nobody
        raise StoreError(
            "not a readable Zarr store (no Zarr group at its root, or a damaged one)",
            path=target,
            hint="felt reads replay buffers written by felt sync (or Diffusion Policy / UMI); "
            "felt inspect describes what a path holds",
        ) from exc
    return root, folder


def rewrite_array_metadata(
    path: Path, keys: Iterable[str], change: Callable[[dict[str, Any]], dict[str, Any]]
) -> None:
    """Rewrite the ``.zarray`` of each ``data/<key>`` of the format-2 store at ``path`` through ``change``.

    Only those files change (the chunks keep their bytes); a folder's are replaced one by one
    atomically, a zip is written anew beside the old one and renamed over it.
    """
    names = {f"data/{k}/.zarray" for k in keys}
    if not path.is_file():
        for name in sorted(names):
            file = path / name
            write_text_atomically(file, json.dumps(change(json.loads(file.read_text())), indent=2))
        return
    tmp = path.with_name(path.name + ".fixing")
    with zipfile.ZipFile(path) as old, zipfile.ZipFile(tmp, "w", allowZip64=True) as new:
        for info in old.infolist():
            data = old.read(info)
            if info.filename in names:
                data = json.dumps(change(json.loads(data)), indent=2).encode()
            new.writestr(info, data, compress_type=info.compress_type)
    os.replace(tmp, path)


__all__ = [
    "create_layout",
    "is_felt_store",
    "is_unfinished_store",
    "is_zip",
    "open_root",
    "ours_or_empty",
    "partial_folder",
    "remove_stale_temporaries",
    "rewrite_array_metadata",
    "zip_folder_store",
]
