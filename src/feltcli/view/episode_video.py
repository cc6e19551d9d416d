"""`felt view`: one episode as a video a person reads at a glance, or as a contact sheet.

Each frame, top to bottom: a header (episode, frame, time), the RGB frame, each tactile key as a
heat-map strip (left | right pad, viridis, one colour scale for the whole episode and every key, so
a generated key compares with the real one by colour), the colour bar of that scale with its
numbers, and a strip chart of the whole episode — the gripper width and each pad's total pressure,
keyed by colour — with a cursor at the current frame
(Touch-in-the-Wild's matcher shows the camera above both pads for the same reason: to see whether
touch lines up with the fingers closing).

Two passes over the episode: the tactile keys and the gripper width first (the colour scale and the
chart need the whole episode), then the frames, block by block (memory: one block). The picture of
a frame is a pure function of its rows (:meth:`EpisodeView.frame`), so a raw episode synced in memory
and the store a `felt sync` with the same flags writes give the same pictures. The video draws the
same pictures in place (:class:`LiveCanvas`): only the regions that change from frame to frame are
redrawn and converted for the encoder.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Sequence
from contextlib import ExitStack
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from feltcli.base.defaults import DEFAULT_RGB_KEY, DEFAULT_TACTILE_KEY, GRIPPER_KEY, TACTILE_SHAPE
from feltcli.base.errors import ConfigError
from feltcli.base.write_lock import WriteLock
from feltcli.sync.episode import SyncSettings
from feltcli.sync.report import unapplied_rgb_latency_notes
from feltcli.view.heatmap import PAD_COLUMNS, ColourScale, PadLayout, colour_bar, label_pads, paint_pads
from feltcli.view.lettering import Lettering, sheet_text_size
from feltcli.view.sources import (
    EpisodeSource,
    RawEpisodeSource,
    StoreEpisode,
    frame_rate,
    is_raw_episode,
    open_source,
)
from feltcli.view.writers import H264_THREADS, Box, Mp4Writer, check_output, write_png

MARGIN_PX = 8
HEADER_PX = 20  # at text size 1, as every length below that holds text
LEFT_COLOUR = (255, 150, 50)  # left pad's curve in the strip chart (orange)
RIGHT_COLOUR = (80, 200, 255)  # right pad's (light blue)
GRIPPER_COLOUR = (235, 235, 235)
CURSOR_COLOUR = (255, 60, 60)
CURSOR_PX = 2  # wide enough to survive the video's halved colour resolution
LEGEND_LINE_PX = 14  # the line before each curve's name in the chart's title


@dataclass(frozen=True)
class ViewSettings:
    """What `felt view` draws and how; the defaults fit an 80-column person's laptop screen."""

    fps: float | None = None  # None: the episode's own frame rate (from its frame times)
    rgb_key: str = DEFAULT_RGB_KEY
    tactile_key: str = DEFAULT_TACTILE_KEY
    extra_keys: tuple[str, ...] = ()  # more tactile-shaped keys, e.g. a generated camera0_tactile_pred
    gripper_key: str = GRIPPER_KEY  # the width the strip chart draws (the camera's gripper)
    cell_px: int = 8  # one tactile cell is a cell_px square
    rgb_px: int = 288  # the RGB frame's largest height on the canvas (a smaller frame: its own size)
    chart_px: int = 120
    frames: int = 8  # frames on a contact sheet
    sheet_columns: int = 4
    block_rows: int = 64
    x264_threads: int = H264_THREADS  # the MP4 encoder's threads (0: x264's choice)
    text_size: float = 1.0  # text and its rows, × (a contact sheet: larger, see sheet_text_size)

    @property
    def tactile_keys(self) -> tuple[str, ...]:
        return (self.tactile_key, *(k for k in self.extra_keys if k != self.tactile_key))

    def validate(self) -> ViewSettings:
        if self.fps is not None and not self.fps > 0:
            raise ConfigError(f"--fps must be > 0, got {self.fps}")
        if not 2 <= self.cell_px <= 32:
            raise ConfigError(f"the cell size must be 2..32 px, got {self.cell_px}")
        if self.frames < 1:
            raise ConfigError(f"--frames must be >= 1, got {self.frames}")
        if not self.text_size >= 0.5:
            raise ConfigError(f"the text size must be >= 0.5, got {self.text_size}")
        return self

    def for_contact_sheet(self, n_frames: int) -> ViewSettings:
        """These settings with the text size of a sheet of ``n_frames``' evenly spaced frames."""
        columns = min(self.sheet_columns, len(sheet_indices(n_frames, self.frames)))
        tile_width = PadLayout(cell_px=self.cell_px).width + 2 * MARGIN_PX
        return replace(self, text_size=sheet_text_size(columns * tile_width))


@dataclass
class EpisodeSummary:
    """The whole episode in numbers: per tactile key each pad's total pressure per frame, the peak
    value over every key (the colour scale), the gripper width in mm (None without one)."""

    totals: dict[str, np.ndarray]  # key -> (N, 2) float64: left, right pad sums
    peak: float
    gripper_mm: np.ndarray | None

    @classmethod
    def scan(
        cls, source: EpisodeSource, keys: Sequence[str], block_rows: int, gripper_key: str = GRIPPER_KEY
    ) -> EpisodeSummary:
        gripper = source.has(gripper_key)
        read = [*keys, gripper_key] if gripper else list(keys)
        totals: dict[str, list[np.ndarray]] = {k: [] for k in keys}
        widths: list[np.ndarray] = []
        peak = 0.0
        for block in source.blocks(read, max(block_rows, 1024)):
            for key in keys:
                rows = _tactile_rows(block[key], key)
                pads = rows.reshape(len(rows), TACTILE_SHAPE[0], 2, PAD_COLUMNS)
                totals[key].append(pads.sum(axis=(1, 3), dtype=np.float64))
                if rows.size:
                    peak = max(peak, float(np.nanmax(rows)))
            if gripper:
                widths.append(np.asarray(block[gripper_key], dtype=np.float64).reshape(-1))
        return cls(
            {k: np.concatenate(v) if v else np.zeros((0, 2)) for k, v in totals.items()},
            peak,
            np.concatenate(widths) * 1000.0 if gripper and widths else None,
        )


def _tactile_rows(rows: np.ndarray, key: str) -> np.ndarray:
    if rows.shape[1:] != TACTILE_SHAPE:
        raise ConfigError(
            f"{key} holds {' × '.join(map(str, rows.shape[1:]))} rows, not tactile frames "
            f"({TACTILE_SHAPE[0]} × {TACTILE_SHAPE[1]})",
            hint="--key takes tactile-shaped keys such as camera0_tactile_pred",
        )
    return rows


Curve = tuple[np.ndarray | None, tuple[int, int, int], str]  # values, colour, legend name ("": none)


class StripChart:
    """Gripper width above, both pads' total pressure below, over the whole episode, each panel's
    title keying its curves' colours; the curves are drawn once and each frame gets a copy with its
    cursor."""

    def __init__(
        self, summary: EpisodeSummary, key: str, width: int, height: int, lettering: Lettering = Lettering()
    ):
        self.width, self.height, self.lettering = width, height, lettering
        self.n = len(summary.totals[key])
        self.x0, self.x1 = MARGIN_PX, width - MARGIN_PX - CURSOR_PX
        self.background = np.zeros((height, width, 3), dtype=np.uint8)
        half = height // 2
        self._panel(0, half, [(summary.gripper_mm, GRIPPER_COLOUR, "")], "gripper width (mm)")
        totals = summary.totals[key]
        curves = [(totals[:, 0], LEFT_COLOUR, "left"), (totals[:, 1], RIGHT_COLOUR, "right")]
        self._panel(half, height, curves, f"total pressure {key}:")

    def x(self, index: int | np.ndarray) -> np.ndarray:
        """The pixel column of frame ``index``."""
        span = max(self.n - 1, 1)
        return np.rint(self.x0 + np.asarray(index) * (self.x1 - 1 - self.x0) / span).astype(np.int32)

    def _panel(self, top: int, bottom: int, curves: list[Curve], title: str) -> None:
        text = self.lettering
        plot_top, plot_bottom, baseline = top + text.px(16), bottom - 4, top + text.px(12)
        cv2.rectangle(self.background, (self.x0, plot_top), (self.x1 - 1, plot_bottom), (60, 60, 60), 1)
        present = [v for v, _, _ in curves if v is not None and len(v)]
        if not present:
            text.put(self.background, f"{title.removesuffix(':')}: not in this data", self.x0, baseline)
            return
        low = min(float(np.nanmin(v)) for v in present)
        high = max(float(np.nanmax(v)) for v in present)
        x = text.put(self.background, title, self.x0, baseline)
        x = self._legend(x, baseline, [(name, colour) for _, colour, name in curves if name])
        text.put(self.background, f"  [{low:.3g} .. {high:.3g}]", x, baseline)
        span = high - low if high > low else 1.0
        xs = self.x(np.arange(self.n))
        for values, colour, _ in curves:
            if values is None or not len(values):
                continue
            level = (np.nan_to_num(values, nan=low) - low) / span
            ys = plot_bottom - 1 - level * (plot_bottom - plot_top - 2)
            points = np.stack([xs, np.rint(ys).astype(np.int32)], axis=1).reshape(-1, 1, 2)
            cv2.polylines(self.background, [points], False, colour, 1, cv2.LINE_AA)

    def _legend(self, x: int, baseline: int, entries: list[tuple[str, tuple[int, int, int]]]) -> int:
        """Each curve's name in its colour after a short line of it, from ``x``; returns where it ends."""
        text = self.lettering
        for name, colour in entries:
            left, right, line_y = x + text.px(8), x + text.px(8 + LEGEND_LINE_PX), baseline - text.px(4)
            self.background[line_y - 1 : line_y + 1, left:right] = colour
            x = text.put(self.background, name, right + text.px(3), baseline, colour=colour)
        return x

    def with_cursors(self, indices: Sequence[int], *, numbered: bool = False) -> np.ndarray:
        chart = self.background.copy()
        text = self.lettering
        for k, index in enumerate(indices):
            x = int(self.x(index))
            chart[:, x : x + CURSOR_PX] = CURSOR_COLOUR
            if numbered:
                label = str(k + 1)
                left = min(x + 2, self.width - text.width(label) - 2)
                text.put(chart, label, left, self.height - text.px(6))
        return chart


class EpisodeCanvas:
    """The picture of one frame; everything that does not change from frame to frame is drawn once."""

    def __init__(
        self,
        name: str,
        n_frames: int,
        rgb_shape: tuple[int, ...] | None,
        settings: ViewSettings,
        scale: ColourScale,
    ):
        self.name, self.n_frames, self.settings, self.scale = name, n_frames, settings, scale
        self.lettering = text = Lettering(settings.text_size)
        self.layout = PadLayout(cell_px=settings.cell_px, label_px=text.px(PadLayout.label_px))
        self.width = self.layout.width + 2 * MARGIN_PX
        self.rgb_size = None if rgb_shape is None else self._fit(rgb_shape)
        self.rgb_top = text.px(HEADER_PX)
        self.tactile_top = self.rgb_top + (self.rgb_size[1] + MARGIN_PX if self.rgb_size else 0)
        self.colour_bar_top = self.heatmap_top(len(settings.tactile_keys))
        bar = colour_bar(self.layout.width, scale, text)
        self.body_height = self.colour_bar_top + len(bar) + 4
        self.body_height += self.body_height % 2
        self.base = np.zeros((self.body_height, self.width, 3), dtype=np.uint8)
        for k, key in enumerate(settings.tactile_keys):  # what never changes is drawn once
            label_pads(self._strip(self.base, k), self.layout, title=key, lettering=text)
        top = self.colour_bar_top
        self.base[top : top + len(bar), MARGIN_PX : MARGIN_PX + bar.shape[1]] = bar

    def _fit(self, rgb_shape: tuple[int, ...]) -> tuple[int, int]:
        """``(width, height)`` of the RGB frame on the canvas: the stored pixels one for one, never
        enlarged, never out of proportion. felt sync's 224 × 224 frames are shown as they are (nothing
        smoothed in, and ≈ 40 % fewer pixels to encode than at 288); a taller frame (a LeRobot
        dataset's 480 × 640) is fitted to ``rgb_px``, a wider one to the canvas's width."""
        height, width = rgb_shape[:2]
        scale = min(1.0, self.settings.rgb_px / height, (self.width - 2 * MARGIN_PX) / width)
        return max(1, round(width * scale)), max(1, round(height * scale))

    def heatmap_top(self, key_index: int) -> int:
        return self.tactile_top + key_index * (self.layout.height + 4)

    @property
    def rgb_box(self) -> Box | None:
        if self.rgb_size is None:
            return None
        w, h = self.rgb_size
        left = (self.width - w) // 2
        return self.rgb_top, left, self.rgb_top + h, left + w

    @property
    def header_box(self) -> Box:
        return 0, 0, self.rgb_top, self.width

    def pads_box(self, key_index: int) -> Box:
        """Both pads' heat maps of tactile key ``key_index`` and the gap between them (the label row
        above is drawn once)."""
        y, x = self.heatmap_top(key_index), MARGIN_PX
        top, left, bottom, _ = self.layout.pad_box(0)
        _, _, _, right = self.layout.pad_box(1)
        return y + top, x + left, y + bottom, x + right

    def _strip(self, image: np.ndarray, key_index: int) -> np.ndarray:
        top = self.heatmap_top(key_index)
        return image[top : top + self.layout.height, MARGIN_PX : MARGIN_PX + self.layout.width]

    def body(self, index: int, time_s: float, rows: dict[str, np.ndarray]) -> np.ndarray:
        """Header, RGB frame and heat maps of frame ``index`` (no chart)."""
        image = self.base.copy()
        self.draw(image, index, time_s, rows)
        return image

    def draw(self, image: np.ndarray, index: int, time_s: float, rows: dict[str, np.ndarray]) -> None:
        """Draw frame ``index`` into the top of ``image``, a copy of :attr:`base` (and more below)."""
        self.draw_header(image, index, time_s)
        self.draw_rgb(image, rows.get(self.settings.rgb_key))
        for k, key in enumerate(self.settings.tactile_keys):
            self.draw_pads(image, k, rows[key])

    def draw_header(self, image: np.ndarray, index: int, time_s: float) -> None:
        """The header text, over what :attr:`base` has in :attr:`header_box` (and never outside it)."""
        text = f"{self.name}   frame {index + 1}/{self.n_frames}   t {time_s:.3f} s"
        self.lettering.put(image[: self.rgb_top], text, MARGIN_PX, self.lettering.px(14))

    def draw_rgb(self, image: np.ndarray, rgb: np.ndarray | None) -> None:
        """The RGB frame, all of :attr:`rgb_box`."""
        if self.rgb_box is not None and rgb is not None:
            top, left, bottom, right = self.rgb_box
            tile = image[top:bottom, left:right]  # resized straight into the picture
            cv2.resize(rgb, (right - left, bottom - top), dst=tile, interpolation=cv2.INTER_LINEAR)

    def draw_pads(self, image: np.ndarray, key_index: int, frame: np.ndarray) -> None:
        """Tactile key ``key_index``'s heat maps, in :meth:`pads_box` (the gap left as it is)."""
        paint_pads(self._strip(image, key_index), frame, self.scale, self.layout)


@dataclass
class ViewReport:
    """What `felt view` wrote."""

    output: str
    data: str
    episode: str
    frames: int  # frames in the episode
    frames_drawn: int
    fps: float
    width: int
    height: int
    colour_scale: list[float]
    keys: list[str]
    seconds: float = 0.0
    contact_sheet_frames: list[int] = field(default_factory=list)
    notes: list[str] = field(default_factory=list)  # e.g. a latency flag that did not apply

    @property
    def frames_per_second(self) -> float:
        return self.frames_drawn / self.seconds if self.seconds > 0 else 0.0

    def to_dict(self) -> dict[str, Any]:
        return {**asdict(self), "frames_per_second": self.frames_per_second}


ViewProgress = Callable[[int, int], None]  # (frames drawn, frames to draw)


class EpisodeView:
    """An opened episode with its summary, canvas and chart: ready to draw any frame.

    ``summary`` and ``scale``: already scanned, and the colour scale several cameras share
    (:class:`CamerasView`); ``label`` follows the episode's name in the header (``camera 1``).
    """

    def __init__(
        self,
        source: EpisodeSource,
        settings: ViewSettings,
        *,
        summary: EpisodeSummary | None = None,
        scale: ColourScale | None = None,
        label: str = "",
    ):
        self.source, self.settings = source, settings
        for key in settings.tactile_keys:
            if not source.has(key):
                raise ConfigError(
                    f"{source.name} has no key {key!r}", hint="--key names a tactile key of DATA"
                )
        if source.n_frames == 0:
            raise ConfigError(f"episode {source.name} has no frames")
        self.times = source.frame_times
        self.fps = settings.fps or frame_rate(self.times)
        if summary is None:
            summary = EpisodeSummary.scan(
                source, settings.tactile_keys, settings.block_rows, settings.gripper_key
            )
        self.summary = summary
        self.scale = scale or ColourScale.for_peak(self.summary.peak)
        self.rgb_key = settings.rgb_key if source.has(settings.rgb_key) else None
        first = next(source.blocks([self.rgb_key], 1)) if self.rgb_key else None
        rgb_shape = None if first is None else tuple(first[self.rgb_key].shape[1:])
        name = f"{source.name}  {label}" if label else source.name
        self.canvas = EpisodeCanvas(name, source.n_frames, rgb_shape, settings, self.scale)
        self.chart = self.strip_chart(self.canvas.width)
        self.base = np.concatenate([self.canvas.base, self.chart.background], axis=0)

    def strip_chart(self, width: int) -> StripChart:
        """The episode's strip chart, ``width`` pixels wide, lettered as the canvas."""
        text = self.canvas.lettering
        height = text.px(self.settings.chart_px)
        return StripChart(self.summary, self.settings.tactile_key, width, height, text)

    @property
    def read_keys(self) -> list[str]:
        return [*([self.rgb_key] if self.rgb_key else []), *self.settings.tactile_keys]

    def frame(self, index: int, rows: dict[str, np.ndarray]) -> np.ndarray:
        """The whole picture of frame ``index`` (``rows``: that frame's row of each read key)."""
        image = self.base.copy()
        self.canvas.draw(image, index, self.time_s(index), rows)
        x = int(self.chart.x(index))
        image[self.canvas.body_height :, x : x + CURSOR_PX] = CURSOR_COLOUR
        return image

    def time_s(self, index: int) -> float:
        """Seconds from the episode's first frame to frame ``index``."""
        return float(self.times[index] - self.times[0])

    def report(self, output: Path, data: str, frames_drawn: int) -> ViewReport:
        return ViewReport(
            output=str(output),
            data=data,
            episode=self.source.name,
            frames=self.source.n_frames,
            frames_drawn=frames_drawn,
            fps=round(self.fps, 6),
            width=self.canvas.width,
            height=self.canvas.body_height + self.chart.height,
            colour_scale=[self.scale.low, self.scale.high],
            keys=self.read_keys,
        )


class LiveCanvas:
    """The video's picture, kept from one frame to the next: each frame repaints only what changes
    and names those regions, so the encoder converts only them — the header row, the RGB frame, a
    key's heat maps when its row differs from the previous frame's (a 23 Hz tactile stream matched to
    60 fps frames repeats each sample 2–3 times), the chart's cursor when it moves. Pixel for pixel
    the picture :meth:`EpisodeView.frame` draws (tests compare every frame)."""

    def __init__(self, view: EpisodeView):
        self.view, self.canvas = view, view.canvas
        self.image = view.base.copy()
        self.chart_top = view.canvas.body_height
        self.cursor_xs = [int(x) for x in view.chart.x(np.arange(view.source.n_frames))]
        self._cursor: int | None = None  # where the cursor is drawn now
        self._shown: dict[str, np.ndarray] = {}  # each tactile key's row on the picture now

    def draw(self, index: int, rows: dict[str, np.ndarray]) -> list[Box]:
        """Make :attr:`image` the picture of frame ``index``; returns the regions that changed."""
        image, canvas = self.image, self.canvas
        top, left, bottom, right = canvas.header_box
        image[top:bottom, left:right] = self.view.base[top:bottom, left:right]
        canvas.draw_header(image, index, self.view.time_s(index))
        changed = [canvas.header_box]
        if canvas.rgb_box is not None:
            canvas.draw_rgb(image, rows[self.view.settings.rgb_key])
            changed.append(canvas.rgb_box)
        for k, key in enumerate(self.view.settings.tactile_keys):
            shown = self._shown.get(key)
            if shown is None or not np.array_equal(shown, rows[key]):  # NaN: never equal, repainted
                canvas.draw_pads(image, k, rows[key])
                changed.append(canvas.pads_box(k))
                self._shown[key] = rows[key].copy()
        changed.extend(self._move_cursor(self.cursor_xs[index]))
        return changed

    def _move_cursor(self, x: int) -> list[Box]:
        """The cursor from where it is to column ``x``; one region over both (frames come in order:
        the cursor steps right by the chart's width over the episode's frames, a pixel or two)."""
        if x == self._cursor:
            return []
        image, old = self.image, x if self._cursor is None else self._cursor
        chart = np.s_[self.chart_top :, old : old + CURSOR_PX]
        image[chart] = self.view.base[chart]
        image[self.chart_top :, x : x + CURSOR_PX] = CURSOR_COLOUR
        self._cursor = x
        return [(self.chart_top, min(old, x), image.shape[0], max(old, x) + CURSOR_PX)]


def _rows_of(block: dict[str, np.ndarray], k: int) -> dict[str, np.ndarray]:
    return {key: rows[k] for key, rows in block.items()}


def write_video(view: EpisodeView, out: Path, progress: ViewProgress | None = None) -> int:
    """Every frame of the episode into ``out`` (MP4); returns the frames written.

    The source reads (decodes) ahead of the drawing and encoding (see :mod:`feltcli.view.sources`).
    """
    n = view.source.n_frames
    blocks = view.source.blocks(view.read_keys, view.settings.block_rows)
    index = 0
    live = LiveCanvas(view)
    height, width = live.image.shape[:2]
    threads = view.settings.x264_threads
    with Mp4Writer(out, fps=view.fps, width=width, height=height, threads=threads) as writer:
        for block in blocks:
            for k in range(len(next(iter(block.values())))):
                changed = live.draw(index, _rows_of(block, k))
                writer.write(live.image, changed)
                index += 1
            if progress:
                progress(index, n)
    return index


def sheet_indices(n_frames: int, count: int) -> list[int]:
    """``count`` frames spread evenly from the first to the last (fewer when the episode is shorter)."""
    return sorted({int(i) for i in np.rint(np.linspace(0, n_frames - 1, min(count, n_frames)))})


def draw_contact_sheet(
    view: EpisodeView, progress: ViewProgress | None = None
) -> tuple[np.ndarray, list[int]]:
    """``settings.frames`` evenly spaced frames in a grid, one strip chart under all of them with a
    numbered cursor per frame: the picture and the frame indices shown. Its text is as large as the
    view's settings say (:meth:`ViewSettings.for_contact_sheet`: readable once shrunk to a screen)."""
    chosen = sheet_indices(view.source.n_frames, view.settings.frames)
    wanted = set(chosen)
    tiles: dict[int, np.ndarray] = {}
    text = view.canvas.lettering
    index = 0
    for block in view.source.blocks(view.read_keys, view.settings.block_rows):
        for k in range(len(next(iter(block.values())))):
            if index in wanted:
                tiles[index] = view.canvas.body(index, view.time_s(index), _rows_of(block, k))
                label = str(chosen.index(index) + 1)
                x = view.canvas.width - MARGIN_PX - text.width(label, scale=1.25)
                text.put(tiles[index], label, x, text.px(15), scale=1.25)
                if progress:
                    progress(len(tiles), len(chosen))
            index += 1
        if len(tiles) == len(chosen):
            break
    columns = min(view.settings.sheet_columns, len(chosen))
    blank = np.zeros_like(tiles[chosen[0]])
    padded = chosen + [-1] * (-len(chosen) % columns)  # the last row filled with blank tiles
    rows = [
        np.concatenate([tiles.get(i, blank) for i in padded[r : r + columns]], axis=1)
        for r in range(0, len(padded), columns)
    ]
    chart = view.strip_chart(rows[0].shape[1])
    return np.concatenate([*rows, chart.with_cursors(chosen, numbered=True)], axis=0), chosen


def write_contact_sheet(view: EpisodeView, out: Path, progress: ViewProgress | None = None) -> list[int]:
    """:func:`draw_contact_sheet` into the PNG ``out``; returns the frame indices shown."""
    picture, chosen = draw_contact_sheet(view, progress)
    write_png(out, picture)
    return chosen


def default_output(data: str | os.PathLike[str], episode: int | None = None) -> Path:
    """`felt view`'s MP4 when none is given, in the working folder: DATA's name, and for a store or
    dataset the index of the episode shown (``episode``: resolved, so `-e -1` of 40 episodes is
    ``…_episode39.mp4``; None for a raw episode folder)."""
    stem = Path(data).name.removesuffix(".zip").removesuffix(".zarr")
    return Path(f"{stem}.mp4" if episode is None else f"{stem}_episode{episode}.mp4")


def view_episode(
    data: str | os.PathLike[str],
    out: str | os.PathLike[str] | None,
    *,
    episode: int = 0,
    settings: ViewSettings = ViewSettings(),
    sync_settings: SyncSettings | None = None,
    contact_sheet: bool = False,
    overwrite: bool = False,
    progress: ViewProgress | None = None,
) -> ViewReport:
    """Draw episode ``episode`` of ``data`` (a store, a LeRobot dataset or one raw episode folder,
    synced in memory with ``sync_settings``) into ``out``: an MP4, or with ``contact_sheet`` a PNG.

    ``episode`` counts from the end when negative (-1: the last). ``out`` None: the MP4
    :func:`default_output` names."""
    started = time.perf_counter()
    settings = settings.validate()
    if out is None and is_raw_episode(Path(data)):
        out = default_output(data)  # known before the episode is synced in memory
    with ExitStack() as held:  # one writer per output file: its lock, from its check to its write
        if out is not None:
            out = Path(out)
            held.enter_context(WriteLock(out, "felt view"))
            check_output(out, overwrite=overwrite)
        source = open_source(data, episode, settings=sync_settings)
        try:
            if out is None:  # a store's episode: named by its index, a negative one resolved
                out = default_output(data, source.index if isinstance(source, StoreEpisode) else None)
                held.enter_context(WriteLock(out, "felt view"))
                check_output(out, overwrite=overwrite)
            view = EpisodeView(
                source, settings.for_contact_sheet(source.n_frames) if contact_sheet else settings
            )
            if contact_sheet:
                picture, chosen = draw_contact_sheet(view, progress)
                write_png(out, picture)
                report = view.report(out, str(data), len(chosen))
                report.height, report.width = picture.shape[:2]  # the sheet's, not one frame's
                report.contact_sheet_frames = chosen
            else:
                report = view.report(out, str(data), write_video(view, out, progress))
        finally:
            source.close()
        if isinstance(source, RawEpisodeSource) and sync_settings is not None:
            report.notes = unapplied_rgb_latency_notes(sync_settings.to_dict(), [source.prepared.report])
        report.seconds = time.perf_counter() - started
        return report


__all__ = [
    "EpisodeCanvas",
    "EpisodeSummary",
    "EpisodeView",
    "LiveCanvas",
    "StripChart",
    "ViewReport",
    "ViewSettings",
    "default_output",
    "draw_contact_sheet",
    "sheet_indices",
    "view_episode",
    "write_contact_sheet",
    "write_video",
]
