"""`felt select STORE OUT`: call :func:`feltcli.store.select.select_episodes` (dropping what
:func:`feltcli.eval.content.flag_filter` marks), draw progress, print."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from feltcli.base.plurals import counted
from feltcli.cli._content_table import THRESHOLD_HELP, parse_thresholds
from feltcli.cli._help import FeltCommand
from feltcli.cli._progress import felt_progress
from feltcli.cli._stopping import polite_stop

if TYPE_CHECKING:
    from feltcli.store.merge import MergeProgress
    from feltcli.store.select import SelectReport


def _list(text: str | None) -> list[str] | None:
    return None if text is None else [k.strip() for k in text.split(",") if k.strip()]


def _store_holds(episodes: int | None) -> str:
    held = "its committed episodes" if episodes is None else counted(episodes, "episode")
    return f"the new store holds {held} (resumable)"


def select(
    context: typer.Context,
    store: Path = typer.Argument(
        ..., help="Replay buffer to read (.zarr folder or .zarr.zip); never changed."
    ),
    out: Path = typer.Argument(..., help="New store to write (.zarr folder or .zarr.zip)."),
    episodes: str = typer.Option(
        None, "--episodes", help="Episodes to keep, e.g. 0-9,12. \\[default: all]", show_default=False
    ),
    drop_flagged: str = typer.Option(
        None,
        "--drop-flagged",
        help="Drop episodes with these content flags (felt inspect --content), e.g. no-contact,frozen-rgb.",
        show_default=False,
    ),
    keys: str = typer.Option(None, "--keys", help="Comma-separated keys to copy (default: all)."),
    drop_keys: str = typer.Option(
        None,
        "--drop-keys",
        help="Comma-separated keys to leave out, e.g. camera0_tactile for the vision-only copy felt "
        "augment is for.",
        show_default=False,
    ),
    threshold: list[str] = typer.Option([], "--threshold", help=THRESHOLD_HELP, show_default=False),
    resume: bool = typer.Option(False, "--resume", help="Continue an interrupted select into OUT."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace OUT (a felt store) once it is done."),
    json_path: Path | None = typer.Option(
        None, "--json", help="Write the report as JSON here.", show_default=False
    ),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
) -> None:
    """Write chosen episodes of a store into a new store, frames copied byte for byte as felt merge.

    Refuses an empty selection or an index out of range (nothing is written then); the new store
    records which episodes of which store it holds.

    Ctrl-C, SIGTERM or SIGUSR1 stop after the episode being copied (committed) with exit code 130,
    143 or 138 (128 + the signal) and print the command that resumes the copy.

    [bold]Example:[/bold] felt select day1.zarr clean.zarr --drop-flagged no-contact,drift
    """
    from feltcli.base.outputs import check_json_report, check_no_overlap, json_report_lock, write_json_report
    from feltcli.eval.content import ContentThresholds, flag_filter
    from feltcli.lerobot.input_kind import require_kind
    from feltcli.store.select import select_episodes

    require_kind(store, ("replay_buffer",), "a replay buffer")  # the one check every command makes
    thresholds = ContentThresholds.from_values(parse_thresholds(threshold))
    flags = _list(drop_flagged)
    if json_path is not None:
        check_no_overlap(json_path, [store, out], what="--json path")
    with json_report_lock(json_path, "felt select"):  # one writer per --json file, for the whole run
        check_json_report(json_path, allowed=resume or overwrite, flag="--resume or --overwrite")
        bar = felt_progress(Console(stderr=True), quiet=quiet)
        task = bar.add_task("copying episodes", total=None)

        def on_progress(event: MergeProgress) -> None:
            label = f"copying episodes ({escape(event.episode)})" if event.episode else "copying episodes"
            bar.update(task, completed=event.episodes_done, total=event.episodes_total, description=label)

        with polite_stop(context.obj, kept=_store_holds, fallback="select") as stop, bar:
            report = select_episodes(
                store,
                out,
                episodes=episodes,
                drop=flag_filter(flags, thresholds) if flags else None,
                keys=_list(keys),
                drop_keys=_list(drop_keys) or (),
                resume=resume,
                overwrite=overwrite,
                progress=on_progress,
                stop=stop,
            )
        from feltcli.cli._tables import report_console

        report_console(json_path).print(_summary(report))
        if json_path is not None:
            write_json_report(json_path, report.to_dict(), command="select")


def _summary(report: SelectReport) -> Table:
    table = Table(title="felt select", show_header=False, title_justify="left")
    table.add_column(style="bold")
    table.add_column(overflow="fold")
    table.add_row("output", escape(report.output))
    table.add_row("from", escape(report.store))
    shown = ", ".join(map(str, report.episodes[:20])) + (" …" if len(report.episodes) > 20 else "")
    table.add_row("episodes", f"{len(report.episodes)} kept: {shown}")
    for flag, indices in report.dropped.items():
        table.add_row(f"dropped {flag}", ", ".join(map(str, indices)) or "none")
    skipped = f", {report.episodes_skipped} already there" if report.episodes_skipped else ""
    written = f"{counted(report.episodes_written, 'episode')}, {counted(report.frames_written, 'frame')}"
    table.add_row("written", f"{written}{skipped}")
    table.add_row("time", f"{report.seconds:.1f} s")
    return table


def register(app: typer.Typer) -> None:
    app.command(name="select", cls=FeltCommand)(select)
