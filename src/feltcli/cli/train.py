"""`felt train`: not built yet."""

from __future__ import annotations

import typer

from feltcli.errors import NotImplementedYetError


def train(
    args: list[str] = typer.Argument(None, help="Arguments (the command is not built yet)."),
) -> None:
    """Train the FELT tactile generator on paired replay buffers.

    [bold]Example:[/bold] felt train data.zarr --out runs/tiny --preset tiny
    """
    raise NotImplementedYetError("felt train is not implemented yet")


def register(app: typer.Typer) -> None:
    app.command(name="train", context_settings={"allow_extra_args": True, "ignore_unknown_options": True})(train)
