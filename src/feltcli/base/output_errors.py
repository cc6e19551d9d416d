"""An operating-system error on an output (a full disk, a read-only folder, …) as one line for a person.

The core leaves such an :class:`OSError` as it is (with its file name where the system gives one);
the CLI turns it into one red line with :func:`describe_os_error`:

- the disk is full (``ENOSPC``, or ``EDQUOT`` for a quota): exit code 1 (:data:`DISK_FULL_EXIT_CODE`),
  naming the output, the space free on its disk, roughly what the run still needs
  (:func:`feltcli.base.disk_space.still_needed`), that nothing already written is lost and the
  command that continues (a run that failed before it had anything to resume,
  :class:`NothingToResume`, is started again with the same command instead);
- the output cannot be written there (read-only file system, permission denied, a path component
  that is a file, …): exit code 2, like every user error, naming the path and the cause.

Any other :class:`OSError` is not described (None): it shows its traceback.
"""

from __future__ import annotations

import errno
import os
import re
import shlex
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from feltcli.base.disk_space import DISK_FULL_ERRNOS, format_bytes, free_bytes, still_needed
from feltcli.base.errors import USER_ERROR_EXIT_CODE

DISK_FULL_EXIT_CODE = 1
"""The exit code of a run stopped by a full disk: it did not finish, and is continued, not fixed."""
OUTPUT_ERRNOS = frozenset(
    {errno.EROFS, errno.EACCES, errno.EPERM, errno.ENOTDIR, errno.EEXIST, errno.EISDIR, errno.ENAMETOOLONG,
     errno.EFBIG, errno.ELOOP}
)  # fmt: skip
"""The errors of an output that cannot be written where it was asked for: the user's to fix."""


class NothingToResume(Exception):
    """A run's output failed (a full disk, …) before it had written anything ``--resume`` continues
    (``felt train`` before its first ``last.pt``), and what it had written was removed: the same
    command starts it again, and nothing in ``path`` blocks that. Raised from the :class:`OSError`."""

    def __init__(self, path: str | os.PathLike[str]):
        super().__init__(f"{path}: nothing to resume yet")
        self.path = Path(path)


@dataclass(frozen=True)
class OutputTarget:
    """What a command writes (``path``), the command line it was run with (``argv``, without the
    program name), whether it has ``--resume``, whether the failed run had anything for it to
    continue (``started``) and the command's own resume arguments where they are not ``argv`` with
    ``--resume`` (``resume_argv``): what a failure's line names and suggests."""

    path: Path | None
    argv: tuple[str, ...] = ()
    resumable: bool = False
    started: bool = True
    resume_argv: tuple[str, ...] | None = None

    def continue_command(self) -> str:
        """The command that continues the run: the same, with ``--resume`` (for ``--overwrite``:
        ``--resume`` continues the store it was building beside the old one), or run again."""
        args = list(self.argv)
        if self.resumable and self.started and self.resume_argv is not None:
            args = list(self.resume_argv)
        elif self.resumable and self.started:
            args = [a for a in args if a != "--overwrite"]
            if "--resume" not in args:
                args.append("--resume")
        return shlex.join(["felt", *args])


_TEMPORARY = (
    re.compile(r"^\.(?P<name>.+)\.\d+\.tmp$"),  # base.atomic_file
    re.compile(r"^\.(?P<stem>.+)\.\d+\.partial(?P<suffix>\.[^.]*)?$"),  # view's files
)


def shown_path(filename: str | os.PathLike[str]) -> str:
    """``filename`` as a person knows it: a temporary felt writes beside a target named as its target."""
    path = Path(filename)
    for pattern in _TEMPORARY:
        match = pattern.match(path.name)
        if match:
            groups = match.groupdict()
            name = groups.get("name") or (groups["stem"] + (groups.get("suffix") or ""))
            return str(path.with_name(name))
    return str(path)


def _chain(exc: BaseException) -> list[BaseException]:
    """``exc`` and what it was raised from or while handling, outermost first."""
    seen: list[BaseException] = []
    current: BaseException | None = exc
    while current is not None and all(current is not s for s in seen):
        seen.append(current)
        current = current.__cause__ or current.__context__
    return seen


def os_error_in(exc: BaseException) -> OSError | None:
    """The :class:`OSError` that ``exc`` is or was raised from (a worker's failure re-raised by its
    pool, a library's error wrapping the system's), or None."""
    return next((e for e in _chain(exc) if isinstance(e, OSError) and e.errno is not None), None)


def output_failure_in(exc: BaseException) -> OSError | None:
    """The :class:`OSError` behind ``exc`` when it is one :func:`describe_os_error` tells in one line
    (a full disk, an output that cannot be written there), else None."""
    cause = os_error_in(exc)
    return cause if cause is not None and cause.errno in DISK_FULL_ERRNOS | OUTPUT_ERRNOS else None


def nothing_to_resume(exc: BaseException) -> bool:
    """Whether ``exc`` is or wraps a :class:`NothingToResume`."""
    return any(isinstance(e, NothingToResume) for e in _chain(exc))


def _inside(filename: str | os.PathLike[str], output: Path) -> bool:
    """Whether ``filename`` is in ``output`` or in what is built beside it (``OUT.partial``)."""
    path, out = os.path.abspath(filename), os.path.abspath(output)
    return any(path == o or path.startswith(o + os.sep) for o in (out, out + ".partial"))


def _file_in_the_way(path: Path) -> Path | None:
    """The first ancestor of ``path`` that exists and is not a folder."""
    for parent in reversed(path.parents):
        if parent.exists() and not parent.is_dir():
            return parent
    return None


def _cause(exc: OSError, path: Path | None) -> str:
    code = exc.errno
    if code == errno.EROFS:
        return "the file system is read-only"
    if code in (errno.EACCES, errno.EPERM):
        return "permission denied"
    if code == errno.ENOTDIR:
        blocker = None if path is None else _file_in_the_way(path)
        return f"{blocker} is a file, not a folder" if blocker else "a part of the path is not a folder"
    if code == errno.EEXIST and path is not None and path.exists() and not path.is_dir():
        return "is a file where a folder is needed"
    if code == errno.EISDIR:
        return "is a folder where a file is needed"
    return (exc.strerror or os.strerror(code or 0)).lower()


def describe_os_error(exc: OSError, target: OutputTarget | None) -> tuple[str, int] | None:
    """The one line (without "error:") and the exit code for ``exc`` met while writing ``target``;
    None for an error that is neither a full disk nor an output that cannot be written."""
    filename = exc.filename if isinstance(exc.filename, (str, os.PathLike)) else None
    output = target.path if target is not None else None
    if exc.errno in DISK_FULL_ERRNOS:
        # a failed write names no file, or a chunk inside the output: the output is named; a file
        # of its own (a --json report) is named
        if filename and not (output is not None and _inside(filename, output)):
            where = shown_path(filename)
        else:
            where = str(output) if output is not None else "the output"
        free = free_bytes(filename or output or ".")
        needs = None if output is None else still_needed(output)
        facts = [f"{format_bytes(free)} free" if free is not None else "free space unknown"]
        if needs:
            facts.append(f"the run needs about {format_bytes(needs)} more")
        what = "a disk quota is used up" if exc.errno == errno.EDQUOT else "the disk is full"
        command = target.continue_command() if target is not None else "the same command"
        if target is not None and not target.started:
            return (
                f"{where}: {what} ({'; '.join(facts)}) before the run saved anything to resume; what it "
                f"wrote was removed and nothing blocks a new start: free some space, then start it "
                f"again with {command}",
                DISK_FULL_EXIT_CODE,
            )
        return (
            f"{where}: {what} ({'; '.join(facts)}); nothing already written is lost: "
            f"free some space, then run {command}",
            DISK_FULL_EXIT_CODE,
        )
    if exc.errno in OUTPUT_ERRNOS:
        shown = shown_path(filename) if filename else (str(output) if output is not None else None)
        cause = _cause(exc, Path(filename) if filename else output)
        return (f"{shown}: {cause}" if shown else cause), USER_ERROR_EXIT_CODE
    return None


def target_for(
    argv: Sequence[str],
    output: str | os.PathLike[str] | None,
    *,
    resumable: bool,
    started: bool = True,
    resume_argv: Sequence[str] | None = None,
) -> OutputTarget:
    """The :class:`OutputTarget` of a command run as ``felt ARGV`` writing ``output``."""
    resume = None if resume_argv is None else tuple(resume_argv)
    return OutputTarget(None if output is None else Path(output), tuple(argv), resumable, started, resume)


__all__ = [
    "DISK_FULL_ERRNOS",
    "DISK_FULL_EXIT_CODE",
    "OUTPUT_ERRNOS",
    "NothingToResume",
    "OutputTarget",
    "describe_os_error",
    "nothing_to_resume",
    "os_error_in",
    "output_failure_in",
    "shown_path",
    "target_for",
]
