"""Text on felt view's pictures, at one size per picture.

Size 1 is the video's: capitals about 9 px high, read with the video shown pixel for pixel. A
contact sheet is several frames wide and shown shrunk to a laptop screen, so its text (and every
row that holds text) is drawn larger by the same factor (:func:`sheet_text_size`).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

TEXT_COLOUR = (235, 235, 235)
FONT = cv2.FONT_HERSHEY_SIMPLEX
FONT_SCALE = 0.4
"""OpenCV's font scale at size 1: capitals about 9 px high."""
SCREEN_WIDTH_PX = 1200
"""About the width of a picture viewer's window on a laptop screen; a wider picture is shrunk to it."""


@dataclass(frozen=True)
class Lettering:
    """The text size of one picture (1: the video's) and the lengths that scale with it."""

    size: float = 1.0

    def px(self, length: int) -> int:
        """``length`` pixels at size 1, at this size."""
        return max(1, round(length * self.size))

    def width(self, text: str, *, scale: float = 1.0) -> int:
        """How wide ``text`` is drawn, in pixels."""
        (width, _), _ = cv2.getTextSize(text, FONT, FONT_SCALE * self.size * scale, 1)
        return width

    def put(
        self,
        image: np.ndarray,
        text: str,
        x: int,
        y: int,
        *,
        colour: tuple[int, int, int] = TEXT_COLOUR,
        scale: float = 1.0,
    ) -> int:
        """``text`` with its baseline at ``y`` (in place); returns the x where it ends."""
        cv2.putText(image, text, (x, y), FONT, FONT_SCALE * self.size * scale, colour, 1, cv2.LINE_AA)
        return x + self.width(text, scale=scale)


def sheet_text_size(sheet_width: int) -> float:
    """The text size of a picture ``sheet_width`` pixels wide: 1, or larger for a picture wider than
    :data:`SCREEN_WIDTH_PX` so that its text is as large as the video's once the picture is shrunk
    to the screen (a 4-frame-wide sheet, 2176 px: digits 14 px high, 8 in the video)."""
    return max(1.0, sheet_width / SCREEN_WIDTH_PX)


__all__ = ["SCREEN_WIDTH_PX", "TEXT_COLOUR", "Lettering", "sheet_text_size"]
