"""Every stored frame identified by its content and its stored time compared with that very frame's
true capture time.

The example generator draws each frame's index into it (``DemoConfig(frame_code=True)``,
:mod:`feltcli.raw.demo_frame_code`) and keeps every frame's true capture time in ``truth.npz``
(``rgb_time``). Matching a stored time to the *nearest* true time instead would pass a clock that is
one or two whole frames off with an error of 0 ms: this check fails it by a whole frame period.
"""

from __future__ import annotations

import hashlib

import numpy as np

from feltcli.raw.demo_frame_code import FrameCodeError, read_frame_code

FRAME_TIME_TOLERANCE_S = 1e-3
"""Allowed error of a stored frame time: a sixteenth of a 60 fps frame period."""


_READ: dict[tuple[tuple[int, ...], str, str], np.ndarray] = {}
"""Indices already read, by the frames' shape and content digest: several tests check the same stored
frames (a clock shifted by whole frames, per shift), and reading a code is the costly part."""


def stored_frame_indices(images: np.ndarray, what: str = "") -> np.ndarray:
    """The video frame index drawn into each stored frame (N, S, S, 3), in stored order."""
    images = np.ascontiguousarray(images)
    key = (images.shape, images.dtype.str, hashlib.sha1(images.data).hexdigest())
    if key not in _READ:
        _READ[key] = _read_indices(images, what)
    return _READ[key].copy()


def _read_indices(images: np.ndarray, what: str) -> np.ndarray:
    index = []
    for row, image in enumerate(images):
        try:
            index.append(read_frame_code(image))
        except FrameCodeError as exc:
            raise AssertionError(f"{what}: stored frame {row}: {exc}") from None
    return np.array(index, dtype=np.int64)


def check_frame_times(
    stored_times: np.ndarray,
    images: np.ndarray,
    true_times: np.ndarray,
    *,
    what: str = "",
    tolerance_s: float = FRAME_TIME_TOLERANCE_S,
) -> np.ndarray:
    """Raise AssertionError unless every stored frame's time is within ``tolerance_s`` of the true
    capture time of the frame its content shows; returns the frames' video indices."""
    index = stored_frame_indices(images, what)
    if len(index) != len(stored_times):
        raise AssertionError(f"{what}: {len(index)} frames but {len(stored_times)} times")
    if len(index) and not (np.diff(index) > 0).all():
        raise AssertionError(f"{what}: stored frames are not in video order: {index.tolist()}")
    error = np.asarray(stored_times, np.float64) - np.asarray(true_times, np.float64)[index]
    worst = int(np.argmax(np.abs(error))) if len(error) else 0
    if len(error) and abs(error[worst]) >= tolerance_s:
        raise AssertionError(
            f"{what}: stored frame {worst} (video frame {index[worst]}) is timed "
            f"{error[worst] * 1e3:+.3f} ms from its capture time (tolerance {tolerance_s * 1e3:.1f} ms)"
        )
    return index
