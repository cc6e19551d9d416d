"""`felt merge STORES... OUT`: parse, call :func:`feltcli.store.merge.merge_stores`, draw progress, print."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from feltcli.base.errors import ConfigError
from feltcli.base.plurals import counted
from feltcli.cli._help import FeltCommand
from feltcli.cli._progress import felt_progress
from feltcli.cli._stopping import polite_stop

if TYPE_CHECKING:
    from feltcli.store.merge import MergeProgress, MergeReport


def _store_holds(episodes: int | None) -> str:
    held = "its committed episodes" if episodes is None else counted(episodes, "episode")
    return f"the merged store holds {held} (resumable)"


def merge(
    context: typer.Context,
    stores: list[Path] = typer.Argument(
        ..., help="Stores to merge (.zarr folders or .zarr.zip), then the output store.", show_default=False
    ),
    keys: str = typer.Option(
        None, "--keys", help="Comma-separated keys to merge (default: all; each must be in every input)."
    ),
    order: str = typer.Option(
        "inputs", "--order", help="inputs: store after store; name: by episode name, as one felt sync writes."
    ),
    allow_mixed_settings: bool = typer.Option(
        False,
        "--allow-mixed-settings",
        help="Merge stores synced with other settings (recorded per episode).",
    ),
    prefix_names: bool = typer.Option(
        False,
        "--prefix-names",
        help="Name each episode STORE/EPISODE (for stores whose episode names repeat).",
    ),
    resume: bool = typer.Option(False, "--resume", help="Continue an interrupted merge into OUT."),
    overwrite: bool = typer.Option(
        False, "--overwrite", help="Replace OUT (a felt store) once the merge is done."
    ),
    json_path: Path | None = typer.Option(
        None, "--json", help="Write the report as JSON here.", show_default=False
    ),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
) -> None:
    """Merge replay buffers episode by episode, copying the compressed frames byte for byte.

    Frames must be comparable (image size and codec); differing sync settings are refused unless
    --allow-mixed-settings. The merged store is safe to read at every moment and --resume continues.

    Ctrl-C, SIGTERM or SIGUSR1 stop after the episode being copied (committed) with exit code 130,
    143 or 138 (128 + the signal) and print the command that resumes the merge.

    [bold]Example:[/bold] felt merge day1.zarr day2.zarr all.zarr --order name
    """
    from feltcli.lerobot.input_kind import require_kind
    from feltcli.store.merge import merge_stores

    if len(stores) < 2:
        raise ConfigError("give the stores to merge and then the output store (at least two paths)")
    *inputs, output = stores
    for path in inputs:
        require_kind(path, ("replay_buffer",), "a replay buffer")  # the one check every command makes
    if order not in ("inputs", "name"):
        raise ConfigError(f"--order {order!r} is not one of inputs, name")
    bar = _MergeBar(quiet)
    with polite_stop(context.obj, kept=_store_holds, fallback="merge") as stop, bar.progress:
        report = merge_stores(
            inputs,
            output,
            keys=None if keys is None else [k.strip() for k in keys.split(",") if k.strip()],
            order=order,  # type: ignore[arg-type]
            allow_mixed_settings=allow_mixed_settings,
            prefix_names=prefix_names,
            resume=resume,
            overwrite=overwrite,
            progress=bar,
            json_path=json_path,
            stop=stop,
        )
    from feltcli.cli._tables import report_console

    report_console(json_path).print(_summary(report))


class _MergeBar:
    """Episodes merged so far, with the one being copied."""

    def __init__(self, quiet: bool):
        self.progress = felt_progress(Console(stderr=True), quiet=quiet)
        self._task = self.progress.add_task("merging episodes", total=None)

    def __call__(self, event: MergeProgress) -> None:
        label = f"merging episodes ({escape(event.episode)})" if event.episode else "merging episodes"
        self.progress.update(
            self._task, completed=event.episodes_done, total=event.episodes_total, description=label
        )


def _summary(report: MergeReport) -> Table:
    table = Table(title="felt merge", show_header=False, title_justify="left")
    table.add_column(style="bold")
    table.add_column()
    table.add_row("output", escape(report.output))
    table.add_row("inputs", escape(", ".join(report.inputs)))
    table.add_row("keys", ", ".join(report.keys))
    skipped = f", {report.episodes_skipped} already there" if report.episodes_skipped else ""
    table.add_row(
        "episodes",
        f"{report.episodes_written} written ({report.frames_written:,} frames, order {report.order})"
        f"{skipped}; the store holds {counted(report.episodes, 'episode')}",
    )
    speed = report.bytes_copied / report.seconds / 2**20 if report.seconds > 0 else 0.0
    table.add_row(
        "frames",
        f"{report.bytes_copied / 2**20:,.1f} MiB of compressed frames copied as they are "
        f"({speed:,.0f} MiB/s)",
    )
    if report.mixed_settings:
        table.add_row("[yellow]mixed settings[/yellow]", escape("; ".join(report.mixed_settings)))
    table.add_row("time", f"{report.seconds:.1f} s")
    return table


def register(app: typer.Typer) -> None:
    app.command(name="merge", cls=FeltCommand)(merge)
