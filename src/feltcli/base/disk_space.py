"""Free space on an output's disk: the check before a large write, and what a run still needs.

A command about to write much (``felt sync``: frames × bytes per stored frame; ``felt augment``:
rows × the key's bytes per row) calls :func:`check_free_space` with its estimate. When the estimate
exceeds what is free it warns (a :class:`DiskSpaceWarning`, which the CLI prints as one yellow line)
and goes on: estimates are rough and space may be freed meanwhile. The estimate is remembered with
the free space at that moment, so that when the disk does fill, :func:`still_needed` tells roughly
how much more the run wants (the estimate less what the disk lost since).
"""

from __future__ import annotations

import errno
import os
import shutil
import warnings
from dataclasses import dataclass
from pathlib import Path

DISK_FULL_ERRNOS = frozenset({errno.ENOSPC, errno.EDQUOT})
"""The errors of a disk with no space left: full (``ENOSPC``), or the user's quota used up (``EDQUOT``)."""


class DiskSpaceWarning(UserWarning):
    """A large write is about to start on a disk with less free space than its estimate."""


@dataclass(frozen=True)
class SpaceEstimate:
    """``needed_bytes`` for a write to ``path``, made when ``free_bytes`` were free there."""

    path: Path
    needed_bytes: int
    free_bytes: int | None


_estimates: dict[Path, SpaceEstimate] = {}


def existing_ancestor(path: str | os.PathLike[str]) -> Path:
    """``path`` or its nearest ancestor that exists: the folder whose disk a new output lands on."""
    p = Path(os.path.abspath(path))
    while not p.exists() and p.parent != p:
        p = p.parent
    return p


def free_bytes(path: str | os.PathLike[str]) -> int | None:
    """Bytes free to this user on the file system ``path`` (or where it would be created) is on;
    None when it cannot be asked."""
    try:
        return shutil.disk_usage(existing_ancestor(path)).free
    except OSError:
        return None


def format_bytes(n: float) -> str:
    """``n`` bytes for a person: ``512 B``, ``3.4 MB``, ``1.2 GB`` (powers of 1000, as ``df -H``)."""
    for unit in ("B", "kB", "MB", "GB", "TB"):
        if abs(n) < 1000 or unit == "TB":
            return f"{n:.0f} {unit}" if unit == "B" else f"{n:.1f} {unit}"
        n /= 1000
    raise AssertionError("unreachable")


def check_free_space(path: str | os.PathLike[str], needed_bytes: int, *, what: str) -> SpaceEstimate:
    """Remember that writing ``what`` to ``path`` needs about ``needed_bytes``; warn (a
    :class:`DiskSpaceWarning`, stack level of the caller's caller) when that is more than is free."""
    target = Path(os.path.abspath(path))
    estimate = SpaceEstimate(target, max(int(needed_bytes), 0), free_bytes(target))
    _estimates[target] = estimate
    if estimate.free_bytes is not None and estimate.needed_bytes > estimate.free_bytes:
        warnings.warn(
            DiskSpaceWarning(
                f"{path}: {what} needs about {format_bytes(estimate.needed_bytes)} but only "
                f"{format_bytes(estimate.free_bytes)} is free on its disk; it may stop when the disk is "
                "full (nothing written is lost)"
            ),
            stacklevel=3,
        )
    return estimate


def still_needed(path: str | os.PathLike[str]) -> int | None:
    """Roughly the bytes a run into ``path`` still needs: its :func:`check_free_space` estimate less
    what the disk lost since (None when no estimate was made)."""
    estimate = _estimates.get(Path(os.path.abspath(path)))
    if estimate is None:
        return None
    now = free_bytes(estimate.path)
    used = 0 if estimate.free_bytes is None or now is None else max(estimate.free_bytes - now, 0)
    return max(estimate.needed_bytes - used, 0)


def forget_estimates() -> None:
    """Drop every remembered estimate (tests; a long-lived Python process running many commands)."""
    _estimates.clear()


__all__ = [
    "DISK_FULL_ERRNOS",
    "DiskSpaceWarning",
    "SpaceEstimate",
    "check_free_space",
    "existing_ancestor",
    "forget_estimates",
    "format_bytes",
    "free_bytes",
    "still_needed",
]
