"""`felt view` (feltcli.view.episode_video): the MP4 decoded back — one frame per row, the heat map
of a known frame in its expected colours, the cursor moving — the contact sheet, the output rules."""

from __future__ import annotations

from pathlib import Path

import av
import cv2
import numpy as np
import pytest
from PIL import Image

from feltcli.base.errors import ConfigError, StoreError
from feltcli.cli import main
from feltcli.view.episode_video import (
    CURSOR_COLOUR,
    LEFT_COLOUR,
    LEGEND_LINE_PX,
    MARGIN_PX,
    RIGHT_COLOUR,
    EpisodeCanvas,
    EpisodeView,
    LiveCanvas,
    ViewSettings,
    default_output,
    sheet_indices,
    view_episode,
    write_video,
)
from feltcli.view.heatmap import COLOUR_BAR_TICKS, ColourScale, PadLayout, pad_heatmaps, viridis_table
from feltcli.view.lettering import SCREEN_WIDTH_PX
from feltcli.view.sources import open_source
from feltcli.view.writers import MARKER, I420Frame, Mp4Writer, is_felt_view_file
from helpers.content_stores import write_episodes

N = 36
KNOWN = 20  # the frame whose heat map is checked


def _episode(n: int = N, seed: int = 0) -> dict[str, np.ndarray]:
    """Left pad: a 4×4-cell block at 0.5 on frame KNOWN, the right pad's peak cell 1.0 on frame 0."""
    rng = np.random.default_rng(seed)
    tactile = np.zeros((n, 12, 64), np.float32)
    tactile[KNOWN, 2:6, 4:8] = 0.5
    tactile[0, 8, 40] = 1.0
    return {
        "camera0_rgb": np.repeat(rng.integers(0, 256, (n, 1, 1, 3), dtype=np.uint8), 32, axis=1).repeat(
            32, 2
        ),
        "camera0_tactile": tactile,
        "camera0_tactile_pred": tactile * 0.5,
        "robot0_gripper_width": np.linspace(0.08, 0.02, n, dtype=np.float32).reshape(n, 1),
        "timestamp": np.arange(n) / 30.0,
    }


@pytest.fixture(scope="module")
def store(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("view") / "s.zarr"
    return write_episodes(path, [("first", _episode(seed=1)), ("second", _episode(seed=2))])


def _decode(path: Path) -> tuple[list[np.ndarray], float]:
    with av.open(str(path)) as container:
        stream = container.streams.video[0]
        rate = float(stream.average_rate)
        return [f.to_ndarray(format="rgb24") for f in container.decode(stream)], rate


def _view(store: Path, **settings) -> EpisodeView:
    return EpisodeView(open_source(store, 1), ViewSettings(**settings))


def test_the_video_has_one_frame_per_row_at_the_episodes_rate(store: Path, tmp_path: Path) -> None:
    report = view_episode(store, tmp_path / "v.mp4", episode=1)
    frames, rate = _decode(tmp_path / "v.mp4")
    assert len(frames) == N == report.frames_drawn
    assert rate == pytest.approx(30.0)
    assert frames[0].shape == (report.height, report.width, 3)
    assert is_felt_view_file(tmp_path / "v.mp4")


def test_the_known_frames_heat_map_has_the_expected_colours(store: Path, tmp_path: Path) -> None:
    view_episode(store, tmp_path / "v.mp4", episode=1)
    frames, _ = _decode(tmp_path / "v.mp4")
    view = _view(store)
    assert view.scale == ColourScale(0.0, 1.0)  # the episode's peak, over both keys
    layout = view.canvas.layout
    top = view.canvas.heatmap_top(0) + layout.label_px
    cell = layout.cell_px

    def colour_at(frame: np.ndarray, row: float, col: float) -> np.ndarray:
        y, x = int(top + row * cell + cell // 2), int(MARGIN_PX + col * cell + cell // 2)
        return frame[y, x].astype(int)

    pressed = viridis_table()[ColourScale(0, 1).indices(np.float32(0.5))].astype(int)
    rest = viridis_table()[0].astype(int)
    assert np.abs(colour_at(frames[KNOWN], 3.5, 5.5) - pressed).max() <= 12
    assert np.abs(colour_at(frames[KNOWN], 9, 20) - rest).max() <= 12
    assert np.abs(colour_at(frames[KNOWN - 1], 3.5, 5.5) - rest).max() <= 12  # one frame earlier: nothing


def test_the_cursor_moves_across_the_chart(store: Path, tmp_path: Path) -> None:
    view_episode(store, tmp_path / "v.mp4", episode=1)
    frames, _ = _decode(tmp_path / "v.mp4")
    view = _view(store)
    chart = slice(view.canvas.body_height, view.canvas.body_height + view.chart.height)
    found = []
    for index in (0, N // 2, N - 1):
        rows = frames[index][chart].astype(int)
        redness = (rows[..., 0] - rows[..., 1]).mean(axis=0)
        found.append(int(np.argmax(redness)))
        assert abs(found[-1] - int(view.chart.x(index))) <= 2
    assert found[0] < found[1] < found[2]
    assert view.chart.with_cursors([5])[:, int(view.chart.x(5))].tolist()[0] == list(CURSOR_COLOUR)


def _all_rows(view: EpisodeView) -> list[dict[str, np.ndarray]]:
    block = next(view.source.blocks(view.read_keys, N))
    return [{k: v[i] for k, v in block.items()} for i in range(N)]


@pytest.mark.parametrize(
    "settings",
    [{"extra_keys": ("camera0_tactile_pred",)}, {"cell_px": 3, "rgb_px": 37}],  # odd sizes and corners
    ids=["two-keys", "odd-boxes"],
)
def test_the_video_draws_in_place_exactly_the_full_redraw_of_every_frame(store: Path, settings) -> None:
    view = _view(store, **settings)
    live, planes = LiveCanvas(view), None
    for index, rows in enumerate(_all_rows(view)):
        changed = live.draw(index, rows)
        reference = view.frame(index, rows)
        np.testing.assert_array_equal(live.image, reference, err_msg=f"frame {index}")
        if planes is None:
            planes = I420Frame(reference.shape[1], reference.shape[0])
            planes.update(live.image)  # the first frame converts the whole picture
        else:
            planes.update(live.image, changed)  # later ones only what changed
        whole = cv2.cvtColor(reference, cv2.COLOR_RGB2YUV_I420)
        np.testing.assert_array_equal(planes.frame.to_ndarray(), whole, err_msg=f"frame {index}")


def test_the_video_is_the_one_the_full_redraws_encode_to(store: Path, tmp_path: Path) -> None:
    view = _view(store, extra_keys=("camera0_tactile_pred",))
    assert write_video(view, tmp_path / "live.mp4") == N
    pictures = [view.frame(i, rows) for i, rows in enumerate(_all_rows(view))]
    height, width = pictures[0].shape[:2]
    with Mp4Writer(tmp_path / "reference.mp4", fps=view.fps, width=width, height=height) as writer:
        for picture in pictures:
            writer.write(picture)  # each picture whole, no regions
    live, _ = _decode(tmp_path / "live.mp4")
    reference, _ = _decode(tmp_path / "reference.mp4")
    for index, (a, b, picture) in enumerate(zip(live, reference, pictures, strict=True)):
        np.testing.assert_array_equal(a, b, err_msg=f"frame {index}")
        assert np.abs(a.astype(int) - picture).mean() < 3, index  # and it looks like the picture


def test_the_rgb_frame_is_shown_pixel_for_pixel_never_enlarged_and_in_proportion(store: Path) -> None:
    view = _view(store)
    source = open_source(store, 1)
    block = next(source.blocks(view.read_keys, N))
    picture = view.frame(KNOWN, {k: v[KNOWN] for k, v in block.items()})
    top, left, bottom, right = view.canvas.rgb_box
    np.testing.assert_array_equal(picture[top:bottom, left:right], block["camera0_rgb"][KNOWN])  # 32 × 32

    def size(shape: tuple[int, int, int]) -> tuple[int, int]:
        return EpisodeCanvas("e", 1, shape, ViewSettings(), ColourScale()).rgb_size

    assert size((224, 224, 3)) == (224, 224)  # felt sync's frames as they are
    assert size((480, 640, 3)) == (384, 288)  # taller than rgb_px: fitted to it
    assert size((224, 1056, 3)) == (528, 112)  # wider than the canvas: fitted to its width, 4.7 : 1 kept


def test_extra_keys_get_their_own_strip_on_the_same_scale(store: Path) -> None:
    view = _view(store, extra_keys=("camera0_tactile_pred",))
    assert view.read_keys == ["camera0_rgb", "camera0_tactile", "camera0_tactile_pred"]
    source = open_source(store, 1)
    block = next(source.blocks(view.read_keys, N))
    picture = view.frame(KNOWN, {k: v[KNOWN] for k, v in block.items()})
    layout = view.canvas.layout
    y = view.canvas.heatmap_top(1) + layout.label_px + 3 * layout.cell_px + 4
    x = MARGIN_PX + 5 * layout.cell_px + 4
    half = viridis_table()[ColourScale(0, 1).indices(np.float32(0.25))]
    assert picture[y, x].tolist() == half.tolist()  # 0.25 on the real key's 0..1 scale


def test_a_key_that_is_not_tactile_is_refused(store: Path) -> None:
    with pytest.raises(ConfigError, match="not tactile frames"):
        _view(store, extra_keys=("robot0_gripper_width",))
    with pytest.raises(ConfigError, match="has no key 'nope'"):
        _view(store, extra_keys=("nope",))


def test_heatmaps_are_nearest_neighbour_and_labelled() -> None:
    frame = np.zeros((12, 64), np.float32)
    frame[0, 0] = 1.0
    layout = PadLayout(cell_px=4)
    strip = pad_heatmaps(frame, ColourScale(0, 1), layout)
    top, left, _, _ = layout.pad_box(0)
    cell = strip[top : top + 4, left : left + 4]
    assert (cell == viridis_table()[255]).all()  # the whole cell, no smoothing into its neighbour
    assert (strip[top + 4, left] == viridis_table()[0]).all()
    assert strip[: layout.label_px].max() > 200  # the pad names are written above


def test_contact_sheet_shows_evenly_spaced_frames(store: Path, tmp_path: Path) -> None:
    report = view_episode(store, tmp_path / "sheet.png", episode=0, contact_sheet=True)
    assert report.contact_sheet_frames == sheet_indices(N, 8) == [0, 5, 10, 15, 20, 25, 30, 35]
    with Image.open(tmp_path / "sheet.png") as image:
        assert image.info["Software"] == MARKER
        assert image.width == 4 * _view(store).canvas.width  # four frames across
        assert (report.width, report.height) == image.size  # the report gives the PNG's size
    assert sheet_indices(3, 8) == [0, 1, 2]


def test_an_existing_file_is_replaced_only_with_overwrite_and_only_when_felt_wrote_it(
    store: Path, tmp_path: Path
) -> None:
    out = tmp_path / "v.mp4"
    view_episode(store, out)
    with pytest.raises(StoreError, match="already exists"):
        view_episode(store, out)
    view_episode(store, out, overwrite=True)
    foreign = tmp_path / "mine.mp4"
    foreign.write_bytes(b"not felt's")
    with pytest.raises(StoreError, match="not a felt view file"):
        view_episode(store, foreign, overwrite=True)
    assert foreign.read_bytes() == b"not felt's"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["mine.mp4", "v.mp4"]  # no leftovers


def test_cli_view_writes_the_file_and_refuses_an_episode_out_of_range(
    store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "cli.mp4"
    with pytest.raises(SystemExit) as done:
        main(["view", str(store), "--episode", "1", "--out", str(out), "-q"])
    assert done.value.code == 0 and out.is_file()
    assert "36 frames" in capsys.readouterr().out
    with pytest.raises(SystemExit) as done:
        main(["view", str(store), "--episode", "5", "--out", str(tmp_path / "x.mp4"), "-q"])
    assert done.value.code == 2
    assert "out of range: the store has 2 episodes" in capsys.readouterr().err
    assert not (tmp_path / "x.mp4").exists()
    with pytest.raises(SystemExit) as done:
        main(["view", str(store), "--rgb-latency", "0.2", "-q"])
    assert done.value.code == 2


def _near(pixels: np.ndarray, colour: tuple[int, int, int], tolerance: int = 0) -> np.ndarray:
    """Where ``pixels`` (``... × 3``) are ``colour``, within ``tolerance`` per channel."""
    return (np.abs(pixels.astype(int) - np.asarray(colour)) <= tolerance).all(axis=-1)


def test_the_pressure_charts_title_keys_left_and_right_by_their_curves_colours(
    store: Path, tmp_path: Path
) -> None:
    view = _view(store)
    chart = view.chart
    title_rows = slice(chart.height // 2, chart.height // 2 + 16)  # the pressure panel's title row
    title = chart.background[title_rows]
    left_xs = np.flatnonzero(_near(title, LEFT_COLOUR).any(axis=0))
    right_xs = np.flatnonzero(_near(title, RIGHT_COLOUR).any(axis=0))
    assert len(left_xs) >= LEGEND_LINE_PX and len(right_xs) >= LEGEND_LINE_PX  # a line of each colour
    assert left_xs.max() < right_xs.min()  # "left" before "right", as in the title
    assert not _near(chart.background[: chart.height // 2], LEFT_COLOUR).any()  # none on the gripper's
    # in the video too, where the title lies in the chart under the body
    view_episode(store, tmp_path / "v.mp4", episode=1)
    frame = _decode(tmp_path / "v.mp4")[0][0]
    decoded = frame[view.canvas.body_height :][title_rows]
    assert _near(decoded[:, left_xs], LEFT_COLOUR, 40).any()
    assert _near(decoded[:, right_xs], RIGHT_COLOUR, 40).any()


def test_the_colour_bar_under_the_heat_maps_runs_the_scale_with_its_numbers(store: Path) -> None:
    view = _view(store, extra_keys=("camera0_tactile_pred",))
    canvas, table = view.canvas, viridis_table()
    top = canvas.colour_bar_top
    assert top == canvas.heatmap_top(1) + canvas.layout.height + 4  # under the last key's strip
    bar = canvas.base[top + 4, MARGIN_PX : MARGIN_PX + canvas.layout.width]
    assert bar[0].tolist() == table[0].tolist()  # the scale's low end, left
    assert bar[-1].tolist() == table[255].tolist()  # its high end, right
    assert bar[len(bar) // 2].tolist() == table[128].tolist()
    numbers = canvas.base[top + 12 : top + 26, MARGIN_PX : MARGIN_PX + canvas.layout.width]
    written = np.flatnonzero(numbers.max(axis=(0, 2)) > 150)
    assert written.min() < 8 and written.max() > canvas.layout.width - 8  # "0" … "1" at both ends
    assert len(np.flatnonzero(np.diff(written) > 20)) >= COLOUR_BAR_TICKS - 1  # five numbers apart
    # drawn once into the picture every frame starts from: the same in every frame
    rows = _all_rows(view)
    for index in (0, KNOWN):
        picture = view.frame(index, rows[index])
        np.testing.assert_array_equal(picture[top : top + 26], canvas.base[top : top + 26])


def _digit_height(picture: np.ndarray, top: int, bottom: int) -> int:
    """Rows of bright text in ``picture[top:bottom]``'s first 20 columns after the margin (a "0")."""
    region = picture[top:bottom, MARGIN_PX : MARGIN_PX + 20].max(axis=(1, 2))
    lit = np.flatnonzero(region > 150)
    return int(lit.max() - lit.min() + 1)


def test_a_contact_sheets_text_is_scaled_with_the_sheet(store: Path, tmp_path: Path) -> None:
    out = tmp_path / "sheet.png"
    view_episode(store, out, episode=0, contact_sheet=True)
    picture = np.asarray(Image.open(out))
    assert picture.shape[1] == 2176  # four 544-px frames
    sheet = EpisodeView(open_source(store, 0), ViewSettings().for_contact_sheet(N))
    assert sheet.canvas.lettering.size == pytest.approx(2176 / SCREEN_WIDTH_PX)
    top = sheet.canvas.colour_bar_top + sheet.canvas.lettering.px(8) + sheet.canvas.lettering.px(3)
    on_sheet = _digit_height(picture, top, sheet.canvas.body_height)
    video = _view(store).canvas
    in_video = _digit_height(video.base, video.colour_bar_top + 11, video.body_height)
    assert on_sheet >= 14  # the colour bar's "0": readable once the sheet is shrunk to 1200 px
    assert in_video <= 11 and on_sheet / in_video > 1.4
    # a sheet of one frame is narrower than a screen: the video's size
    assert ViewSettings(frames=1).for_contact_sheet(N).text_size == 1.0


def test_cli_view_gives_the_contact_sheets_own_size(
    store: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "sheet.png"
    with pytest.raises(SystemExit) as done:
        main(["view", str(store), "--png", str(out), "-q"])
    assert done.value.code == 0
    with Image.open(out) as image:
        width, height = image.size
    printed = capsys.readouterr().out
    assert f"{width}×{height}" in printed and width == 2176


def test_a_negative_episode_is_counted_from_the_end_and_named_by_its_own_index(
    store: Path, tmp_path: Path, monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str]
) -> None:
    monkeypatch.chdir(tmp_path)
    with pytest.raises(SystemExit) as done:
        main(["view", str(store), "-e", "-1", "-q"])  # the store has 2 episodes: -1 is episode 1
    assert done.value.code == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["s_episode1.mp4"]
    assert "wrote s_episode1.mp4: second," in capsys.readouterr().out
    assert default_output(store, 0) == Path("s_episode0.mp4")
    assert default_output(tmp_path / "ep_003") == Path("ep_003.mp4")  # a raw episode folder
    with pytest.raises(SystemExit) as done:
        main(["view", str(store), "-e", "-3", "-q"])
    assert done.value.code == 2 and "out of range" in capsys.readouterr().err
