"""The wrist cameras of one episode folder (docs/raw-format.md, "Several cameras").

camera0 is the episode folder's own files (``rgb.mp4``, ``tactile.*``, ``robot.*``, ``meta.json``, …),
so a single-camera folder is read exactly as before. A bimanual rig adds ``camera1/`` (and
``camera2/``, ``camera3/``): each sub-folder holds the same file names as an episode folder, for
that camera's video and frame clock, its gripper's tactile pads (optional: a gripper without pads)
and its robot log, and its own ``meta.json`` (latencies, clock, camera clock offset, mask). The
cameras are numbered without holes: ``camera2/`` without ``camera1/`` is refused.
"""

from __future__ import annotations

from feltcli.base.errors import InputError
from feltcli.raw.episode import RawEpisode

MAX_CAMERAS = 4
"""Wrist cameras an episode may hold: camera0 (the folder's own files) and camera1..camera3."""


def camera_folder_name(index: int) -> str:
    """``camera{index}``: the sub-folder of camera ``index`` >= 1, and its keys' prefix."""
    return f"camera{index}"


def further_cameras(raw: RawEpisode) -> list[RawEpisode]:
    """camera1, camera2, … of an episode, each as a :class:`RawEpisode` whose folder is its
    sub-folder (named ``<episode>/camera{i}``); empty for a single-camera episode.

    Raises :class:`InputError` for a numbering with a hole or a camera folder without its video.
    """
    present = [i for i in range(1, MAX_CAMERAS) if (raw.folder / camera_folder_name(i)).is_dir()]
    if present != list(range(1, len(present) + 1)):
        found = ", ".join(camera_folder_name(i) for i in present)
        raise InputError(
            f"has camera folders {found}: cameras are numbered camera1, camera2, … without holes",
            path=raw.folder,
        )
    beyond = raw.folder / camera_folder_name(MAX_CAMERAS)
    if beyond.is_dir():
        raise InputError(
            f"has {beyond.name}/: at most {MAX_CAMERAS} cameras (camera0..camera3)", path=raw.folder
        )
    cameras = []
    for i in present:
        folder = raw.folder / camera_folder_name(i)
        camera = RawEpisode(f"{raw.name}/{folder.name}", folder)
        if not camera.video.is_file():
            raise InputError("missing rgb.mp4 (every camera folder holds its own video)", path=folder)
        cameras.append(camera)
    return cameras
