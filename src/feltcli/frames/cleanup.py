"""Frame clean-up for `felt sync`: fixed-artifact mask, ArUco tag removal, centre-crop geometry.

Paper supplement, "Timestamp Alignment and Sensor Synchronization": "fixed visual artifacts are
masked. Visible ArUco tags are inpainted when present, and frames are center-cropped and resized
to 224 × 224."

Where the work happens, and why (``bench/sync_bench.py`` measures it, see ``docs/sync.md``):

- tags are *detected* on the luma of the crop widened by :data:`TAG_SEARCH_MARGIN` (:class:`TagSearch`;
  a tag outside it cannot reach the stored image), halved a power-of-two number of times so that the
  full frame would be at most ``--aruco-detect-width`` wide (detection cost grows with the pixels
  searched), and the corners are mapped back to full-resolution coordinates; recall
  against OpenCV's default detector on the full frame is printed by ``bench/sync_bench.py``;
- the crop and the area resize run in PyAV's swscale (:mod:`feltcli.frames.video`), so this module works on
  the small output image: the mask is applied there (any output pixel whose source footprint touches
  an artifact pixel is painted black, so nothing of an artifact bleeds in), and each detected tag's
  slightly enlarged quad is filled from the colour of its border or, with
  ``method="telea"``, by ``cv2.inpaint`` on a small region around it (inpainting the full frame
  would cost far more).
"""

from __future__ import annotations

import contextlib
import copy
import math
import os
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from feltcli.base.defaults import ARUCO_DICT
from feltcli.base.errors import ConfigError, InputError

TAG_ENLARGE = 1.3
"""Each detected tag quad is scaled by this about its centre before inpainting, so the black border's
anti-aliased edge and a part of the white quiet zone go too."""
INPAINT_RADIUS_PX = 3
"""Neighbourhood of ``cv2.inpaint`` (method ``telea``)."""
ADAPTIVE_WINDOW_PX = 13
INPAINT_METHODS = ("fill", "telea")
"""``fill``: the enlarged quad takes the mean colour of a thin ring around it (the cheaper).
``telea``: ``cv2.inpaint`` (Telea) on a small region around the quad."""


@dataclass(frozen=True)
class CropBox:
    """The centred square cut from a full frame: top-left corner and side, in full-frame pixels.

    The offsets are even so that chroma-subsampled (4:2:0) frames crop without a half-pixel shift.
    """

    x0: int
    y0: int
    side: int

    @classmethod
    def centered(cls, width: int, height: int) -> CropBox:
        side = min(width, height)
        return cls(x0=((width - side) // 2) & ~1, y0=((height - side) // 2) & ~1, side=side)

    def to_output(self, points: np.ndarray, size: int) -> np.ndarray:
        """Map full-frame pixel coordinates (x, y) to output-image coordinates.

        Pixel centres map to pixel centres: an area resize by ``s`` sends x to (x + 0.5)·s − 0.5.
        """
        scale = size / self.side
        offset = np.array([self.x0, self.y0], dtype=np.float64)
        return (np.asarray(points, dtype=np.float64) - offset + 0.5) * scale - 0.5


def paint_map(keep: np.ndarray, crop: CropBox, size: int) -> np.ndarray:
    """Output pixels to paint black: those whose source footprint contains any artifact pixel.

    ``keep`` is the full-resolution mask (True = keep). Returns a boolean (size, size) map.
    """
    square = keep[crop.y0 : crop.y0 + crop.side, crop.x0 : crop.x0 + crop.side].astype(np.float32)
    kept_fraction = cv2.resize(square, (size, size), interpolation=cv2.INTER_AREA)
    return kept_fraction < 1.0 - 1e-6


@contextlib.contextmanager
def single_threaded_opencv() -> Iterator[None]:
    """Run OpenCV calls on the calling thread only, restoring its thread count afterwards.

    `felt sync` already runs frames in parallel; OpenCV's own pool on top of that busy-waits
    between calls (measured, 1080p, one worker: 191k ``sched_yield`` calls for 658 frames, none
    with one thread).
    """
    before = cv2.getNumThreads()
    cv2.setNumThreads(1)
    try:
        yield
    finally:
        cv2.setNumThreads(before)


def aruco_dictionary(name: str) -> cv2.aruco.Dictionary:
    """An OpenCV predefined ArUco dictionary by name (``DICT_4X4_50`` …)."""
    value = getattr(cv2.aruco, name, None) if name.startswith("DICT_") else None
    if not isinstance(value, int):
        known = sorted(n for n in dir(cv2.aruco) if n.startswith("DICT_"))
        raise ConfigError(f"unknown ArUco dictionary {name!r}", hint=f"choose one of {', '.join(known)}")
    return cv2.aruco.getPredefinedDictionary(value)


def detection_factor(width: int, max_width: int) -> int:
    """The power-of-two factor that reduces a frame of ``width`` to at most ``max_width`` pixels wide.

    Powers of two because halving a grey image with area averaging is OpenCV's fast path, where
    other factors take its general (and much slower) area resize.
    """
    if max_width <= 0:
        raise ConfigError(f"the ArUco detection width must be positive, got {max_width}")
    factor = 1
    while width / factor > max_width:
        factor *= 2
    return factor


TAG_SEARCH_MARGIN = 0.125
"""Tags are looked for in the crop widened by this share of its side on every side (135 px at 1080p)
rather than in the whole frame: only a tag that reaches into the crop matters, and a tag cut by the
crop's edge is still found when it lies wholly inside the widened box — a tag up to ≈ 0.87 × the
margin across (117 px at 1080p) anywhere its painted-out square can reach the crop."""


@dataclass(frozen=True)
class TagSearch:
    """Where tags are detected: a box of the full frame (``x0, y0, width, height``, on the pixel grid
    of the reduction) whose luma is halved to ``1 / factor``, and the longer side the reduced *whole*
    frame would have (OpenCV's marker size limits are relative to the image's longer side, so they
    are rescaled to give the same limits in pixels as detection on the whole reduced frame).

    Because the box starts on multiples of ``factor``, its reduced pixels are exactly those of the
    reduced whole frame at the same places.
    """

    x0: int
    y0: int
    width: int
    height: int
    factor: int
    frame_side: int  # the longer side of the whole frame reduced by ``factor``

    @classmethod
    def around(
        cls,
        crop: CropBox,
        frame_width: int,
        frame_height: int,
        factor: int,
        margin: float = TAG_SEARCH_MARGIN,
    ) -> TagSearch:
        pad = int(round(crop.side * margin))
        x0 = max(0, crop.x0 - pad) // factor * factor
        y0 = max(0, crop.y0 - pad) // factor * factor
        x1 = min(frame_width, crop.x0 + crop.side + pad)
        y1 = min(frame_height, crop.y0 + crop.side + pad)
        return cls(
            x0=x0,
            y0=y0,
            width=(x1 - x0) // factor * factor,
            height=(y1 - y0) // factor * factor,
            factor=factor,
            frame_side=max(_reduced(frame_width, factor), _reduced(frame_height, factor)),
        )

    @property
    def side(self) -> int:
        """The longer side of the reduced box."""
        return max(_reduced(self.width, self.factor), _reduced(self.height, self.factor))

    def reduce(self, luma: np.ndarray) -> np.ndarray:
        """The box's luma, reduced by ``factor`` (``luma``: the whole frame's 8-bit luma)."""
        box = luma[self.y0 : self.y0 + self.height, self.x0 : self.x0 + self.width]
        return halve(box, self.factor.bit_length() - 1)


def _reduced(length: int, factor: int) -> int:
    """A side after halving ``log2(factor)`` times (each halving drops an odd trailing pixel)."""
    while factor > 1:
        length, factor = length // 2, factor // 2
    return length


def halve(gray: np.ndarray, times: int) -> np.ndarray:
    """Area-average a grey image down by 2**times (odd trailing rows/columns are dropped)."""
    for _ in range(times):
        height, width = gray.shape
        gray = cv2.resize(
            gray[: height // 2 * 2, : width // 2 * 2], (width // 2, height // 2), interpolation=cv2.INTER_AREA
        )
    return np.ascontiguousarray(gray)


class TagDetector:
    """ArUco detection on a reduced luma image; corners come back in full-resolution coordinates."""

    def __init__(self, dictionary: str = ARUCO_DICT, search: TagSearch | None = None):
        self.dictionary_name = dictionary
        self.search = search
        params = cv2.aruco.DetectorParameters()
        if search is not None and search.side != search.frame_side:
            # OpenCV's limits are int(rate × longer side): keep the whole reduced frame's pixel limits
            for name in ("minMarkerPerimeterRate", "maxMarkerPerimeterRate"):
                pixels = int(getattr(params, name) * search.frame_side)
                setattr(params, name, (pixels + 0.5) / search.side)
        # OpenCV rejects candidates within 3 px of the image edge; on a reduced image that drops tags
        # cut by the frame's edge (measured: 5 of 35 missed at 1080p). Keep them.
        params.minDistanceToBorder = 0
        # One adaptive-threshold window instead of OpenCV's three (3, 13, 23): one thresholding pass
        # instead of three, with the same recall on the example dataset; a tag's outer contour
        # survives a window smaller than its cells.
        params.adaptiveThreshWinSizeMin = ADAPTIVE_WINDOW_PX
        params.adaptiveThreshWinSizeMax = ADAPTIVE_WINDOW_PX
        self._detector = cv2.aruco.ArucoDetector(aruco_dictionary(dictionary), params)

    def detect(self, luma: np.ndarray, factor: int | None = None) -> list[np.ndarray]:
        """Quads (4, 2) float64, in full-frame pixels, of the tags found in ``luma``: the reduced box of
        this detector's :class:`TagSearch`, else a whole frame reduced by ``factor`` (default 1)."""
        corners, ids, _ = self._detector.detectMarkers(luma)
        if ids is None:
            return []
        search = self.search
        f = factor if factor is not None else search.factor if search is not None else 1
        origin = np.array([search.x0, search.y0], dtype=np.float64) if search is not None else 0.0
        # Reduced pixel x covers full-frame pixels [x·f, x·f + f), whose centre is (x + 0.5)·f − 0.5.
        return [(np.asarray(c, dtype=np.float64).reshape(4, 2) + 0.5) * f - 0.5 + origin for c in corners]

    def ids(self, image: np.ndarray) -> list[int]:
        """Ids of the tags detectable in an image (RGB or grey), e.g. to check a stored frame."""
        gray = cv2.cvtColor(image, cv2.COLOR_RGB2GRAY) if image.ndim == 3 else image
        _, ids, _ = self._detector.detectMarkers(np.ascontiguousarray(gray))
        return [] if ids is None else sorted(int(i) for i in ids.ravel())


def inpaint_quads(
    image: np.ndarray,
    quads: list[np.ndarray],
    *,
    enlarge: float = TAG_ENLARGE,
    method: str = "fill",
    radius: int = INPAINT_RADIUS_PX,
) -> int:
    """Paint out each quad (output-image coordinates), enlarged about its centre, in place.

    ``method`` is ``fill`` (mean colour of a 2-px ring around the quad) or ``telea`` (``cv2.inpaint``).
    Works on a small region around each quad. Returns how many quads touched the image.
    """
    if method not in INPAINT_METHODS:
        raise ConfigError(
            f"unknown inpaint method {method!r}", hint=f"choose one of {', '.join(INPAINT_METHODS)}"
        )
    height, width = image.shape[:2]
    painted = 0
    for quad in quads:
        centre = quad.mean(axis=0)
        grown = (quad - centre) * enlarge + centre
        margin = radius + 2
        x_lo = max(0, int(math.floor(grown[:, 0].min())) - margin)
        y_lo = max(0, int(math.floor(grown[:, 1].min())) - margin)
        x_hi = min(width, int(math.ceil(grown[:, 0].max())) + margin + 1)
        y_hi = min(height, int(math.ceil(grown[:, 1].max())) + margin + 1)
        if x_hi <= x_lo or y_hi <= y_lo:
            continue  # the tag lies outside the crop
        roi = image[y_lo:y_hi, x_lo:x_hi]
        hole = np.zeros(roi.shape[:2], dtype=np.uint8)
        polygon = np.round((grown - [x_lo, y_lo]) * 16).astype(np.int32)  # 4 fractional bits
        cv2.fillConvexPoly(hole, polygon, 255, lineType=cv2.LINE_8, shift=4)
        if not hole.any():
            continue
        if method == "telea":
            roi[...] = cv2.inpaint(np.ascontiguousarray(roi), hole, radius, cv2.INPAINT_TELEA)
        else:
            ring = cv2.dilate(hole, _RING_KERNEL) & ~hole
            if not ring.any():  # the quad covers the whole region
                ring = np.full_like(hole, 255)
            mean = cv2.mean(np.ascontiguousarray(roi), mask=ring)[:3]
            roi[hole > 0] = np.round(mean).astype(np.uint8)
        painted += 1
    return painted


_RING_KERNEL = np.ones((5, 5), dtype=np.uint8)


class FrameCleaner:
    """Per-episode clean-up of output frames: paint out the fixed mask, then inpaint detected tags.

    The luma handed to :meth:`clean` is the detector's :class:`TagSearch` box, or, for a detector
    without one, the whole frame reduced by ``detect_factor`` (default 1).
    """

    def __init__(
        self,
        crop: CropBox,
        size: int,
        *,
        keep_mask: np.ndarray | None = None,
        detector: TagDetector | None = None,
        detect_factor: int | None = None,
        enlarge: float = TAG_ENLARGE,
        method: str = "fill",
    ):
        if method not in INPAINT_METHODS:
            raise ConfigError(
                f"unknown inpaint method {method!r}", hint=f"choose one of {', '.join(INPAINT_METHODS)}"
            )
        self.crop = crop
        self.size = size
        paint = None if keep_mask is None else paint_map(keep_mask, crop, size)
        # Painting is ``image &= keep_bits`` (0 on painted pixels, 255 elsewhere): one vectorised
        # pass, where assigning through the boolean map gathers and scatters every painted pixel.
        self._keep_bits = (
            None
            if paint is None or not paint.any()
            else np.repeat(np.where(paint, 0, 255).astype(np.uint8)[..., None], 3, axis=2)
        )
        self.detector = detector
        self.detect_factor = detect_factor
        self.enlarge = enlarge
        self.method = method

    def copy(self) -> FrameCleaner:
        """An equal cleaner with its own detector, for another thread."""
        twin = copy.copy(self)
        if self.detector is not None:
            twin.detector = TagDetector(self.detector.dictionary_name, self.detector.search)
        return twin

    def clean(self, image: np.ndarray, luma_reduced: np.ndarray | None) -> int:
        """Clean ``image`` (size, size, 3) in place; returns the number of tags inpainted."""
        if self._keep_bits is not None:
            np.bitwise_and(image, self._keep_bits, out=image)
        if self.detector is None or luma_reduced is None:
            return 0
        quads = self.detector.detect(luma_reduced, self.detect_factor)
        if not quads:
            return 0
        return inpaint_quads(
            image,
            [self.crop.to_output(q, self.size) for q in quads],
            enlarge=self.enlarge,
            method=self.method,
        )


def load_validity_mask(
    path: str | os.PathLike[str], frame_shape: tuple[int, int] | None = None
) -> np.ndarray:
    """A fisheye validity mask from a PNG (white = valid pixel), as an (H, W) bool array."""
    path = Path(path)
    image = cv2.imread(str(path), cv2.IMREAD_GRAYSCALE)
    if image is None:
        raise InputError("cannot read the validity mask (expected a PNG, white = valid)", path=path)
    if frame_shape is not None and image.shape != tuple(frame_shape):
        raise InputError(
            f"validity mask is {image.shape[1]}x{image.shape[0]} but the stored frames are "
            f"{frame_shape[1]}x{frame_shape[0]}",
            path=path,
            hint="make the mask at the synced frame size",
        )
    return image > 127
