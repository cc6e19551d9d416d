"""Where commands write: never over what is not theirs, never over an input, never leaving neither.

Every output path of every command goes through here:

- :func:`check_no_overlap` refuses an output that equals, contains or lies inside one of the
  command's inputs (``felt sync data/raw data --overwrite`` would have deleted the raw recordings).
- :func:`check_replaceable` refuses an existing output unless the command was given the flag that
  replaces it *and* the path is that command's own kind of output, recognised by felt's own marker
  (a store's ``feltcli_version`` attribute, a report's :data:`REPORT_MARKER`, a JSON report's
  ``"felt"`` entry, a run's ``config.json``): ``--overwrite`` on a folder of the user's own files is
  refused, not obeyed.
- :func:`replace_path` puts a finished new output in place: an existing one is moved aside to
  ``<path>.replaced`` first and deleted only once the new one is there, so a crash at any point
  leaves the old output, the new one, or both (the next run cleans up), never neither.

Every ``--json PATH`` takes ``-`` for stdout (:data:`STDOUT`): :func:`check_json_report` has
nothing to refuse then, and :func:`write_json_report` prints the report instead of writing a file
named ``-``. A command holds :func:`json_report_lock` on its ``--json`` file for the whole run, so a
second run naming the same file is refused at once, not after its work (one writer per output,
:mod:`feltcli.base.write_lock`).
"""

from __future__ import annotations

import json
import os
import shutil
import sys
from collections.abc import Callable, Iterable, Mapping
from contextlib import AbstractContextManager, nullcontext
from pathlib import Path
from typing import TYPE_CHECKING, Any

from feltcli.base.disk_space import DISK_FULL_ERRNOS
from feltcli.base.errors import ConfigError, StoreError
from feltcli.base.write_lock import write_lock

if TYPE_CHECKING:
    from feltcli.base.distributed import DistContext

STDOUT = "-"
"""The ``--json`` path that means stdout."""

REPORT_MARKER = "felt_report.json"
"""The file that makes a folder a felt report (``felt metrics --report``)."""


def _real(path: str | os.PathLike[str]) -> Path:
    return Path(os.path.realpath(os.path.abspath(path)))


def _within(inner: Path, outer: Path) -> bool:
    return inner == outer or outer in inner.parents


def check_no_overlap(
    output: str | os.PathLike[str], inputs: Iterable[str | os.PathLike[str] | None], *, what: str = "output"
) -> None:
    """Refuse an output that is, contains or lies inside any of ``inputs`` (symlinks resolved);
    ``-`` (stdout) is no path."""
    if is_stdout(output):
        return
    out = _real(output)
    for given in inputs:
        if given is None:
            continue
        inp = _real(given)
        if out == inp:
            problem = f"the {what} is the input {given}"
        elif _within(inp, out):
            problem = f"the {what} contains the input {given}"
        elif _within(out, inp):
            problem = f"the {what} lies inside the input {given}"
        else:
            continue
        raise ConfigError(problem, path=output, hint=f"write the {what} somewhere else")


def check_replaceable(
    path: str | os.PathLike[str],
    *,
    allowed: bool,
    is_ours: Callable[[Path], bool],
    kind: str,
    flag: str = "--overwrite",
) -> bool:
    """Whether ``path`` exists; if it does, refuse unless ``allowed`` (the flag was given) and it is ours.

    ``kind`` names the output in messages ("store", "report folder", "JSON report").
    """
    path = Path(path)
    if not (path.exists() or path.is_symlink()):
        return False
    if not allowed:
        raise StoreError(f"{kind} already exists", path=path, hint=f"pass {flag} to replace it")
    if not is_ours(path):
        raise StoreError(
            f"exists and is not a {kind} written by felt; {flag} only replaces felt's own outputs",
            path=path,
            hint="choose another path, or move this one away yourself",
        )
    return True


def remove_ours(path: Path, is_ours: Callable[[Path], bool]) -> None:
    """Delete ``path`` if it is felt's own (a link is unlinked, never followed); refuse anything else."""
    if path.is_symlink():
        path.unlink()
    elif not path.exists():
        return
    elif is_ours(path):
        shutil.rmtree(path) if path.is_dir() else path.unlink()
    else:
        raise StoreError(
            "is in the way of felt's output and was not made by felt",
            path=path,
            hint="move it away; felt puts a new output here before moving it into place",
        )


def aside_path(target: Path) -> Path:
    return target.with_name(target.name + ".replaced")


def replace_path(new: Path, target: Path, is_ours: Callable[[Path], bool]) -> None:
    """Move the finished ``new`` to ``target``; an existing ``target`` goes aside first, and only once
    ``new`` is in place is it deleted."""
    aside = aside_path(target)
    if target.exists() or target.is_symlink():
        remove_ours(aside, is_ours)
        os.rename(target, aside)
    os.rename(new, target)
    remove_ours(aside, is_ours)


# ---------------------------------------------------------------------- kinds of output
def is_felt_report(path: Path) -> bool:
    """A ``felt metrics --report`` folder: it holds :data:`REPORT_MARKER`."""
    return path.is_dir() and (path / REPORT_MARKER).is_file()


def is_felt_json_report(path: Path) -> bool:
    """A JSON report felt wrote: a JSON object with a ``"felt"`` entry (see :func:`write_json_report`)."""
    try:
        data = json.loads(path.read_text())
    except (OSError, ValueError, UnicodeDecodeError):
        return False
    return isinstance(data, dict) and isinstance(data.get("felt"), dict)


def is_stdout(path: str | os.PathLike[str] | None) -> bool:
    """Whether a ``--json`` path is ``-``, stdout."""
    return path is not None and os.fspath(path) == STDOUT


def check_json_report(
    path: str | os.PathLike[str] | None, *, allowed: bool, flag: str = "--overwrite"
) -> None:
    """Before any work: refuse a ``--json`` path that exists unless ``allowed`` and a felt JSON report
    (``-``, stdout, is always fine)."""
    if path is not None and not is_stdout(path):
        check_replaceable(path, allowed=allowed, is_ours=is_felt_json_report, kind="JSON report", flag=flag)


def json_report_lock(
    path: str | os.PathLike[str] | None, command: str, dist: DistContext | None = None
) -> AbstractContextManager[None]:
    """The write lock of a ``--json`` file, held by ``command`` from before its checks to after the
    report is written (under torchrun rank 0 holds it, as it writes the report); None and ``-``
    (stdout) take none."""
    if path is None or is_stdout(path):
        return nullcontext()
    return write_lock(path, command, dist)


def write_json_report(path: str | os.PathLike[str], payload: Mapping[str, Any], *, command: str) -> None:
    """Write ``payload`` with a ``"felt"`` entry (command, version) atomically (temporary file, rename);
    ``-`` prints it on stdout."""
    from feltcli.base.version import __version__

    data = {"felt": {"command": command, "version": __version__}, **payload}
    if is_stdout(path):
        sys.stdout.write(json.dumps(data, indent=2, default=str) + "\n")
        sys.stdout.flush()
        return
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    try:
        tmp.write_text(json.dumps(data, indent=2, default=str) + "\n")
        os.replace(tmp, path)
    except OSError as exc:
        tmp.unlink(missing_ok=True)
        if exc.errno in DISK_FULL_ERRNOS:  # the CLI's one line for a full disk names the report
            exc.filename = exc.filename or str(path)
            raise
        raise ConfigError(f"cannot write the JSON report ({exc})", path=path) from exc
