"""Tactile frames as pictures: viridis heat maps with one fixed colour scale, cells upsampled without
smoothing, the two pads side by side and labelled (left | right), and the colour bar that keys them.

Pure numpy / OpenCV: a ``(12, 64)`` frame in, an RGB ``uint8`` picture out. The colour map is
OpenCV's viridis (the same 256 colours as matplotlib's), read once into a table.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np

from feltcli.base.defaults import TACTILE_SHAPE
from feltcli.view.lettering import Lettering

PAD_COLUMNS = TACTILE_SHAPE[1] // 2
"""Cells across one pad: the tactile image is two 12×32 FlexiTac pads side by side, left | right."""
PAD_NAMES = ("left", "right")


@lru_cache(maxsize=1)
def viridis_table() -> np.ndarray:
    """The 256 viridis colours as RGB ``uint8`` (index 0 = the scale's low end)."""
    ramp = np.arange(256, dtype=np.uint8).reshape(1, 256)
    bgr = cv2.applyColorMap(ramp, cv2.COLORMAP_VIRIDIS)[0]
    return np.ascontiguousarray(bgr[:, ::-1])


@dataclass(frozen=True)
class ColourScale:
    """Values ``low..high`` map onto viridis; values outside are clipped. One per episode, so that a
    frame's colours can be compared with every other frame's (and a generated key with the real one)."""

    low: float = 0.0
    high: float = 1.0

    @classmethod
    def for_peak(cls, peak: float) -> ColourScale:
        """0 up to the episode's peak value (1.0 when nothing is pressed, so noise stays dark)."""
        return cls(0.0, float(peak) if np.isfinite(peak) and peak > 0 else 1.0)

    def indices(self, values: np.ndarray) -> np.ndarray:
        span = self.high - self.low if self.high > self.low else 1.0
        scaled = (np.asarray(values, dtype=np.float32) - self.low) * np.float32(255.0 / span)
        # fmax / fmin pass over NaN: NaN → 0, ±inf → 255 / 0, as nan_to_num then clip did, in fewer passes
        return np.fmin(np.fmax(scaled, 0), 255).astype(np.uint8)

    def colours(self, values: np.ndarray) -> np.ndarray:
        """RGB ``uint8`` of ``values`` (any shape; a colour axis is added)."""
        return viridis_table()[self.indices(values)]


def upsample(image: np.ndarray, cell_px: int) -> np.ndarray:
    """Each cell as a ``cell_px`` square of its own colour (nearest neighbour: no smoothing)."""
    return np.repeat(np.repeat(image, cell_px, axis=0), cell_px, axis=1)


@dataclass(frozen=True)
class PadLayout:
    """Where the two pads go in a heat-map strip: cell size, gap between them, label row height."""

    cell_px: int = 8
    gap_px: int = 16
    label_px: int = 16

    @property
    def pad_width(self) -> int:
        return PAD_COLUMNS * self.cell_px

    @property
    def width(self) -> int:
        return 2 * self.pad_width + self.gap_px

    @property
    def height(self) -> int:
        return self.label_px + TACTILE_SHAPE[0] * self.cell_px

    def pad_box(self, pad: int) -> tuple[int, int, int, int]:
        """``(top, left, bottom, right)`` of pad 0 (left) or 1 (right) inside the strip."""
        left = pad * (self.pad_width + self.gap_px)
        return self.label_px, left, self.height, left + self.pad_width


def label_pads(
    strip: np.ndarray, layout: PadLayout, *, title: str = "", lettering: Lettering = Lettering()
) -> None:
    """Write ``title`` and the pad names in a strip's label row (in place)."""
    baseline = layout.label_px - lettering.px(4)
    for pad, name in enumerate(PAD_NAMES):
        _, left, _, _ = layout.pad_box(pad)
        lettering.put(strip, f"{title}  {name}" if title and pad == 0 else name, left + 2, baseline)


def paint_pads(strip: np.ndarray, frame: np.ndarray, scale: ColourScale, layout: PadLayout) -> None:
    """Paint one ``(12, 64)`` frame's cells into a strip (``layout.height × layout.width``, in place)."""
    colours = scale.colours(frame)
    for pad in range(2):
        top, left, bottom, right = layout.pad_box(pad)
        cells = colours[:, pad * PAD_COLUMNS : (pad + 1) * PAD_COLUMNS]
        # exact nearest neighbour (each cell a cell_px square), faster than np.repeat
        strip[top:bottom, left:right] = cv2.resize(
            cells, (right - left, bottom - top), interpolation=cv2.INTER_NEAREST_EXACT
        )


def pad_heatmaps(
    frame: np.ndarray, scale: ColourScale, layout: PadLayout = PadLayout(), *, title: str = ""
) -> np.ndarray:
    """One ``(12, 64)`` tactile frame as an RGB strip: ``title`` and the pad names above, the left
    pad's heat map, a gap, the right pad's (``layout.height × layout.width``)."""
    strip = np.zeros((layout.height, layout.width, 3), dtype=np.uint8)
    label_pads(strip, layout, title=title)
    paint_pads(strip, frame, scale, layout)
    return strip


COLOUR_BAR_TICKS = 5
"""Numbers under the colour bar: its low end, its high end and the quarters between (fewer on a
bar too narrow for five: the halves, or the ends only)."""


def colour_bar(width: int, scale: ColourScale, lettering: Lettering = Lettering()) -> np.ndarray:
    """The heat maps' key: viridis from ``scale.low`` (left) to ``scale.high`` (right), ``width``
    pixels wide, with the values at :data:`COLOUR_BAR_TICKS` even steps written under it."""
    bar_px, tick_px = lettering.px(8), lettering.px(3)
    image = np.zeros((bar_px + lettering.px(18), width, 3), dtype=np.uint8)
    levels = np.rint(np.linspace(0, 255, width)).astype(np.uint8)
    image[:bar_px] = viridis_table()[levels]
    baseline = bar_px + lettering.px(15)
    for ticks in (COLOUR_BAR_TICKS, 3, 2):
        labels = [f"{scale.low + k * (scale.high - scale.low) / (ticks - 1):.3g}" for k in range(ticks)]
        if sum(lettering.width(t) + lettering.px(8) for t in labels) <= width:
            break
    for k, text in enumerate(labels):
        x = round(k * (width - 1) / (ticks - 1))
        image[bar_px : bar_px + tick_px, x] = (235, 235, 235)
        text_width = lettering.width(text)
        lettering.put(image, text, min(max(x - text_width // 2, 0), width - text_width), baseline)
    return image


__all__ = [
    "COLOUR_BAR_TICKS",
    "PAD_NAMES",
    "ColourScale",
    "PadLayout",
    "colour_bar",
    "label_pads",
    "paint_pads",
    "pad_heatmaps",
    "upsample",
    "viridis_table",
]
