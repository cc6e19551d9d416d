"""`felt augment` on several wrist cameras: one key per camera, in one run, each resumable on its own.

Camera ``i``'s frames are ``camera{i}_rgb`` (``observation.images.camera{i}`` in a LeRobot dataset)
and its key ``camera{i}_tactile`` / ``camera{i}_tactile_latent`` (``observation.tactile.camera{i}``
…): :func:`camera_configs` turns one :class:`~feltcli.augment.config.AugmentConfig` into one per
camera, and :func:`augment_cameras` runs :func:`~feltcli.augment.run.augment_store` for each in
turn, so every key is written, resumed and recorded exactly as a single camera's. With
``--output`` the first camera's run makes the copy and the others add their keys to it.

Which cameras (``cameras`` None): every RGB camera that lacks the key: its key is absent, or was
written by felt augment and the run resumes or overwrites (a camera whose key holds recorded
tactile, as ``felt sync`` writes, is left alone). A store with one camera, or a run naming its own
RGB key or key, is the single-camera run it always was.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import feltcli.augment.lerobot_target as lerobot_target
from feltcli.augment.config import AugmentConfig, AugmentReport, ProgressCallback
from feltcli.augment.run import _check_json_report, augment_store
from feltcli.base.cameras import cameras_with, key_for_camera
from feltcli.base.defaults import DEFAULT_RGB_KEY
from feltcli.base.distributed import SINGLE_PROCESS, DistContext
from feltcli.base.errors import ConfigError, FeltError, StoreError
from feltcli.base.outputs import write_json_report
from feltcli.lerobot.layout import LeRobotDir
from feltcli.lerobot.names import lerobot_name
from feltcli.model.inference import TactileGenerator
from feltcli.store.replay_buffer import ReplayBuffer

_LEROBOT_IMAGES = "observation.images."


@dataclass(frozen=True)
class CameraRun:
    """One camera's part of a run: the camera and the settings its key is written with."""

    camera: int
    config: AugmentConfig


@dataclass
class CamerasReport:
    """What a run did: one report per camera's key (``cameras`` None: the single-camera run)."""

    cameras: tuple[int, ...] | None
    reports: list[AugmentReport]

    def to_dict(self) -> dict[str, Any]:
        """The ``--json`` report: a single camera's report as it always was, else one per camera."""
        if self.cameras is None:
            return self.reports[0].to_dict()
        return {"cameras": list(self.cameras), "keys": [r.to_dict() for r in self.reports]}


class _StoreKeys:
    """The input's cameras and keys, as either format names them."""

    def __init__(self, store: Path):
        self.lerobot = lerobot_target.recognises(store)
        if self.lerobot:
            dataset = LeRobotDir.open(store)
            self.features = dataset.features
            stems = [
                k.removeprefix(_LEROBOT_IMAGES) for k in dataset.video_keys if k.startswith(_LEROBOT_IMAGES)
            ]
            self.rgb_cameras = cameras_with([f"{stem}_rgb" for stem in stems], "rgb")
        else:
            with ReplayBuffer.open(store) as rb:
                self.keys = set(rb.keys())
                self.added = {k for k in self.keys if rb.is_added_key(k)}
            self.rgb_cameras = cameras_with(self.keys, "rgb")

    def has(self, key: str) -> bool:
        return key in (self.features if self.lerobot else self.keys)

    def is_felts(self, key: str) -> bool:
        """Whether ``key`` was written by felt augment (may be resumed or replaced)."""
        if self.lerobot:
            return lerobot_target.is_felt_feature(self.features.get(key))
        return key in self.added


def camera_configs(
    store: str | os.PathLike[str], config: AugmentConfig, cameras: Sequence[int] | None = None
) -> list[CameraRun] | None:
    """One :class:`CameraRun` per camera to augment; None: the single-camera run ``config`` is."""
    store = Path(store)
    if cameras is not None and not cameras:
        raise ConfigError("no camera to augment (cameras is empty)")
    named_keys = config.key is not None or config.rgb_key != DEFAULT_RGB_KEY
    if cameras is None and named_keys:
        return None
    try:
        found = _StoreKeys(store)
    except FeltError:
        if cameras is None:
            return None  # the single-camera run refuses the input, as it always did
        raise
    if cameras is None and len(found.rgb_cameras) <= 1:
        return None
    runs = [
        CameraRun(c, _camera_config(config, c, lerobot=found.lerobot)) for c in cameras or found.rgb_cameras
    ]
    if cameras is None:
        keys = ", ".join(run.config.output_key for run in runs)
        runs = [run for run in runs if _lacks_key(found, run.config)]
        if not runs:
            raise StoreError(
                f"every camera already has its key ({keys})",
                path=store,
                hint="pass --resume or --overwrite for keys felt augment wrote, or --cameras to choose",
            )
    if len(runs) > 1 and config.output is not None and Path(config.output).name.endswith(".zip"):
        raise ConfigError(
            "several cameras' keys cannot go into a .zarr.zip --output (a zip is written once)",
            hint="write a .zarr folder --output, or one camera at a time with --cameras",
        )
    return runs


def _camera_config(config: AugmentConfig, camera: int, *, lerobot: bool) -> AugmentConfig:
    """``config`` for camera ``camera``: its RGB key and its key (the format's names)."""
    rgb_key = config.rgb_key
    if lerobot and rgb_key == DEFAULT_RGB_KEY:
        rgb_key = lerobot_name(rgb_key)
    try:
        rgb_key = key_for_camera(rgb_key, camera)
        key = None if config.key is None else key_for_camera(config.key, camera)
    except ValueError as exc:
        raise ConfigError(str(exc), hint="name keys camera{i}_... to augment several cameras") from exc
    camera_config = replace(config, rgb_key=rgb_key, key=key)
    if lerobot:
        camera_config = lerobot_target.default_names(camera_config)
    elif key is None:
        camera_config = replace(camera_config, key=key_for_camera(camera_config.output_key, camera))
    return camera_config


def _lacks_key(found: _StoreKeys, config: AugmentConfig) -> bool:
    key = config.output_key
    if not found.has(key):
        return True
    return found.is_felts(key) and (config.resume or config.overwrite)


def augment_cameras(
    store: str | os.PathLike[str],
    config: AugmentConfig = AugmentConfig(),
    *,
    cameras: Sequence[int] | None = None,
    checkpoint: str | os.PathLike[str] | None = None,
    runs_dir: str | os.PathLike[str] | None = None,
    generator: TactileGenerator | None = None,
    progress: ProgressCallback | None = None,
    on_camera: Callable[[CameraRun], None] | None = None,
    dist: DistContext = SINGLE_PROCESS,
    json_report: str | os.PathLike[str] | None = None,
) -> CamerasReport:
    """Each camera's key (:func:`camera_configs`), one after another; ``on_camera(run)`` before each.

    A single-camera store is :func:`~feltcli.augment.run.augment_store`'s run, unchanged.
    """
    config.validate()
    runs = camera_configs(store, config, cameras)
    if runs is None:
        report = augment_store(
            store,
            config,
            checkpoint=checkpoint,
            runs_dir=runs_dir,
            generator=generator,
            progress=progress,
            dist=dist,
            json_report=json_report,
        )
        return CamerasReport(None, [report])
    _check_json_report(json_report, store, config, checkpoint)
    reports: list[AugmentReport] = []
    source = store
    for i, run in enumerate(runs):
        camera_config = run.config
        if i > 0 and config.output is not None:
            source, camera_config = config.output, replace(camera_config, output=None)  # the copy
        if on_camera is not None:
            on_camera(run)
        reports.append(
            augment_store(
                source,
                camera_config,
                checkpoint=checkpoint,
                runs_dir=runs_dir,
                generator=generator,
                progress=progress,
                dist=dist,
            )
        )
    result = CamerasReport(tuple(run.camera for run in runs), reports)
    if json_report is not None and dist.is_main:
        write_json_report(json_report, result.to_dict(), command="augment")
    return result


__all__ = ["CameraRun", "CamerasReport", "augment_cameras", "camera_configs"]
