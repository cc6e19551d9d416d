"""`felt sync RAW OUT`:
run :func:`feltcli.sync.dataset.sync_dataset`, draw progress and the report."""

from __future__ import annotations

import contextlib
import dataclasses
import json
import os
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import typer
from rich.console import Console
from rich.markup import escape
from rich.progress import Progress
from rich.table import Table

from feltcli.base import defaults
from feltcli.base.errors import ConfigError, InputError
from feltcli.cli._help import FeltCommand
from feltcli.cli._progress import FramesPerSecondColumn, felt_progress
from feltcli.cli._ranks import torchrun_ranks

if TYPE_CHECKING:
    from feltcli.sync.dataset import SyncProgress, SyncReport, SyncSettings


def _settings(config: Path | None, flags: dict[str, Any]) -> SyncSettings:
    """Defaults ← ``--config`` JSON file ← flags given on the command line."""
    from feltcli.sync.dataset import SyncSettings

    values: dict[str, Any] = {}
    if config is not None:
        try:
            values = json.loads(config.read_text())
        except (OSError, json.JSONDecodeError) as exc:
            raise InputError(f"not a readable JSON settings file ({exc})", path=config) from exc
        if not isinstance(values, dict):
            raise ConfigError("the settings file must hold a JSON object", path=config)
        known = {f.name for f in dataclasses.fields(SyncSettings)}
        unknown = sorted(set(values) - known)
        if unknown:
            raise ConfigError(
                f"unknown settings {unknown}", path=config, hint=f"known: {', '.join(sorted(known))}"
            )
    values.update({k: v for k, v in flags.items() if v is not None})
    try:
        return SyncSettings(**values)
    except TypeError as exc:
        raise ConfigError(f"bad settings: {exc}", path=config) from exc


def _table(report: SyncReport) -> Table:
    table = Table(title=f"felt sync → {escape(report.output)}", title_justify="left")
    for name, justify in (
        ("episode", "left"),
        ("status", "left"),
        ("frames kept", "right"),
        ("max tactile gap", "right"),
        ("tags inpainted", "right"),
        ("fps", "right"),
        ("reason", "left"),
    ):
        table.add_column(name, justify=justify, overflow="fold", no_wrap=name in ("episode", "status"))  # type: ignore[arg-type]
    style = {"kept": "green", "rejected": "red", "skipped": "dim"}
    for e in report.episodes:
        table.add_row(
            escape(e.name),
            f"[{style[e.status]}]{e.status}[/]",
            f"{e.frames_kept}/{e.frames_total}" if e.frames_total else "",
            "" if e.max_tactile_gap_ms is None else f"{e.max_tactile_gap_ms:.1f} ms",
            "" if e.status == "rejected" else str(e.tags_inpainted),
            "" if e.fps is None or e.status == "skipped" else f"{e.fps:,.0f}",
            escape(e.reason),
        )
    return table


def sync(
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
    max_tactile_gap: float = typer.Option(
        None,
        "--max-tactile-gap",
        help=f"Reject an episode when a frame's matched tactile sample is further (s). "
        f"\\[default: {defaults.MAX_TACTILE_GAP_S}]",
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
    an episode with a tactile gap above --max-tactile-gap is rejected.
    Frames are masked, ArUco tags inpainted, centre-cropped and resized to --size.

    [bold]Example:[/bold] felt sync raw/ out.zarr --workers 2 --json report.json
    """
    from feltcli.base.outputs import check_json_report, check_no_overlap, write_json_report
    from feltcli.sync.dataset import default_workers, sync_dataset
    from feltcli.sync.sharding import parse_shard

    if json_path is not None:
        check_no_overlap(json_path, [raw, out], what="--json path")
    check_json_report(json_path, allowed=resume or overwrite, flag="--resume or --overwrite")
    settings = _settings(
        config,
        {
            "rgb_latency_s": rgb_latency,
            "tactile_latency_s": tactile_latency,
            "robot_latency_s": robot_latency,
            "max_tactile_gap_s": max_tactile_gap,
            "size": size,
            "mask": None if mask is None else str(mask),
            "aruco_dict": aruco_dict,
            "inpaint": False if no_inpaint else None,
            "inpaint_method": inpaint_method,
            "aruco_detect_width": aruco_detect_width,
            "image_codec": image_codec,
        },
    )
    console = Console(stderr=True)
    progress = felt_progress(console, FramesPerSecondColumn(only_marked=True), quiet=quiet)
    tasks: dict[str, Any] = {}

    def on_progress(event: SyncProgress) -> None:
        if not tasks:
            tasks["episodes"] = progress.add_task("episodes", total=event.episodes_total)
            tasks["frames"] = progress.add_task("frames", total=max(event.frames_total, 1), rate=True)
        progress.update(tasks["episodes"], completed=event.episodes_done)
        progress.update(
            tasks["frames"], completed=event.frames_done, total=max(event.frames_total, event.frames_done, 1)
        )
        if event.event == "episode_started" and event.episode:
            progress.update(tasks["episodes"], description=f"episodes ({escape(event.episode)})")

    options: dict[str, Any] = {
        "workers": workers if workers is not None else default_workers(),
        "resume": resume,
        "overwrite": overwrite,
        "block_frames": block_frames,
        "decode_threads": decode_threads,
    }
    if os.environ.get("WORLD_SIZE", "1") not in ("", "1"):  # launched by torchrun: one share per rank
        if shard is not None:
            raise ConfigError("--shard and torchrun exclude each other: each rank takes its share itself")
        report = _sync_across_ranks(raw, out, settings, options, progress, on_progress)
        if report is None:
            return
    else:
        with progress:
            report = sync_dataset(
                raw,
                out,
                settings,
                **options,
                on_progress=on_progress,
                shard=None if shard is None else parse_shard(shard),
            )
    stdout = Console(highlight=False)
    stdout.print(_table(report))
    fps = f" at {report.fps:,.0f} fps" if report.fps else ""
    stdout.print(
        f"kept {len(report.kept)}, rejected {len(report.rejected)}, skipped {len(report.skipped)}: "
        f"{report.frames_written} frames written{fps} in {report.seconds:.1f} s; "
        f"the store holds {report.store_episodes} episodes"
    )
    if json_path is not None:
        write_json_report(json_path, report.to_dict(), command="sync")
    if report.exit_code:
        stdout.print("[bold red]no episode was written[/bold red]")
        raise typer.Exit(report.exit_code)


def _sync_across_ranks(
    raw: Path,
    out: Path,
    settings: SyncSettings,
    options: dict[str, Any],
    progress: Progress,
    on_progress: Callable[[SyncProgress], None],
) -> SyncReport | None:
    """Under torchrun: this rank's share, rank 0's merge; the report on rank 0, None elsewhere."""
    from feltcli.sync.sharded import sync_across_ranks

    with torchrun_ranks("cpu") as ctx, progress if ctx.is_main else contextlib.nullcontext():
        report = sync_across_ranks(
            raw, out, settings, dist=ctx, **options, on_progress=on_progress if ctx.is_main else None
        )
    return report if ctx.is_main else None


def register(app: typer.Typer) -> None:
    app.command(name="sync", cls=FeltCommand)(sync)
