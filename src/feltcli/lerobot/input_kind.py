"""What kind of input a path is — recognised by its files alone, before any command does any work.

A replay buffer, a LeRobot dataset, a raw-data folder, a `felt train` run folder, a runs folder,
a checkpoint: each command takes some of these, and given another one it says what the path is and
which command takes it ("out.zarr is a replay buffer, not a raw-data folder: felt sync reads raw
episode folders"), instead of failing inside a library with that library's words
(``GroupNotFoundError``, ``KeyError: 174812789``) or, worse, running on it (`felt sync` treating
a store's ``data/`` and ``meta/`` as episodes).

Only names are read (a folder's entries, a zip's central directory), never data. It lives here,
beside :mod:`feltcli.lerobot.readers`, which opens both stored formats: it must know LeRobot's
layout, and every command that reads data (sync and up) may import it.
"""

from __future__ import annotations

import os
import shlex
import zipfile
from pathlib import Path
from typing import Literal

from feltcli.base.errors import InputError
from feltcli.lerobot.paths import INFO_PATH

Kind = Literal["missing", "replay_buffer", "zarr3", "lerobot", "raw", "run", "runs", "checkpoint", "other"]

RUN_MARKERS = ("last.pt", "best.pt", "metrics.csv")
"""What `felt train` writes into a run folder beside its ``config.json`` (:mod:`feltcli.train.run_folder`)."""
RGB_VIDEO = "rgb.mp4"  # what makes a raw episode folder (docs/raw-format.md)

WHAT: dict[str, str] = {
    "missing": "does not exist",
    "replay_buffer": "a replay buffer",
    "zarr3": "a Zarr format 3 store",
    "lerobot": "a LeRobot dataset",
    "raw": "a raw-data folder",
    "run": "a felt train run folder",
    "runs": "a folder of felt train runs",
    "checkpoint": "a checkpoint file",
    "other": "not a recognised input",
}
TAKEN_BY: dict[str, str] = {
    "replay_buffer": "felt train, augment, metrics, inspect, select and merge read replay buffers",
    "zarr3": "felt reads Zarr format 2 stores (Diffusion Policy / UMI layout): write it again as format 2",
    "lerobot": "felt train, augment, metrics and inspect read LeRobot datasets",
    "raw": "felt sync reads raw episode folders: felt sync {path} OUT.zarr",
    "run": "pass its checkpoint, {run_best}",
    "runs": "pass a run's checkpoint, {latest_best} (or --runs-dir {path})",
    "checkpoint": "felt augment STORE --checkpoint {path} runs it",
}


def _zip_names(path: Path) -> list[str]:
    try:
        with zipfile.ZipFile(path) as zf:
            return zf.namelist()
    except (OSError, zipfile.BadZipFile):
        return []


def input_kind(path: str | os.PathLike[str]) -> Kind:
    """The kind of ``path``, from the names of its files ("other" when nothing matches)."""
    path = Path(path)
    if not path.exists():
        return "missing"
    if path.is_file():
        if path.suffix in (".pt", ".pth"):
            return "checkpoint"
        names = _zip_names(path)
        if ".zgroup" in names:
            return "replay_buffer"
        if "zarr.json" in names:
            return "zarr3"
        if any(name.endswith("/data.pkl") for name in names):  # torch.save's zip layout
            return "checkpoint"
        return "other"
    if (path / INFO_PATH).is_file():
        return "lerobot"
    if (path / ".zgroup").is_file():
        return "replay_buffer"
    if (path / "zarr.json").is_file():
        return "zarr3"
    if (path / "config.json").is_file() and any((path / m).exists() for m in RUN_MARKERS):
        return "run"
    if (path / "latest").is_symlink() or (path / "latest").is_file():
        return "runs"
    if (path / RGB_VIDEO).exists() or any(
        (child / RGB_VIDEO).exists() for child in _subfolders(path)
    ):
        return "raw"
    return "other"


def _subfolders(path: Path, limit: int = 64) -> list[Path]:
    """A few subfolders (a raw folder of 10,000 episodes is recognised by its first ones)."""
    out = []
    for entry in sorted(os.scandir(path), key=lambda e: e.name):
        if entry.is_dir() and not entry.name.startswith("."):
            out.append(Path(entry.path))
            if len(out) == limit:
                break
    return out


def require_kind(path: str | os.PathLike[str], accepted: tuple[Kind, ...], expected: str) -> Kind:
    """Refuse ``path`` if it is a recognised kind not in ``accepted``; ``expected`` names what was
    wanted ("a raw-data folder"). A missing path or one of no recognised kind passes: the reader
    that opens it names its own problem (a missing file, a damaged store)."""
    kind = input_kind(path)
    if kind in accepted or kind in ("missing", "other"):
        return kind
    shown = os.fspath(path).rstrip("/") or "/"
    advice = TAKEN_BY[kind].format(  # each path shell-quoted: the advice is pasted into a shell
        path=shlex.quote(shown),
        run_best=shlex.quote(f"{shown}/best.pt"),
        latest_best=shlex.quote(f"{shown}/latest/best.pt"),
    )
    raise InputError(f"is {WHAT[kind]}, not {expected}: {advice}", path=path)

