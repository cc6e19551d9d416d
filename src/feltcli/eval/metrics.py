"""Tactile prediction metrics of the paper, streamed over replay-buffer blocks.

Definitions follow the supplement, Sec. "Tactile Prediction Metrics" (``ssec:supp_prediction_metrics``)
and Sec. "Threshold Sensitivity Analysis" (``ssec:supp_threshold_sensitivity``). Tactile images
are in the stored layout ``(N, 12, 64)``: the left pad is columns 0–31, the right pad 32–63.

The pure per-frame functions live in :mod:`feltcli.eval.frame_metrics` (``energy_ratio``,
``frame_accuracy``, ``panel_asymmetry_error``, ``temporal_change`` …, re-exported here).
:class:`MetricAccumulator` computes the same figures block by block, keeping per-episode sums, so a
store of any size gives the result the in-memory functions give on its concatenated rows, and
per-episode values feed the bootstrap confidence intervals (episodes resampled with replacement,
:mod:`feltcli.eval.bootstrap`). :func:`evaluate_stores` runs the accumulator over a prediction key
and a ground-truth key (:mod:`feltcli.eval.store_pair` opens and aligns them).
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from feltcli.base.defaults import DEFAULT_TACTILE_KEY, TIMESTAMP_KEY
from feltcli.base.errors import ConfigError, InputError
from feltcli.base.renamed_names import renamed_getattr
from feltcli.eval.bootstrap import (
    MetricValue,
    bootstrap_ratio_ci,
    covering_interval,
    episode_resample_weights,
)
from feltcli.eval.events import (
    DEFAULT_EVENT_WINDOW_S,
    DEFAULT_JOIN_GAP,
    DEFAULT_MIN_CONTACT,
    ContactTimeline,
    EventsReport,
)
from feltcli.eval.frame_metrics import (
    RENAMED_IN_0_3,
    SWEEP_MIN_CELLS,
    SWEEP_TAUS,
    as_tactile,
    energy_ratio,
    energy_ratio_per_frame,
    frame_accuracy,
    frame_accuracy_sweep,
    frame_pad_matches,
    mean_abs_change,
    mean_absolute_error,
    pad_active_cells,
    pad_contact,
    pad_mean_pressure,
    pad_pressure_sums,
    pad_view,
    panel_asymmetry_error,
    panel_asymmetry_per_frame,
    sweep_matches,
    temporal_change,
)
from feltcli.eval.store_pair import Align, StorePair, open_store_pair

DEFAULT_BLOCK_ROWS = 4096

ProgressCallback = Callable[[int, int], None]


@dataclass(frozen=True)
class MetricsConfig:
    """Evaluation settings; defaults are the paper's (supplement, "Tactile Prediction Metrics").

    ``contact_tau`` / ``contact_min_cells``: a pad is in contact when at least 12 cells exceed
    0.2 (the paper's defaults, "about 3.1% of the 12x32 panel area").
    ``energy_min_gt``: the paper scores the energy ratio on frames "with nontrivial ground-truth
    pressure" without a number; here that is a total GT pressure sum_q y_q above this value
    (1.0 = one fully pressed cell, or five cells at the contact threshold). Not from the paper.
    ``energy_clip`` (10) and ``energy_eps`` (1e-9) and ``asym_eps`` (1e-6) are the paper's.
    ``bootstrap_resamples`` episode resamples give the ``confidence`` interval (not in the paper).
    ``event_min_contact`` (3 frames), ``event_window_s`` (0.5 s), ``event_join_gap`` (1: dropouts
    of at most that many frames out of contact are closed before runs are cut) and ``event_fps``
    (times when the stores have neither a ``timestamp`` key nor a LeRobot frame rate) set the
    contact events of :mod:`feltcli.eval.events` (not in the paper).
    """

    contact_tau: float = 0.20
    contact_min_cells: int = 12
    energy_min_gt: float = 1.0
    energy_clip: float = 10.0
    energy_eps: float = 1e-9
    asym_eps: float = 1e-6
    sweep_min_cells: tuple[int, ...] = SWEEP_MIN_CELLS
    sweep_taus: tuple[float, ...] = SWEEP_TAUS
    bootstrap_resamples: int = 1000
    bootstrap_seed: int = 0
    confidence: float = 0.95
    event_min_contact: int = DEFAULT_MIN_CONTACT
    event_window_s: float = DEFAULT_EVENT_WINDOW_S
    event_join_gap: int = DEFAULT_JOIN_GAP
    event_fps: float | None = None

    def __post_init__(self) -> None:
        if not 0.0 < self.confidence < 1.0:
            raise ConfigError(f"confidence must lie in (0, 1), got {self.confidence}")
        if self.contact_min_cells < 1:
            raise ConfigError(f"the contact cell count must be at least 1, got {self.contact_min_cells}")
        if self.bootstrap_resamples < 0:
            raise ConfigError(f"bootstrap resamples must be >= 0, got {self.bootstrap_resamples}")
        if self.energy_clip <= 0:
            raise ConfigError(f"the energy clip must be positive, got {self.energy_clip}")
        if self.event_min_contact < 1:
            raise ConfigError(f"--min-contact must be at least 1 frame, got {self.event_min_contact}")
        if not self.event_window_s > 0:
            raise ConfigError(f"--event-window must be positive, got {self.event_window_s} s")
        if self.event_join_gap < 0:
            raise ConfigError(f"--join-gap must be at least 0 frames, got {self.event_join_gap}")
        if self.event_fps is not None and not self.event_fps > 0:
            raise ConfigError(f"--fps must be positive, got {self.event_fps}")

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


# ---------------------------------------------------------------------------------------- streaming
METRIC_NAMES: tuple[str, ...] = (
    "lpips",
    "energy_ratio",
    "frame_accuracy",
    "panel_asymmetry_error",
    "temporal_change_pred",
    "temporal_change_gt",
    "temporal_change_ratio",
)


@dataclass
class SweepResult:
    """Frame accuracy over the threshold grid (rows: ``min_cells``, columns: ``taus``) with bootstrap CIs."""

    min_cells: tuple[int, ...]
    taus: tuple[float, ...]
    accuracy: np.ndarray
    ci_low: np.ndarray
    ci_high: np.ndarray

    def to_dict(self) -> dict[str, Any]:
        def clean(a: np.ndarray) -> list[list[float | None]]:
            return [[float(v) if math.isfinite(v) else None for v in row] for row in a]

        return {
            "min_cells": list(self.min_cells),
            "taus": list(self.taus),
            "accuracy": clean(self.accuracy),
            "ci_low": clean(self.ci_low),
            "ci_high": clean(self.ci_high),
        }


@dataclass
class EpisodeMetrics:
    index: int
    name: str
    n_frames: int
    values: dict[str, float]

    def to_dict(self) -> dict[str, Any]:
        vals = {k: (v if math.isfinite(v) else None) for k, v in self.values.items()}
        return {"index": self.index, "name": self.name, "n_frames": self.n_frames, **vals}


ENERGY_RATIO_PLAUSIBLE = (0.5, 2.0)
"""An energy ratio (predicted ÷ real pressure, ideal 1) outside this range is called out."""


@dataclass
class MetricsReport:
    """Everything ``felt metrics`` reports: settings, overall figures with CIs, per episode, sweep."""

    settings: dict[str, Any]
    overall: dict[str, MetricValue]
    per_episode: list[EpisodeMetrics]
    sweep: SweepResult | None
    lpips_status: str
    n_frames: int
    peak_gt_rows: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=np.int64))
    excluded_nonfinite: dict[str, int] = field(default_factory=dict)  # allow_nonfinite: frames left out
    events: EventsReport | None = None
    events_status: str = "not requested"  # "ok", or why there are no contact events
    baseline_mae: dict[str, float] = field(default_factory=dict)  # felt baseline keys beside the GT
    # each overall figure's per-episode (numerator, denominator) sums: what pools several cameras
    episode_sums: dict[str, tuple[np.ndarray, np.ndarray]] = field(default_factory=dict, repr=False)

    def warnings(self) -> list[str]:
        """Where these figures would mislead a reader, in plain words (also in the JSON)."""
        found = []
        mae, zeros = self.overall.get("mae"), self.overall.get("zeros_mae")
        if mae is not None and zeros is not None and math.isfinite(mae.value) and mae.value >= zeros.value:
            found.append(
                f"the prediction is no better than predicting all zeros: MAE {mae.value:.5f}, "
                f"all-zeros MAE {zeros.value:.5f}"
            )
        for name, baseline in self.baseline_mae.items():
            if mae is not None and math.isfinite(mae.value) and mae.value >= baseline:
                found.append(
                    f"the prediction is no better than the {name} baseline: MAE {mae.value:.5f}, "
                    f"{name} MAE {baseline:.5f}"
                )
        energy = self.overall.get("energy_ratio")
        if (
            energy is not None
            and math.isfinite(energy.value)
            and not (ENERGY_RATIO_PLAUSIBLE[0] <= energy.value <= ENERGY_RATIO_PLAUSIBLE[1])
        ):
            low, high = ENERGY_RATIO_PLAUSIBLE
            found.append(
                f"energy ratio {energy.value:.4g} is outside [{low:g}, {high:g}]: the predicted pressure "
                f"is {energy.value:.3g}× the real one, whatever the other figures say"
            )
        return found

    def to_dict(self) -> dict[str, Any]:
        return {
            "settings": self.settings,
            "warnings": self.warnings(),
            "baseline_mae": self.baseline_mae,
            "n_frames": self.n_frames,
            "excluded_nonfinite_frames": self.excluded_nonfinite,
            "n_episodes": len(self.per_episode),
            "lpips_status": self.lpips_status,
            "overall": {k: v.to_dict() for k, v in self.overall.items()},
            "per_episode": [e.to_dict() for e in self.per_episode],
            "sweep": None if self.sweep is None else self.sweep.to_dict(),
            "events_status": self.events_status,
            "events": None if self.events is None else self.events.to_dict(),
        }


class EpisodeRuns:
    """A block's runs of equal episode ids (episodes are nondecreasing, so each appears once)."""

    def __init__(self, episode: np.ndarray):
        self.starts = np.flatnonzero(np.r_[True, episode[1:] != episode[:-1]])
        self.stops = np.r_[self.starts[1:], len(episode)]
        self.episodes = episode[self.starts]

    def add(self, target: np.ndarray, values: np.ndarray) -> None:
        """Add per-row ``values`` into the per-episode sums ``target``."""
        target[self.episodes] += np.add.reduceat(values, self.starts, axis=0)


class MetricAccumulator:
    """Per-episode sums of every metric, fed block by block in row order.

    ``update(pred, gt, episode)`` takes consecutive rows (``episode`` = episode index of each row,
    nondecreasing); rows of one episode may span blocks. The frame-to-frame change across a block
    boundary is counted when both rows belong to the same episode, so any blocking gives the same
    sums. :meth:`result` turns the sums into pooled values, per-episode values and bootstrap CIs.
    """

    def __init__(self, n_episodes: int, config: MetricsConfig = MetricsConfig(), *, sweep: bool = False):
        self.config = config
        self.n_episodes = n_episodes
        self.sweep = sweep
        e = n_episodes
        self.frames = np.zeros(e)
        self.abs_error_sum = np.zeros(e)  # |pred - gt| summed over the cells of each episode
        self.gt_abs_sum = np.zeros(e)  # |gt|: the all-zeros prediction's error, the floor to beat
        self.cells = np.zeros(e)
        self.energy_sum = np.zeros(e)
        self.energy_n = np.zeros(e)
        self.pad_matches = np.zeros(e)
        self.asym_sum = np.zeros(e)
        self.asym_n = np.zeros(e)
        self.lpips_sum = np.zeros(e)
        self.lpips_n = np.zeros(e)
        self.change_pred_sum = np.zeros(e)
        self.change_gt_sum = np.zeros(e)
        self.change_n = np.zeros(e)
        self.sweep_matches = np.zeros((e, len(config.sweep_min_cells), len(config.sweep_taus)))
        self.peak_gt_energy = np.full(e, -np.inf)
        self.peak_gt_row = np.zeros(e, dtype=np.int64)
        self._rows_seen = 0
        self._last: tuple[np.ndarray, np.ndarray, int] | None = None

    def update(
        self, pred: np.ndarray, gt: np.ndarray, episode: np.ndarray, lpips: np.ndarray | None = None
    ) -> None:
        pred, gt = as_tactile(pred, "prediction"), as_tactile(gt, "ground truth")
        episode = np.asarray(episode, dtype=np.int64)
        if len(pred) != len(gt) or len(gt) != len(episode):
            raise InputError(
                f"block lengths differ: prediction {len(pred)}, ground truth {len(gt)}, "
                f"episode ids {len(episode)}"
            )
        if len(gt) == 0:
            return
        runs = EpisodeRuns(episode)
        self._add_frame_sums(runs, pred, gt, lpips)
        self._add_block_steps(pred, gt, episode)
        self._track_peak_gt(runs, gt)
        if self.sweep:
            cfg = self.config
            runs.add(
                self.sweep_matches,
                sweep_matches(pred, gt, cfg.sweep_min_cells, cfg.sweep_taus).astype(np.float64),
            )

    def _add_frame_sums(
        self, runs: EpisodeRuns, pred: np.ndarray, gt: np.ndarray, lpips: np.ndarray | None
    ) -> None:
        """The per-frame metrics of a block, added into their episodes' sums."""
        cfg = self.config
        runs.add(self.frames, np.ones(len(gt)))
        runs.add(self.abs_error_sum, np.abs(pred.astype(np.float64) - gt).sum(axis=(1, 2)))
        runs.add(self.gt_abs_sum, np.abs(gt.astype(np.float64)).sum(axis=(1, 2)))
        runs.add(self.cells, np.full(len(gt), float(gt.shape[1] * gt.shape[2])))

        # Each metric is its per-frame function, reduced here (one definition per metric).
        ratio, valid = energy_ratio_per_frame(
            pred, gt, min_gt=cfg.energy_min_gt, clip=cfg.energy_clip, eps=cfg.energy_eps
        )
        runs.add(self.energy_sum, np.where(valid, ratio, 0.0))
        runs.add(self.energy_n, valid.astype(np.float64))
        matches = frame_pad_matches(pred, gt, cfg.contact_tau, cfg.contact_min_cells)
        runs.add(self.pad_matches, matches.astype(np.float64))
        asym, contact = panel_asymmetry_per_frame(
            pred, gt, tau=cfg.contact_tau, min_cells=cfg.contact_min_cells, eps=cfg.asym_eps
        )
        runs.add(self.asym_sum, np.where(contact, asym, 0.0))
        runs.add(self.asym_n, contact.astype(np.float64))
        if lpips is not None:
            runs.add(self.lpips_sum, np.asarray(lpips, dtype=np.float64))
            runs.add(self.lpips_n, np.ones(len(gt)))

    def _add_block_steps(self, pred: np.ndarray, gt: np.ndarray, episode: np.ndarray) -> None:
        """Frame-to-frame change within episodes; the first row pairs with the previous block's last row."""
        if self._last is not None and self._last[2] == episode[0]:
            self._add_steps(
                episode[:1],
                mean_abs_change(np.concatenate([self._last[0], pred[:1]])),
                mean_abs_change(np.concatenate([self._last[1], gt[:1]])),
            )
        if len(gt) > 1:
            same = episode[1:] == episode[:-1]
            self._add_steps(episode[1:][same], mean_abs_change(pred)[same], mean_abs_change(gt)[same])
        self._last = (pred[-1:].copy(), gt[-1:].copy(), int(episode[-1]))

    def _track_peak_gt(self, runs: EpisodeRuns, gt: np.ndarray) -> None:
        """Each episode's row of peak total GT pressure so far: the frame the report shows."""
        gt_energy = gt.sum(axis=(1, 2), dtype=np.float64)
        rows = np.arange(self._rows_seen, self._rows_seen + len(gt))
        for ep, lo, hi in zip(runs.episodes, runs.starts, runs.stops, strict=True):
            best = lo + int(np.argmax(gt_energy[lo:hi]))
            if gt_energy[best] > self.peak_gt_energy[ep]:
                self.peak_gt_energy[ep] = gt_energy[best]
                self.peak_gt_row[ep] = rows[best]
        self._rows_seen += len(gt)

    def _add_steps(self, episode: np.ndarray, change_pred: np.ndarray, change_gt: np.ndarray) -> None:
        if len(episode) == 0:
            return
        e = self.n_episodes
        self.change_pred_sum += np.bincount(episode, weights=change_pred, minlength=e)
        self.change_gt_sum += np.bincount(episode, weights=change_gt, minlength=e)
        self.change_n += np.bincount(episode, minlength=e)

    def fractions(self) -> dict[str, tuple[np.ndarray, np.ndarray]]:
        """Each metric as per-episode (numerator, denominator) sums; the value is sum(num)/sum(den)."""
        out = {
            "mae": (self.abs_error_sum, self.cells),
            "zeros_mae": (self.gt_abs_sum, self.cells),
            "lpips": (self.lpips_sum, self.lpips_n),
            "energy_ratio": (self.energy_sum, self.energy_n),
            "frame_accuracy": (self.pad_matches, 2.0 * self.frames),
            "panel_asymmetry_error": (self.asym_sum, self.asym_n),
            "temporal_change_pred": (self.change_pred_sum, self.change_n),
            "temporal_change_gt": (self.change_gt_sum, self.change_n),
            "temporal_change_ratio": (self.change_pred_sum, self.change_gt_sum),
        }
        return out

    def result(
        self,
        *,
        episode_names: list[str] | None = None,
        settings: dict[str, Any] | None = None,
        lpips_status: str = "",
    ) -> MetricsReport:
        cfg = self.config
        weights = episode_resample_weights(self.n_episodes, cfg.bootstrap_resamples, cfg.bootstrap_seed)
        overall, per_episode_values = self._pooled(weights)
        names = episode_names or [f"episode_{i}" for i in range(self.n_episodes)]
        per_episode = [
            EpisodeMetrics(
                i, names[i], int(self.frames[i]), {k: float(v[i]) for k, v in per_episode_values.items()}
            )
            for i in range(self.n_episodes)
        ]
        return MetricsReport(
            settings=settings or {"metrics": cfg.to_dict()},
            overall=overall,
            per_episode=per_episode,
            sweep=self._sweep_result(weights) if self.sweep else None,
            lpips_status=lpips_status,
            n_frames=int(self.frames.sum()),
            peak_gt_rows=self.peak_gt_row.copy(),
            episode_sums={name: sums for name, sums in self.fractions().items() if name in overall},
        )

    def _pooled(self, weights: np.ndarray) -> tuple[dict[str, MetricValue], dict[str, np.ndarray]]:
        """Each metric pooled over all frames with its CI, and its per-episode values (NaN: none)."""
        overall: dict[str, MetricValue] = {}
        per_episode_values: dict[str, np.ndarray] = {}
        for name, (num, den) in self.fractions().items():
            if name == "lpips" and not self.lpips_n.any():
                continue
            total = den.sum()
            value = float(num.sum() / total) if total > 0 else math.nan
            # an interval that cannot hold its point is left out, with the reason (as the events')
            low, high, note = covering_interval(
                value,
                *bootstrap_ratio_ci(num, den, weights, self.config.confidence),
                episodes_counted=int((den > 0).sum()),
                resamples=weights.shape[0],
            )
            count = {
                "mae": self.frames.sum(),
                "zeros_mae": self.frames.sum(),
                "frame_accuracy": 2 * self.frames.sum(),
                "temporal_change_ratio": self.change_n.sum(),
            }.get(name, total)
            overall[name] = MetricValue(value, low, high, int(count), note)
            with np.errstate(invalid="ignore", divide="ignore"):
                per_episode_values[name] = np.where(den > 0, num / np.where(den > 0, den, 1.0), np.nan)
        return overall, per_episode_values

    def _sweep_result(self, weights: np.ndarray) -> SweepResult:
        cfg = self.config
        pads = 2.0 * self.frames
        accuracy = self.sweep_matches.sum(axis=0) / max(pads.sum(), 1.0)
        low = np.full_like(accuracy, np.nan)
        high = np.full_like(accuracy, np.nan)
        counted = int((pads > 0).sum())
        for i, j in np.ndindex(accuracy.shape):
            bounds = bootstrap_ratio_ci(self.sweep_matches[:, i, j], pads, weights, cfg.confidence)
            # NaN where the interval would not hold its point (the overall figure's note says why)
            low[i, j], high[i, j], _ = covering_interval(
                float(accuracy[i, j]), *bounds, episodes_counted=counted, resamples=weights.shape[0]
            )
        return SweepResult(cfg.sweep_min_cells, cfg.sweep_taus, accuracy, low, high)


# ---------------------------------------------------------------------------------------- stores
class LpipsLike(Protocol):
    """What :func:`evaluate_stores` needs from an LPIPS scorer (:class:`~feltcli.eval.lpips.LpipsScorer`)."""

    settings: dict[str, Any]

    def distances(self, pred: np.ndarray, gt: np.ndarray) -> np.ndarray: ...


def evaluate_stores(
    pred_path: str | os.PathLike[str],
    gt_path: str | os.PathLike[str],
    *,
    pred_key: str = DEFAULT_TACTILE_KEY,
    gt_key: str = DEFAULT_TACTILE_KEY,
    config: MetricsConfig = MetricsConfig(),
    lpips: LpipsLike | None = None,
    lpips_status: str = "not requested",
    align: Align = "index",
    sweep: bool = False,
    block_rows: int = DEFAULT_BLOCK_ROWS,
    progress: ProgressCallback | None = None,
    allow_nonfinite: bool = False,
) -> MetricsReport:
    """Score ``pred_key`` of ``pred_path`` against ``gt_key`` of ``gt_path``, streaming over blocks.

    Memory is bounded by ``block_rows`` (plus per-episode sums). ``lpips`` (a scorer with loaded
    weights) adds LPIPS; ``lpips_status`` is reported either way ("ok" or why it is unavailable).

    A NaN or infinite value in either key is refused (naming the key, the number of values and
    frames, and the first row): every metric would silently skip or mis-count it. With
    ``allow_nonfinite`` the frames holding one are left out of every metric and counted in the
    report (the temporal change then pairs the kept frames on either side of a gap).
    """
    pair = open_store_pair(pred_path, gt_path, pred_key=pred_key, gt_key=gt_key, align=align)
    try:
        return score_store_pair(
            pair,
            config=config,
            lpips=lpips,
            lpips_status=lpips_status,
            sweep=sweep,
            block_rows=block_rows,
            progress=progress,
            allow_nonfinite=allow_nonfinite,
            settings=run_settings(pred_path, gt_path, pair, align=align, config=config, lpips=lpips),
        )
    finally:
        pair.close()


def run_settings(
    pred_path: str | os.PathLike[str],
    gt_path: str | os.PathLike[str],
    pair: StorePair,
    *,
    align: Align,
    config: MetricsConfig,
    lpips: LpipsLike | None,
) -> dict[str, Any]:
    """What a report records about how it was made (the ``settings`` of the JSON)."""
    return {
        "pred_store": str(pred_path),
        "gt_store": str(gt_path),
        "pred_key": pair.pred_key,
        "gt_key": pair.gt_key,
        "align": align,
        "max_align_gap_s": pair.max_align_gap_s,
        "metrics": config.to_dict(),
        "lpips": None if lpips is None else lpips.settings,
    }


def score_store_pair(
    pair: StorePair,
    *,
    config: MetricsConfig = MetricsConfig(),
    lpips: LpipsLike | None = None,
    lpips_status: str = "not requested",
    sweep: bool = False,
    events: bool = True,
    block_rows: int = DEFAULT_BLOCK_ROWS,
    progress: ProgressCallback | None = None,
    allow_nonfinite: bool = False,
    settings: dict[str, Any] | None = None,
) -> MetricsReport:
    """:func:`evaluate_stores` on a pair already open (the caller closes it)."""
    gt = pair.gt
    acc = MetricAccumulator(gt.n_episodes, config, sweep=sweep)
    times, time_source = pair.row_times(config.event_fps) if events else (None, "skipped (--no-events)")
    timeline = ContactTimeline(gt.n_episodes) if times is not None else None
    nonfinite = {
        "prediction": _NonFinite(pair.pred_key, pair.pred.path),
        "ground truth": _NonFinite(pair.gt_key, gt.path),
    }
    excluded = 0
    for lo, pred_block, gt_block in pair.blocks(block_rows):
        rows = np.arange(lo, lo + len(gt_block))
        bad = nonfinite["prediction"].add(pred_block, lo) | nonfinite["ground truth"].add(gt_block, lo)
        if bad.any():
            excluded += int(bad.sum())
            keep = ~bad
            pred_block, gt_block, rows = pred_block[keep], gt_block[keep], rows[keep]
        if not allow_nonfinite and any(n.values for n in nonfinite.values()):
            continue  # refused below, with the whole count
        episode = gt.episode_of_row(rows)
        lpips_values = None if lpips is None else lpips.distances(pred_block, gt_block)
        acc.update(pred_block, gt_block, episode, lpips_values)
        if timeline is not None:
            contact = (
                pad_contact(b, config.contact_tau, config.contact_min_cells) for b in (gt_block, pred_block)
            )
            timeline.add(rows, episode, *contact)
        if progress is not None:
            progress(lo + len(gt_block), gt.n_steps)
    if not allow_nonfinite:
        for role, found in nonfinite.items():
            found.refuse(role)
    report = acc.result(episode_names=gt.episode_names, settings=settings, lpips_status=lpips_status)
    report.excluded_nonfinite = {
        **{f"{role} ({f.key})": f.frames for role, f in nonfinite.items() if f.frames},
        **({"frames left out": excluded} if excluded else {}),
    }
    if timeline is not None and times is not None:
        report.events = _score_events(timeline, times, time_source, config)
        report.events_status = "ok"
        for ep, values in zip(report.per_episode, report.events.per_episode, strict=True):
            ep.values.update(values)
    else:
        report.events_status = time_source
    return report


def _score_events(
    timeline: ContactTimeline, times: np.ndarray, source: str, config: MetricsConfig
) -> EventsReport:
    weights = episode_resample_weights(timeline.n_episodes, config.bootstrap_resamples, config.bootstrap_seed)
    settings = {
        "min_contact_frames": config.event_min_contact,
        "window_s": config.event_window_s,
        "join_gap_frames": config.event_join_gap,
        "contact_tau": config.contact_tau,
        "contact_min_cells": config.contact_min_cells,
        "time_source": source,
    }
    return timeline.result(
        times,
        min_contact=config.event_min_contact,
        window_s=config.event_window_s,
        join_gap=config.event_join_gap,
        weights=weights,
        confidence=config.confidence,
        settings=settings,
    )


@dataclass
class _NonFinite:
    """NaN / infinite values found in one key, block by block."""

    key: str
    path: Path
    values: int = 0
    frames: int = 0
    first_row: int | None = None

    def add(self, block: np.ndarray, first_row: int) -> np.ndarray:
        """Count the block's non-finite values; returns which of its frames hold one."""
        bad_values = ~np.isfinite(block)
        bad = bad_values.reshape(len(block), -1).any(axis=1)
        if bad.any():
            self.values += int(bad_values.sum())
            self.frames += int(bad.sum())
            if self.first_row is None:
                self.first_row = first_row + int(np.flatnonzero(bad)[0])
        return bad

    def refuse(self, role: str) -> None:
        """Raise if any value was found (the frames are refused unless ``allow_nonfinite``)."""
        if self.values:
            raise InputError(
                f"{role} key {self.key!r} has {self.values:,} NaN or infinite values in "
                f"{self.frames:,} frames (first at row {self.first_row})",
                path=self.path,
                hint="fix the key, or pass --allow-nonfinite to leave those frames out (counted)",
            )


__all__ = [  # the names this module has always offered, wherever they are defined now
    "DEFAULT_BLOCK_ROWS",
    "METRIC_NAMES",
    "SWEEP_MIN_CELLS",
    "SWEEP_TAUS",
    "TIMESTAMP_KEY",
    "Align",
    "EpisodeMetrics",
    "EventsReport",
    "LpipsLike",
    "MetricAccumulator",
    "MetricValue",
    "MetricsConfig",
    "MetricsReport",
    "ProgressCallback",
    "StorePair",
    "SweepResult",
    "as_tactile",
    "bootstrap_ratio_ci",
    "energy_ratio",
    "energy_ratio_per_frame",
    "episode_resample_weights",
    "evaluate_stores",
    "frame_accuracy",
    "frame_accuracy_sweep",
    "frame_pad_matches",
    "mean_abs_change",
    "mean_absolute_error",
    "open_store_pair",
    "pad_active_cells",
    "pad_contact",
    "pad_mean_pressure",
    "pad_pressure_sums",
    "pad_view",
    "panel_asymmetry_error",
    "panel_asymmetry_per_frame",
    "score_store_pair",
    "sweep_matches",
    "temporal_change",
]

__getattr__ = renamed_getattr(__name__, RENAMED_IN_0_3)  # the names of feltcli 0.2, deprecated
