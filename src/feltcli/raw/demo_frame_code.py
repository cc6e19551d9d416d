"""The frame index code the example dataset draws into its videos (``DemoConfig.frame_code``) and its
reader: a clock test identifies every stored frame by its content, so a clock one frame off fails.

The code is a row of black and white cells centred along the bottom of the frame's centre square
(the part `felt sync` crops and resizes to 224 x 224): below the filmed QR clock, and where the
table's ArUco tags never reach (`felt sync` paints over each tag it finds, and the tags ride on the
moving table at the top of the view). It covers the fingers' bottom rows, so a frame that carries it
is not one to read the gripper opening from. :data:`FRAME_CODE_BITS` bits of the frame's index, most
significant first, then an even-parity cell. A cell is a twentieth of the square's side (12 px at
240, 11 px in a stored 224² frame), so the code survives the encoder and the resize; a cell that
reads neither black nor white, or a parity that fails, is an error, never an index.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator

import numpy as np

FRAME_CODE_BITS = 12
"""Index bits: 4096 frames, 68 s at 60 fps."""

_CELLS = FRAME_CODE_BITS + 1  # the index bits and the parity cell
_CELL = 1 / 20  # a cell's side, as a fraction of the centre square's side


class FrameCodeError(ValueError):
    """A frame whose code cannot be read (no code drawn, or a damaged one)."""


def _cell_box(side: int, k: int) -> tuple[slice, slice]:
    """Rows and columns of cell ``k`` in a centre square of ``side`` pixels."""
    size = side * _CELL
    top, left = side - 1.2 * size, side / 2 + (k - _CELLS / 2) * size
    return slice(round(top), round(top + size)), slice(round(left), round(left + size))


def _bits(index: int) -> list[int]:
    if not 0 <= index < 2**FRAME_CODE_BITS:
        raise ValueError(f"frame index {index} does not fit {FRAME_CODE_BITS} bits")
    bits = [(index >> (FRAME_CODE_BITS - 1 - k)) & 1 for k in range(FRAME_CODE_BITS)]
    return [*bits, sum(bits) % 2]


def draw_frame_code(frame: np.ndarray, index: int) -> np.ndarray:
    """A copy of ``frame`` (H, W, 3) with ``index`` drawn into its centre square's bottom row."""
    height, width = frame.shape[:2]
    side = min(height, width)
    y0, x0 = (height - side) // 2, (width - side) // 2
    out = frame.copy()
    for k, bit in enumerate(_bits(index)):
        rows, cols = _cell_box(side, k)
        out[y0 + rows.start : y0 + rows.stop, x0 + cols.start : x0 + cols.stop] = 255 * bit
    return out


def with_frame_codes(frames: Iterable[np.ndarray]) -> Iterator[np.ndarray]:
    """The frames, each with its index drawn in (:func:`draw_frame_code`)."""
    for index, frame in enumerate(frames):
        yield draw_frame_code(frame, index)


def read_frame_code(square: np.ndarray) -> int:
    """The index drawn into ``square``: a centre-square frame (H = W) at any size, e.g. a stored one."""
    side = square.shape[0]
    if square.shape[1] != side:
        raise FrameCodeError(f"the frame code is read from a square frame, got {square.shape[:2]}")
    grey = square.astype(np.float64).mean(axis=-1) if square.ndim == 3 else square.astype(np.float64)
    bits = []
    for k in range(_CELLS):
        rows, cols = _cell_box(side, k)
        dr, dc = (rows.stop - rows.start) // 4, (cols.stop - cols.start) // 4  # the cell's middle half
        level = grey[rows.start + dr : rows.stop - dr, cols.start + dc : cols.stop - dc].mean()
        if 64 < level < 192:
            raise FrameCodeError(f"frame code cell {k} reads {level:.0f}: neither black nor white")
        bits.append(int(level >= 128))
    if sum(bits) % 2:
        raise FrameCodeError(f"frame code {bits} fails its parity")
    return int("".join(map(str, bits[:FRAME_CODE_BITS])), 2)
