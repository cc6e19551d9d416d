"""`felt view DATA`: call :func:`feltcli.view.cameras.view_cameras`, draw progress, print."""

from __future__ import annotations

from pathlib import Path

import typer
from rich.console import Console
from rich.markup import escape

from feltcli.base import defaults
from feltcli.base.errors import ConfigError
from feltcli.cli._help import FeltCommand
from feltcli.cli._progress import FramesPerSecondColumn, felt_progress


def view(
    data: Path = typer.Argument(
        ..., help="A replay buffer (.zarr / .zarr.zip), a LeRobot v3 dataset, or ONE raw episode folder."
    ),
    episode: int = typer.Option(
        0, "--episode", "-e", help="Episode index (stores and datasets); -1 is the last."
    ),
    out: Path = typer.Option(
        None, "--out", "-o", help="MP4 to write. \\[default: DATA_episodeN.mp4 here]", show_default=False
    ),
    key: list[str] = typer.Option(
        [], "--key", help="Another tactile key to show under the real one (repeatable).", show_default=False
    ),
    fps: float = typer.Option(None, "--fps", help="Frame rate of the video. \\[default: the episode's own]"),
    png: Path = typer.Option(
        None,
        "--png",
        help="Write a contact sheet of --frames frames to this PNG instead.",
        show_default=False,
    ),
    frames: int = typer.Option(8, "--frames", help="Frames on the contact sheet, evenly spaced."),
    cameras: str = typer.Option(
        None,
        "--cameras",
        help="Wrist cameras side by side, e.g. 0,1, each with its pads and its gripper's chart. "
        "\\[default: every camera with tactile]",
        show_default=False,
    ),
    overwrite: bool = typer.Option(
        False, "--overwrite", help="Replace an existing file written by felt view."
    ),
    rgb_latency: float = typer.Option(
        None, "--rgb-latency", help="Raw episode: RGB latency (s), as felt sync."
    ),
    tactile_latency: float = typer.Option(
        None, "--tactile-latency", help="Raw episode: tactile latency (s)."
    ),
    robot_latency: float = typer.Option(
        None, "--robot-latency", help="Raw episode: robot-state latency (s)."
    ),
    max_tactile_gap: float = typer.Option(
        None, "--max-tactile-gap", help="Raw episode: tactile gap limit (s)."
    ),
    max_robot_gap: float = typer.Option(
        None, "--max-robot-gap", help="Raw episode: robot-log gap limit (s)."
    ),
    size: int = typer.Option(
        None,
        "--size",
        help=f"Raw episode: side of the cropped frames (px). \\[default: {defaults.OUTPUT_SIZE}]",
    ),
    mask: Path = typer.Option(None, "--mask", help="Raw episode: artifact mask (white = keep)."),
    no_inpaint: bool = typer.Option(False, "--no-inpaint", help="Raw episode: keep ArUco tags."),
    clock: str = typer.Option(
        None, "--clock", help="Raw episode: frame clock, as felt sync --clock. \\[default: auto]"
    ),
    camera_clock_offset: float = typer.Option(
        None, "--camera-clock-offset", help="Raw episode: timecode clock offset (s), as felt sync."
    ),
    qr_latency: float = typer.Option(None, "--qr-latency", help="Raw episode: QR clock latency (s)."),
    config: Path = typer.Option(None, "--config", help="Raw episode: JSON file of felt sync settings."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
) -> None:
    """Watch one episode: the RGB frame, both pads as heat maps (one colour scale per episode), and
    a strip chart of gripper width and pad pressure with a cursor. A raw episode folder is synced
    in memory with felt sync's flags, so a latency can be checked by eye; nothing else is written.

    [bold]Example:[/bold] felt view raw/ep_003 --rgb-latency 0.262 --out ep_003.mp4
    """
    from feltcli.sync.command import settings_from
    from feltcli.view.cameras import view_cameras
    from feltcli.view.episode_video import ViewSettings
    from feltcli.view.sources import is_raw_episode

    sync_flags = {
        "rgb_latency_s": rgb_latency,
        "tactile_latency_s": tactile_latency,
        "robot_latency_s": robot_latency,
        "max_tactile_gap_s": max_tactile_gap,
        "max_robot_gap_s": max_robot_gap,
        "size": size,
        "mask": None if mask is None else str(mask),
        "inpaint": False if no_inpaint else None,
        "clock": clock,
        "camera_clock_offset_s": camera_clock_offset,
        "qr_latency_s": qr_latency,
    }
    raw = is_raw_episode(data)
    if not raw and (config is not None or any(v is not None for v in sync_flags.values())):
        raise ConfigError("the felt sync flags apply to a raw episode folder only", path=data)
    if out is not None and png is not None:
        raise ConfigError("--out and --png exclude each other", hint="--png writes a contact sheet instead")
    target = png or out  # None: DATA_episodeN.mp4, N the episode's own index (-1 resolved)
    settings = ViewSettings(fps=fps, extra_keys=tuple(key), frames=frames)
    console = Console(stderr=True)
    bar = felt_progress(console, FramesPerSecondColumn(), quiet=quiet)
    task = bar.add_task("drawing frames", total=None)

    def on_progress(done: int, total: int) -> None:
        bar.update(task, completed=done, total=total)

    with bar:
        report = view_cameras(
            data,
            target,
            episode=episode,
            cameras=None if cameras is None else _parse_cameras(cameras),
            settings=settings,
            sync_settings=settings_from(config, sync_flags) if raw else None,
            contact_sheet=png is not None,
            overwrite=overwrite,
            progress=on_progress,
        )
    what = (
        f"contact sheet of frames {report.contact_sheet_frames}" if png else f"{report.frames_drawn} frames"
    )
    for note in report.notes:
        Console(stderr=True, highlight=False).print(f"[yellow]warning:[/yellow] {escape(note)}")
    Console(highlight=False).print(
        f"wrote {escape(report.output)}: {escape(report.episode)}, {what}, {report.width}×{report.height} "
        f"at {report.fps:.2f} fps, colour scale {report.colour_scale[0]:.2f}..{report.colour_scale[1]:.2f} "
        f"({report.seconds:.1f} s)"
    )


def _parse_cameras(text: str) -> tuple[int, ...]:
    from feltcli.base.cameras import parse_cameras

    try:
        return parse_cameras(text)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--cameras") from None


def register(app: typer.Typer) -> None:
    app.command(name="view", cls=FeltCommand)(view)
