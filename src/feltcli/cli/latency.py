"""`felt latency RAW_DIR`: run :func:`feltcli.latency.run.measure_latencies`, draw progress, print
the episodes, the pooled estimates and the `felt sync` flags that use them."""

from __future__ import annotations

import json
import shlex
from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.console import Console
from rich.markup import escape
from rich.table import Table

from feltcli.base import defaults
from feltcli.base.plurals import counted
from feltcli.cli._help import FeltCommand
from feltcli.cli._progress import felt_progress

if TYPE_CHECKING:
    from feltcli.latency.estimate import Pooled
    from feltcli.latency.report import LatencyReport


def _seconds(value: float | None) -> str:
    return "" if value is None else f"{value:.3f}"


def _table(report: LatencyReport, camera: str | None = None) -> Table:
    title = "felt latency (reference: the robot log)"
    if camera is not None:
        title = f"{camera} (reference: its own robot log)"
    table = Table(title=title, title_justify="left")
    table.add_column("episode", no_wrap=True)
    table.add_column("status", no_wrap=True)
    table.add_column("rgb (s)", justify="right")
    table.add_column("tactile (s)", justify="right")
    table.add_column("conf", justify="right")
    for e in report.episodes:  # the reasons go under the table, a line each (a column took 7 lines)
        row = e.to_dict()
        style = "green" if e.status == "ok" else "yellow"
        table.add_row(
            escape(e.name),
            f"[{style}]{e.status}[/]",
            _seconds(row["rgb_latency_s"]),
            _seconds(row["tactile_latency_s"]),
            f"{e.confidence:.2f}",
        )
    return table


def _reasons(report: LatencyReport) -> list[str]:
    """Why an estimate is missing, one paragraph per episode under the table (as felt sync does)."""
    return [f"[yellow]•[/yellow] {escape(e.name)}: {escape(e.reason)}" for e in report.episodes if e.reason]


def _pads_table(report: LatencyReport, camera: str | None = None) -> Table:
    """Per episode: the frame clock sync times it by, and each pad's own latency."""
    table = Table(title="clocks and pads" + ("" if camera is None else f" of {camera}"), title_justify="left")
    table.add_column("episode", no_wrap=True)
    table.add_column("clock", no_wrap=True)
    table.add_column("left (s)", justify="right")
    table.add_column("right (s)", justify="right")
    table.add_column("R−L (ms)", justify="right")
    table.add_column("pads", no_wrap=True)
    for e in report.episodes:
        pads = e.pads
        verdict = "" if pads is None else ("[bold]differ[/]" if pads.differ else "agree")
        shared = f" +{'/'.join(e.shared_streams)}" if e.shared_streams else ""
        table.add_row(
            escape(e.name),
            ("" if e.clock is None else e.clock.name) + escape(shared),
            _seconds(e.left.latency_s if e.left.status == "ok" else None),
            _seconds(e.right.latency_s if e.right.status == "ok" else None),
            "" if pads is None else f"{pads.difference_s * 1000:+.1f}±{pads.standard_error_s * 1000:.1f}",
            verdict,
        )
    return table


def _interval(pooled: Pooled) -> str:
    lo, hi = pooled.ci95_s or (0.0, 0.0)
    over = counted(pooled.episodes_used, "episode")
    return f"{pooled.estimate_s:.3f} s, 95% [{lo:.3f}, {hi:.3f}] over {over}"


def _pooled_lines(report: LatencyReport) -> list[str]:
    """The pooled estimates, one line each (≤ 80 columns): RGB for receive-time clocks, each
    capture clock's correction, tactile, each pad, and whether the pads differ."""
    lines = []
    for stream in ("rgb", "tactile"):
        pooled, configured = report.pooled[stream], report.configured[stream]
        # the RGB line is the receive-time episodes': left out when every episode has a capture clock
        only_capture = stream == "rgb" and report.rgb_clocks and "receive" not in report.rgb_clocks
        if not pooled.episodes_used:
            if not only_capture:
                lines.append(f"{stream:<8} undetermined in every episode (configured {configured:.3f} s)")
        else:
            lines += _estimate_lines(stream, report)
        if stream == "rgb":
            lines += _capture_lines(report)
    lines += _pad_lines(report)
    return lines


def _estimate_lines(stream: str, report: LatencyReport) -> list[str]:
    """The pooled estimate against what sync applied to its episodes: the configured latency, or
    meta.json's where an episode sets its own (then a line says so)."""
    pooled, applied = report.pooled[stream], report.applied(stream)
    compared = report.configured[stream] if applied is None else applied.mean_s
    delta = ((pooled.estimate_s or 0.0) - compared) * 1000.0
    lines = [f"{stream:<8} {_interval(pooled)} ({round(delta):+d} ms vs {compared:.3f})"]  # no "-0 ms"
    if applied is not None and applied.set_in_meta:
        setters = f"{applied.set_in_meta} of {counted(applied.episodes, 'episode')}"
        what = "vs the mean applied" if applied.distinct > 1 else "vs what they applied"
        lines.append(f"  ({setters} set {stream}_latency_s in meta.json; {what})")
    return lines


def _capture_lines(report: LatencyReport) -> list[str]:
    lines = []
    for family, pool in report.rgb_clocks.items():
        if family == "receive":
            continue
        if not pool.value.episodes_used:
            lines.append(f"rgb/{family} undetermined in every episode")
            continue
        # L for a capture clock: how far its frame times are off the robot log's
        lines.append(f"rgb/{family:<8} {_interval(pool.latency)}")
        lo, hi = pool.value.ci95_s or (0.0, 0.0)
        lines.append(f"  → {pool.flag} {pool.value.estimate_s:.3f}, 95% [{lo:.3f}, {hi:.3f}]")
        if pool.set_in_meta:
            setters = counted(pool.set_in_meta, "episode")
            lines.append(f"  ({setters} set {pool.setting.key} in meta.json, which wins)")
    return lines


def _pad_lines(report: LatencyReport) -> list[str]:
    lines = []
    for side in ("left", "right"):
        pooled = report.pads.get(side)
        if pooled is not None and pooled.episodes_used:
            lines.append(f"  {side:<6} {_interval(pooled)}")
    difference = report.pads.get("right_minus_left")
    if difference is None or not difference.episodes_used or difference.ci95_s is None:
        return lines
    lo, hi = (v * 1000 for v in difference.ci95_s)
    text = f"right − left {difference.estimate_s * 1000:+.1f} ms, 95% [{lo:+.1f}, {hi:+.1f}]"
    if report.pads_differ:
        lines.append(f"  the pads DIFFER: {text}")
        lines.append("  (felt sync applies one tactile latency to both pads)")
    else:
        lines.append(f"  the pads agree: {text}")
    return lines


def latency(
    raw: Path = typer.Argument(..., help="Folder of raw episodes, as felt sync reads it."),
    episodes: str = typer.Option(
        None, "--episodes", help="Comma-separated episode names to measure (default: all)."
    ),
    rgb_latency: float = typer.Option(
        defaults.RGB_LATENCY_S, "--rgb-latency", help="Configured RGB latency (s): the search centre."
    ),
    tactile_latency: float = typer.Option(
        defaults.TACTILE_LATENCY_S, "--tactile-latency", help="Configured tactile latency (s)."
    ),
    robot_latency: float = typer.Option(
        defaults.ROBOT_LATENCY_S, "--robot-latency", help="Robot-state latency (s): the reference."
    ),
    search: float = typer.Option(0.5, "--search", help="Search this far (s) either side of each latency."),
    clock: str = typer.Option(
        "auto", "--clock", help="Frame clock, as felt sync --clock: auto, timestamps, meta, timecode or qr."
    ),
    camera_clock_offset: float = typer.Option(
        0.0, "--camera-clock-offset", help="Seconds added to the timecode clock (as felt sync)."
    ),
    qr_latency: float = typer.Option(
        defaults.QR_LATENCY_S, "--qr-latency", help="QR clock latency (s), as felt sync."
    ),
    workers: int = typer.Option(
        None, "--workers", "-w", help="Episodes measured in parallel. \\[default: number of cores]"
    ),
    json_path: Path = typer.Option(None, "--json", help="Also write the report as JSON to this file."),
    overwrite: bool = typer.Option(False, "--overwrite", help="Replace an existing --json report."),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
) -> None:
    """Measure the RGB and tactile latencies from the recordings themselves.

    Relative to the robot log: the lag that makes the gripper width best predictable from the
    frames, and the lag at which what both pads feel follows the squeeze the width implies, also
    for each pad on its own (docs/latency.md). Episodes that cannot tell are undetermined, with the
    reason; exit code 1 when none can. Prints the felt sync flags that use the pooled estimates:
    for timecode / QR episodes, the camera clock offset / QR latency that times their frames.

    [bold]Example:[/bold] felt latency raw/ --workers 2 --json latency.json
    """
    from feltcli.base.cores import usable_cores
    from feltcli.base.outputs import check_json_report, check_no_overlap, json_report_lock, write_json_report
    from feltcli.latency.run import LatencySettings, measure_latencies
    from feltcli.sync.frame_clock import ClockOptions

    if json_path is not None:
        check_no_overlap(json_path, [raw], what="--json path")
    with json_report_lock(json_path, "felt latency"):  # one writer per --json file, for the whole run
        check_json_report(json_path, allowed=overwrite)
        settings = LatencySettings(
            rgb_latency_s=rgb_latency,
            tactile_latency_s=tactile_latency,
            robot_latency_s=robot_latency,
            search_s=search,
            clock=ClockOptions(clock, camera_clock_offset, qr_latency),
        )
        names = None if episodes is None else [n.strip() for n in episodes.split(",") if n.strip()]
        bar = felt_progress(Console(stderr=True), quiet=quiet)
        task = bar.add_task("episodes", total=None)
        with bar:
            report = measure_latencies(
                raw,
                settings,
                episodes=names,
                workers=workers if workers is not None else usable_cores(),
                on_episode=lambda done, total, name: bar.update(
                    task, completed=done, total=total, description=f"episodes ({escape(name)})"
                ),
            )
        from feltcli.cli._tables import report_console

        out = report_console(json_path)
        out.print(_table(report))
        for line in _reasons(report):
            out.print(line)
        out.print(_pads_table(report))
        for line in _pooled_lines(report):
            out.print(escape(line))
        for camera, camera_report in report.cameras.items():  # a bimanual take's camera1..
            out.print(_table(camera_report, camera))
            for line in _reasons(camera_report):
                out.print(line)
            out.print(_pads_table(camera_report, camera))
            for line in _pooled_lines(camera_report):
                out.print(escape(line))
        if json_path is not None:
            write_json_report(json_path, report.to_dict(), command="latency")
    if report.exit_code:
        out.print("[bold red]no episode determined a latency[/bold red]")
        raise typer.Exit(report.exit_code)
    # a command to paste: shell-quoted, and never broken into lines by the console (soft wrap)
    out.print(f"use: {escape(shlex.join(['felt', 'sync', str(raw), 'OUT.zarr']))} \\", soft_wrap=True)
    out.print(f"  {report.sync_flags()}", soft_wrap=True)
    out.print("(an episode's meta.json latencies and clock settings win over these flags)")
    cameras = {name: r.setting_values() for name, r in report.cameras.items() if r.setting_values()}
    if cameras:  # one line a camera (80 columns): its entry of --config's "cameras"
        out.print('further cameras: felt sync --config\'s "cameras" (or camera{i}/meta.json):')
        for name, values in cameras.items():
            rounded = {key: round(value, 3) for key, value in values.items()}
            out.print(f"  {json.dumps(name)}: {json.dumps(rounded)}", soft_wrap=True)


def register(app: typer.Typer) -> None:
    app.command(name="latency", cls=FeltCommand)(latency)
