"""The `felt` command line: parsing and printing only; every command calls one core function.

Each command lives in its own module of this package (``cli/sync.py`` …) and is registered here.
A command module declares its options (its typed signature) but imports its core module inside the
command, when it runs: ``felt --help``, ``felt --version`` and ``felt COMMAND --help`` import
neither torch nor zarr (``tests/test_cli.py`` checks; ``bench/startup_bench.py`` times them).
A :class:`~feltcli.base.errors.FeltError` becomes one red line on stderr and exit code 2; so does an
output that cannot be written (read-only, permission denied, a path component that is a file), and
a full disk becomes one red line and exit code 1 (:mod:`feltcli.base.output_errors`, naming what
the command writes: :mod:`feltcli.cli._output_target`). A
:class:`~feltcli.base.disk_space.DiskSpaceWarning` is one yellow line. Any other exception is a bug
and shows its traceback.
"""

from __future__ import annotations

import gc
import os
import signal
import sys
import threading
import warnings
from collections.abc import Callable, Sequence
from typing import Any

import typer
from rich.console import Console
from rich.markup import escape

from feltcli.base.disk_space import DiskSpaceWarning
from feltcli.base.errors import USER_ERROR_EXIT_CODE, FeltError
from feltcli.base.version import __version__
from feltcli.cli import (
    augment,
    baseline,
    export,
    inspect,
    latency,
    merge,
    metrics,
    select,
    sync,
    train,
    view,
)
from feltcli.cli._help import FeltGroup

app = typer.Typer(
    cls=FeltGroup,
    name="felt",
    help=(
        "FELT visuo-tactile pipeline: [bold]sync[/bold] raw demonstrations into a replay buffer, "
        "[bold]train[/bold] the tactile generator, [bold]augment[/bold] vision-only data, "
        "score predictions with [bold]metrics[/bold]."
        "\n\n[bold]Example:[/bold] felt sync raw/ out.zarr"
    ),
    rich_markup_mode="rich",
    no_args_is_help=True,
    add_completion=False,
    pretty_exceptions_enable=False,
)


def _version_callback(value: bool) -> None:
    if value:
        typer.echo(f"felt {__version__}")
        raise typer.Exit(0)


@app.callback()
def _root(
    version: bool = typer.Option(
        False, "--version", callback=_version_callback, is_eager=True, help="Print the version and exit."
    ),
) -> None:
    """FELT visuo-tactile pipeline."""


for _module in (sync, train, augment, metrics):
    _module.register(app)
baseline.register(app)
inspect.register(app)
merge.register(app)
export.register(app)
latency.register(app)
view.register(app)
select.register(app)

err_console = Console(stderr=True, highlight=False, soft_wrap=True)


INTERRUPTED_EXIT_CODE = 130


def _print_interrupted() -> None:
    if os.environ.get("RANK", "0") == "0":  # under torchrun, rank 0 speaks for all ranks
        err_console.print("[bold red]interrupted[/bold red] (re-run with --resume to continue)")


def _os_error_line(exc: BaseException, argv: Sequence[str]) -> tuple[str, int] | None:
    """The one line and exit code of a full disk or an unwritable output behind ``exc``, or None."""
    from feltcli.base.output_errors import describe_os_error, nothing_to_resume, os_error_in, target_for
    from feltcli.cli import _output_target

    cause = os_error_in(exc)
    if cause is None:
        return None
    output, resumable = _output_target.recorded()
    started = not nothing_to_resume(exc)
    target = target_for(
        argv, output, resumable=resumable, started=started, resume_argv=_output_target.resume_command()
    )
    return describe_os_error(cause, target)


def _showing_disk_space_warnings(show: Callable[..., None]) -> Callable[..., None]:
    """``warnings.showwarning`` that prints a :class:`DiskSpaceWarning` as one yellow line and hands
    the others to ``show`` (Python's, or a test runner's)."""

    def show_warning(message: Warning | str, category: type[Warning], *rest: Any) -> None:
        if issubclass(category, DiskSpaceWarning):
            err_console.print(f"[bold yellow]warning:[/bold yellow] {escape(str(message))}")
        else:
            show(message, category, *rest)

    return show_warning


def main(argv: Sequence[str] | None = None) -> None:
    """Entry point of the `felt` console script; exits with the command's status.

    Run as the process's own command (``argv`` None: `felt`, `python -m feltcli`, each torchrun
    worker), it collects the garbage the command left and freezes what is still alive on the way
    out: the interpreter's last collections would otherwise walk every object torch and the other
    libraries made at import, a sizeable share of a short command's CPU time, only to free memory
    that the exit frees anyway. Nothing of feltcli's own waits on a collection at exit.
    """
    args = list(argv) if argv is not None else sys.argv[1:]
    try:
        with warnings.catch_warnings():
            warnings.showwarning = _showing_disk_space_warnings(warnings.showwarning)
            _main(args)
    finally:
        if argv is None:
            gc.collect()  # the command's own garbage, finalizers included, as the exit would
            gc.freeze()


def _main(argv: list[str]) -> None:
    from feltcli.cli import _output_target

    _output_target.forget()
    command = typer.main.get_command(app)
    # Typer turns a KeyboardInterrupt inside a command into a silent exit status 130; note the
    # signal so that Ctrl-C still says what happened and how to go on.
    interrupted: list[bool] = []

    def on_sigint(signum: int, frame: object) -> None:
        interrupted.append(True)
        signal.default_int_handler(signum, frame)

    watching = (
        threading.current_thread() is threading.main_thread()
        and signal.getsignal(signal.SIGINT) is signal.default_int_handler
    )
    if watching:
        signal.signal(signal.SIGINT, on_sigint)
    try:
        args = list(argv) if argv is not None else sys.argv[1:]
        # the command line as given, for a command that prints how to go on (``--resume``)
        result = command.main(args=args, prog_name="felt", standalone_mode=False, obj={"argv": args})
    except FeltError as exc:
        err_console.print(f"[bold red]error:[/bold red] {escape(exc.one_line())}")
        sys.exit(USER_ERROR_EXIT_CODE)
    except typer.Exit as exc:
        sys.exit(exc.exit_code)
    except typer.TyperException as exc:  # a usage error: missing argument, unknown option, bad value
        from typer import rich_utils

        rich_utils.rich_format_error(exc)  # type: ignore[arg-type]  # as a standalone Typer app shows it
        sys.exit(exc.exit_code)
    except (typer.Abort, KeyboardInterrupt):
        _print_interrupted()
        sys.exit(INTERRUPTED_EXIT_CODE)
    except Exception as exc:  # a full disk, an unwritable output (or an error raised while handling
        # one, e.g. a pool's shutdown error: the OSError is the cause) is one line; the rest are bugs
        described = _os_error_line(exc, argv)
        if described is None:
            raise
        err_console.print(f"[bold red]error:[/bold red] {escape(described[0])}")
        sys.exit(described[1])
    finally:
        if watching:
            signal.signal(signal.SIGINT, signal.default_int_handler)
    if result == INTERRUPTED_EXIT_CODE and interrupted:
        _print_interrupted()
    sys.exit(result if isinstance(result, int) else 0)
