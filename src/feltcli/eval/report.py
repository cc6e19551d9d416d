"""The visual report of ``felt metrics --report DIR``: PNGs and an ``index.html`` that shows them.

- ``samples.png``: for sampled frames, the RGB frame beside the ground-truth and predicted tactile
  heat maps (viridis; GT and prediction of a row share one colour scale; left/right pads labelled).
  Half the samples are the frame of peak GT pressure of evenly spaced episodes (contact is what a
  reader wants to check), half are random frames (seeded).
- ``sweep.png``: frame accuracy vs ``n_min`` at tau = 0.20 and vs tau at ``n_min`` = 12, with the
  bootstrap band, like the supplement's threshold-sensitivity figure (``fig:supp_frame_acc_sweep``).
- ``per_episode.png``: one bar chart per metric, one bar per episode, the pooled value as a line.
- ``events.png``: for the sampled frames' episodes, contact over time of the left and right pad,
  ground truth above prediction (light: contact frames, dark: contact events; a legend says so).

Plots use matplotlib's object API (``Figure`` + Agg canvas), never ``pyplot``, so it runs headless
and leaves no global state. The report is written to ``DIR.partial`` and renamed into place.
"""

from __future__ import annotations

import html
import json
import math
import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from matplotlib.axes import Axes
from matplotlib.figure import Figure
from matplotlib.image import AxesImage
from matplotlib.patches import Patch

from feltcli.base.defaults import DEFAULT_RGB_KEY
from feltcli.base.outputs import REPORT_MARKER, check_replaceable, is_felt_report, remove_ours, replace_path
from feltcli.base.plurals import counted
from feltcli.eval.events import contact_runs, event_frames, frame_durations
from feltcli.eval.frame_metrics import energy_ratio_per_frame, pad_contact
from feltcli.eval.metrics import MetricsReport, MetricValue
from feltcli.eval.store_pair import Align, StorePair, open_store_pair

METRIC_LABELS = {
    "mae": "MAE ↓",
    "zeros_mae": "  all-zeros MAE",
    "lpips": "LPIPS ↓",
    "energy_ratio": "Energy ratio →1",
    "frame_accuracy": "Frame accuracy ↑",
    "panel_asymmetry_error": "Panel asymmetry ↓",
    "temporal_change_pred": "Temporal change pred",
    "temporal_change_gt": "Temporal change GT",
    "temporal_change_ratio": "Temporal pred/GT →1",
}


SAMPLE_VMAX = 1.0
"""The heat maps' fixed upper end: tactile images are normalised to [0, 1] (paper, "Collection Hardware")."""


@dataclass
class ReportSample:
    """One frame to show: where it is, its RGB frame (if any store has one) and both tactile images."""

    row: int
    episode: str
    frame: int
    rgb: np.ndarray | None
    gt: np.ndarray
    pred: np.ndarray


def choose_sample_rows(report: MetricsReport, episode_ends: np.ndarray, n: int, seed: int = 0) -> np.ndarray:
    """Sorted GT rows: peak-GT-pressure frames of evenly spaced episodes, then random frames (seeded)."""
    n_steps = int(episode_ends[-1]) if len(episode_ends) else 0
    n = min(n, n_steps)
    if n <= 0:
        return np.zeros(0, dtype=np.int64)
    n_peak = min((n + 1) // 2, len(report.peak_gt_rows))
    picked = np.linspace(0, len(report.peak_gt_rows) - 1, n_peak).round().astype(int) if n_peak else []
    rows = {int(report.peak_gt_rows[e]) for e in picked}
    rng = np.random.default_rng(seed)
    for row in rng.permutation(n_steps):
        if len(rows) >= n:
            break
        rows.add(int(row))
    return np.array(sorted(rows), dtype=np.int64)


def collect_samples(
    pred_path: str | os.PathLike[str],
    gt_path: str | os.PathLike[str],
    rows: np.ndarray,
    *,
    pred_key: str,
    gt_key: str,
    align: Align = "index",
    rgb_key: str = DEFAULT_RGB_KEY,
) -> list[ReportSample]:
    """Read the chosen GT rows, their predictions and RGB frames (GT store first, then the prediction's)."""
    pair = open_store_pair(pred_path, gt_path, pred_key=pred_key, gt_key=gt_key, align=align)
    try:
        return read_samples(pair, rows, rgb_key=rgb_key)
    finally:
        pair.close()


def read_samples(pair: StorePair, rows: np.ndarray, *, rgb_key: str = DEFAULT_RGB_KEY) -> list[ReportSample]:
    """:func:`collect_samples` from a pair already open (the caller closes it)."""
    gt_rb, pred_rb = pair.gt, pair.pred
    pred_rows = rows if pair.pred_rows is None else pair.pred_rows[rows]
    # RGB from the GT store when it has frames, else from the prediction store (its matched row).
    rgb_store, rgb_rows = None, rows
    if rgb_key in gt_rb:
        rgb_store = gt_rb
    elif rgb_key in pred_rb:
        rgb_store, rgb_rows = pred_rb, pred_rows
    names = gt_rb.episode_names
    episodes = gt_rb.episode_of_row(rows)
    samples = []
    for row, pred_row, rgb_row, ep in zip(rows, pred_rows, rgb_rows, episodes, strict=True):
        rgb = None
        if rgb_store is not None:
            frame = rgb_store.read(rgb_key, int(rgb_row), int(rgb_row) + 1)[0]
            rgb = frame if frame.ndim == 3 and frame.shape[-1] == 3 else None
        samples.append(
            ReportSample(
                row=int(row),
                episode=names[int(ep)],
                frame=int(row - gt_rb.episode_slice(int(ep)).start),
                rgb=rgb,
                gt=gt_rb.read(pair.gt_key, int(row), int(row) + 1)[0].astype(np.float32),
                pred=pred_rb.read(pair.pred_key, int(pred_row), int(pred_row) + 1)[0].astype(np.float32),
            )
        )
    return samples


# ---------------------------------------------------------------------------------------- figures
def _tactile_axes(ax: Axes, tactile: np.ndarray, vmax: float, title: str) -> AxesImage:
    half = tactile.shape[1] // 2
    image = ax.imshow(tactile, cmap="viridis", vmin=0.0, vmax=vmax, interpolation="nearest", aspect="equal")
    ax.axvline(half - 0.5, color="white", linewidth=2.0)
    ax.set_xticks([half / 2 - 0.5, half + half / 2 - 0.5], ["left pad", "right pad"])
    ax.set_yticks([])
    ax.tick_params(axis="x", length=0, labelsize=8)
    ax.set_title(title, fontsize=9)
    return image


def _contact_text(tactile: np.ndarray, tau: float, min_cells: int) -> str:
    left, right = pad_contact(tactile[None], tau, min_cells)[0]
    return f"L {'on' if left else 'off'} / R {'on' if right else 'off'}"


def samples_figure(samples: list[ReportSample], *, tau: float = 0.2, min_cells: int = 12) -> Figure:
    """RGB | GT | prediction per row; every heat map on the same fixed scale 0–1 (the paper's
    normalised range), with a colour bar, so that rows compare by eye."""
    has_rgb = any(s.rgb is not None for s in samples)
    ratios = ([1.0] if has_rgb else []) + [2.4, 2.4, 0.08]
    fig = Figure(figsize=(sum(ratios) * 2.2, 2.1 * max(len(samples), 1)), layout="constrained")
    grid = fig.add_gridspec(max(len(samples), 1), len(ratios), width_ratios=ratios)
    for i, s in enumerate(samples):
        col = 0
        if has_rgb:
            ax = fig.add_subplot(grid[i, 0])
            if s.rgb is not None:
                ax.imshow(s.rgb)
            ax.set_axis_off()
            ax.set_title(f"{s.episode} frame {s.frame}", fontsize=9)
            col = 1
        pred = np.clip(s.pred, 0.0, None)
        vmax = SAMPLE_VMAX  # one fixed scale for every heat map: GT noise at 0.006 stays dark
        ratio, valid = energy_ratio_per_frame(s.pred[None], s.gt[None])
        energy = f"energy ratio {ratio[0]:.2f}" if valid[0] else "GT energy trivial"
        gt_title = f"ground truth ({_contact_text(s.gt, tau, min_cells)})"
        if not has_rgb:
            gt_title = f"{s.episode} frame {s.frame}: " + gt_title
        _tactile_axes(fig.add_subplot(grid[i, col]), s.gt, vmax, gt_title)
        image = _tactile_axes(
            fig.add_subplot(grid[i, col + 1]),
            pred,
            vmax,
            f"prediction ({_contact_text(pred, tau, min_cells)}, {energy})",
        )
        bar = fig.colorbar(image, cax=fig.add_subplot(grid[i, col + 2]))
        bar.ax.tick_params(labelsize=7)
    if not samples:
        fig.add_subplot(grid[0, 0]).text(0.5, 0.5, "no frames", ha="center")
    return fig


def sweep_figure(report: MetricsReport, *, tau: float = 0.20, min_cells: int = 12) -> Figure:
    """(a) accuracy vs n_min at tau; (b) accuracy vs tau at n_min; dotted line at the default."""
    sweep = report.sweep
    if sweep is None:
        raise ValueError("the report has no threshold sweep")
    fig = Figure(figsize=(9.0, 3.4), layout="constrained")
    n_mins, taus = np.asarray(sweep.min_cells), np.asarray(sweep.taus)
    tau_col = int(np.argmin(np.abs(taus - tau)))
    n_row = int(np.argmin(np.abs(n_mins - min_cells)))
    plots = [
        (n_mins, sweep.accuracy[:, tau_col], sweep.ci_low[:, tau_col], sweep.ci_high[:, tau_col],
         "minimum active cells n_min", f"(a) tau = {taus[tau_col]:.2f}", n_mins[n_row]),
        (taus, sweep.accuracy[n_row], sweep.ci_low[n_row], sweep.ci_high[n_row],
         "intensity threshold tau", f"(b) n_min = {n_mins[n_row]}", taus[tau_col]),
    ]  # fmt: skip
    for k, (x, y, low, high, xlabel, title, default) in enumerate(plots):
        ax = fig.add_subplot(1, 2, k + 1)
        ax.plot(x, y, marker="o", color="tab:blue", label="frame accuracy")
        if np.isfinite(low).all() and np.isfinite(high).all():
            ax.fill_between(x, low, high, color="tab:blue", alpha=0.2, label="95% CI (episodes)")
        ax.axvline(default, color="gray", linestyle=":", label="paper default")
        ax.set_xlabel(xlabel)
        ax.set_ylabel("frame accuracy")
        ax.set_title(title, fontsize=10)
        ax.set_ylim(max(0.0, float(np.nanmin(low if np.isfinite(low).all() else y)) - 0.05), 1.0)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=8, loc="best")
    return fig


def _contact_spans(times: np.ndarray, contact: np.ndarray) -> list[tuple[float, float]]:
    """``(start, width)`` in seconds of each run of contact frames (a frame lasts to the next one)."""
    duration = frame_durations(times)
    starts, stops = contact_runs(contact, 1, join_gap=0)  # every frame as it is: no dropout closed
    return [
        (float(times[a]), float(times[b - 1] + duration[b - 1] - times[a]))
        for a, b in zip(starts, stops, strict=True)
    ]


EVENT_COLOURS = {"gt": ("#a1d99b", "#1b7a3a"), "pred": ("#cbc9e2", "#54278f")}
"""Per lane role, (contact frames, contact events): a light and a dark shade of one hue, so an event
reads as a dark bar over the light one of the frames it joins."""


def events_figure(
    report: MetricsReport, episodes: list[int], *, min_contact: int = 3, join_gap: int = 1
) -> Figure:
    """Per episode, contact over time for the left and right pad, GT above prediction.

    Light bars: frames in contact; dark bars over them: contact events (runs of at least
    ``min_contact`` frames once dropouts of at most ``join_gap`` frames are closed), in the shades
    of :data:`EVENT_COLOURS`, keyed by a legend.
    """
    events = report.events
    fig = Figure(figsize=(9.0, 1.3 * max(len(episodes), 1) + 0.6), layout="constrained")
    lanes = [("GT left", 0, "gt"), ("pred left", 0, "pred"), ("GT right", 1, "gt"), ("pred right", 1, "pred")]
    for k, index in enumerate(episodes):
        ax = fig.add_subplot(max(len(episodes), 1), 1, k + 1)
        times, gt, pred = events.episode_timeline(index) if events is not None else (np.zeros(0),) * 3
        times = times - times[0] if len(times) else times  # from the episode's first frame
        for lane, (_, pad, role) in enumerate(lanes):
            contact = (gt if role == "gt" else pred)[:, pad] if len(times) else np.zeros(0, bool)
            light, dark = EVENT_COLOURS[role]
            y = len(lanes) - 1 - lane
            ax.broken_barh(_contact_spans(times, contact), (y - 0.35, 0.7), color=light)
            spans = _contact_spans(times, event_frames(contact, min_contact, join_gap=join_gap))
            ax.broken_barh(spans, (y - 0.35, 0.7), color=dark)
        ax.set_yticks(range(len(lanes)), [label for label, _, _ in reversed(lanes)], fontsize=7)
        if len(times):
            ax.set_xlim(0.0, float(times[-1] + frame_durations(times)[-1]))
        ax.set_title(report.per_episode[index].name, fontsize=9, loc="left")
        ax.grid(axis="x", alpha=0.3)
        if k == len(episodes) - 1:
            ax.set_xlabel("time in episode (s)")
    if not episodes:
        fig.add_subplot(1, 1, 1).text(0.5, 0.5, "no episodes", ha="center")
    event = f"event (≥ {min_contact} frames, gaps ≤ {join_gap} closed)"
    handles = [  # two columns: contact frames, events; a row per role
        Patch(color=EVENT_COLOURS[role][shade], label=f"{name} {what}")
        for shade, what in enumerate(("contact frame", event))
        for role, name in (("gt", "GT"), ("pred", "pred"))
    ]
    fig.suptitle("Contact timelines (light: contact frames, dark: contact events)", fontsize=10)
    fig.legend(handles=handles, loc="outside lower center", ncols=2, fontsize=7, frameon=False)
    return fig


def sample_episodes(report: MetricsReport, samples: list[ReportSample], limit: int = 8) -> list[int]:
    """Indices of the episodes the sampled frames come from, in order, at most ``limit``."""
    index = {e.name: e.index for e in report.per_episode}
    return list(dict.fromkeys(index[s.episode] for s in samples if s.episode in index))[:limit]


def per_episode_figure(report: MetricsReport) -> Figure:
    """One bar chart per metric (rows), one bar per episode; the pooled value as a dashed line."""
    names = [n for n in METRIC_LABELS if n in report.overall and n != "temporal_change_gt"]
    episodes = report.per_episode
    width = min(16.0, max(6.0, 0.25 * len(episodes) + 2.0))
    fig = Figure(figsize=(width, 1.9 * len(names) + 0.6), layout="constrained")
    x = np.arange(len(episodes))
    for k, name in enumerate(names):
        ax = fig.add_subplot(len(names), 1, k + 1)
        values = np.array([e.values.get(name, math.nan) for e in episodes], dtype=float)
        ax.bar(
            x,
            np.nan_to_num(values, nan=0.0),
            color="tab:blue" if name != "temporal_change_pred" else "tab:orange",
        )
        if name == "temporal_change_pred":
            gt_values = np.array(
                [e.values.get("temporal_change_gt", math.nan) for e in episodes], dtype=float
            )
            ax.plot(x, gt_values, "k_", markersize=10, label="ground truth")
            ax.legend(fontsize=8, loc="upper right")
        overall = report.overall[name].value
        if math.isfinite(overall):
            ax.axhline(overall, color="crimson", linestyle="--", linewidth=1.0)
        if name in ("energy_ratio", "temporal_change_ratio"):
            ax.axhline(1.0, color="gray", linestyle=":", linewidth=1.0)
        missing = np.flatnonzero(~np.isfinite(values))
        if len(missing):
            ax.plot(missing, np.zeros(len(missing)), "x", color="gray", label="no valid frames")
        ax.set_ylabel(METRIC_LABELS[name], fontsize=8)
        ax.set_xlim(-0.6, len(episodes) - 0.4)
        step = max(1, len(episodes) // 30)
        ax.set_xticks(x[::step], [episodes[i].name for i in x[::step]], rotation=60, fontsize=7, ha="right")
        if k < len(names) - 1:
            ax.tick_params(labelbottom=False)
        ax.grid(axis="y", alpha=0.3)
    fig.suptitle("Per-episode metrics (dashed: pooled over all frames)", fontsize=10)
    return fig


# ---------------------------------------------------------------------------------------- html
def _fmt(value: float) -> str:
    return "n/a" if not math.isfinite(value) else f"{value:.4g}"


def _value_cell(v: MetricValue) -> str:
    ci = "" if not math.isfinite(v.ci_low) else f" [{_fmt(v.ci_low)}, {_fmt(v.ci_high)}]"
    return f"<td>{_fmt(v.value)}</td><td>{html.escape(ci.strip())}</td><td>{v.count}</td>"


def index_html(report: MetricsReport, images: list[tuple[str, str]]) -> str:
    """A self-contained page: the settings, the overall table with CIs, then the figures."""
    rows = "".join(
        f"<tr><th>{html.escape(METRIC_LABELS.get(k, k))}</th>{_value_cell(v)}</tr>"
        for k, v in report.overall.items()
    )
    lpips_line = (
        ""
        if "lpips" in report.overall
        else f"<p><b>LPIPS unavailable:</b> {html.escape(report.lpips_status)}</p>"
    ) + "".join(f'<p style="color:#b35900"><b>warning:</b> {html.escape(w)}</p>' for w in report.warnings())
    settings = html.escape(
        "\n".join(f"{k}: {v}" for k, v in report.settings.items() if not isinstance(v, dict))
        + "\n"
        + "\n".join(f"{k}: {v}" for k, v in (report.settings.get("metrics") or {}).items())
    )
    figures = "".join(
        f'<h2>{html.escape(title)}</h2><p><img src="{html.escape(name)}" alt="{html.escape(title)}"></p>'
        for name, title in images
    )
    return f"""<!DOCTYPE html>
<html lang="en"><head><meta charset="utf-8"><title>felt metrics report</title>
<style>body{{font-family:sans-serif;margin:2em;max-width:1400px}}table{{border-collapse:collapse}}
td,th{{border:1px solid #ccc;padding:4px 10px;text-align:right}}img{{max-width:100%}}
pre{{background:#f6f6f6;padding:1em}}</style>
</head><body>
<h1>felt metrics</h1>
<p>{counted(report.n_frames, "frame")} in {counted(len(report.per_episode), "episode")}.
Confidence intervals: 95% percentile bootstrap over episodes.</p>
<table><tr><th>metric</th><th>value</th><th>95% CI</th><th>frames / pads / steps</th></tr>{rows}</table>
{lpips_line}
{figures}
<h2>Settings</h2><pre>{settings}</pre>
</body></html>
"""


def write_report(
    out_dir: str | os.PathLike[str],
    report: MetricsReport,
    samples: list[ReportSample],
    *,
    overwrite: bool = False,
) -> Path:
    """Write the PNGs and ``index.html`` into ``out_dir``; returns the path of ``index.html``.

    An existing ``out_dir`` is replaced only with ``overwrite`` and only if it is a felt report (it
    holds :data:`~feltcli.base.outputs.REPORT_MARKER`); the report is assembled in ``out_dir.partial`` and
    moved into place, the old one deleted only then, so a failure leaves no half-written report.
    """
    out = Path(out_dir)
    check_report_dir(out, overwrite=overwrite)
    staging = out.with_name(out.name + ".partial")
    remove_ours(staging, lambda p: is_felt_report(p) or (p.is_dir() and not any(p.iterdir())))
    staging.mkdir(parents=True)
    from feltcli.base.version import __version__

    (staging / REPORT_MARKER).write_text(
        json.dumps({"felt": "metrics report", "version": __version__}) + "\n"
    )
    cfg = report.settings.get("metrics", {})
    tau, min_cells = float(cfg.get("contact_tau", 0.2)), int(cfg.get("contact_min_cells", 12))
    images: list[tuple[str, str]] = []
    figures: list[tuple[str, str, Figure]] = [
        (
            "samples.png",
            "Sampled frames: RGB, ground truth, prediction",
            samples_figure(samples, tau=tau, min_cells=min_cells),
        )
    ]
    if report.sweep is not None:
        figures.append(
            (
                "sweep.png",
                "Frame accuracy threshold sensitivity",
                sweep_figure(report, tau=tau, min_cells=min_cells),
            )
        )
    figures.append(("per_episode.png", "Per-episode metrics", per_episode_figure(report)))
    if report.events is not None:
        min_contact, join_gap = int(cfg.get("event_min_contact", 3)), int(cfg.get("event_join_gap", 1))
        timelines = events_figure(
            report, sample_episodes(report, samples), min_contact=min_contact, join_gap=join_gap
        )
        figures.append(("events.png", "Contact timelines of the sampled episodes", timelines))
    for name, title, fig in figures:
        fig.savefig(staging / name, dpi=110)
        images.append((name, title))
    (staging / "index.html").write_text(index_html(report, images), encoding="utf-8")
    replace_path(staging, out, is_felt_report)
    return out / "index.html"


def check_report_dir(out: Path, *, overwrite: bool) -> None:
    """Before any work: an existing report folder is replaced only with ``overwrite``, if felt's."""
    check_replaceable(out, allowed=overwrite, is_ours=is_felt_report, kind="report folder")
