"""Every moment a reader could look at a store while felt writes it, and kill -9 at any of them.

What a reader sees of a folder store changes only through a few file-system calls: ``os.replace``
(zarr's and feltcli's atomic writes end in it), ``os.rename`` (a key moved into ``data/``, a new store
moved into place), ``os.link`` (zarr's exclusive writes) and ``os.unlink`` / ``os.rmdir`` (chunks
deleted). (Chunk files past an array's shape are written in place, without any of these: no reader
looks there, so they change nothing a reader sees.)
:func:`snapshots_of` copies the store after each such call that touches it or the folder it is
built in (``<store>.partial``), so a test can hand every state a reader could have
seen to another loader (:func:`writes_counted` only counts them);
``python store_moments.py N STORE felt ARGS...`` runs the felt CLI and
SIGKILLs itself right after the N-th such call, or exits 3 if the command ends first
(``N:SIGTERM`` sends itself that signal instead and exits with the command's code).
:func:`kill_each` runs several such commands, each in a process of its own forked from
:mod:`helpers.forked_felt`'s server, which imported the commands' modules once (torch alone is
seconds of CPU per interpreter).
"""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

_CALLS = ("replace", "rename", "link", "unlink", "rmdir")


def _touches(folders: tuple[str, ...], args: tuple[object, ...], kwargs: dict[str, object]) -> bool:
    if kwargs.get("dir_fd") is not None:  # shutil.rmtree's fd-relative calls: inside the tree it removes
        return True
    paths = [os.path.abspath(a) + os.sep for a in args[:2] if isinstance(a, str | os.PathLike)]
    return any(path.startswith(folders) for path in paths)


@contextlib.contextmanager
def _after_each_write(folder: Path, action: Callable[[], None]) -> Iterator[None]:
    # the store, and the folder a new store is built in before it moves there
    folder_str = (os.path.abspath(folder) + os.sep, os.path.abspath(folder) + ".partial" + os.sep)
    originals = {name: getattr(os, name) for name in _CALLS}
    lock = threading.RLock()
    busy = threading.local()

    def wrap(name: str) -> Callable[..., object]:
        real = originals[name]

        def call(*args: object, **kwargs: object) -> object:
            if getattr(busy, "on", False):
                return real(*args, **kwargs)
            with lock:
                result = real(*args, **kwargs)
                if _touches(folder_str, args, kwargs):
                    busy.on = True
                    try:
                        action()
                    finally:
                        busy.on = False
                return result

        return call

    for name in _CALLS:
        setattr(os, name, wrap(name))
    try:
        yield
    finally:
        for name, real in originals.items():
            setattr(os, name, real)


@contextlib.contextmanager
def snapshots_of(store: Path, dest: Path) -> Iterator[list[Path]]:
    """Copy ``store`` into ``dest/0000``, ``dest/0001``, … after every write to it; yields the list."""
    snapshots: list[Path] = []
    ignore = shutil.ignore_patterns("*.partial", "*.tmp")

    def snapshot() -> None:
        if store.exists():
            target = dest / f"{len(snapshots):04d}" / store.name
            shutil.copytree(store, target, ignore=ignore)
            snapshots.append(target)

    with _after_each_write(store, snapshot):
        yield snapshots


@contextlib.contextmanager
def writes_counted(store: Path) -> Iterator[list[int]]:
    """Count the writes to ``store`` (the moments :func:`snapshots_of` would copy) without copying
    it; yields a one-item list that holds the count."""
    count = [0]

    def add_one() -> None:
        if store.exists():  # as snapshots_of: a moment is a state of the store a reader could open
            count[0] += 1

    with _after_each_write(store, add_one):
        yield count


def kill_each(runs: list[tuple[int | str, Path, list[str]]]) -> list[int]:
    """Run ``felt ARGS`` for each ``(N, STORE, ARGS)`` of ``runs`` as ``python store_moments.py N
    STORE felt ARGS`` does, one after the other, each forked from :mod:`helpers.forked_felt`'s server
    (which imported the commands' core modules once); the exit codes as :class:`subprocess.Popen`
    gives them (-9: killed by SIGKILL, 3: the command finished first). Each run's stderr goes to
    this process's (pytest shows it when the test fails)."""
    from helpers import forked_felt

    codes = []
    for n, store, args in runs:
        done = forked_felt.run(
            [__file__, str(n), str(store), "felt", *args], stdout=subprocess.DEVNULL, timeout=600
        )
        sys.stderr.write(done.stderr)
        codes.append(done.returncode)
    return codes


def main(argv: list[str]) -> None:
    """``N`` (SIGKILL at the N-th write) or ``N:SIGTERM`` (that signal, the command goes on and this
    exits with its code) or ``N:SIGTERM:SIGTERM`` (a second one at the next write)."""
    when, store, command = argv[0].split(":"), Path(argv[1]), argv[2:]
    kill_after = max(int(when[0]), 1)  # 0: at the first write, as 1
    signals = [getattr(signal, name) for name in when[1:]] or [signal.SIGKILL]
    count = [0]

    def count_and_signal() -> None:
        count[0] += 1
        if kill_after <= count[0] < kill_after + len(signals):
            os.kill(os.getpid(), signals[count[0] - kill_after])

    from feltcli.cli import main as felt

    assert command[0] == "felt"
    with _after_each_write(store, count_and_signal):
        try:
            felt(command[1:])
        except SystemExit as exc:
            if count[0] >= kill_after:  # signalled: the command's own exit code
                sys.exit(exc.code)
    sys.exit(3)  # the command finished before the N-th write


if __name__ == "__main__":
    main(sys.argv[1:])
