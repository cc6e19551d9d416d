"""Frame clean-up: crop geometry, mask painting, ArUco detection on reduced images, tag inpainting."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from feltcli.base.errors import ConfigError
from feltcli.frames.cleanup import (
    CropBox,
    FrameCleaner,
    TagDetector,
    TagSearch,
    aruco_dictionary,
    detection_factor,
    halve,
    inpaint_quads,
    paint_map,
)


def scene_with_tag(
    width: int = 640, height: int = 480, side: int = 120, x: int = 300, y: int = 150, tag_id: int = 7
) -> tuple[np.ndarray, np.ndarray]:
    """A grey textured scene with one DICT_4X4_50 tag (white border) at (x, y); returns image and corners."""
    rng = np.random.default_rng(0)
    img = np.clip(110 + 15 * rng.standard_normal((height, width)), 0, 255).astype(np.uint8)
    marker = cv2.aruco.generateImageMarker(
        cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50), tag_id, side
    )
    img[max(0, y - 15) : y + side + 15, max(0, x - 15) : x + side + 15] = 255
    img[y : y + side, x : x + side] = marker
    corners = np.array([[x, y], [x + side - 1, y], [x + side - 1, y + side - 1], [x, y + side - 1]], float)
    return np.repeat(img[:, :, None], 3, axis=2), corners


def test_crop_box_is_the_centred_square_with_even_offsets() -> None:
    assert CropBox.centered(1920, 1080) == CropBox(420, 0, 1080)
    assert CropBox.centered(2704, 1520) == CropBox(592, 0, 1520)
    assert CropBox.centered(480, 640) == CropBox(0, 80, 480)
    assert CropBox.centered(643, 480) == CropBox(80, 0, 480)  # (643 - 480) // 2 = 81 → 80


def test_full_frame_points_map_to_output_pixels() -> None:
    box = CropBox.centered(1920, 1080)
    out = box.to_output(np.array([[420.0, 0.0], [959.5, 539.5], [1499.0, 1079.0]]), 224)
    s = 224 / 1080
    np.testing.assert_allclose(out[0], [0.5 * s - 0.5] * 2)
    np.testing.assert_allclose(out[1], [111.5, 111.5])  # the crop centre is the output centre
    np.testing.assert_allclose(out[2], [223.5 - 0.5 * s] * 2)


def test_mask_paints_every_output_pixel_an_artifact_touches() -> None:
    keep = np.ones((100, 100), dtype=bool)
    keep[50, 50] = False  # one artifact pixel
    paint = paint_map(keep, CropBox.centered(100, 100), 10)
    assert paint.sum() == 1 and paint[5, 5]
    cleaner = FrameCleaner(CropBox.centered(100, 100), 10, keep_mask=keep)
    image = np.full((10, 10, 3), 200, dtype=np.uint8)
    assert cleaner.clean(image, None) == 0
    assert image[5, 5].tolist() == [0, 0, 0] and image[5, 6].tolist() == [200, 200, 200]


def test_tag_corners_from_a_reduced_image_come_back_in_full_resolution() -> None:
    image, corners = scene_with_tag()
    grey = image[:, :, 0]
    detector = TagDetector("DICT_4X4_50")
    full = detector.detect(grey, 1)
    half = detector.detect(cv2.resize(grey, (320, 240), interpolation=cv2.INTER_AREA), 2)
    assert len(full) == 1 and len(half) == 1
    np.testing.assert_allclose(full[0], corners, atol=1.0)
    np.testing.assert_allclose(half[0], corners, atol=2.0)
    assert detector.ids(image) == [7]


def test_a_tag_cut_by_the_image_edge_is_still_found_on_a_reduced_image() -> None:
    image, _ = scene_with_tag(y=6)  # the white border is cut by the top edge
    grey = cv2.resize(image[:, :, 0], (160, 120), interpolation=cv2.INTER_AREA)  # the tag starts at row 1.5
    assert len(TagDetector().detect(grey, 4)) == 1
    opencv_default = cv2.aruco.ArucoDetector(aruco_dictionary("DICT_4X4_50"), cv2.aruco.DetectorParameters())
    assert len(opencv_default.detectMarkers(grey)[0]) == 0  # OpenCV's 3-px border margin would drop it


@pytest.mark.parametrize("method", ["fill", "telea"])
def test_inpainting_removes_the_tag_and_only_around_it(method: str) -> None:
    image, _ = scene_with_tag(width=224, height=224, side=60, x=80, y=60)
    detector = TagDetector()
    quads = detector.detect(image[:, :, 0], 1)
    before = image.copy()
    assert inpaint_quads(image, quads, enlarge=1.3, method=method) == 1
    assert detector.ids(image) == []
    assert np.array_equal(image[:, :50], before[:, :50])  # far from the tag nothing changes
    inner = image[75:105, 95:125].astype(float)
    assert inner.std() < 20  # the tag's black and white cells are gone


def test_frame_cleaner_detects_on_the_reduced_full_frame_and_inpaints_the_output() -> None:
    image, _ = scene_with_tag(width=640, height=480, side=160, x=260, y=150)
    box = CropBox.centered(640, 480)
    output = cv2.resize(
        image[box.y0 : box.y0 + box.side, box.x0 : box.x0 + box.side], (224, 224), cv2.INTER_AREA
    )
    detector = TagDetector()
    assert detector.ids(output) == [7]
    luma = cv2.resize(image[:, :, 0], (320, 240), interpolation=cv2.INTER_AREA)
    cleaner = FrameCleaner(box, 224, detector=detector, detect_factor=2)
    assert cleaner.clean(output, luma) == 1
    assert detector.ids(output) == []


def test_detection_factor_and_dictionary_names() -> None:
    assert [detection_factor(w, 720) for w in (640, 1280, 1920, 2704, 3840)] == [1, 2, 4, 4, 8]
    assert aruco_dictionary("DICT_5X5_100") is not None
    with pytest.raises(ConfigError, match="unknown ArUco dictionary 'DICT_9X9'"):
        aruco_dictionary("DICT_9X9")
    with pytest.raises(ConfigError, match="unknown inpaint method"):
        inpaint_quads(np.zeros((4, 4, 3), np.uint8), [], method="blur")


def test_tag_search_box_is_the_widened_crop_on_the_reduction_grid() -> None:
    crop = CropBox.centered(1920, 1080)
    search = TagSearch.around(crop, 1920, 1080, factor=4)
    assert (search.x0, search.y0, search.width, search.height) == (284, 0, 1348, 1080)
    assert search.x0 % 4 == 0 and search.width % 4 == 0
    assert (search.frame_side, search.side) == (480, 337)
    luma = np.random.default_rng(1).integers(0, 256, (1080, 1920), dtype=np.uint8)
    whole = halve(luma, 2)  # the whole frame reduced: the box's pixels are the same pixels
    np.testing.assert_array_equal(search.reduce(luma), whole[:, 284 // 4 : (284 + 1348) // 4])


def test_tags_found_in_the_search_box_are_those_of_the_whole_frame() -> None:
    """Same quads (full-frame pixels) as detection on the whole reduced frame, for a tag inside the
    crop and one cut by the crop's edge; OpenCV's marker size limits (relative to the image's longer
    side) are rescaled to the same pixels as on the whole reduced frame."""
    width, height = 1280, 720
    grey = np.clip(
        110 + 15 * np.random.default_rng(0).standard_normal((height, width)), 0, 255
    ).astype(np.uint8)
    dictionary = cv2.aruco.getPredefinedDictionary(cv2.aruco.DICT_4X4_50)
    for tag_id, side, x, y in [(3, 96, 500, 300), (5, 96, 240, 100)]:
        grey[y - 12 : y + side + 12, x - 12 : x + side + 12] = 255
        grey[y : y + side, x : x + side] = cv2.aruco.generateImageMarker(dictionary, tag_id, side)
    crop = CropBox.centered(width, height)  # x 280..1000: tag 5 (x 240..336) is cut by its edge
    factor = detection_factor(width, 720)
    search = TagSearch.around(crop, width, height, factor)
    assert search.x0 < 240 and search.width < width
    whole = TagDetector().detect(halve(grey, factor.bit_length() - 1), factor)
    boxed = TagDetector(search=search).detect(search.reduce(grey))
    assert len(whole) == 2 and len(boxed) == 2
    params = TagDetector(search=search)._detector.getDetectorParameters()
    default = cv2.aruco.DetectorParameters()
    for name in ("minMarkerPerimeterRate", "maxMarkerPerimeterRate"):
        assert int(getattr(params, name) * search.side) == int(getattr(default, name) * search.frame_side)
    key = lambda q: tuple(np.round(q.mean(axis=0)))  # noqa: E731
    for a, b in zip(sorted(whole, key=key), sorted(boxed, key=key), strict=True):
        np.testing.assert_allclose(a, b)
