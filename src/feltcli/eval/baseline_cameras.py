"""`felt baseline` on several wrist cameras: each camera's prediction key, in one run.

Camera ``i``'s baseline reads ``camera{i}_rgb`` / ``camera{i}_tactile`` and writes the camera-0
key with ``camera0_`` replaced (``camera1_tactile_pred_nn``), exactly as a single camera's run of
:mod:`feltcli.eval.baselines` would with those keys. Which cameras (``cameras`` None): every camera
that has tactile, as ``felt train`` pools them: the training store's (``nn``, ``mean-train-frame``)
or the target's (``zeros``, whose tactile key is only a shape reference). A store with one such
camera, or a run naming its own keys, is the single-camera run it always was. Every camera's key is
checked before any is written, so a refusal leaves the target untouched. ``nn`` loads its encoder
once for all cameras.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

from feltcli.base.cameras import cameras_with, key_for_camera
from feltcli.base.defaults import BASELINE_KEYS, DEFAULT_RGB_KEY, DEFAULT_TACTILE_KEY
from feltcli.base.errors import ConfigError, FeltError
from feltcli.eval.baselines import (
    BaselineResult,
    DescriptorFn,
    EncoderDescriptor,
    ProgressCallback,
    check_prediction_key,
    load_retrieval_encoder,
    mean_train_frame_baseline,
    nearest_neighbour_baseline,
    zeros_baseline,
)
from feltcli.store.replay_buffer import ReplayBuffer


@dataclass(frozen=True)
class CameraKeys:
    """One camera's part of a run: its RGB key, its tactile key and the prediction key it gets."""

    camera: int
    key: str
    rgb_key: str
    tactile_key: str


@dataclass
class CamerasBaselineResult:
    """What a run wrote: one result per camera (``cameras`` None: the single-camera run)."""

    cameras: tuple[int, ...] | None
    results: list[BaselineResult]

    def to_dict(self) -> dict[str, Any]:
        """The ``--json`` report: a single camera's as it always was, else one per camera."""
        if self.cameras is None:
            return self.results[0].to_dict()
        return {"cameras": list(self.cameras), "keys": [r.to_dict() for r in self.results]}


def camera_keys(
    cameras_from: str | os.PathLike[str],
    *,
    baseline: str,
    cameras: Sequence[int] | None = None,
    key: str | None = None,
    rgb_key: str = DEFAULT_RGB_KEY,
    tactile_key: str = DEFAULT_TACTILE_KEY,
) -> list[CameraKeys] | None:
    """Each camera's keys (``key`` None: the baseline's default); None: the single-camera run.

    ``cameras_from`` is the store whose tactile cameras are the default.
    """
    if cameras is not None and not cameras:
        raise ConfigError("no camera to predict for (cameras is empty)")
    named_keys = key is not None or rgb_key != DEFAULT_RGB_KEY or tactile_key != DEFAULT_TACTILE_KEY
    if cameras is None:
        if named_keys:
            return None
        try:
            with ReplayBuffer.open(cameras_from, "r") as rb:
                found = cameras_with(rb.keys(), "tactile")
        except FeltError:
            return None  # the single-camera run refuses the input, as it always did
        if len(found) <= 1:
            return None
        cameras = found
    key = BASELINE_KEYS[baseline] if key is None else key
    try:
        return [
            CameraKeys(c, key_for_camera(key, c), key_for_camera(rgb_key, c), key_for_camera(tactile_key, c))
            for c in cameras
        ]
    except ValueError as exc:
        raise ConfigError(str(exc), hint="name keys camera{i}_... to run on several cameras") from exc


def _check_keys(target: str | os.PathLike[str], runs: list[CameraKeys], overwrite: bool) -> None:
    """Refuse before any camera's work: any camera's key that the run may not write."""
    try:
        rb = ReplayBuffer.open(target, "r")
    except FeltError:
        return  # the first camera's run refuses the target, as a single camera's does
    with rb:
        for run in runs:
            check_prediction_key(rb, run.key, overwrite)


def _each_camera(
    target: str | os.PathLike[str],
    runs: list[CameraKeys],
    overwrite: bool,
    run_one: Callable[[CameraKeys], BaselineResult],
    on_camera: Callable[[CameraKeys], None] | None,
) -> CamerasBaselineResult:
    _check_keys(target, runs, overwrite)
    results: list[BaselineResult] = []
    for run in runs:
        if on_camera is not None:
            on_camera(run)
        results.append(run_one(run))
    return CamerasBaselineResult(tuple(run.camera for run in runs), results)


def zeros_cameras(
    target: str | os.PathLike[str],
    *,
    cameras: Sequence[int] | None = None,
    key: str | None = None,
    tactile_key: str = DEFAULT_TACTILE_KEY,
    overwrite: bool = False,
    progress: ProgressCallback | None = None,
    on_camera: Callable[[CameraKeys], None] | None = None,
) -> CamerasBaselineResult:
    """:func:`~feltcli.eval.baselines.zeros_baseline` for each camera (default: the target's
    tactile cameras)."""
    runs = camera_keys(target, baseline="zeros", cameras=cameras, key=key, tactile_key=tactile_key)
    if runs is None:
        result = zeros_baseline(
            target,
            key=BASELINE_KEYS["zeros"] if key is None else key,
            tactile_key=tactile_key,
            overwrite=overwrite,
            progress=progress,
        )
        return CamerasBaselineResult(None, [result])
    return _each_camera(
        target,
        runs,
        overwrite,
        lambda run: zeros_baseline(
            target, key=run.key, tactile_key=run.tactile_key, overwrite=overwrite, progress=progress
        ),
        on_camera,
    )


def mean_train_frame_cameras(
    train: str | os.PathLike[str],
    target: str | os.PathLike[str],
    *,
    cameras: Sequence[int] | None = None,
    key: str | None = None,
    tactile_key: str = DEFAULT_TACTILE_KEY,
    overwrite: bool = False,
    progress: ProgressCallback | None = None,
    on_camera: Callable[[CameraKeys], None] | None = None,
) -> CamerasBaselineResult:
    """:func:`~feltcli.eval.baselines.mean_train_frame_baseline` for each camera: camera ``i``'s
    mean training frame of ``camera{i}_tactile`` (default cameras: the training store's tactile ones)."""
    runs = camera_keys(train, baseline="mean-train-frame", cameras=cameras, key=key, tactile_key=tactile_key)
    if runs is None:
        result = mean_train_frame_baseline(
            train,
            target,
            key=BASELINE_KEYS["mean-train-frame"] if key is None else key,
            tactile_key=tactile_key,
            overwrite=overwrite,
            progress=progress,
        )
        return CamerasBaselineResult(None, [result])
    return _each_camera(
        target,
        runs,
        overwrite,
        lambda run: mean_train_frame_baseline(
            train, target, key=run.key, tactile_key=run.tactile_key, overwrite=overwrite, progress=progress
        ),
        on_camera,
    )


def nearest_neighbour_cameras(
    train: str | os.PathLike[str],
    target: str | os.PathLike[str],
    describe: DescriptorFn,
    *,
    cameras: Sequence[int] | None = None,
    key: str | None = None,
    rgb_key: str = DEFAULT_RGB_KEY,
    tactile_key: str = DEFAULT_TACTILE_KEY,
    batch_rows: int = 64,
    overwrite: bool = False,
    encoder_info: dict[str, Any] | None = None,
    progress: ProgressCallback | None = None,
    on_camera: Callable[[CameraKeys], None] | None = None,
) -> CamerasBaselineResult:
    """:func:`~feltcli.eval.baselines.nearest_neighbour_baseline` for each camera: camera ``i``'s
    target frames retrieve from camera ``i``'s training frames (default cameras: the training
    store's tactile ones)."""
    runs = camera_keys(
        train, baseline="nn", cameras=cameras, key=key, rgb_key=rgb_key, tactile_key=tactile_key
    )

    def run_one(run: CameraKeys) -> BaselineResult:
        return nearest_neighbour_baseline(
            train,
            target,
            describe,
            key=run.key,
            rgb_key=run.rgb_key,
            tactile_key=run.tactile_key,
            batch_rows=batch_rows,
            overwrite=overwrite,
            encoder_info=encoder_info,
            progress=progress,
        )

    if runs is None:
        single = CameraKeys(0, BASELINE_KEYS["nn"] if key is None else key, rgb_key, tactile_key)
        return CamerasBaselineResult(None, [run_one(single)])
    return _each_camera(target, runs, overwrite, run_one, on_camera)


def nearest_neighbour_cameras_from_encoder(
    train: str | os.PathLike[str],
    target: str | os.PathLike[str],
    *,
    cameras: Sequence[int] | None = None,
    encoder_weights: str | os.PathLike[str] | None = None,
    checkpoint: str | os.PathLike[str] | None = None,
    encoder_size: str = "vitb14",
    device: str = "auto",
    key: str | None = None,
    rgb_key: str = DEFAULT_RGB_KEY,
    tactile_key: str = DEFAULT_TACTILE_KEY,
    batch_rows: int = 64,
    overwrite: bool = False,
    progress: ProgressCallback | None = None,
    on_camera: Callable[[CameraKeys], None] | None = None,
) -> CamerasBaselineResult:
    """``felt baseline nn``: the frozen encoder loaded once
    (:func:`~feltcli.eval.baselines.load_retrieval_encoder`), then :func:`nearest_neighbour_cameras`."""
    from feltcli.model.inference import resolve_device

    device = str(resolve_device(device))
    encoder, info = load_retrieval_encoder(
        encoder_weights=encoder_weights, checkpoint=checkpoint, encoder_size=encoder_size, device=device
    )
    return nearest_neighbour_cameras(
        train,
        target,
        EncoderDescriptor(encoder, device=device),
        cameras=cameras,
        key=key,
        rgb_key=rgb_key,
        tactile_key=tactile_key,
        batch_rows=batch_rows,
        overwrite=overwrite,
        encoder_info=info,
        progress=progress,
        on_camera=on_camera,
    )


__all__ = [
    "CameraKeys",
    "CamerasBaselineResult",
    "camera_keys",
    "mean_train_frame_cameras",
    "nearest_neighbour_cameras",
    "nearest_neighbour_cameras_from_encoder",
    "zeros_cameras",
]
