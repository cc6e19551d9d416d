"""`felt augment`: not built yet."""

from __future__ import annotations

import typer

from feltcli.errors import NotImplementedYetError


def augment(
    args: list[str] = typer.Argument(None, help="Arguments (the command is not built yet)."),
) -> None:
    """Write generated tactile images or latent features into a replay buffer.

    [bold]Example:[/bold] felt augment vision_only.zarr --mode latent
    """
    raise NotImplementedYetError("felt augment is not implemented yet")


def register(app: typer.Typer) -> None:
    app.command(name="augment", context_settings={"allow_extra_args": True, "ignore_unknown_options": True})(augment)
