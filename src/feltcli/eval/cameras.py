"""`felt metrics` on several wrist cameras: each camera's key scored on its own, and all pooled.

Camera ``i``'s prediction and ground truth are the camera-0 keys with ``camera0`` replaced
(``camera0_tactile`` → ``camera1_tactile``, :func:`~feltcli.base.cameras.key_for_camera`). Each
camera is one :func:`~feltcli.eval.run.run_metrics` run, so its figures are exactly those of a
single-camera store. The **pooled** figures are every metric over the frames of all cameras:
each is a ratio of per-episode sums (:class:`~feltcli.eval.metrics.MetricAccumulator`), so the
pooled value adds the cameras' sums episode by episode, and its interval resamples episodes with
all their cameras (a bimanual episode's two grippers are not independent samples). Contact events
and the threshold sweep stay per camera.

Which cameras (``cameras`` None): every camera whose prediction key is in the prediction store and
whose ground-truth key is in the ground-truth store; one camera (or keys that name no camera) is
the single-camera run it always was.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

from feltcli.base.cameras import MAX_CAMERAS, key_for_camera
from feltcli.base.errors import ConfigError, FeltError, InputError
from feltcli.base.outputs import write_json_report
from feltcli.eval.bootstrap import MetricValue, bootstrap_ratio_ci, episode_resample_weights
from feltcli.eval.metrics import MetricsConfig, MetricsReport, ProgressCallback
from feltcli.eval.run import MetricsRequest, MetricsRun, run_metrics
from feltcli.lerobot.readers import open_readable

_COUNTED_IN_FRAMES = {"mae": 1, "zeros_mae": 1, "frame_accuracy": 2}
"""Figures whose count is frames (×2: pads) rather than their denominator, as a single camera's."""


@dataclass
class CameraMetricsRun:
    """Each camera's run and the pooled figures (``cameras`` None: the single-camera run)."""

    cameras: tuple[int, ...] | None
    runs: list[MetricsRun]
    pooled: dict[str, MetricValue]
    json_path: Path | None = None

    @property
    def n_frames(self) -> int:
        return sum(run.report.n_frames for run in self.runs)

    def to_dict(self) -> dict[str, Any]:
        """The ``--json`` report: a single camera's as it always was, else per camera and pooled."""
        if self.cameras is None:
            return self.runs[0].report.to_dict()
        return {
            "cameras": list(self.cameras),
            "per_camera": {
                f"camera{c}": run.report.to_dict() for c, run in zip(self.cameras, self.runs, strict=True)
            },
            "pooled": {
                "n_frames": self.n_frames,
                "n_episodes": len(self.runs[0].report.per_episode),
                "overall": {name: value.to_dict() for name, value in self.pooled.items()},
            },
        }


def metric_cameras(request: MetricsRequest, cameras: Sequence[int] | None = None) -> tuple[int, ...] | None:
    """The cameras to score; None: the single-camera run ``request`` is."""
    if cameras is not None:
        if not cameras:
            raise ConfigError("no camera to score (cameras is empty)")
        try:
            for camera in cameras:
                key_for_camera(request.pred_key, camera), key_for_camera(request.gt_key, camera)
        except ValueError as exc:
            raise ConfigError(str(exc), hint="name keys camera{i}_... to score several cameras") from exc
        return tuple(cameras)
    try:
        candidates = [
            (c, key_for_camera(request.pred_key, c), key_for_camera(request.gt_key, c))
            for c in range(MAX_CAMERAS)
        ]
    except ValueError:
        return None  # keys that name no camera: one pair
    try:
        with open_readable(request.pred) as pred, open_readable(request.gt) as gt:
            pred_keys, gt_keys = set(pred.keys()), set(gt.keys())
    except FeltError:
        return None  # the single-camera run refuses the inputs, as it always did
    found = tuple(c for c, p, g in candidates if p in pred_keys and g in gt_keys)
    return found if len(found) > 1 else None


def pool_cameras(reports: Sequence[MetricsReport], config: MetricsConfig) -> dict[str, MetricValue]:
    """Every figure all ``reports`` hold, over the frames of all of them (same episodes in each)."""
    n_episodes = {len(report.per_episode) for report in reports}
    if len(n_episodes) != 1:
        raise InputError(f"the cameras' keys have different episodes ({sorted(n_episodes)} episodes)")
    weights = episode_resample_weights(n_episodes.pop(), config.bootstrap_resamples, config.bootstrap_seed)
    pooled: dict[str, MetricValue] = {}
    names = [name for name in reports[0].overall if all(name in r.episode_sums for r in reports)]
    for name in names:
        num = sum(r.episode_sums[name][0] for r in reports)
        den = sum(r.episode_sums[name][1] for r in reports)
        total = float(den.sum())
        value = float(num.sum()) / total if total > 0 else float("nan")
        low, high = bootstrap_ratio_ci(num, den, weights, config.confidence)
        per_frame = _COUNTED_IN_FRAMES.get(name)
        if per_frame is not None:
            count = per_frame * sum(r.n_frames for r in reports)
        else:
            count = sum(r.overall[name].count for r in reports)
        pooled[name] = MetricValue(value, low, high, int(count))
    return pooled


def run_camera_metrics(
    request: MetricsRequest,
    cameras: Sequence[int] | None = None,
    progress: ProgressCallback | None = None,
) -> CameraMetricsRun:
    """Score each camera (:func:`metric_cameras`), then pool them; ``--report DIR`` writes one report
    per camera into ``DIR/camera{i}``, ``--json`` one file with every camera and the pooled figures."""
    chosen = metric_cameras(request, cameras)
    if chosen is None:
        run = run_metrics(request, progress)
        return CameraMetricsRun(None, [run], dict(run.report.overall), run.json_path)
    replace(request, report_dir=None).check()  # the --json path; each camera's report folder below
    runs = []
    for camera in chosen:
        camera_request = replace(
            request,
            pred_key=key_for_camera(request.pred_key, camera),
            gt_key=key_for_camera(request.gt_key, camera),
            rgb_key=_rgb_key(request.rgb_key, camera),
            json_path=None,
            report_dir=None if request.report_dir is None else request.report_dir / f"camera{camera}",
        )
        runs.append(run_metrics(camera_request, progress))
    result = CameraMetricsRun(chosen, runs, pool_cameras([run.report for run in runs], request.config))
    if request.json_path is not None:
        write_json_report(request.json_path, result.to_dict(), command="metrics")
        result.json_path = request.json_path
    return result


def _rgb_key(rgb_key: str, camera: int) -> str:
    """The report's frames of camera ``camera``; an RGB key that names no camera is shown for each."""
    try:
        return key_for_camera(rgb_key, camera)
    except ValueError:
        return rgb_key


__all__ = ["CameraMetricsRun", "metric_cameras", "pool_cameras", "run_camera_metrics"]
