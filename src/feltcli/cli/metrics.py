"""`felt metrics`: not built yet."""

from __future__ import annotations

import typer

from feltcli.errors import NotImplementedYetError


def metrics(
    args: list[str] = typer.Argument(None, help="Arguments (the command is not built yet)."),
) -> None:
    """Score predicted tactile images against ground truth (LPIPS, energy ratio, frame accuracy, panel asymmetry).

    [bold]Example:[/bold] felt metrics pred.zarr gt.zarr --json metrics.json
    """
    raise NotImplementedYetError("felt metrics is not implemented yet")


def register(app: typer.Typer) -> None:
    app.command(name="metrics", context_settings={"allow_extra_args": True, "ignore_unknown_options": True})(metrics)
