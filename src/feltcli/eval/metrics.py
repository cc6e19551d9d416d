"""Tactile prediction metrics of the paper, streamed over replay-buffer blocks.

Definitions follow the supplement, Sec. "Tactile Prediction Metrics" (``ssec:supp_prediction_metrics``)
and Sec. "Threshold Sensitivity Analysis" (``ssec:supp_threshold_sensitivity``). Tactile images
are in the stored layout ``(N, 12, 64)``: the left pad is columns 0–31, the right pad 32–63.

The pure functions (``energy_ratio``, ``frame_accuracy``, ``panel_asymmetry_error``,
``temporal_change`` …) take whole arrays. :class:`MetricAccumulator` computes the same figures
block by block, keeping per-episode sums, so a store of any size gives the result the in-memory
functions give on its concatenated rows, and per-episode values feed the bootstrap confidence
intervals (episodes resampled with replacement, :func:`bootstrap_ratio_ci`).
:func:`evaluate_stores` runs the accumulator over a prediction key and a ground-truth key.
"""

from __future__ import annotations

import math
import os
from collections.abc import Callable, Iterator
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np

from feltcli.base.defaults import DEFAULT_TACTILE_KEY
from feltcli.base.errors import ConfigError, InputError
from feltcli.lerobot.readers import Readable, open_readable

TIMESTAMP_KEY = "timestamp"
DEFAULT_BLOCK_ROWS = 4096

# Supplement, "Threshold Sensitivity Analysis": the 8 x 5 grid of the sweep figure.
SWEEP_MIN_CELLS: tuple[int, ...] = (4, 6, 8, 10, 12, 14, 16, 20)
SWEEP_TAUS: tuple[float, ...] = (0.10, 0.15, 0.20, 0.25, 0.30)

ProgressCallback = Callable[[int, int], None]
Align = Literal["index", "timestamp"]


@dataclass(frozen=True)
class MetricsConfig:
    """Evaluation settings; defaults are the paper's (supplement, "Tactile Prediction Metrics").

    ``contact_tau`` / ``contact_min_cells``: a panel is in contact when at least 12 cells exceed
    0.2 (the paper's defaults, "about 3.1% of the 12x32 panel area").
    ``energy_min_gt``: the paper scores the energy ratio on frames "with nontrivial ground-truth
    pressure" without a number; here that is a total GT pressure sum_q y_q above this value
    (1.0 = one fully pressed cell, or five cells at the contact threshold). Not from the paper.
    ``energy_clip`` (10) and ``energy_eps`` (1e-9) and ``asym_eps`` (1e-6) are the paper's.
    ``bootstrap_resamples`` episode resamples give the ``confidence`` interval (not in the paper).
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

    def __post_init__(self) -> None:
        if not 0.0 < self.confidence < 1.0:
            raise ConfigError(f"confidence must lie in (0, 1), got {self.confidence}")
        if self.contact_min_cells < 1:
            raise ConfigError(f"the contact cell count must be at least 1, got {self.contact_min_cells}")
        if self.bootstrap_resamples < 0:
            raise ConfigError(f"bootstrap resamples must be >= 0, got {self.bootstrap_resamples}")
        if self.energy_clip <= 0:
            raise ConfigError(f"the energy clip must be positive, got {self.energy_clip}")

    def to_dict(self) -> dict[str, Any]:
        return {k: list(v) if isinstance(v, tuple) else v for k, v in asdict(self).items()}


# ---------------------------------------------------------------------------------------- pure functions
def as_tactile(array: np.ndarray, name: str = "tactile") -> np.ndarray:
    """``(N, H, W)`` float32 with an even width (two pads side by side)."""
    array = np.asarray(array)
    if array.ndim != 3 or array.shape[-1] % 2:
        raise InputError(f"{name} must be (N, H, W) with W = two pads side by side, got shape {array.shape}")
    return array.astype(np.float32, copy=False)


def panel_view(tactile: np.ndarray) -> np.ndarray:
    """``(N, H, W)`` → ``(N, H, 2, W/2)``: axis 2 is the pad (0 = left, 1 = right). No copy."""
    n, h, w = tactile.shape
    return tactile.reshape(n, h, 2, w // 2)


def panel_active_cells(tactile: np.ndarray, tau: float) -> np.ndarray:
    """Number of cells per pad whose value exceeds ``tau`` (strictly), ``(N, 2)``."""
    n, h, w = tactile.shape
    above = (tactile > tau).reshape(n, h, 2, w // 2).transpose(0, 2, 1, 3).reshape(n, 2, h * w // 2)
    return np.count_nonzero(above, axis=2)


def panel_contact(tactile: np.ndarray, tau: float = 0.20, min_cells: int = 12) -> np.ndarray:
    """Contact state per pad, ``(N, 2)`` bool: at least ``min_cells`` cells exceed ``tau``.

    Supplement, "Frame Accuracy": "a panel is marked as in contact if at least 12 cells exceed
    intensity 0.2".
    """
    return panel_active_cells(tactile, tau) >= min_cells


def frame_panel_matches(
    pred: np.ndarray, gt: np.ndarray, tau: float = 0.20, min_cells: int = 12
) -> np.ndarray:
    """Pads per frame (0, 1 or 2) whose predicted contact state equals the ground truth's."""
    return np.count_nonzero(panel_contact(pred, tau, min_cells) == panel_contact(gt, tau, min_cells), axis=1)


def frame_accuracy(pred: np.ndarray, gt: np.ndarray, tau: float = 0.20, min_cells: int = 12) -> float:
    """Fraction of pads (two per frame) whose binary contact state matches the ground truth.

    Supplement, "Frame Accuracy"; the defaults ``tau=0.2``, ``min_cells=12`` are the paper's.
    """
    pred, gt = as_tactile(pred, "prediction"), as_tactile(gt, "ground truth")
    if len(gt) == 0:
        return math.nan
    return float(frame_panel_matches(pred, gt, tau, min_cells).sum() / (2 * len(gt)))


def energy_ratio_per_frame(
    pred: np.ndarray, gt: np.ndarray, *, min_gt: float = 1.0, clip: float = 10.0, eps: float = 1e-9
) -> tuple[np.ndarray, np.ndarray]:
    """``r_t = min(sum_q max(pred,0) / (sum_q gt + 1e-9), 10)`` per frame and the valid-frame mask.

    Supplement, "Energy Ratio". A frame is valid ("nontrivial ground-truth pressure") when its
    GT pressure sum exceeds ``min_gt`` (see :class:`MetricsConfig`).
    """
    gt_energy = gt.sum(axis=(1, 2), dtype=np.float64)
    pred_energy = panel_pressure_sums(pred).sum(axis=1)
    ratio = np.minimum(pred_energy / (gt_energy + eps), clip)
    return ratio, gt_energy > min_gt


def energy_ratio(pred: np.ndarray, gt: np.ndarray, *, min_gt: float = 1.0, clip: float = 10.0) -> float:
    """Mean energy ratio over frames with nontrivial GT pressure (NaN if none). Supplement, "Energy Ratio"."""
    ratio, valid = energy_ratio_per_frame(as_tactile(pred), as_tactile(gt), min_gt=min_gt, clip=clip)
    return float(ratio[valid].mean()) if valid.any() else math.nan


def panel_pressure_sums(tactile: np.ndarray) -> np.ndarray:
    """Summed pressure per pad ``(N, 2)`` (float64), negative values clipped to 0 first."""
    return np.maximum(panel_view(tactile), 0).sum(axis=(1, 3), dtype=np.float64)


def panel_mean_pressure(tactile: np.ndarray) -> np.ndarray:
    """Mean pressure per pad ``(N, 2)`` (float64), negative values clipped to 0 first."""
    n, h, w = tactile.shape
    return panel_pressure_sums(tactile) / (h * w // 2)


def panel_asymmetry_per_frame(
    pred: np.ndarray, gt: np.ndarray, *, tau: float = 0.20, min_cells: int = 12, eps: float = 1e-6
) -> tuple[np.ndarray, np.ndarray]:
    """``|log((Ê_L+1e-6)/(Ê_R+1e-6)) - log((E_L+1e-6)/(E_R+1e-6))|`` per frame and the contact-frame mask.

    Supplement, "Panel Asymmetry Error": E is the mean pressure over a pad. Contact frames are
    frames where at least one GT pad is in contact (the frame-accuracy rule). Negative values are
    clipped to 0 before the mean so the logarithm is defined (a no-op for the nonnegative
    intensity head and for sensor data).
    """
    e_pred, e_gt = panel_mean_pressure(pred), panel_mean_pressure(gt)
    error = np.abs(
        np.log(e_pred[:, 0] + eps)
        - np.log(e_pred[:, 1] + eps)
        - np.log(e_gt[:, 0] + eps)
        + np.log(e_gt[:, 1] + eps)
    )
    return error, panel_contact(gt, tau, min_cells).any(axis=1)


def panel_asymmetry_error(
    pred: np.ndarray, gt: np.ndarray, *, tau: float = 0.20, min_cells: int = 12
) -> float:
    """Mean panel asymmetry error over GT contact frames (NaN when there are none)."""
    err, contact = panel_asymmetry_per_frame(as_tactile(pred), as_tactile(gt), tau=tau, min_cells=min_cells)
    return float(err[contact].mean()) if contact.any() else math.nan


def mean_absolute_error(pred: np.ndarray, gt: np.ndarray) -> float:
    """Mean |ŷ - y| over every cell of every frame: the validation MAE ``felt train`` selects on."""
    pred, gt = as_tactile(pred, "prediction"), as_tactile(gt, "ground truth")
    return float(np.abs(pred.astype(np.float64) - gt).mean()) if len(gt) else math.nan


def mean_abs_change(tactile: np.ndarray) -> np.ndarray:
    """Mean absolute cell change between consecutive rows, ``(N-1,)`` (row t vs row t-1)."""
    change = np.abs(tactile[1:] - tactile[:-1]).reshape(max(len(tactile) - 1, 0), -1)
    return change.mean(axis=1, dtype=np.float64)


def temporal_change(tactile: np.ndarray, episode_ends: np.ndarray) -> float:
    """Temporal stability: mean over within-episode steps of the mean absolute frame-to-frame change.

    The paper names per-frame prediction's temporal instability as a limitation (supplement,
    "Limitations and Data Requirement Clarification", "Temporal stability") without a metric; this
    is ours. Compare the prediction's value with the ground truth's: a ratio well above 1 means
    flicker. Steps across an episode boundary are not counted.
    """
    tactile = as_tactile(tactile)
    change = mean_abs_change(tactile)
    same_episode = np.ones(len(change), dtype=bool)
    boundaries = np.asarray(episode_ends, dtype=np.int64)[:-1]
    same_episode[boundaries[(boundaries >= 1) & (boundaries < len(tactile))] - 1] = False
    return float(change[same_episode].mean()) if same_episode.any() else math.nan


def frame_accuracy_sweep(
    pred: np.ndarray,
    gt: np.ndarray,
    min_cells: tuple[int, ...] = SWEEP_MIN_CELLS,
    taus: tuple[float, ...] = SWEEP_TAUS,
) -> np.ndarray:
    """Frame accuracy over the ``min_cells x taus`` grid, ``(len(min_cells), len(taus))``.

    Supplement, "Threshold Sensitivity Analysis" (n_min in {4..20}, tau in {0.10..0.30}).
    """
    pred, gt = as_tactile(pred), as_tactile(gt)
    return sweep_matches(pred, gt, min_cells, taus).sum(axis=0) / (2 * len(gt))


def sweep_matches(
    pred: np.ndarray, gt: np.ndarray, min_cells: tuple[int, ...], taus: tuple[float, ...]
) -> np.ndarray:
    """Matching pads per frame for every grid point, ``(N, len(min_cells), len(taus))``."""
    out = np.empty((len(gt), len(min_cells), len(taus)), dtype=np.int64)
    thresholds = np.asarray(min_cells)[None, :, None]
    for j, tau in enumerate(taus):
        pred_on = panel_active_cells(pred, tau)[:, None, :] >= thresholds
        gt_on = panel_active_cells(gt, tau)[:, None, :] >= thresholds
        out[:, :, j] = np.count_nonzero(pred_on == gt_on, axis=2)
    return out


# ---------------------------------------------------------------------------------------- bootstrap
def episode_resample_weights(n_episodes: int, resamples: int, seed: int) -> np.ndarray:
    """``(resamples, n_episodes)`` counts: how often each episode is drawn in each resample.

    Drawing ``n_episodes`` episodes with replacement is a multinomial draw of the counts.
    """
    if n_episodes == 0:
        return np.zeros((resamples, 0))
    rng = np.random.default_rng(seed)
    return rng.multinomial(n_episodes, np.full(n_episodes, 1.0 / n_episodes), size=resamples).astype(
        np.float64
    )


def bootstrap_ratio_ci(
    numerators: np.ndarray, denominators: np.ndarray, weights: np.ndarray, confidence: float = 0.95
) -> tuple[float, float]:
    """Percentile interval of ``sum(num) / sum(den)`` over episode resamples (cluster bootstrap).

    ``numerators`` / ``denominators`` are per-episode sums (e.g. sum of energy ratios and the number
    of valid frames), so each resample's value is the pooled metric of the resampled episodes,
    exactly as the point estimate pools all frames. Resamples whose denominator is 0 (no valid frame
    drawn) are left out. NaN when fewer than two episodes or no usable resample.
    """
    if weights.shape[0] == 0 or weights.shape[1] < 2:
        return math.nan, math.nan
    num = weights @ numerators
    den = weights @ denominators
    ok = den > 0
    if not ok.any():
        return math.nan, math.nan
    values = num[ok] / den[ok]
    alpha = (1.0 - confidence) / 2.0
    low, high = np.quantile(values, [alpha, 1.0 - alpha])
    return float(low), float(high)


# ---------------------------------------------------------------------------------------- streaming
@dataclass
class MetricValue:
    """One figure: the pooled value, its bootstrap interval, and how many frames (or steps) it counts."""

    value: float
    ci_low: float = math.nan
    ci_high: float = math.nan
    count: int = 0

    def to_dict(self) -> dict[str, Any]:
        return {
            k: (None if isinstance(v, float) and not math.isfinite(v) else v) for k, v in asdict(self).items()
        }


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

    def to_dict(self) -> dict[str, Any]:
        return {
            "settings": self.settings,
            "n_frames": self.n_frames,
            "excluded_nonfinite_frames": self.excluded_nonfinite,
            "n_episodes": len(self.per_episode),
            "lpips_status": self.lpips_status,
            "overall": {k: v.to_dict() for k, v in self.overall.items()},
            "per_episode": [e.to_dict() for e in self.per_episode],
            "sweep": None if self.sweep is None else self.sweep.to_dict(),
        }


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
        self.cells = np.zeros(e)
        self.energy_sum = np.zeros(e)
        self.energy_n = np.zeros(e)
        self.panel_matches = np.zeros(e)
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
        cfg = self.config
        pred, gt = as_tactile(pred, "prediction"), as_tactile(gt, "ground truth")
        episode = np.asarray(episode, dtype=np.int64)
        if len(pred) != len(gt) or len(gt) != len(episode):
            raise InputError(
                f"block lengths differ: prediction {len(pred)}, ground truth {len(gt)}, "
                f"episode ids {len(episode)}"
            )
        if len(gt) == 0:
            return
        starts = np.flatnonzero(np.r_[True, episode[1:] != episode[:-1]])
        eps = episode[starts]

        def add(target: np.ndarray, values: np.ndarray) -> None:
            target[eps] += np.add.reduceat(values, starts, axis=0)

        add(self.frames, np.ones(len(gt)))
        add(self.abs_error_sum, np.abs(pred.astype(np.float64) - gt).sum(axis=(1, 2)))
        add(self.cells, np.full(len(gt), float(gt.shape[1] * gt.shape[2])))

        # Each metric is its per-frame function, reduced here (one definition per metric).
        ratio, valid = energy_ratio_per_frame(
            pred, gt, min_gt=cfg.energy_min_gt, clip=cfg.energy_clip, eps=cfg.energy_eps
        )
        add(self.energy_sum, np.where(valid, ratio, 0.0))
        add(self.energy_n, valid.astype(np.float64))
        matches = frame_panel_matches(pred, gt, cfg.contact_tau, cfg.contact_min_cells)
        add(self.panel_matches, matches.astype(np.float64))
        asym, contact = panel_asymmetry_per_frame(
            pred, gt, tau=cfg.contact_tau, min_cells=cfg.contact_min_cells, eps=cfg.asym_eps
        )
        add(self.asym_sum, np.where(contact, asym, 0.0))
        add(self.asym_n, contact.astype(np.float64))
        gt_energy = gt.sum(axis=(1, 2), dtype=np.float64)  # for the frame shown in the report

        if lpips is not None:
            add(self.lpips_sum, np.asarray(lpips, dtype=np.float64))
            add(self.lpips_n, np.ones(len(gt)))

        # Frame-to-frame change within episodes; the first row pairs with the previous block's last row.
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

        rows = np.arange(self._rows_seen, self._rows_seen + len(gt))
        for ep, lo, hi in zip(eps, starts, np.r_[starts[1:], len(gt)], strict=True):
            best = lo + int(np.argmax(gt_energy[lo:hi]))
            if gt_energy[best] > self.peak_gt_energy[ep]:
                self.peak_gt_energy[ep] = gt_energy[best]
                self.peak_gt_row[ep] = rows[best]
        self._rows_seen += len(gt)

        if self.sweep:
            add(
                self.sweep_matches,
                sweep_matches(pred, gt, cfg.sweep_min_cells, cfg.sweep_taus).astype(np.float64),
            )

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
            "lpips": (self.lpips_sum, self.lpips_n),
            "energy_ratio": (self.energy_sum, self.energy_n),
            "frame_accuracy": (self.panel_matches, 2.0 * self.frames),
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
        overall: dict[str, MetricValue] = {}
        per_episode_values: dict[str, np.ndarray] = {}
        for name, (num, den) in self.fractions().items():
            if name == "lpips" and not self.lpips_n.any():
                continue
            total = den.sum()
            value = float(num.sum() / total) if total > 0 else math.nan
            low, high = bootstrap_ratio_ci(num, den, weights, cfg.confidence)
            count = {
                "mae": self.frames.sum(),
                "frame_accuracy": 2 * self.frames.sum(),
                "temporal_change_ratio": self.change_n.sum(),
            }.get(name, total)
            overall[name] = MetricValue(value, low, high, int(count))
            with np.errstate(invalid="ignore", divide="ignore"):
                per_episode_values[name] = np.where(den > 0, num / np.where(den > 0, den, 1.0), np.nan)
        names = episode_names or [f"episode_{i}" for i in range(self.n_episodes)]
        per_episode = [
            EpisodeMetrics(
                i, names[i], int(self.frames[i]), {k: float(v[i]) for k, v in per_episode_values.items()}
            )
            for i in range(self.n_episodes)
        ]
        sweep = None
        if self.sweep:
            panels = 2.0 * self.frames
            accuracy = self.sweep_matches.sum(axis=0) / max(panels.sum(), 1.0)
            low = np.full_like(accuracy, np.nan)
            high = np.full_like(accuracy, np.nan)
            for i, j in np.ndindex(accuracy.shape):
                low[i, j], high[i, j] = bootstrap_ratio_ci(
                    self.sweep_matches[:, i, j], panels, weights, cfg.confidence
                )
            sweep = SweepResult(cfg.sweep_min_cells, cfg.sweep_taus, accuracy, low, high)
        return MetricsReport(
            settings=settings or {"metrics": cfg.to_dict()},
            overall=overall,
            per_episode=per_episode,
            sweep=sweep,
            lpips_status=lpips_status,
            n_frames=int(self.frames.sum()),
            peak_gt_rows=self.peak_gt_row.copy(),
        )


# ---------------------------------------------------------------------------------------- stores
class LpipsLike(Protocol):
    """What :func:`evaluate_stores` needs from an LPIPS scorer (:class:`~feltcli.eval.lpips.LpipsScorer`)."""

    settings: dict[str, Any]

    def distances(self, pred: np.ndarray, gt: np.ndarray) -> np.ndarray: ...


@dataclass
class StorePair:
    """An opened prediction / ground-truth pair and the GT-row → prediction-row mapping."""

    pred: Readable
    gt: Readable
    pred_key: str
    gt_key: str
    pred_rows: np.ndarray | None  # None: row i of the prediction is row i of the GT
    max_align_gap_s: float | None

    def close(self) -> None:
        self.pred.close()
        if self.gt is not self.pred:
            self.gt.close()

    def blocks(self, block_rows: int) -> Iterator[tuple[int, np.ndarray, np.ndarray]]:
        """``(first_gt_row, pred_rows, gt_rows)`` blocks in GT row order."""
        chunk = self.gt.chunk_rows(self.gt_key)
        block_rows = chunk * max(1, block_rows // chunk)
        for lo, gt_block in self.gt.iter_blocks(self.gt_key, block_rows):
            hi = lo + len(gt_block)
            if self.pred_rows is None:
                pred_block = self.pred.read(self.pred_key, lo, hi)
            else:
                rows = self.pred_rows[lo:hi]
                first = int(rows.min())
                pred_block = self.pred.read(self.pred_key, first, int(rows.max()) + 1)[rows - first]
            yield lo, pred_block, gt_block


def _same_path(a: str | os.PathLike[str], b: str | os.PathLike[str]) -> bool:
    return os.path.realpath(a) == os.path.realpath(b)


def open_store_pair(
    pred_path: str | os.PathLike[str],
    gt_path: str | os.PathLike[str],
    *,
    pred_key: str = DEFAULT_TACTILE_KEY,
    gt_key: str = DEFAULT_TACTILE_KEY,
    align: Align = "index",
) -> StorePair:
    """Open both stores read-only and check they can be compared (clear errors otherwise).

    ``align="index"``: equal step counts and episode ends, row i against row i.
    ``align="timestamp"``: equal episode counts; each GT row is matched, within its episode, to the
    prediction row with the nearest ``timestamp``.
    """
    if align not in ("index", "timestamp"):
        raise ConfigError(f"unknown alignment {align!r}", hint="use 'index' or 'timestamp'")
    same = _same_path(pred_path, gt_path)
    if same and pred_key == gt_key:
        raise ConfigError(
            f"prediction and ground truth are the same key {pred_key!r} of {pred_path}",
            hint="pass --pred-key (e.g. camera0_tactile_pred_nn) or --gt-key",
        )
    pred = open_readable(pred_path)
    gt = pred if same else open_readable(gt_path)
    try:
        for rb, key, role in ((pred, pred_key, "prediction"), (gt, gt_key, "ground-truth")):
            if key not in rb:
                raise InputError(
                    f"has no {role} key {key!r}", path=rb.path, hint=f"keys: {', '.join(rb.keys()) or 'none'}"
                )
            shape = rb.row_shape(key)
            if len(shape) != 2 or shape[1] % 2:
                raise InputError(
                    f"{role} key {key!r} has rows of shape {shape}; expected (H, W) tactile images, "
                    "two pads side by side",
                    path=rb.path,
                )
            if not np.issubdtype(rb.dtype(key), np.number):
                raise InputError(f"{role} key {key!r} is not numeric ({rb.dtype(key)})", path=rb.path)
        if pred.row_shape(pred_key) != gt.row_shape(gt_key):
            raise InputError(
                f"prediction rows {pred.row_shape(pred_key)} differ from ground-truth rows "
                f"{gt.row_shape(gt_key)} in {gt.path}",
                path=pred.path,
            )
        if gt.n_episodes == 0:
            raise InputError("has no episodes to score", path=gt.path)
        pred_rows, max_gap = None, None
        if align == "index":
            if pred.n_steps != gt.n_steps or not np.array_equal(pred.episode_ends, gt.episode_ends):
                raise InputError(
                    f"{pred.n_steps} steps in {pred.n_episodes} episodes, but {gt.path} has "
                    f"{gt.n_steps} steps in {gt.n_episodes} episodes; the episode ends must be equal",
                    path=pred.path,
                    hint="score stores made from the same episodes, or pass --align timestamp",
                )
        else:
            pred_rows, max_gap = _timestamp_alignment(pred, gt)
        return StorePair(pred, gt, pred_key, gt_key, pred_rows, max_gap)
    except BaseException:
        pred.close()
        if gt is not pred:
            gt.close()
        raise


def _timestamp_alignment(pred: Readable, gt: Readable) -> tuple[np.ndarray, float]:
    for rb in (pred, gt):
        if TIMESTAMP_KEY not in rb:
            raise InputError(
                f"has no {TIMESTAMP_KEY!r} key to align by", path=rb.path, hint="use --align index"
            )
    if pred.n_episodes != gt.n_episodes:
        raise InputError(
            f"{pred.n_episodes} episodes, but {gt.path} has {gt.n_episodes}; timestamp alignment pairs "
            "episodes in order",
            path=pred.path,
        )
    rows = np.empty(gt.n_steps, dtype=np.int64)
    max_gap = 0.0
    for e in range(gt.n_episodes):
        gs, ps = gt.episode_slice(e), pred.episode_slice(e)
        t_gt = gt.read(TIMESTAMP_KEY, gs.start, gs.stop).astype(np.float64).reshape(-1)
        t_pred = pred.read(TIMESTAMP_KEY, ps.start, ps.stop).astype(np.float64).reshape(-1)
        if np.any(np.diff(t_pred) < 0):
            raise InputError(f"timestamps of episode {e} are not sorted", path=pred.path)
        right = (
            np.clip(np.searchsorted(t_pred, t_gt), 1, len(t_pred) - 1)
            if len(t_pred) > 1
            else np.zeros(len(t_gt), dtype=np.int64)
        )
        left = np.maximum(right - 1, 0)
        nearest = np.where(np.abs(t_pred[left] - t_gt) <= np.abs(t_pred[right] - t_gt), left, right)
        rows[gs] = ps.start + nearest
        max_gap = max(max_gap, float(np.max(np.abs(t_pred[nearest] - t_gt))))
    return rows, max_gap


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
        gt = pair.gt
        acc = MetricAccumulator(gt.n_episodes, config, sweep=sweep)
        total = gt.n_steps
        nonfinite = {
            "prediction": _NonFinite(pred_key, pair.pred.path),
            "ground truth": _NonFinite(gt_key, gt.path),
        }
        excluded = 0
        for lo, pred_block, gt_block in pair.blocks(block_rows):
            episode = gt.episode_of_row(np.arange(lo, lo + len(gt_block)))
            bad = nonfinite["prediction"].add(pred_block, lo) | nonfinite["ground truth"].add(gt_block, lo)
            if bad.any():
                excluded += int(bad.sum())
                keep = ~bad
                pred_block, gt_block, episode = pred_block[keep], gt_block[keep], episode[keep]
            if not allow_nonfinite and any(n.values for n in nonfinite.values()):
                continue  # refused below, with the whole count
            lpips_values = None if lpips is None else lpips.distances(pred_block, gt_block)
            acc.update(pred_block, gt_block, episode, lpips_values)
            if progress is not None:
                progress(lo + len(gt_block), total)
        for role, found in nonfinite.items():
            if found.values and not allow_nonfinite:
                raise InputError(
                    f"{role} key {found.key!r} has {found.values:,} NaN or infinite values in "
                    f"{found.frames:,} frames (first at row {found.first_row})",
                    path=found.path,
                    hint="fix the key, or pass --allow-nonfinite to leave those frames out (counted)",
                )
        settings = {
            "pred_store": str(pred_path),
            "gt_store": str(gt_path),
            "pred_key": pred_key,
            "gt_key": gt_key,
            "align": align,
            "max_align_gap_s": pair.max_align_gap_s,
            "metrics": config.to_dict(),
            "lpips": None if lpips is None else lpips.settings,
        }
        report = acc.result(episode_names=gt.episode_names, settings=settings, lpips_status=lpips_status)
        report.excluded_nonfinite = {
            **{f"{role} ({f.key})": f.frames for role, f in nonfinite.items() if f.frames},
            **({"frames left out": excluded} if excluded else {}),
        }
        return report
    finally:
        pair.close()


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
