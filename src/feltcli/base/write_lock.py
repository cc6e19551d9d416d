"""One writer per output: an advisory lock beside every output a command writes.

Two ``felt sync`` runs into one output used to interleave silently: one reported a store that was
missing chunks, the other died on a key the first had just moved. Every command that writes a
store, a key, a dataset or a run folder now holds :class:`WriteLock` on it for the whole run:

- the lock is a file **beside** the output, ``OUT.lock`` (a store is a folder that may not exist
  yet and is built as ``OUT.partial``, so the lock cannot live inside it; beside it, no loader
  that lists the store's keys ever sees it). It names the writer: command, pid, host, start time;
- it is taken with ``fcntl.flock`` on the open file *before anything is touched*, without waiting:
  a second writer is refused at once, naming the first (:class:`~feltcli.base.errors.OutputInUse`,
  a user error);
- the operating system releases a ``flock`` when its process ends however it ends (kill -9, a
  crash), so a lock file left behind is free: the next writer takes it over with a one-line note
  naming the writer that left it;
- a clean exit (success or a reported error) removes the file;
- it is re-entrant within a process (a sharded sync's rank 0 holds the output for the job and then
  merges into it), and under ``torchrun`` rank 0 alone takes it, before any rank goes on
  (:func:`write_lock`).

Readers take no lock. On a network filesystem ``flock`` excludes writers on other machines only
where the mount supports locking (NFSv4, NFSv3 with ``lockd``; not ``nolock``), see docs/scaling.md.
"""

from __future__ import annotations

import fcntl
import json
import os
import socket
import sys
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path
from typing import TYPE_CHECKING, Any

from feltcli.base.errors import OutputInUse

if TYPE_CHECKING:
    from feltcli.base.distributed import DistContext

LOCK_SUFFIX = ".lock"

_held: dict[Path, int] = {}
"""The locks this process holds (lock file → how many :class:`WriteLock` blocks hold it)."""


def lock_path(output: str | os.PathLike[str]) -> Path:
    """The lock file of ``output``: ``OUT.lock``, beside it (symlinks resolved: one output, one lock,
    whatever path names it)."""
    out = Path(os.path.realpath(os.path.abspath(output)))
    return out.with_name(out.name + LOCK_SUFFIX)


def describe_holder(record: dict[str, Any]) -> str:
    """``felt sync (pid 1234, started 12:03:07 on host node7)`` from a lock file's record."""
    started = record.get("started")
    when = "?"
    if isinstance(started, (int, float)):
        local = time.localtime(started)
        today = time.strftime("%Y%m%d") == time.strftime("%Y%m%d", local)
        when = time.strftime("%H:%M:%S" if today else "%Y-%m-%d %H:%M:%S", local)
    return (
        f"{record.get('command', 'an unknown command')} (pid {record.get('pid', '?')}, "
        f"started {when} on host {record.get('host', '?')})"
    )


def note(text: str) -> None:
    """A one-line note on stderr (a lock taken over); replaceable by a caller that shows notes itself."""
    sys.stderr.write(f"note: {text}\n")
    sys.stderr.flush()


class WriteLock:
    """Hold the write lock of ``output`` for a ``with`` block (see the module docstring).

    ``command`` names the writer in the refusal another writer gets ("felt sync").
    """

    def __init__(self, output: str | os.PathLike[str], command: str):
        self.output = Path(output)
        self.command = command
        self.path = lock_path(output)
        self._fd: int | None = None
        self._made: list[Path] = []  # parent folders the lock created (removed again if left empty)

    def __enter__(self) -> WriteLock:
        self.acquire()
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()

    def acquire(self) -> None:
        """Take the lock, or raise :class:`OutputInUse` naming the writer that holds it."""
        if self._fd is not None:
            return
        if self.path in _held:  # this process holds it already (an outer block)
            _held[self.path] += 1
            self._fd = -1
            return
        self._make_parents()
        while True:
            fd = os.open(self.path, os.O_RDWR | os.O_CREAT, 0o644)
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                holder = _holder_record(fd)
                os.close(fd)
                raise OutputInUse(
                    f"is being written by {describe_holder(holder) if holder else 'another felt process'}",
                    path=self.output,
                    hint=f"wait for it or stop it; the lock is {self.path}",
                ) from None
            if _same_file(fd, self.path):
                break
            os.close(fd)  # the holder removed the file between our open and our flock: open it anew
        left = _read_record(fd)
        if left:
            note(f"{self.output}: taking over the write lock left by {describe_holder(left)}{_gone(left)}")
        _write_record(fd, self.command)
        self._fd = fd
        _held[self.path] = 1

    def release(self) -> None:
        """Give the lock back; the outermost block of this process removes the file."""
        fd, self._fd = self._fd, None
        if fd is None:
            return
        _held[self.path] -= 1
        if _held[self.path] > 0:
            return
        del _held[self.path]
        try:
            self.path.unlink(missing_ok=True)  # while still locked: nobody takes an unlinked file
        finally:
            os.close(fd)
        for folder in self._made:  # the command wrote nothing there (refused, failed early)
            try:
                folder.rmdir()
            except OSError:
                break
        self._made = []

    def _make_parents(self) -> None:
        missing = [p for p in self.path.parents if not p.exists()]
        self.path.parent.mkdir(parents=True, exist_ok=True)
        self._made = missing  # deepest first


@contextmanager
def write_lock(
    output: str | os.PathLike[str], command: str, dist: DistContext | None = None
) -> Iterator[None]:
    """:class:`WriteLock` for one process, or for a torchrun job: rank 0 takes it and every rank
    waits for that (a refusal stops every rank, reported once by rank 0); the others never take it."""
    if dist is None or not dist.is_distributed:
        with WriteLock(output, command):
            yield
        return
    from feltcli.base.distributed import every_rank_agrees

    lock = WriteLock(output, command)
    with every_rank_agrees(dist):
        if dist.is_main:
            lock.acquire()
    try:
        yield
    finally:
        lock.release()


def _read_record(fd: int) -> dict[str, Any] | None:
    try:
        text = os.pread(fd, 64 * 1024, 0).decode("utf-8", "replace")
        record = json.loads(text) if text.strip() else None
    except (OSError, ValueError):
        return None
    return record if isinstance(record, dict) else None


HOLDER_RECORD_WAIT_S = 2.0
"""How long a refused writer waits for the holder's record: a holder writes it just after taking the
lock, so one that started a moment before is seen locked with the file still empty, or still naming
the writer that left it (two runs started at once)."""


def _holder_record(fd: int) -> dict[str, Any] | None:
    """The record of the process holding the lock on ``fd``, once it has written it (None: not
    within :data:`HOLDER_RECORD_WAIT_S`, or not readable)."""
    deadline = time.monotonic() + HOLDER_RECORD_WAIT_S
    while True:
        record = _read_record(fd)
        if record is not None and _is_live(record):
            return record
        if time.monotonic() >= deadline:
            return None
        time.sleep(0.01)


def _is_live(record: dict[str, Any]) -> bool:
    """Whether ``record`` may name the holder: its process exists, or it ran on another host."""
    pid = record.get("pid")
    return record.get("host") != socket.gethostname() or (isinstance(pid, int) and pid_alive(pid))


def _write_record(fd: int, command: str) -> None:
    record = {
        "command": command,
        "pid": os.getpid(),
        "host": socket.gethostname(),
        "started": time.time(),
        "argv": sys.argv,
    }
    data = (json.dumps(record) + "\n").encode()
    os.pwrite(fd, data, 0)  # then cut what a longer old record left: never empty in between
    os.ftruncate(fd, len(data))


def _same_file(fd: int, path: Path) -> bool:
    try:
        on_disk = os.stat(path)
    except FileNotFoundError:
        return False
    mine = os.fstat(fd)
    return (mine.st_dev, mine.st_ino) == (on_disk.st_dev, on_disk.st_ino)


def _gone(record: dict[str, Any]) -> str:
    """Why a lock nobody holds was left: its process is gone (this host), or it ran elsewhere."""
    return ", which no longer holds it" if _is_live(record) else ", a process that no longer exists"


def pid_alive(pid: int) -> bool:
    """Whether a process ``pid`` exists on this host (one of another user's counts as alive)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


__all__ = ["LOCK_SUFFIX", "WriteLock", "describe_holder", "lock_path", "note", "pid_alive", "write_lock"]
