"""The frame index code the example draws into its videos, read back from the stored 224² frame."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import av
import cv2
import numpy as np
import pytest

from feltcli.raw.demo import DemoConfig, generate_raw_dataset
from feltcli.raw.demo_frame_code import (
    FRAME_CODE_BITS,
    FrameCodeError,
    _cell_box,
    draw_frame_code,
    read_frame_code,
)


def _stored(frame: np.ndarray, side: int = 224) -> np.ndarray:
    """The centre square resized to ``side``, as `felt sync` stores a frame."""
    height, width = frame.shape[:2]
    square = min(height, width)
    y0, x0 = (height - square) // 2, (width - square) // 2
    return cv2.resize(frame[y0 : y0 + square, x0 : x0 + square], (side, side), interpolation=cv2.INTER_AREA)


@pytest.mark.parametrize("size", [(240, 320), (480, 640), (720, 1280), (300, 300)])
@pytest.mark.parametrize("index", [0, 1, 5, 1000, 2**FRAME_CODE_BITS - 1])
def test_an_index_drawn_into_any_frame_size_reads_back_from_the_stored_square(
    size: tuple[int, int], index: int
) -> None:
    frame = np.random.default_rng(index).integers(60, 200, (*size, 3), dtype=np.uint8)
    assert read_frame_code(_stored(draw_frame_code(frame, index))) == index


def test_a_frame_without_a_code_or_with_a_damaged_one_is_an_error_never_an_index() -> None:
    frame = np.full((240, 320, 3), 120, np.uint8)
    with pytest.raises(FrameCodeError, match="neither black nor white"):
        read_frame_code(_stored(frame))
    coded = _stored(draw_frame_code(frame, 6))
    rows, cols = _cell_box(224, 0)  # the top bit's cell: one bit flipped, the parity no longer holds
    flipped = coded.copy()
    flipped[rows, cols] = 255
    with pytest.raises(FrameCodeError, match="parity"):
        read_frame_code(flipped)
    with pytest.raises(ValueError, match="does not fit"):
        draw_frame_code(frame, 2**FRAME_CODE_BITS)
    with pytest.raises(FrameCodeError, match="square"):
        read_frame_code(np.zeros((10, 20, 3), np.uint8))


def test_the_generator_codes_each_video_frame_only_when_asked(tmp_path: Path) -> None:
    base = DemoConfig(n_episodes=1, duration_s=1.0, width=320, height=240, with_mask=False, clock="qr")
    [coded] = generate_raw_dataset(tmp_path / "coded", dataclasses.replace(base, frame_code=True))
    [plain] = generate_raw_dataset(tmp_path / "plain", base)
    with av.open(str(coded / "rgb.mp4")) as c:
        frames = [f.to_ndarray(format="rgb24") for f in c.decode(video=0)]
    assert [read_frame_code(_stored(f)) for f in frames] == list(range(len(frames)))
    with av.open(str(plain / "rgb.mp4")) as c:
        first = next(c.decode(video=0)).to_ndarray(format="rgb24")
    with pytest.raises(FrameCodeError):
        read_frame_code(_stored(first))
