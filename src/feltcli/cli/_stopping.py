"""A command stopped by a signal (Ctrl-C, SIGTERM, SIGUSR1): the reason, what it kept, the command
that continues it (``--resume``), and the exit code 128 + the signal.

:func:`polite_stop` gives a command's core the :class:`~feltcli.base.stop_signals.StopRequest` to
check and turns the :class:`~feltcli.base.stop_signals.Interrupted` it raises into that message and
exit code. Under torchrun it gives None: a signal stops every rank at once, as Ctrl-C does.
"""

from __future__ import annotations

import shlex
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING, Any

import typer
from rich.console import Console
from rich.markup import escape

if TYPE_CHECKING:
    from feltcli.base.stop_signals import Interrupted, StopRequest

console = Console(stderr=True, highlight=False)


def resume_command(obj: Any, fallback: str) -> str:
    """The command line as given (``context.obj["argv"]``), with ``--resume`` in place of
    ``--overwrite`` (a resumed run replaces the output as the one it continues would have)."""
    argv = list(obj["argv"]) if isinstance(obj, dict) and "argv" in obj else [fallback, "..."]
    argv = [arg for arg in argv if arg != "--overwrite"]
    if "--resume" not in argv:
        argv.append("--resume")
    return shlex.join(["felt", *argv])


def stopped_message(stopped: Interrupted, obj: Any, *, kept: str, fallback: str) -> str:
    """Why the command stopped, what it kept (``kept``, e.g. "the store holds 2 episodes") and the
    command that goes on, in Rich markup."""
    how = f"[bold yellow]stopped[/bold yellow] by {stopped.signal_name}"
    command = escape(resume_command(obj, fallback))
    return f"{how} after the episode in progress; {escape(kept)}; continue with:\n  {command}"


@contextmanager
def polite_stop(
    obj: Any, *, kept: Callable[[int | None], str], fallback: str, enabled: bool = True
) -> Iterator[StopRequest | None]:
    """The stop request for the block (None unless ``enabled``); an :class:`Interrupted` from it
    prints :func:`stopped_message` (``kept`` says what was kept, from how far it got:
    :attr:`Interrupted.step`) and exits with 128 + the signal. Enter it outside the progress bars,
    so that the message follows them."""
    from feltcli.base.stop_signals import Interrupted, StopRequest

    if not enabled:
        yield None
        return
    try:
        with StopRequest() as stop:
            yield stop
    except Interrupted as stopped:
        message = stopped_message(stopped, obj, kept=kept(stopped.step), fallback=fallback)
        console.print(message, soft_wrap=True)
        raise typer.Exit(stopped.exit_code) from None
