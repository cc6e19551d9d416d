"""`felt` and `torchrun` commands in processes of their own, forked from one server per test process
that imported torch and felt's core modules once.

An interpreter that imports torch spends 2 s of CPU on it (4 s for ``felt train``, whose AdamW
imports ``torch._dynamo``), and the suite's signal, kill -9 and torchrun tests start dozens of
commands. :func:`start` hands each command to :mod:`multiprocessing`'s fork server (started once,
with :data:`PRELOAD` imported); the command is still a process of its own, with its own pid, signals,
exit code (minus the signal number when a signal ended it, as :class:`subprocess.Popen` says),
environment, working folder and session, and its own stdout and stderr. What it does not share with
a new interpreter: the modules of :data:`PRELOAD` are imported already (``feltcli.cli`` and the
command modules are not: they make their rich consoles from the environment as they are imported),
and the interpreter ends without running ``atexit`` handlers (as every multiprocessing child).
A torchrun command (``argv[0] == "torchrun"``) runs torchrun's own ``main``; with
:func:`helpers.torchrun_launch.torchrun`'s arguments its workers are forked from it in turn. A
``SCRIPT.py`` (:mod:`helpers.store_moments`) runs as ``python SCRIPT.py ARGS`` would run it.

Where the new interpreter is the behaviour checked (import costs, the first use of a deprecated
path, a refusal whose messages are torchrun's), tests start ``python -m feltcli`` themselves.
"""

from __future__ import annotations

import atexit
import multiprocessing
import os
import runpy
import signal
import subprocess
import sys
import threading
from collections.abc import Mapping, Sequence
from functools import cache
from multiprocessing import reduction
from pathlib import Path
from typing import Any

PRELOAD = (
    "torch",
    "torch._dynamo",
    "torch.distributed.run",
    "feltcli.train.loop",
    "feltcli.augment.run",
    "feltcli.sync.sharded",
    "feltcli.lerobot.export",
)
"""What the fork server imports before it forks a command (torch._dynamo: AdamW imports it)."""


class _Fd:
    """A file descriptor handed to the child (duplicated into it as multiprocessing hands a pipe)."""

    def __init__(self, fd: int):
        self.fd = fd

    def __reduce__(self) -> tuple[Any, ...]:
        return _rebuild_fd, (reduction.DupFd(self.fd),)


def _rebuild_fd(dup: Any) -> int:
    return dup.detach()


def new_interpreter_signals() -> None:
    """The stop signals' handlers a new interpreter starts with (a forked process has its parent's:
    the fork server's, or torchrun's in a forked worker), SIGINT's even in a background job."""
    signal.signal(signal.SIGINT, signal.default_int_handler)
    for signum in (signal.SIGTERM, signal.SIGUSR1, signal.SIGHUP):
        signal.signal(signum, signal.SIG_DFL)


def _child(
    argv: list[str], env: dict[str, str], cwd: str, out: int | None, err: int | None, session: bool
) -> None:
    """In the forked process: the command's session, signal handlers, streams (the descriptors
    :class:`_Fd` handed over; None: /dev/null), environment and folder, then the command (its
    SystemExit is the process's exit code)."""
    if session:
        os.setsid()
    new_interpreter_signals()
    for target, source in ((1, out), (2, err)):
        fd = os.open(os.devnull, os.O_WRONLY) if source is None else source
        os.dup2(fd, target)
        os.close(fd)
    os.environ.clear()
    os.environ.update(env)
    os.chdir(cwd)
    sys.argv = list(argv)
    if argv[0] == "torchrun":
        from torch.distributed.run import main as torchrun

        torchrun()
    elif argv[0].endswith(".py"):  # a script, as `python SCRIPT ARGS` runs it
        runpy.run_path(argv[0], run_name="__main__")
    else:
        from feltcli.cli import main

        main()


_started: list[ForkedProcess] = []


def _kill_the_left() -> None:
    """At the end of the test process, before multiprocessing joins its children: kill a command a
    failed test left running (a :class:`subprocess.Popen` child would not hold the exit up)."""
    for process in _started:
        process.kill()


@cache
def _server() -> multiprocessing.context.ForkServerContext:
    context = multiprocessing.get_context("forkserver")
    context.set_forkserver_preload(list(PRELOAD))
    atexit.register(_kill_the_left)  # after multiprocessing's own: run before it
    return context  # type: ignore[return-value]


class ForkedProcess:
    """The part of :class:`subprocess.Popen` the tests use, for a command :func:`start` forked."""

    def __init__(self, process: Any, pipes: dict[str, int], text: bool):
        self._process = process
        self.pid: int = process.pid
        self._text = text
        self._read: dict[str, bytes] = {}
        self._readers = [
            threading.Thread(target=self._drain, args=(n, fd), daemon=True) for n, fd in pipes.items()
        ]
        for reader in self._readers:
            reader.start()

    def _drain(self, name: str, fd: int) -> None:
        chunks = []
        with os.fdopen(fd, "rb") as stream:
            while chunk := stream.read1(1 << 16):
                chunks.append(chunk)
        self._read[name] = b"".join(chunks)

    @property
    def returncode(self) -> int | None:
        return self._process.exitcode

    def poll(self) -> int | None:
        return self._process.exitcode

    def wait(self, timeout: float | None = None) -> int:
        self._process.join(timeout)
        if self._process.exitcode is None:
            raise subprocess.TimeoutExpired(f"felt process {self.pid}", timeout or 0)
        return self._process.exitcode

    def send_signal(self, signum: int) -> None:
        if self._process.exitcode is None:
            os.kill(self.pid, signum)

    def kill(self) -> None:
        self.send_signal(signal.SIGKILL)

    def communicate(self, timeout: float | None = None) -> tuple[Any, Any]:
        """Wait for the end (``timeout``: :class:`subprocess.TimeoutExpired`); stdout and stderr as
        read (None where not a pipe), text or bytes as asked."""
        self.wait(timeout)
        for reader in self._readers:
            reader.join(timeout)
        got = [self._read.get(name) for name in ("stdout", "stderr")]
        return tuple(g.decode() if self._text and g is not None else g for g in got)  # type: ignore[return-value]


def start(
    argv: Sequence[str],
    *,
    env: Mapping[str, str] | None = None,
    cwd: str | os.PathLike[str] | None = None,
    stdout: int | None = subprocess.PIPE,
    stderr: int | None = subprocess.PIPE,
    text: bool = False,
    start_new_session: bool = False,
) -> ForkedProcess:
    """``argv`` (``["felt", COMMAND, ...]``, ``["torchrun", ...]`` or ``[SCRIPT.py, ...]``) forked
    from the server;
    ``stdout`` / ``stderr``: :data:`subprocess.PIPE` (read by :meth:`ForkedProcess.communicate`) or
    :data:`subprocess.DEVNULL`."""
    pipes, ends = {}, {}
    for name, how in (("stdout", stdout), ("stderr", stderr)):
        if how == subprocess.PIPE:
            pipes[name], ends[name] = os.pipe()
        elif how not in (subprocess.DEVNULL, None):
            raise ValueError(f"{name}: PIPE or DEVNULL, not {how!r}")
    args = (
        list(argv),
        dict(os.environ if env is None else env),
        str(Path(cwd) if cwd is not None else Path.cwd()),
        *(_Fd(ends[name]) if name in ends else None for name in ("stdout", "stderr")),
        start_new_session,
    )
    process = _server().Process(target=_child, args=args, name=" ".join(argv[:2]))
    try:
        process.start()
    finally:
        for fd in ends.values():
            os.close(fd)  # the child has its own copies: the pipes end when it (and its children) end
    forked = ForkedProcess(process, pipes, text)
    _started.append(forked)
    return forked


def run(
    argv: Sequence[str], *, timeout: float, capture_output: bool = True, text: bool = True, **how: Any
) -> subprocess.CompletedProcess[Any]:
    """:func:`start`, then its end: as ``subprocess.run(ARGV, capture_output=True, ...)`` (the
    only way it is called)."""
    if not capture_output:
        raise ValueError("forked_felt.run captures stdout and stderr")
    process = start(argv, text=text, **how)
    try:
        out, err = process.communicate(timeout=timeout)
    finally:
        process.kill()
    return subprocess.CompletedProcess(list(argv), process.wait(), out, err)
