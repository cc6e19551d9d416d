"""Stopping a long command politely: Ctrl-C (SIGINT), SIGTERM and SIGUSR1 finish the unit of work in
progress (train's step, then ``last.pt``; augment's batch; sync's, select's and export's episode;
merge's episode and its commit), leave the output resumable and stop; a second signal stops at once.

SIGTERM is what a batch scheduler sends on preemption and at the time limit (SLURM, Kubernetes,
``docker stop``, ``timeout``); SIGUSR1 is what ``sbatch --signal=USR1@120`` sends two minutes
before it. A stopped run ends with :class:`Interrupted`, whose exit code is 128 + the signal number
(130 for Ctrl-C, 143 for SIGTERM, 138 for SIGUSR1 on Linux), so a requeue script can tell an
unfinished run from a finished (0) or failed (2) one.

A command's core takes a :class:`StopRequest` (``stop=``) and calls :meth:`StopRequest.check`
where its output is resumable; the CLI installs the handlers, prints the reason and the command
that goes on (``--resume``). Worker processes of a command ignore the signals
(:func:`ignore_stop_signals`): the process that writes the output decides.
"""

from __future__ import annotations

import os
import signal
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any

STOP_SIGNALS: tuple[signal.Signals, ...] = tuple(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGUSR1") if hasattr(signal, name)
)


def stop_exit_code(signum: int) -> int:
    """The exit status of a run stopped by ``signum``: 128 + its number, as a shell reports a signal."""
    return 128 + int(signum)


class Interrupted(KeyboardInterrupt):
    """A run stopped by a signal. ``resumable``: the output holds where it stopped (train's
    ``last.pt``, a store's committed episodes, an export's finished episodes; ``--resume`` continues
    it); otherwise nothing resumable existed yet and the output is as before. ``step``: how far it
    got, in the command's own unit (train's step, the episodes a store holds), where one is known.

    A :class:`KeyboardInterrupt`, so that a stop passes every ``except Exception`` on its way out.
    """

    def __init__(self, signum: int, *, resumable: bool, step: int | None = None):
        super().__init__(signum)
        self.signum, self.resumable, self.step = int(signum), resumable, step

    @property
    def signal_name(self) -> str:
        return signal.Signals(self.signum).name

    @property
    def exit_code(self) -> int:
        return stop_exit_code(self.signum)


class StopRequest:
    """Turns the first stop signal into "finish this unit of work, stop resumably"; a second one
    stops at once.

    ``requested`` and ``signum`` say whether and how a stop was asked for; a core checks them
    between units of work and :meth:`check` raises :class:`Interrupted`. A second SIGINT raises
    :class:`KeyboardInterrupt` where the program is; a second SIGTERM or SIGUSR1 ends the process as
    that signal's default action does (the output is then what it was, as after ``kill -9``).
    Outside the main thread (where Python runs no handlers) this is a no-op.
    """

    def __init__(self) -> None:
        self.requested = False
        self.signum: int | None = None
        self._previous: dict[int, Any] = {}

    def __enter__(self) -> StopRequest:
        if threading.current_thread() is threading.main_thread():
            for signum in STOP_SIGNALS:
                self._previous[signum] = signal.signal(signum, self._handle)
        return self

    def _handle(self, signum: int, frame: Any) -> None:
        if self.requested:
            self._stop_now(signum, frame)
        self.requested, self.signum = True, signum

    def _stop_now(self, signum: int, frame: Any) -> None:
        if signum == signal.SIGINT:
            previous = self._previous.get(signum)
            if callable(previous):  # the handler before ours (the CLI's notes the Ctrl-C) raises
                previous(signum, frame)
            raise KeyboardInterrupt
        signal.signal(signum, signal.SIG_DFL)
        os.kill(os.getpid(), signum)

    def check(self, *, resumable: bool, step: int | None = None) -> None:
        """Raise :class:`Interrupted` when a stop was asked for (between phases, where no step runs)."""
        if self.requested and self.signum is not None:
            raise Interrupted(self.signum, resumable=resumable, step=step)

    def __exit__(self, *exc: object) -> None:
        for signum, previous in self._previous.items():
            signal.signal(signum, previous if previous is not None else signal.SIG_DFL)
        self._previous.clear()


def ignore_stop_signals() -> None:
    """In a worker process: leave Ctrl-C, SIGTERM and SIGUSR1 to the process that started it (a
    scheduler and a terminal signal every process of the job); it ends its workers itself."""
    for signum in STOP_SIGNALS:
        signal.signal(signum, signal.SIG_IGN)
    signal.pthread_sigmask(signal.SIG_UNBLOCK, STOP_SIGNALS)


@contextmanager
def signals_held() -> Iterator[None]:
    """Hold the stop signals back from this process for the block (they arrive at its end): a
    process started inside it begins with them blocked, so that a signal during its start-up (before
    it can call :func:`ignore_stop_signals`) neither kills it nor prints a traceback."""
    if not hasattr(signal, "pthread_sigmask") or threading.current_thread() is not threading.main_thread():
        yield
        return
    previous = signal.pthread_sigmask(signal.SIG_BLOCK, STOP_SIGNALS)
    try:
        yield
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, previous)
