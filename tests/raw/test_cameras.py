"""The cameras of an episode folder (docs/raw-format.md, "Several cameras"): camera0 is the folder's
own files, camera1.. its numbered sub-folders, refused with a hole in the numbering or no video."""

from __future__ import annotations

from pathlib import Path

import pytest

from feltcli.base.errors import InputError
from feltcli.raw.cameras import further_cameras
from feltcli.raw.episode import RawEpisode


def _episode(tmp_path: Path, *cameras: str, video: bool = True) -> RawEpisode:
    folder = tmp_path / "episode_000"
    folder.mkdir()
    (folder / "rgb.mp4").write_bytes(b"")
    for name in cameras:
        (folder / name).mkdir()
        if video:
            (folder / name / "rgb.mp4").write_bytes(b"")
    return RawEpisode(folder.name, folder)


def test_a_single_camera_folder_has_no_further_cameras(tmp_path: Path) -> None:
    assert further_cameras(_episode(tmp_path, "masks")) == []


def test_camera_folders_are_the_further_cameras_in_order(tmp_path: Path) -> None:
    raw = _episode(tmp_path, "camera2", "camera1")
    cameras = further_cameras(raw)
    assert [c.name for c in cameras] == ["episode_000/camera1", "episode_000/camera2"]
    assert cameras[1].video == raw.folder / "camera2" / "rgb.mp4"


@pytest.mark.parametrize(
    "cameras, video, problem",
    [
        (("camera2",), True, "numbered camera1, camera2, … without holes"),
        (("camera1", "camera3"), True, "without holes"),
        (("camera1", "camera2", "camera3", "camera4"), True, "at most 4 cameras"),
        (("camera1",), False, "missing rgb.mp4"),
    ],
)
def test_a_camera_layout_felt_cannot_read_is_refused(
    tmp_path: Path, cameras: tuple[str, ...], video: bool, problem: str
) -> None:
    with pytest.raises(InputError, match=problem):
        further_cameras(_episode(tmp_path, *cameras, video=video))
