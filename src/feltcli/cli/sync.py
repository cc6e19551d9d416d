"""`felt sync RAW OUT`: parse, run :func:`feltcli.sync.command.run_sync`, draw progress and the report."""

from __future__ import annotations

import contextlib
from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import Progress, TaskID
from rich.table import Table

from feltcli.base import defaults
from feltcli.base.plurals import counted
from feltcli.cli._help import FeltCommand
from feltcli.cli._progress import FramesPerSecondColumn, felt_progress
from feltcli.cli._ranks import torchrun_ranks
from feltcli.cli._stopping import polite_stop

if TYPE_CHECKING:
    from feltcli.sync.episode import EpisodeReport
    from feltcli.sync.report import SyncProgress, SyncReport


class _SyncBars:
    """The episodes and frames bars, drawn from the core's :class:`SyncProgress` events."""

    def __init__(self, progress: Progress):
        self.progress = progress
        self.tasks: dict[str, TaskID] = {}

    def __call__(self, event: SyncProgress) -> None:
        progress, tasks = self.progress, self.tasks
        if not tasks:
            tasks["episodes"] = progress.add_task("episodes", total=event.episodes_total)
            tasks["frames"] = progress.add_task("frames", total=max(event.frames_total, 1), rate=True)
        progress.update(tasks["episodes"], completed=event.episodes_done)
        progress.update(
            tasks["frames"], completed=event.frames_done, total=max(event.frames_total, event.frames_done, 1)
        )
        if event.event == "episode_started" and event.episode:
            progress.update(tasks["episodes"], description=f"episodes ({escape(event.episode)})")


SYNC_COLUMNS = (
    ("episode", "left"),
    ("status", "left"),
    ("clock", "left"),
    ("frames", "right"),
    ("tactile gap", "right"),
    ("tags", "right"),
    ("synced/s", "right"),
)
"""The table's columns; ``synced/s`` is frames kept per second of processing, not the video's rate."""
DROPPED_FIRST = ("synced/s", "tags", "tactile gap")
"""Narrow columns dropped, in this order, when the table is wider than the terminal."""


def _table(report: SyncReport) -> Table:
    table = Table()  # its title (a path of any length) is a line above it
    lead_in = any(e.lead_in_frames for e in report.episodes)
    for name, justify in SYNC_COLUMNS:
        # a cell is never folded: a clock with shared streams wraps between its words only
        table.add_column(name, justify=justify, no_wrap=name != "clock")  # type: ignore[arg-type]
        if name == "frames" and lead_in:
            table.add_column("lead-in", justify="right", no_wrap=True)
    style = {"kept": "green", "rejected": "red", "skipped": "dim"}
    for e in report.episodes:
        cells = [
            escape(e.name),
            f"[{style[e.status]}]{e.status}[/]",
            _clock_cell(e),
            f"{e.frames_kept}/{e.frames_total}" if e.frames_total else "",
            *([str(e.lead_in_frames) if e.lead_in_frames else ""] if lead_in else []),
            "" if e.max_tactile_gap_ms is None else f"{e.max_tactile_gap_ms:.1f} ms",
            "" if e.status == "rejected" else str(e.tags_inpainted),
            "" if e.fps is None or e.status == "skipped" else f"{e.fps:,.0f}",
        ]
        table.add_row(*cells)
    return table


def _reasons(report: SyncReport) -> list[str]:
    """Why each episode was rejected or skipped: one line per episode, under the table."""
    return [f"{escape(e.name)} {e.status}: {escape(e.reason)}" for e in report.episodes if e.reason]


def _clock_cell(episode: EpisodeReport) -> str:
    """The frame clock, the camera clock's offset from a QR clock over a timecode ("qr, camera
    +2.000 s"), "+ shared tactile/robot" when the session's streams stood in, and each further
    camera's clock ("; camera1 timecode", "+ shared robot" when it read the session's)."""
    offset = episode.camera_clock_offset_s
    camera = "" if offset is None else f", camera {offset:+.3f} s"
    shared = f" + shared {'/'.join(episode.shared_streams)}" if episode.shared_streams else ""
    further = "".join(  # a bimanual take's
        f"; {c['camera']} {c['clock']}"
        + (f" + shared {'/'.join(c['shared_streams'])}" if c.get("shared_streams") else "")
        for c in episode.cameras
    )
    return f"{episode.clock}{camera}{shared}{further}"


def _store_holds(episodes: int | None) -> str:
    held = "its committed episodes" if episodes is None else counted(episodes, "episode")
    return f"the store holds {held} (resumable)"


def sync(
    context: typer.Context,
    raw: Path = typer.Argument(
        ..., help="Folder of raw episodes (raw/<episode>/rgb.mp4, tactile.*, robot.*)."
    ),
    out: Path = typer.Argument(..., help="Replay buffer to write: a .zarr folder (or .zarr.zip)."),
    workers: int = typer.Option(
        None, "--workers", "-w", help="Episodes processed in parallel. \\[default: number of cores]"
    ),
    resume: bool = typer.Option(
        False, "--resume", help="Continue an existing store: skip episodes it holds."
    ),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing output."),
    shard: str = typer.Option(
        None,
        "--shard",
        metavar="<I/N>",
        help="Sync only share I of N of the episodes (balanced by frames), e.g. for a SLURM array; "
        "then felt merge the parts --order name.",
        show_default=False,
    ),
    rgb_latency: float = typer.Option(
        None,
        "--rgb-latency",
        help=f"RGB latency (s), GoPro→HDMI capture. \\[default: {defaults.RGB_LATENCY_S}]",
    ),
    tactile_latency: float = typer.Option(
        None, "--tactile-latency", help=f"Tactile latency (s). \\[default: {defaults.TACTILE_LATENCY_S}]"
    ),
    robot_latency: float = typer.Option(
        None, "--robot-latency", help=f"Robot-state latency (s). \\[default: {defaults.ROBOT_LATENCY_S}]"
    ),
    clock: str = typer.Option(
        None,
        "--clock",
        help="Frame clock: auto (the first that exists: timestamps, meta, then a filmed QR clock "
        "before the timecode) or one of timestamps (rgb_timestamps.npy), meta (video_start_time + "
        "PTS), timecode (GoPro MP4 timecode + creation_time), qr (a filmed QR clock). timecode and "
        "qr give capture times: no RGB latency is subtracted. \\[default: auto]",
    ),
    camera_clock_offset: float = typer.Option(
        None,
        "--camera-clock-offset",
        help="Seconds added to the camera's timecode clock to get host time (UMI's "
        "calibrate_timecode_offset). \\[default: 0]",
    ),
    qr_latency: float = typer.Option(
        None,
        "--qr-latency",
        help=f"QR clock: the filmed time is shown this long before it is captured (s). "
        f"\\[default: {defaults.QR_LATENCY_S}]",
    ),
    qr_search: float = typer.Option(
        None,
        "--qr-search",
        help="QR clock: look for the code in the first this many seconds. "
        f"\\[default: {defaults.QR_SEARCH_S:g}]",
    ),
    keep_lead_in: bool = typer.Option(
        False,
        "--keep-lead-in",
        help="QR clock: also store the lead-in (the frames up to the last QR code and the black "
        "stretch after it), which is dropped by default.",
    ),
    max_tactile_gap: float = typer.Option(
        None,
        "--max-tactile-gap",
        help=f"Reject an episode when a frame's matched tactile sample is further (s). "
        f"\\[default: {defaults.MAX_TACTILE_GAP_S}]",
    ),
    max_robot_gap: float = typer.Option(
        None,
        "--max-robot-gap",
        help="Reject an episode when a frame's robot pose / gripper width would be interpolated "
        f"between samples further apart (s). \\[default: {defaults.MAX_ROBOT_GAP_S}]",
    ),
    max_camera_miss: float = typer.Option(
        None,
        "--max-camera-miss",
        help="Several cameras: reject an episode when camera1.. lack a frame within half a frame "
        "period for more than this share of camera0's frames (dropped frames, a wrong clock). "
        f"\\[default: {defaults.MAX_CAMERA_MISS_SHARE}]",
    ),
    size: int = typer.Option(
        None, "--size", help=f"Side of the stored square frames (px). \\[default: {defaults.OUTPUT_SIZE}]"
    ),
    mask: Path = typer.Option(
        None, "--mask", help="Artifact mask (white = keep) for episodes whose meta.json names none."
    ),
    aruco_dict: str = typer.Option(
        None,
        "--aruco-dict",
        help=f"OpenCV ArUco dictionary of the tags to inpaint. \\[default: {defaults.ARUCO_DICT}]",
    ),
    no_inpaint: bool = typer.Option(
        False, "--no-inpaint", help="Keep ArUco tags (no detection, no inpainting)."
    ),
    inpaint_method: str = typer.Option(
        None,
        "--inpaint-method",
        help=f"fill (border colour) or telea (cv2.inpaint). \\[default: {defaults.INPAINT_METHOD}]",
    ),
    aruco_detect_width: int = typer.Option(
        None,
        "--aruco-detect-width",
        help=f"Detect tags on the frame reduced by a whole factor to at most this width (px). "
        f"\\[default: {defaults.ARUCO_DETECT_WIDTH}]",
    ),
    image_codec: str = typer.Option(
        None,
        "--image-codec",
        help="camera0_rgb codec: jpegxl (lossless), jpegxl-lossy or blosc-zstd. "
        f"\\[default: {defaults.IMAGE_CODEC}]",
    ),
    config: Path = typer.Option(None, "--config", help="JSON file of settings (flags given here win)."),
    latencies: Path = typer.Option(
        None,
        "--latencies",
        help="A felt latency --json report: its pooled estimates are the RGB and tactile latencies, "
        "and the timecode / QR episodes' --camera-clock-offset / --qr-latency where it has them "
        "(flags given here win; an episode's meta.json wins over both).",
    ),
    block_frames: int = typer.Option(
        defaults.BLOCK_FRAMES, "--block-frames", help="Frames per written block (memory per block)."
    ),
    decode_threads: int = typer.Option(
        None, "--decode-threads", help="Decoder threads per worker. \\[default: cores / workers]"
    ),
    json_path: Path = typer.Option(None, "--json", help="Also write the report as JSON to this file."),
    quiet: bool = typer.Option(
        False, "--quiet", "-q", help="No progress bars (the report table is printed)."
    ),
) -> None:
    """Synchronize raw demonstrations (MP4, tactile, robot log) into a Zarr replay buffer.

    The paper's supplement, "Timestamp Alignment": corrected time = received time − latency;
    RGB frames are the reference, trimmed to the span all streams cover;
    each pad gives its nearest tactile sample, robot state is interpolated (slerp for orientation);
    an episode with a tactile gap above --max-tactile-gap, or a frame inside a robot-log hole
    wider than --max-robot-gap, is rejected.
    Frames are masked, ArUco tags inpainted, centre-cropped and resized to --size.

    Ctrl-C, SIGTERM or SIGUSR1 stop after the episode being written with exit code 130, 143 or 138
    (128 + the signal) and print the command that resumes the store.

    [bold]Example:[/bold] felt sync raw/ out.zarr --workers 2 --json report.json
    """
    from feltcli.base.outputs import check_json_report, check_no_overlap, json_report_lock, write_json_report
    from feltcli.sync.command import launched_by_torchrun, run_sync, settings_from

    if json_path is not None:
        check_no_overlap(json_path, [raw, out], what="--json path")
    check_json_report(json_path, allowed=resume or overwrite, flag="--resume or --overwrite")
    from feltcli.latency.report import read_latencies

    settings = settings_from(
        config,
        {
            "rgb_latency_s": rgb_latency,
            "tactile_latency_s": tactile_latency,
            "robot_latency_s": robot_latency,
            "max_tactile_gap_s": max_tactile_gap,
            "max_robot_gap_s": max_robot_gap,
            "max_camera_miss_share": max_camera_miss,
            "clock": clock,
            "camera_clock_offset_s": camera_clock_offset,
            "qr_latency_s": qr_latency,
            "qr_search_s": qr_search,
            "keep_lead_in": True if keep_lead_in else None,
            "size": size,
            "mask": None if mask is None else str(mask),
            "aruco_dict": aruco_dict,
            "inpaint": False if no_inpaint else None,
            "inpaint_method": inpaint_method,
            "aruco_detect_width": aruco_detect_width,
            "image_codec": image_codec,
        },
        latencies=None if latencies is None else read_latencies(latencies),
    )
    progress = felt_progress(Console(stderr=True), FramesPerSecondColumn(only_marked=True), quiet=quiet)
    torchrun = launched_by_torchrun()
    ranks = torchrun_ranks("cpu") if torchrun else contextlib.nullcontext()
    stopping = polite_stop(context.obj, kept=_store_holds, fallback="sync", enabled=not torchrun)
    with (
        stopping as stop,
        ranks as dist,
        json_report_lock(json_path, "felt sync", dist),  # one writer per --json file
    ):
        with progress if dist is None or dist.is_main else contextlib.nullcontext():
            report = run_sync(
                raw,
                out,
                settings,
                workers=workers,
                resume=resume,
                overwrite=overwrite,
                block_frames=block_frames,
                decode_threads=decode_threads,
                shard=shard,
                dist=dist,
                on_progress=_SyncBars(progress),
                stop=stop,
            )
        if report is None:  # another torchrun rank: rank 0 prints the report
            return
        _print_report(report, json_path)
        if json_path is not None:
            write_json_report(json_path, report.to_dict(), command="sync")
    if report.exit_code:
        from feltcli.cli._tables import report_console

        report_console(json_path).print("[bold red]no episode was written[/bold red]")
        raise typer.Exit(report.exit_code)


def _print_report(report: SyncReport, json_path: Path | None = None) -> None:
    from feltcli.cli._tables import print_fitted, report_console

    stdout = report_console(json_path)
    stdout.print(f"[bold]felt sync[/bold] → {escape(report.output)}")
    print_fitted(stdout, _table(report), DROPPED_FIRST)
    for line in _reasons(report):
        stdout.print(f"[yellow]•[/yellow] {line}")
    for line in report.latency_notes():
        stdout.print(f"[yellow]warning:[/yellow] {escape(line)}")
    fps = f" at {report.fps:,.0f} frames/s" if report.fps else ""
    stdout.print(
        f"kept {len(report.kept)}, rejected {len(report.rejected)}, skipped {len(report.skipped)}: "
        f"{report.frames_written} frames written{fps} in {report.seconds:.1f} s; "
        f"the store holds {counted(report.store_episodes, 'episode')}"
    )


def register(app: typer.Typer) -> None:
    app.command(name="sync", cls=FeltCommand)(sync)
