"""`felt export lerobot`: parse, call :func:`feltcli.lerobot.export.export_lerobot`, draw progress, print."""

from __future__ import annotations

from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.console import Console
from rich.progress import Progress, TaskID
from rich.table import Table

from feltcli.cli._help import FeltCommand, FeltGroup
from feltcli.cli._progress import felt_progress
from feltcli.cli._stopping import polite_stop

if TYPE_CHECKING:
    from feltcli.lerobot.export import ExportProgress, ExportReport

console = Console(stderr=True, highlight=False)

export_app = typer.Typer(
    cls=FeltGroup,
    help=(
        "Write a replay buffer in another dataset format (LeRobot v3.0)."
        "\n\n[bold]Example:[/bold] felt export lerobot demo/train.zarr demo/train_lerobot"
    ),
    no_args_is_help=True,
)


def _episodes_kept(episodes: int | None) -> str:
    return "every finished episode is kept in the unfinished dataset beside it (resumable)"


@export_app.command("lerobot", cls=FeltCommand)
def lerobot(
    context: typer.Context,
    store: Path = typer.Argument(
        ..., help="Replay buffer to export (.zarr folder or .zarr.zip).", show_default=False
    ),
    out_dir: Path = typer.Argument(..., help="LeRobot v3.0 dataset folder to write.", show_default=False),
    fps: int | None = typer.Option(
        None, "--fps", help="Frame rate to declare (default: the store's timestamps).", show_default=False
    ),
    task: str | None = typer.Option(
        None, "--task", help="Task text of every episode (default 'demonstration').", show_default=False
    ),
    task_file: Path | None = typer.Option(
        None,
        "--task-file",
        help="One task per line in episode order, or a JSON object: episode name → task.",
        show_default=False,
    ),
    action: str = typer.Option(
        "next-state",
        "--action",
        help="next-state: the action at t is the state at t + 1; state: the state at t; none.",
    ),
    state_keys: str | None = typer.Option(
        None,
        "--state-keys",
        help="Comma-separated store keys that make observation.state "
        "(default: robot0_eef_pos, robot0_eef_rot_axis_angle, robot0_gripper_width).",
        show_default=False,
    ),
    vcodec: str = typer.Option("libsvtav1", "--vcodec", help="h264, hevc or libsvtav1 (LeRobot's default)."),
    crf: int = typer.Option(30, "--crf", help="Constant rate factor (lower: better quality, larger files)."),
    gop: int = typer.Option(
        2, "--gop", help="Frames between key frames (LeRobot: 2, for fast random access)."
    ),
    robot_type: str | None = typer.Option(
        None, "--robot-type", help="info.json robot_type.", show_default=False
    ),
    resume: bool = typer.Option(
        False, "--resume", help="Continue an interrupted export (after Ctrl-C or a crash)."
    ),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace a dataset felt exported earlier."),
    json_report: Path | None = typer.Option(
        None, "--json", help="Write the run report as JSON here (- for stdout).", show_default=False
    ),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bars (the summary is printed)."),
) -> None:
    """Export a replay buffer as a LeRobot v3.0 dataset: camera keys become mp4 videos, tactile
    and robot keys parquet columns (observation.tactile.*, observation.state, action), with
    LeRobot's stats. Built beside OUT_DIR and moved there when complete; --resume continues.

    Ctrl-C, SIGTERM or SIGUSR1 stop after the episode being exported with exit code 130, 143 or
    138 (128 + the signal) and print the command that resumes the export.

    [bold]Example:[/bold] felt export lerobot demo/train.zarr out_lerobot --vcodec h264
    """
    from feltcli.base.outputs import check_json_report, json_report_lock, write_json_report
    from feltcli.lerobot.export import ExportConfig, export_lerobot

    config = ExportConfig(
        fps=fps,
        task=task,
        task_file=task_file,
        action=action,  # type: ignore[arg-type]
        state_keys=None
        if state_keys is None
        else tuple(k.strip() for k in state_keys.split(",") if k.strip()),
        vcodec=vcodec,
        crf=crf,
        gop=gop,
        robot_type=robot_type,
        resume=resume,
        overwrite=overwrite,
    )
    with json_report_lock(json_report, "felt export lerobot"):  # one writer per --json file
        check_json_report(json_report, allowed=overwrite)
        bars = _ExportBars(felt_progress(console, quiet=quiet))
        with polite_stop(context.obj, kept=_episodes_kept, fallback="export lerobot") as stop:
            try:
                report = export_lerobot(store, out_dir, config, progress=bars, stop=stop)
            finally:
                bars.stop()
        _print_report(report, json_report)
        if json_report is not None:
            write_json_report(json_report, report.to_dict(), command="export lerobot")


class _ExportBars:
    """The episodes and assembling bars, started at the first progress event (a refusal before any
    work prints as one line, with no bar)."""

    def __init__(self, bar: Progress):
        self.bar = bar
        self.tasks: dict[str, TaskID] = {}

    def __call__(self, event: ExportProgress) -> None:
        if not self.tasks:
            self.bar.start()
        if event.phase not in self.tasks:
            label = "episodes" if event.phase == "episodes" else "assembling"
            self.tasks[event.phase] = self.bar.add_task(label, total=event.total, completed=event.done)
        self.bar.update(self.tasks[event.phase], completed=event.done)

    def stop(self) -> None:
        if self.tasks:
            self.bar.stop()


def _print_report(report: ExportReport, json_path: Path | None = None) -> None:
    from feltcli.cli._tables import report_console

    table = Table(title="felt export lerobot", show_header=False, title_justify="left")
    table.add_column(style="bold")
    table.add_column()
    table.add_row("dataset", f"{report.output}  (from {report.store})")
    resumed = f", {report.resumed_episodes} from an earlier run" if report.resumed_episodes else ""
    resumed = ", already complete: nothing to do" if report.already_complete else resumed
    table.add_row("episodes", f"{report.episodes:,} ({report.frames:,} frames at {report.fps} fps){resumed}")
    for name, source in report.features.items():
        table.add_row(name, source)
    table.add_row(
        "files", f"{report.data_files} data, {report.video_files} video ({report.video_bytes / 1e6:.1f} MB)"
    )
    table.add_row("time", f"{report.seconds:.1f} s, {report.frames_per_s:,.1f} frames/s")
    out = report_console(json_path)
    out.print(table)
    if report.store_fps is not None:
        out.print(
            f"[bold yellow]note:[/bold yellow] the store runs at {report.store_fps:.3f} frames/s; LeRobot "
            f"v3.0's fps is an integer, so info.json says {report.fps} and the timestamps are "
            f"frame_index / {report.fps} (the exact rate is kept in meta/feltcli.json, store_fps)"
        )


def register(app: typer.Typer) -> None:
    app.add_typer(export_app, name="export")
