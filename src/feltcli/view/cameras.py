"""`felt view` of an episode with several wrist cameras: the cameras side by side.

Each camera ``i`` is the single-camera picture of :mod:`feltcli.view.episode_video` drawn from its
own keys: ``camera{i}_rgb``, its pads ``camera{i}_tactile`` (and the ``--key`` keys of camera
``i``: ``camera0_tactile_pred`` → ``camera1_tactile_pred``), and one strip chart for its gripper
(``robot{i}_gripper_width`` and its pads' pressure). Every camera's heat maps share one colour
scale (the peak over all of them), so the two grippers compare by colour. The video repaints, per
frame, only the regions of each camera's picture that changed (:class:`LiveCanvas`, offset into the
row); a contact sheet is each camera's sheet, side by side.

Which cameras (``cameras`` None): every camera whose tactile key the episode has; one camera (or a
raw episode folder, or keys that name no camera) is the single-camera view it always was.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from feltcli.base.cameras import MAX_CAMERAS, key_for_camera
from feltcli.base.errors import ConfigError, FeltError
from feltcli.sync.episode import SyncSettings
from feltcli.view.episode_video import (
    MARGIN_PX,
    EpisodeSummary,
    EpisodeView,
    LiveCanvas,
    ViewProgress,
    ViewReport,
    ViewSettings,
    default_output,
    draw_contact_sheet,
    view_episode,
)
from feltcli.view.heatmap import ColourScale
from feltcli.view.sources import EpisodeSource, StoreEpisode, is_raw_episode, open_source
from feltcli.view.writers import Box, Mp4Writer, check_output, write_png


def camera_settings(settings: ViewSettings, camera: int) -> ViewSettings:
    """``settings`` for camera ``camera``: its RGB key, tactile keys and gripper."""
    try:
        return replace(
            settings,
            rgb_key=key_for_camera(settings.rgb_key, camera),
            tactile_key=key_for_camera(settings.tactile_key, camera),
            extra_keys=tuple(key_for_camera(k, camera) for k in settings.extra_keys),
            gripper_key=key_for_camera(settings.gripper_key, camera),
        )
    except ValueError as exc:
        raise ConfigError(str(exc), hint="name keys camera{i}_... to view several cameras") from exc


def episode_cameras(source: EpisodeSource, settings: ViewSettings) -> tuple[int, ...]:
    """The cameras whose tactile key (``settings.tactile_key`` for each camera) ``source`` has."""
    try:
        keys = [(c, key_for_camera(settings.tactile_key, c)) for c in range(MAX_CAMERAS)]
    except ValueError:
        return ()
    return tuple(c for c, key in keys if source.has(key))


class CamerasView:
    """One episode's cameras, each an :class:`EpisodeView` of its keys, sharing one colour scale."""

    def __init__(self, source: EpisodeSource, settings: ViewSettings, cameras: Sequence[int]):
        self.source, self.cameras = source, tuple(cameras)
        per_camera = [camera_settings(settings, c) for c in self.cameras]
        summaries = []
        for camera_settings_ in per_camera:
            for key in camera_settings_.tactile_keys:
                if not source.has(key):
                    raise ConfigError(
                        f"{source.name} has no key {key!r}", hint="--cameras names cameras of DATA"
                    )
            summaries.append(
                EpisodeSummary.scan(
                    source, camera_settings_.tactile_keys, settings.block_rows, camera_settings_.gripper_key
                )
            )
        scale = ColourScale.for_peak(max(summary.peak for summary in summaries))
        self.views = [
            EpisodeView(source, s, summary=summary, scale=scale, label=f"camera {c}")
            for c, s, summary in zip(self.cameras, per_camera, summaries, strict=True)
        ]
        self.lefts = [k * (view.canvas.width + MARGIN_PX) for k, view in enumerate(self.views)]
        self.width = self.lefts[-1] + self.views[-1].canvas.width
        self.height = max(view.base.shape[0] for view in self.views)
        self.height += self.height % 2  # the encoder's halved colour resolution

    @property
    def read_keys(self) -> list[str]:
        return list(dict.fromkeys(key for view in self.views for key in view.read_keys))

    def report(self, output: Path, data: str, frames_drawn: int) -> ViewReport:
        report = self.views[0].report(output, data, frames_drawn)
        report.width, report.height = self.width, self.height
        report.keys = self.read_keys
        return report


class CamerasCanvas:
    """The video's picture of every camera, side by side: each camera's :class:`LiveCanvas` repaints
    what changed in its own picture, and only those regions are copied into the row and encoded."""

    def __init__(self, view: CamerasView):
        self.view = view
        self.lives = [LiveCanvas(v) for v in view.views]
        self.image = np.zeros((view.height, view.width, 3), dtype=np.uint8)
        for live, left in zip(self.lives, view.lefts, strict=True):
            height, width = live.image.shape[:2]
            self.image[:height, left : left + width] = live.image

    def draw(self, index: int, rows: dict[str, np.ndarray]) -> list[Box]:
        changed: list[Box] = []
        for live, left in zip(self.lives, self.view.lefts, strict=True):
            for top, x0, bottom, x1 in live.draw(index, rows):
                self.image[top:bottom, left + x0 : left + x1] = live.image[top:bottom, x0:x1]
                changed.append((top, left + x0, bottom, left + x1))
        return changed


def write_cameras_video(view: CamerasView, out: Path, progress: ViewProgress | None = None) -> int:
    """Every frame of the episode, every camera side by side, into ``out`` (MP4); the frames written."""
    n = view.source.n_frames
    canvas = CamerasCanvas(view)
    settings = view.views[0].settings
    index = 0
    with Mp4Writer(
        out, fps=view.views[0].fps, width=view.width, height=view.height, threads=settings.x264_threads
    ) as writer:
        for block in view.source.blocks(view.read_keys, settings.block_rows):
            for k in range(len(next(iter(block.values())))):
                changed = canvas.draw(index, {key: rows[k] for key, rows in block.items()})
                writer.write(canvas.image, changed)
                index += 1
            if progress:
                progress(index, n)
    return index


def draw_cameras_sheet(
    view: CamerasView, progress: ViewProgress | None = None
) -> tuple[np.ndarray, list[int]]:
    """Each camera's contact sheet (the same frames), side by side."""
    sheets = [draw_contact_sheet(v, progress) for v in view.views]
    height = max(sheet.shape[0] for sheet, _ in sheets)
    gap = np.zeros((height, MARGIN_PX, 3), dtype=np.uint8)
    parts: list[np.ndarray] = []
    for k, (sheet, _) in enumerate(sheets):
        padded = np.zeros((height, *sheet.shape[1:]), dtype=np.uint8)
        padded[: sheet.shape[0]] = sheet
        parts.extend([gap, padded] if k else [padded])
    return np.concatenate(parts, axis=1), sheets[0][1]


def view_cameras(
    data: str | os.PathLike[str],
    out: str | os.PathLike[str] | None,
    *,
    episode: int = 0,
    cameras: Sequence[int] | None = None,
    settings: ViewSettings = ViewSettings(),
    sync_settings: SyncSettings | None = None,
    contact_sheet: bool = False,
    overwrite: bool = False,
    progress: ViewProgress | None = None,
) -> ViewReport:
    """:func:`~feltcli.view.episode_video.view_episode` with every camera (:func:`episode_cameras`,
    or ``cameras``) side by side; one camera is that function's view, unchanged."""
    started = time.perf_counter()
    settings = settings.validate()
    single = {
        "episode": episode,
        "settings": settings,
        "sync_settings": sync_settings,
        "contact_sheet": contact_sheet,
        "overwrite": overwrite,
        "progress": progress,
    }
    if cameras is not None and not cameras:
        raise ConfigError("no camera to view (cameras is empty)")
    if is_raw_episode(Path(data)):
        if cameras is not None and tuple(cameras) != (0,):
            raise ConfigError("a raw episode folder is viewed as one camera", path=data)
        return view_episode(data, out, **single)  # type: ignore[arg-type]
    try:
        source = open_source(data, episode)
    except FeltError:
        if cameras is not None:
            raise
        return view_episode(data, out, **single)  # type: ignore[arg-type]  (refuses it as it always did)
    try:
        chosen = tuple(cameras) if cameras is not None else episode_cameras(source, settings)
        report = None
        if len(chosen) > 1 or (cameras is not None and chosen != (0,)):
            report = _draw_cameras(source, data, out, chosen, settings, contact_sheet, overwrite, progress)
    finally:
        source.close()
    if report is None:  # one camera
        return view_episode(data, out, **single)  # type: ignore[arg-type]
    report.seconds = time.perf_counter() - started
    return report


def _draw_cameras(
    source: EpisodeSource,
    data: str | os.PathLike[str],
    out: str | os.PathLike[str] | None,
    cameras: tuple[int, ...],
    settings: ViewSettings,
    contact_sheet: bool,
    overwrite: bool,
    progress: ViewProgress | None,
) -> ViewReport:
    if out is None:  # a store's episode: named by its index, a negative one resolved
        out = default_output(data, source.index if isinstance(source, StoreEpisode) else None)
    out = Path(out)
    check_output(out, overwrite=overwrite)
    if contact_sheet:
        settings = settings.for_contact_sheet(source.n_frames)
    view = CamerasView(source, settings, cameras)
    if not contact_sheet:
        return view.report(out, str(data), write_cameras_video(view, out, progress))
    picture, shown = draw_cameras_sheet(view, progress)
    write_png(out, picture)
    report = view.report(out, str(data), len(shown))
    report.height, report.width = picture.shape[:2]  # the sheet's, not one frame's
    report.contact_sheet_frames = shown
    return report


__all__ = [
    "CamerasCanvas",
    "CamerasView",
    "camera_settings",
    "draw_cameras_sheet",
    "episode_cameras",
    "view_cameras",
    "write_cameras_video",
]
