"""`felt baseline`: not built yet."""

from __future__ import annotations

import typer

from feltcli.errors import NotImplementedYetError

baseline_app = typer.Typer(help="Baseline predictors (nearest neighbour, zeros, mean frame).", no_args_is_help=True)


@baseline_app.command("nn")
def nn(
    args: list[str] = typer.Argument(None, help="Arguments (the command is not built yet)."),
) -> None:
    """Nearest-neighbour tactile retrieval baseline.

    [bold]Example:[/bold] felt baseline nn train.zarr target.zarr
    """
    raise NotImplementedYetError("felt baseline nn is not implemented yet")


def register(app: typer.Typer) -> None:
    app.add_typer(baseline_app, name="baseline")
