"""`felt metrics`: parse, call :func:`feltcli.eval.cameras.run_camera_metrics` (scores each camera, writes
JSON / report), print tables."""

from __future__ import annotations

import math
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING

import typer
from rich.console import Console
from rich.table import Table

from feltcli.base.defaults import DEFAULT_RGB_KEY, DEFAULT_TACTILE_KEY, LPIPS_SIZE
from feltcli.base.errors import ConfigError
from feltcli.base.plurals import counted
from feltcli.cli._help import FeltCommand
from feltcli.cli._progress import felt_progress

if TYPE_CHECKING:
    from rich.progress import Progress, TaskID

    from feltcli.eval.cameras import CameraMetricsRun
    from feltcli.eval.events import EventsReport
    from feltcli.eval.metrics import MetricsReport, MetricValue
    from feltcli.eval.run import MetricsRun

console = Console(stderr=True, highlight=False)


def parse_size(text: str) -> tuple[int, int]:
    """``"48x256"`` → ``(48, 256)``."""
    try:
        h, w = (int(v) for v in text.lower().split("x"))
    except ValueError:
        raise ConfigError(f"--lpips-size {text!r} is not HxW (e.g. 48x256)") from None
    return h, w


def metrics(
    pred: Path = typer.Argument(
        ..., help="Store holding the predictions (.zarr, .zarr.zip or a LeRobot dataset).", show_default=False
    ),
    gt: Path = typer.Argument(
        ..., help="Store holding the ground truth (may be the same store).", show_default=False
    ),
    pred_key: str = typer.Option(DEFAULT_TACTILE_KEY, "--pred-key", help="Prediction key in PRED."),
    gt_key: str = typer.Option(DEFAULT_TACTILE_KEY, "--gt-key", help="Ground-truth key in GT."),
    align: str = typer.Option(
        "index", "--align", help="index: equal episode ends, row i vs row i; timestamp: nearest 'timestamp'."
    ),
    tau: float = typer.Option(0.20, "--tau", help="Contact intensity threshold (paper: 0.20)."),
    n_min: int = typer.Option(
        12, "--n-min", help="Cells above --tau for a pad to be in contact (paper: 12)."
    ),
    energy_min_gt: float = typer.Option(
        1.0, "--energy-min-gt", help="Energy ratio counts frames whose GT pressure sum exceeds this."
    ),
    sweep: bool = typer.Option(False, "--sweep", help="Frame accuracy over the paper's 8x5 threshold grid."),
    no_events: bool = typer.Option(
        False, "--no-events", help="Skip the contact events (onset / release timing, F1)."
    ),
    min_contact: int = typer.Option(
        3, "--min-contact", help="Consecutive contact frames that make a contact event."
    ),
    event_window: float = typer.Option(
        0.5, "--event-window", help="Seconds within which a predicted onset / release matches the GT's."
    ),
    join_gap: int = typer.Option(
        1,
        "--join-gap",
        help="Close dropouts of at most N frames out of contact before cutting events (0: none).",
    ),
    fps: float | None = typer.Option(
        None,
        "--fps",
        help="Frame rate for event times when no store has timestamps or a LeRobot fps.",
        show_default=False,
    ),
    per_episode: bool = typer.Option(False, "--per-episode", help="Print a table row per episode."),
    bootstrap: int = typer.Option(1000, "--bootstrap", help="Episode resamples for the 95% CIs (0: none)."),
    seed: int = typer.Option(0, "--seed", help="Seed of the bootstrap and of the report's frame sample."),
    lpips_weights: Path | None = typer.Option(
        None,
        "--lpips-weights",
        help="torchvision alexnet-owt-7be5be79.pth (default: the torch hub cache folder).",
        show_default=False,
    ),
    lpips_heads: Path | None = typer.Option(
        None,
        "--lpips-heads",
        help="LPIPS v0.1 alex.pth linear heads (default: an installed lpips package's weights/v0.1/).",
        show_default=False,
    ),
    no_lpips: bool = typer.Option(False, "--no-lpips", help="Skip LPIPS (the slow metric)."),
    lpips_size: str = typer.Option(
        f"{LPIPS_SIZE[0]}x{LPIPS_SIZE[1]}", "--lpips-size", help="Upsampled LPIPS input HxW."
    ),
    device: str = typer.Option(
        "auto", "--device", help="Device for LPIPS: auto (a GPU when there is one), cpu, cuda or cuda:N."
    ),
    quiet: bool = typer.Option(False, "--quiet", "-q", help="No progress bar."),
    json_path: Path | None = typer.Option(
        None, "--json", help="Write every figure and the settings as JSON here.", show_default=False
    ),
    report_dir: Path | None = typer.Option(
        None, "--report", help="Write PNGs and index.html into this folder.", show_default=False
    ),
    cameras: str | None = typer.Option(
        None,
        "--cameras",
        help="Wrist cameras to score, e.g. 0,1: each camera's keys (camera0 → cameraN in --pred-key / "
        "--gt-key), then all pooled. \\[default: every camera with both keys]",
        show_default=False,
    ),
    samples: int = typer.Option(8, "--samples", help="Frames shown in the report."),
    rgb_key: str = typer.Option(DEFAULT_RGB_KEY, "--rgb-key", help="RGB key shown in the report."),
    allow_nonfinite: bool = typer.Option(
        False,
        "--allow-nonfinite",
        help="Leave frames with NaN / infinite values out (counted in the report) instead of refusing.",
    ),
    overwrite: bool = typer.Option(
        False, "--overwrite", help="Replace an existing --json file / --report folder (felt's own only)."
    ),
) -> None:
    """Score predicted tactile images against ground truth, with 95% bootstrap CIs over episodes.

    LPIPS, energy ratio, frame accuracy, panel asymmetry error and temporal stability; contact events:
    onset / release timing (ms, late positive), event precision / recall / F1, GT contact time covered.
    LPIPS needs --lpips-weights alexnet-owt-7be5be79.pth --lpips-heads alex.pth (else: unavailable).
    --report DIR writes sample frames, threshold-sweep curves and per-episode bars.

    [bold]Example:[/bold] felt metrics pred.zarr gt.zarr --json metrics.json
    """
    from feltcli.eval.cameras import run_camera_metrics
    from feltcli.eval.metrics import MetricsConfig
    from feltcli.eval.run import MetricsRequest

    request = MetricsRequest(
        pred=pred,
        gt=gt,
        pred_key=pred_key,
        gt_key=gt_key,
        align=align,
        config=MetricsConfig(
            contact_tau=tau,
            contact_min_cells=n_min,
            energy_min_gt=energy_min_gt,
            bootstrap_resamples=bootstrap,
            bootstrap_seed=seed,
            event_min_contact=min_contact,
            event_window_s=event_window,
            event_join_gap=join_gap,
            event_fps=fps,
        ),
        sweep=sweep,
        events=not no_events,
        use_lpips=not no_lpips,
        lpips_weights=lpips_weights,
        lpips_heads=lpips_heads,
        lpips_size=parse_size(lpips_size),
        device=device,
        json_path=json_path,
        report_dir=report_dir,
        samples=samples,
        sample_seed=seed,
        rgb_key=rgb_key,
        allow_nonfinite=allow_nonfinite,
        overwrite=overwrite,
    )
    camera_list = None if cameras is None else _parse_cameras(cameras)
    with felt_progress(console, quiet=quiet) as bar:
        progress = _BarProgress(bar, bar.add_task("scoring frames", total=None))
        result = run_camera_metrics(request, camera_list, progress=progress)
    if result.cameras is None:
        print_run(result.runs[0], sweep=sweep, per_episode=per_episode)
        return
    print_cameras(result, sweep=sweep, per_episode=per_episode)


def _parse_cameras(text: str) -> tuple[int, ...]:
    from feltcli.base.cameras import parse_cameras

    try:
        return parse_cameras(text)
    except ValueError as exc:
        raise typer.BadParameter(str(exc), param_hint="--cameras") from None


def print_cameras(result: CameraMetricsRun, *, sweep: bool, per_episode: bool) -> None:
    """Each camera's tables, then one row per camera and the pooled row."""
    from feltcli.base.outputs import is_stdout
    from feltcli.cli._tables import report_console

    out = report_console(result.json_path)
    assert result.cameras is not None
    for camera, run in zip(result.cameras, result.runs, strict=True):
        settings = run.report.settings
        out.print(
            f"[bold]camera {camera}[/bold]: {settings.get('pred_key', '')} vs {settings.get('gt_key', '')}"
        )
        print_run(replace(run, json_path=result.json_path), sweep=sweep, per_episode=per_episode, wrote=False)
    out.print(cameras_table(result))
    if result.json_path is not None and not is_stdout(result.json_path):
        out.print(f"wrote {result.json_path}")


CAMERA_COLUMNS = (
    ("MAE", "mae"),
    ("LPIPS", "lpips"),
    ("energy", "energy_ratio"),
    ("accuracy", "frame_accuracy"),
    ("asym.", "panel_asymmetry_error"),
    ("temporal", "temporal_change_ratio"),
)
"""The pooled table's columns: the paper's figures, short enough for 80 columns."""


def cameras_table(result: CameraMetricsRun) -> Table:
    """A row per camera and the pooled row (every camera's frames; CIs over episodes in --json)."""
    assert result.cameras is not None
    rows = [
        (f"camera {c}", run.report.overall, run.report.n_frames)
        for c, run in zip(result.cameras, result.runs, strict=True)
    ]
    rows.append(("pooled", result.pooled, result.n_frames))
    names = [(header, key) for header, key in CAMERA_COLUMNS if all(key in overall for _, overall, _ in rows)]
    table = Table(
        title=f"felt metrics: {counted(len(result.cameras), 'camera')}, pooled", title_justify="left"
    )
    table.add_column("camera", style="bold")
    table.add_column("frames", justify="right")
    for header, _ in names:
        table.add_column(header, justify="right")
    for i, (label, overall, n_frames) in enumerate(rows):
        if i == len(rows) - 1:
            table.add_section()
        table.add_row(label, f"{n_frames:,}", *(_fmt(overall[key].value) for _, key in names))
    return table


class _BarProgress:
    """The scoring callback: moves one bar of a Rich progress display."""

    def __init__(self, bar: Progress, task: TaskID):
        self.bar, self.task = bar, task

    def __call__(self, done: int, total: int) -> None:
        self.bar.update(self.task, completed=done, total=total)


def print_run(run: MetricsRun, *, sweep: bool, per_episode: bool, wrote: bool = True) -> None:
    """The tables and notes of a run, on stdout (stderr when ``--json -`` takes stdout)."""
    from feltcli.base.outputs import is_stdout
    from feltcli.cli._tables import report_console

    result = run.report
    out = report_console(run.json_path)  # stderr when --json - takes stdout
    out.print(overall_table(result))
    for warning in result.warnings():
        out.print(f"[bold yellow]warning:[/bold yellow] {warning}")
    if "lpips" not in result.overall:
        out.print(f"[yellow]LPIPS unavailable:[/yellow] {result.lpips_status}")
    if sweep and result.sweep is not None:
        out.print(sweep_table(result))
    if result.events is None:
        out.print(f"[yellow]contact events unavailable:[/yellow] {result.events_status}")
    if per_episode:
        out.print(per_episode_table(result))
        if result.events is not None:
            out.print(per_episode_events_table(result))
    if result.excluded_nonfinite:
        left_out = ", ".join(f"{k} {v:,}" for k, v in result.excluded_nonfinite.items())
        out.print(f"[yellow]frames with NaN / infinite values left out:[/yellow] {left_out}")
    if wrote and run.json_path is not None and not is_stdout(run.json_path):
        out.print(f"wrote {run.json_path}")
    if run.report_index is not None:
        out.print(f"wrote {run.report_index}")


def _fmt(value: float, digits: int = 4) -> str:
    return "n/a" if not math.isfinite(value) else f"{value:.{digits}f}"


def overall_table(result: MetricsReport) -> Table:
    from feltcli.eval.report import METRIC_LABELS

    table = Table(
        title=(
            f"felt metrics: {counted(result.n_frames, 'frame')}, "
            f"{counted(len(result.per_episode), 'episode')}"
        ),
        title_justify="left",
    )
    table.add_column("metric", style="bold")
    table.add_column("value", justify="right")
    table.add_column("95% CI (episodes)", justify="right")
    table.add_column("counted", justify="right")
    units = {
        "mae": "frames",
        "frame_accuracy": "pads",
        "temporal_change_pred": "steps",
        "temporal_change_gt": "steps",
        "temporal_change_ratio": "steps",
        "energy_ratio": "frames",
        "panel_asymmetry_error": "contact frames",
        "lpips": "frames",
    }
    for name, value in result.overall.items():
        table.add_row(
            METRIC_LABELS.get(name, name),
            _fmt(value.value),
            _ci(value, 4),
            f"{value.count:,} {units.get(name, '')}",
        )
    if result.events is not None:
        _add_event_rows(table, result.events)
    return table


def _ci(value: MetricValue, digits: int) -> str:
    if not math.isfinite(value.ci_low):
        return f"[dim]n/a: {value.ci_note}[/dim]" if value.ci_note else ""
    return f"[{_fmt(value.ci_low, digits)}, {_fmt(value.ci_high, digits)}]"


def _add_event_rows(table: Table, events: EventsReport) -> None:
    """Timing in ms (1 decimal), then the event rates, under the per-frame metrics."""
    table.add_section()
    for kind, timing in (("onset", events.onset_ms), ("release", events.release_ms)):
        n = f"{timing.mean_signed.count:,} {kind}s"
        table.add_row(
            f"{kind.capitalize()} ms (late +)",
            _fmt(timing.mean_signed.value, 1),
            _ci(timing.mean_signed, 1),
            n,
        )
        table.add_row(f"  |{kind}| median ms", _fmt(timing.median_abs.value, 1), _ci(timing.median_abs, 1), n)
    rates = (
        ("Event precision ↑", events.precision, "pred events"),
        ("Event recall ↑", events.recall, "GT events"),
        ("Event F1 ↑", events.f1, "events"),
        ("GT contact covered ↑", events.coverage, "GT events"),
    )
    for label, value, unit in rates:
        table.add_row(label, _fmt(value.value), _ci(value, 4), f"{value.count:,} {unit}")


def sweep_table(result: MetricsReport) -> Table:
    sweep = result.sweep
    assert sweep is not None
    table = Table(title="frame accuracy: n_min (rows) x tau (columns)", title_justify="left")
    table.add_column("n_min", justify="right", style="bold")
    for tau in sweep.taus:
        table.add_column(f"tau {tau:.2f}", justify="right")
    for i, n_min in enumerate(sweep.min_cells):
        table.add_row(str(n_min), *(_fmt(v, 3) for v in sweep.accuracy[i]))
    return table


def per_episode_table(result: MetricsReport) -> Table:
    shown = (
        "mae",
        "lpips",
        "energy_ratio",
        "frame_accuracy",
        "panel_asymmetry_error",
        "temporal_change_ratio",
    )
    names = [n for n in shown if n in result.overall]
    table = Table(title="per episode", title_justify="left")
    table.add_column("episode", style="bold")
    table.add_column("frames", justify="right")
    for name in names:
        table.add_column(name.replace("_", " "), justify="right")
    for ep in result.per_episode:
        table.add_row(ep.name, str(ep.n_frames), *(_fmt(ep.values.get(n, math.nan)) for n in names))
    return table


def per_episode_events_table(result: MetricsReport) -> Table:
    """Per episode: GT / predicted / matched events, mean signed timing errors, F1 and coverage."""
    columns = (
        ("GT", "gt_events", 0),
        ("pred", "pred_events", 0),
        ("found", "matched_onsets", 0),
        ("onset ms", "onset_ms", 1),
        ("rel. ms", "release_ms", 1),
        ("F1", "event_f1", 3),
        ("covered", "contact_coverage", 3),
    )
    table = Table(title="contact events per episode (GT, predicted, found)", title_justify="left")
    table.add_column("episode", style="bold")
    for header, _, _ in columns:
        table.add_column(header, justify="right")
    for ep in result.per_episode:
        table.add_row(ep.name, *(_fmt(ep.values.get(key, math.nan), digits) for _, key, digits in columns))
    return table


def register(app: typer.Typer) -> None:
    app.command(name="metrics", cls=FeltCommand)(metrics)
