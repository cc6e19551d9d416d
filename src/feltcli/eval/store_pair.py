"""A prediction store and a ground-truth store opened side by side, and which rows pair up.

``align="index"``: equal episode ends, row i against row i. ``align="timestamp"``: each GT row is
matched, within its episode, to the prediction row with the nearest ``timestamp``. A store is a
replay buffer or a LeRobot dataset (:func:`feltcli.lerobot.readers.open_readable`).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from dataclasses import dataclass
from typing import Literal

import numpy as np

from feltcli.base.defaults import DEFAULT_TACTILE_KEY, TIMESTAMP_KEY
from feltcli.base.errors import ConfigError, InputError
from feltcli.base.plurals import counted
from feltcli.lerobot.readers import Readable, open_readable

Align = Literal["index", "timestamp"]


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

    def row_times(self, fps: float | None = None) -> tuple[np.ndarray | None, str]:
        """Each GT row's time in seconds and where it came from, or ``None`` and why not.

        The first of: the GT store's ``timestamp`` key; the prediction store's (its aligned rows);
        the frame rate of a LeRobot dataset (GT first); ``fps``. Frame-rate times count from each
        episode's first frame; only differences within an episode are used.
        """
        if TIMESTAMP_KEY in self.gt:
            return _timestamps(self.gt), f"{TIMESTAMP_KEY!r} key of the ground truth"
        if TIMESTAMP_KEY in self.pred:
            stamps = _timestamps(self.pred)
            return (stamps if self.pred_rows is None else stamps[self.pred_rows]), (
                f"{TIMESTAMP_KEY!r} key of the prediction"
            )
        for rb, role in ((self.gt, "ground truth"), (self.pred, "prediction")):
            dataset_fps = getattr(getattr(rb, "dataset", None), "fps", None)  # a LeRobot dataset's
            if dataset_fps:
                return _frame_rate_times(self.gt, float(dataset_fps)), f"LeRobot fps {dataset_fps} ({role})"
        if fps:
            return _frame_rate_times(self.gt, float(fps)), f"--fps {fps:g}"
        return None, f"no {TIMESTAMP_KEY!r} key and no frame rate (pass --fps)"


def _timestamps(rb: Readable) -> np.ndarray:
    return rb.read(TIMESTAMP_KEY, 0, rb.n_steps).astype(np.float64).reshape(rb.n_steps)


def _frame_rate_times(rb: Readable, fps: float) -> np.ndarray:
    rows = np.arange(rb.n_steps)
    starts = np.concatenate([[0], rb.episode_ends[:-1]]).astype(np.int64)
    return (rows - starts[rb.episode_of_row(rows)]) / fps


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
        _check_tactile_keys(pred, pred_key, gt, gt_key)
        pred_rows, max_gap = None, None
        if align == "index":
            _check_equal_episodes(pred, gt)
        else:
            pred_rows, max_gap = _timestamp_alignment(pred, gt)
        return StorePair(pred, gt, pred_key, gt_key, pred_rows, max_gap)
    except BaseException:
        pred.close()
        if gt is not pred:
            gt.close()
        raise


def _check_tactile_keys(pred: Readable, pred_key: str, gt: Readable, gt_key: str) -> None:
    """Both keys exist, hold numeric (H, W) images of two pads, of one shape; the GT has episodes."""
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


def _check_equal_episodes(pred: Readable, gt: Readable) -> None:
    if pred.n_steps != gt.n_steps or not np.array_equal(pred.episode_ends, gt.episode_ends):
        raise InputError(
            f"{counted(pred.n_steps, 'step')} in {counted(pred.n_episodes, 'episode')}, but {gt.path} "
            f"has {counted(gt.n_steps, 'step')} in {counted(gt.n_episodes, 'episode')}; the episode "
            "ends must be equal",
            path=pred.path,
            hint="score stores made from the same episodes, or pass --align timestamp",
        )


def _timestamp_alignment(pred: Readable, gt: Readable) -> tuple[np.ndarray, float]:
    for rb in (pred, gt):
        if TIMESTAMP_KEY not in rb:
            raise InputError(
                f"has no {TIMESTAMP_KEY!r} key to align by", path=rb.path, hint="use --align index"
            )
    if pred.n_episodes != gt.n_episodes:
        raise InputError(
            f"{counted(pred.n_episodes, 'episode')}, but {gt.path} has {gt.n_episodes}; timestamp "
            "alignment pairs episodes in order",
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
