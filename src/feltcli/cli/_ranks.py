"""The one place a command runs its core under torchrun: rank 0 speaks, the other ranks exit quietly.

``felt train``, ``felt augment`` and ``felt sync`` can be launched by ``torchrun`` with several
processes. Every rank runs the same core call; when it fails, rank 0 prints the message and the
others leave with the same exit code and no second copy of it.
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from typing import TYPE_CHECKING

import typer

from feltcli.base.errors import USER_ERROR_EXIT_CODE

if TYPE_CHECKING:
    from feltcli.base.distributed import DistContext

INTERRUPTED_EXIT_CODE = 130


@contextmanager
def torchrun_ranks(device: str) -> Iterator[DistContext]:
    """Join the torchrun process group (a no-op in one plain process) and leave it at the end.

    A failure that rank 0 reports, a failed peer or a stop signal ends a non-zero rank with exit
    code 2 (128 + the signal for a stop: 130 for Ctrl-C, 143 for SIGTERM) and no message; rank 0
    lets the error through for the CLI to print.
    """
    from feltcli.base import distributed

    ctx = distributed.setup(device)
    try:
        yield ctx
    except (distributed.ReportedByRankZero, distributed.PeerFailed) as exc:
        if ctx.is_main:
            raise
        raise typer.Exit(USER_ERROR_EXIT_CODE) from exc  # rank 0 prints the message
    except KeyboardInterrupt as exc:  # Ctrl-C, or a polite stop (its exit code: 128 + the signal)
        if ctx.is_main:
            raise
        raise typer.Exit(getattr(exc, "exit_code", INTERRUPTED_EXIT_CODE)) from None
    finally:
        distributed.teardown()
