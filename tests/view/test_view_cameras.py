"""`felt view` of two wrist cameras: side by side, each with its pads and its gripper's chart, one
colour scale; the video drawn in place equals the full redraw of every frame; one camera unchanged."""

from __future__ import annotations

from pathlib import Path

import av
import numpy as np
import pytest
from PIL import Image

from feltcli.cli import main
from feltcli.view.cameras import CamerasCanvas, CamerasView, episode_cameras, view_cameras
from feltcli.view.episode_video import MARGIN_PX, ViewSettings, view_episode
from feltcli.view.sources import open_source
from helpers.camera_stores import write_camera_store

FRAMES = 10


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return write_camera_store(
        tmp_path_factory.mktemp("view") / "two.zarr", n_episodes=2, frames_per_episode=FRAMES
    )


def test_every_camera_with_tactile_is_shown_with_its_own_keys_and_gripper(store: Path) -> None:
    source = open_source(store, 1)
    assert episode_cameras(source, ViewSettings()) == (0, 1)
    view = CamerasView(source, ViewSettings(), (0, 1))
    assert view.read_keys == ["camera0_rgb", "camera0_tactile", "camera1_rgb", "camera1_tactile"]
    block = next(
        source.blocks(
            ["robot0_gripper_width", "robot1_gripper_width", "camera0_tactile", "camera1_tactile"], FRAMES
        )
    )
    for camera, camera_view in enumerate(view.views):
        np.testing.assert_allclose(
            camera_view.summary.gripper_mm, block[f"robot{camera}_gripper_width"].reshape(-1) * 1000.0
        )
    peak = max(float(block[f"camera{c}_tactile"].max()) for c in (0, 1))
    assert view.views[0].scale == view.views[1].scale and view.views[0].scale.high == pytest.approx(peak)
    assert view.width == 2 * view.views[0].canvas.width + MARGIN_PX
    source.close()


def test_the_row_drawn_in_place_is_each_cameras_full_redraw_side_by_side(store: Path) -> None:
    source = open_source(store, 0)
    view = CamerasView(source, ViewSettings(), (0, 1))
    canvas = CamerasCanvas(view)
    block = next(source.blocks(view.read_keys, FRAMES))
    for index in range(FRAMES):
        rows = {key: values[index] for key, values in block.items()}
        canvas.draw(index, rows)
        for camera_view, left in zip(view.views, view.lefts, strict=True):
            picture = camera_view.frame(index, rows)
            height, width = picture.shape[:2]
            np.testing.assert_array_equal(
                canvas.image[:height, left : left + width], picture, err_msg=str(index)
            )
    assert not np.array_equal(
        canvas.image[:, : view.views[0].canvas.width],
        canvas.image[:, view.lefts[1] : view.lefts[1] + view.views[1].canvas.width],
    )
    source.close()


def test_the_video_and_the_contact_sheet_hold_both_cameras(store: Path, tmp_path: Path) -> None:
    report = view_cameras(store, tmp_path / "two.mp4")
    assert report.frames_drawn == FRAMES and "camera1_tactile" in report.keys
    with av.open(str(tmp_path / "two.mp4")) as container:
        frames = [f.to_ndarray(format="rgb24") for f in container.decode(video=0)]
    assert len(frames) == FRAMES and frames[0].shape[:2] == (report.height, report.width)
    single = view_episode(store, tmp_path / "one.png", contact_sheet=True, settings=ViewSettings(frames=4))
    sheet = view_cameras(store, tmp_path / "two.png", contact_sheet=True, settings=ViewSettings(frames=4))
    assert (
        sheet.width == 2 * single.width + MARGIN_PX
        and sheet.contact_sheet_frames == single.contact_sheet_frames
    )
    assert Image.open(tmp_path / "two.png").size == (sheet.width, sheet.height)


def test_one_camera_is_the_view_it_always_was(store: Path, tmp_path: Path) -> None:
    one = view_cameras(store, tmp_path / "one.mp4", cameras=[0])
    alone = view_episode(store, tmp_path / "alone.mp4")
    assert (one.width, one.height, one.keys) == (alone.width, alone.height, alone.keys)
    assert (tmp_path / "one.mp4").read_bytes() == (tmp_path / "alone.mp4").read_bytes()
    single = write_camera_store(
        tmp_path / "single.zarr", n_episodes=1, frames_per_episode=4, tactile_cameras=(0,)
    )
    assert view_cameras(single, tmp_path / "s.mp4").keys == ["camera0_rgb", "camera0_tactile"]


def test_felt_view_cameras_flag(store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as info:
        main(["view", str(store), "--cameras", "1,0", "--out", str(tmp_path / "v.mp4"), "-q"])
    assert info.value.code in (0, None)
    assert "wrote" in capsys.readouterr().out


def test_a_raw_bimanual_episode_is_shown_with_both_cameras_as_its_synced_store_holds_them(
    bimanual_raw: Path, bimanual_store: Path
) -> None:
    """A few seconds: the raw take is synced in memory and both cameras' frames decoded."""
    raw = open_source(bimanual_raw / "episode_000", 0)
    stored = open_source(bimanual_store, 0)
    assert episode_cameras(raw, ViewSettings()) == (0, 1)
    keys = ["camera0_rgb", "camera1_rgb", "camera0_tactile", "camera1_tactile", "robot1_gripper_width"]
    assert all(raw.has(key) for key in keys) and raw.n_frames == stored.n_frames
    for key in keys:
        got = np.concatenate([block[key] for block in raw.blocks([key], 64)])
        want = np.concatenate([block[key] for block in stored.blocks([key], 64)])
        np.testing.assert_array_equal(got, want, err_msg=key)
    assert CamerasView(raw, ViewSettings(), (0, 1)).width == CamerasView(stored, ViewSettings(), (0, 1)).width
    raw.close()
    stored.close()
