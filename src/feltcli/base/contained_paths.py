"""Paths named by a dataset's own metadata, kept inside that dataset.

A dataset is untrusted input (downloaded from a hub, shared between labs): a file name it carries
(a LeRobot ``data_path`` template, a raw ``meta.json`` mask, a run pointer) is joined onto its root
only when it is relative and stays inside by its own ``..`` steps (:func:`contained`), and a file
felt rewrites must not be a symlink out of it (:func:`check_writable`, :func:`escaping_links`).
Reading through a symlink is allowed: links to a shared copy of a file are how users and caches
save space, and reading one changes nothing.
"""

from __future__ import annotations

import os
from collections.abc import Iterable, Iterator
from pathlib import Path

from feltcli.base.errors import InputError


def contained(
    root: str | os.PathLike[str],
    name: str,
    *,
    what: str,
    within: str = "the dataset",
    hint: str | None = None,
) -> Path:
    """``root / name``, or an :class:`InputError` naming ``what`` when ``name`` is absolute or its
    ``..`` steps climb out of ``root`` (``what`` and ``within`` word the message:
    ``"meta/info.json data_path leads outside the dataset: '../x.parquet'"``)."""
    root = Path(root)
    if not isinstance(name, str) or not name or "\0" in name:
        raise InputError(f"{what} is not a file name: {name!r}", path=root)
    normal = os.path.normpath(name)
    if os.path.isabs(name) or normal == ".." or normal.startswith(".." + os.sep):
        raise InputError(
            f"{what} leads outside {within}: {name!r}",
            path=root,
            hint=hint or f"felt only reads and writes files inside {within}",
        )
    return root / name


def leads_outside(root: str | os.PathLike[str], path: str | os.PathLike[str]) -> Path | None:
    """Where ``path`` really is (symlinks followed) when that is outside ``root``, else None."""
    target = Path(path).resolve()
    return None if target.is_relative_to(Path(root).resolve()) else target


def check_writable(
    root: str | os.PathLike[str], path: str | os.PathLike[str], *, what: str, within: str = "the dataset"
) -> None:
    """Refuse to write ``path`` (a file of ``root``) when it, or a folder on the way, is a symlink
    leading outside ``root``: the write would change a file that is not the dataset's."""
    target = leads_outside(root, path)
    if target is not None:
        shown = os.path.relpath(os.path.abspath(path), os.path.abspath(root))
        raise InputError(
            f"{what} {shown} is a symlink leading outside {within} (to {target}); "
            "felt does not write through it",
            path=root,
            hint="replace the link by a copy of the file it points at (cp -L), then run again",
        )


def escaping_links(root: str | os.PathLike[str]) -> Iterator[tuple[Path, Path]]:
    """``(link, target)`` of every symlink under ``root`` that leads outside it (not followed)."""
    base = Path(root).resolve()
    for folder, dirs, files in os.walk(root):
        for name in sorted([*dirs, *files]):
            path = Path(folder) / name
            if path.is_symlink():
                target = path.resolve()
                if not target.is_relative_to(base):
                    yield path, target


def check_no_escaping_links(root: str | os.PathLike[str], *, within: str = "the dataset") -> None:
    """Refuse to rewrite ``root`` when any symlink in it leads outside (the first one is named)."""
    for link, target in escaping_links(root):
        check_writable(root, link, what="folder" if target.is_dir() else "file", within=within)


def check_folders_writable(
    root: str | os.PathLike[str], folders: Iterable[str], *, within: str = "the store"
) -> None:
    """Refuse to write into ``root`` when one of its ``folders`` (relative names; the ones a writer
    creates files in) is a symlink leading outside it. Cheaper than :func:`escaping_links` for a
    store of a million chunk files, whose chunk writes replace a file rather than write through it."""
    for name in folders:
        path = Path(root) / name
        if path.is_symlink():
            check_writable(root, path, what="folder", within=within)


__all__ = [
    "check_folders_writable",
    "check_no_escaping_links",
    "check_writable",
    "contained",
    "escaping_links",
    "leads_outside",
]
