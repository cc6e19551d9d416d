"""The paper's per-frame tactile metrics as pure functions of whole arrays (no files).

Definitions follow the supplement, Sec. "Tactile Prediction Metrics" (``ssec:supp_prediction_metrics``)
and Sec. "Threshold Sensitivity Analysis" (``ssec:supp_threshold_sensitivity``). Tactile images
are in the stored layout ``(N, 12, 64)``: the left pad is columns 0–31, the right pad 32–63.
:mod:`feltcli.eval.metrics` reduces the ``*_per_frame`` forms over episodes, block by block.
"""

from __future__ import annotations

import math

import numpy as np

from feltcli.base.contact import pad_active_cells, pad_contact, pad_view
from feltcli.base.errors import InputError
from feltcli.base.renamed_names import renamed_getattr

# Supplement, "Threshold Sensitivity Analysis": the 8 x 5 grid of the sweep figure.
SWEEP_MIN_CELLS: tuple[int, ...] = (4, 6, 8, 10, 12, 14, 16, 20)
SWEEP_TAUS: tuple[float, ...] = (0.10, 0.15, 0.20, 0.25, 0.30)


def as_tactile(array: np.ndarray, name: str = "tactile") -> np.ndarray:
    """``(N, H, W)`` float32 with an even width (two pads side by side)."""
    array = np.asarray(array)
    if array.ndim != 3 or array.shape[-1] % 2:
        raise InputError(f"{name} must be (N, H, W) with W = two pads side by side, got shape {array.shape}")
    return array.astype(np.float32, copy=False)


def frame_pad_matches(pred: np.ndarray, gt: np.ndarray, tau: float = 0.20, min_cells: int = 12) -> np.ndarray:
    """Pads per frame (0, 1 or 2) whose predicted contact state equals the ground truth's."""
    return np.count_nonzero(pad_contact(pred, tau, min_cells) == pad_contact(gt, tau, min_cells), axis=1)


def frame_accuracy(pred: np.ndarray, gt: np.ndarray, tau: float = 0.20, min_cells: int = 12) -> float:
    """Fraction of pads (two per frame) whose binary contact state matches the ground truth.

    Supplement, "Frame Accuracy"; the defaults ``tau=0.2``, ``min_cells=12`` are the paper's.
    """
    pred, gt = as_tactile(pred, "prediction"), as_tactile(gt, "ground truth")
    if len(gt) == 0:
        return math.nan
    return float(frame_pad_matches(pred, gt, tau, min_cells).sum() / (2 * len(gt)))


def energy_ratio_per_frame(
    pred: np.ndarray, gt: np.ndarray, *, min_gt: float = 1.0, clip: float = 10.0, eps: float = 1e-9
) -> tuple[np.ndarray, np.ndarray]:
    """``r_t = min(sum_q max(pred,0) / (sum_q gt + 1e-9), 10)`` per frame and the valid-frame mask.

    Supplement, "Energy Ratio". A frame is valid ("nontrivial ground-truth pressure") when its
    GT pressure sum exceeds ``min_gt`` (see :class:`MetricsConfig`).
    """
    gt_energy = gt.sum(axis=(1, 2), dtype=np.float64)
    pred_energy = pad_pressure_sums(pred).sum(axis=1)
    ratio = np.minimum(pred_energy / (gt_energy + eps), clip)
    return ratio, gt_energy > min_gt


def energy_ratio(pred: np.ndarray, gt: np.ndarray, *, min_gt: float = 1.0, clip: float = 10.0) -> float:
    """Mean energy ratio over frames with nontrivial GT pressure (NaN if none). Supplement, "Energy Ratio"."""
    ratio, valid = energy_ratio_per_frame(as_tactile(pred), as_tactile(gt), min_gt=min_gt, clip=clip)
    return float(ratio[valid].mean()) if valid.any() else math.nan


def pad_pressure_sums(tactile: np.ndarray) -> np.ndarray:
    """Summed pressure per pad ``(N, 2)`` (float64), negative values clipped to 0 first."""
    return np.maximum(pad_view(tactile), 0).sum(axis=(1, 3), dtype=np.float64)


def pad_mean_pressure(tactile: np.ndarray) -> np.ndarray:
    """Mean pressure per pad ``(N, 2)`` (float64), negative values clipped to 0 first."""
    n, h, w = tactile.shape
    return pad_pressure_sums(tactile) / (h * w // 2)


def panel_asymmetry_per_frame(
    pred: np.ndarray, gt: np.ndarray, *, tau: float = 0.20, min_cells: int = 12, eps: float = 1e-6
) -> tuple[np.ndarray, np.ndarray]:
    """``|log((Ê_L+1e-6)/(Ê_R+1e-6)) - log((E_L+1e-6)/(E_R+1e-6))|`` per frame and the contact-frame mask.

    Supplement, "Panel Asymmetry Error": E is the mean pressure over a pad. Contact frames are
    frames where at least one GT pad is in contact (the frame-accuracy rule). Negative values are
    clipped to 0 before the mean so the logarithm is defined (a no-op for the nonnegative
    intensity head and for sensor data).
    """
    e_pred, e_gt = pad_mean_pressure(pred), pad_mean_pressure(gt)
    error = np.abs(
        np.log(e_pred[:, 0] + eps)
        - np.log(e_pred[:, 1] + eps)
        - np.log(e_gt[:, 0] + eps)
        + np.log(e_gt[:, 1] + eps)
    )
    return error, pad_contact(gt, tau, min_cells).any(axis=1)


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
        pred_on = pad_active_cells(pred, tau)[:, None, :] >= thresholds
        gt_on = pad_active_cells(gt, tau)[:, None, :] >= thresholds
        out[:, :, j] = np.count_nonzero(pred_on == gt_on, axis=2)
    return out


__getattr__ = renamed_getattr(
    __name__,
    {
        "frame_panel_matches": "frame_pad_matches",
        "panel_pressure_sums": "pad_pressure_sums",
        "panel_mean_pressure": "pad_mean_pressure",
        "panel_view": "pad_view",
        "panel_active_cells": "pad_active_cells",
        "panel_contact": "pad_contact",
    },
)  # the names of feltcli 0.2, deprecated
