"""`felt sync`: not built yet."""

from __future__ import annotations

import typer

from feltcli.errors import NotImplementedYetError


def sync(
    args: list[str] = typer.Argument(None, help="Arguments (the command is not built yet)."),
) -> None:
    """Synchronize raw demonstrations (MP4, tactile, robot log) into a Zarr replay buffer.

    [bold]Example:[/bold] felt sync raw/ out.zarr --workers 2
    """
    raise NotImplementedYetError("felt sync is not implemented yet")


def register(app: typer.Typer) -> None:
    app.command(name="sync", context_settings={"allow_extra_args": True, "ignore_unknown_options": True})(sync)
