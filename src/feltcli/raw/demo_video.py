"""The example dataset's wrist camera: the scene rendered frame by frame (table, ArUco tags, objects,
fingers, a fixed lens smudge), written as an MP4 with PyAV; and the gripper opening read back from a
frame (the ground truth tests compare `felt sync`'s gripper width with).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable, Iterator
from pathlib import Path

import av
import cv2
import numpy as np

from feltcli.raw.demo_clocks import VideoClockTags
from feltcli.raw.demo_config import DemoConfig
from feltcli.raw.demo_scene import (
    ARUCO_BORDER,
    ARUCO_DICTIONARY,
    ARUCO_SIDE,
    FINGERTIP_V,
    LEFT_FINGER_RGB,
    MASK_RADIUS_SIGMAS,
    PAD_LENGTH_M,
    RIGHT_FINGER_RGB,
    SCENE_PX_PER_M,
    SHADOW_RGB,
    SMUDGE_CENTER,
    SMUDGE_DEPTH,
    SMUDGE_SIGMA,
    EpisodePlan,
    Grasp,
    PhysicalEpisode,
    robot_pose,
    scene_state,
    video_rate,
)

# ----------------------------------------------------------------------------------------------------
# Rendering the wrist camera.


def _table_texture(rng: np.random.Generator, height: int, width: int) -> np.ndarray:
    """A wood-like table (float32 RGB), precomputed once per episode."""
    yy = np.arange(height, dtype=np.float32)[:, None]
    low = cv2.resize(rng.random((max(height // 24, 2), max(width // 24, 2))).astype(np.float32),
                     (width, height), interpolation=cv2.INTER_CUBIC)
    fine = cv2.resize(rng.random((max(height // 3, 2), max(width // 40, 2))).astype(np.float32),
                      (width, height), interpolation=cv2.INTER_LINEAR)
    grain = 0.5 + 0.5 * np.sin(yy * (2 * np.pi / (0.035 * height)) + 6.0 * low)
    shade = 0.78 + 0.12 * grain + 0.10 * fine
    base = np.array([150.0, 118.0, 86.0], dtype=np.float32) * rng.uniform(0.85, 1.1)
    return shade[:, :, None] * base[None, None, :]


def _draw_tags(texture: np.ndarray, plan: EpisodePlan, width: int, height: int, margin: int) -> None:
    dictionary = cv2.aruco.getPredefinedDictionary(ARUCO_DICTIONARY)
    square = min(width, height)
    side = max(int(round(ARUCO_SIDE * square)), 24)
    border = max(int(round(ARUCO_BORDER * square)), 4)
    for tag_id, (u, v) in zip(plan.aruco_ids, plan.aruco_centers, strict=True):
        cx, cy = _to_px(u, v, width, height)
        marker = cv2.aruco.generateImageMarker(dictionary, int(tag_id), side)
        printed = np.pad(marker, border, constant_values=255).astype(np.float32) * 0.92
        x0 = margin + int(round(cx)) - printed.shape[1] // 2
        y0 = margin + int(round(cy)) - printed.shape[0] // 2
        texture[y0:y0 + printed.shape[0], x0:x0 + printed.shape[1]] = printed[:, :, None]


def smudge_alpha(width: int, height: int) -> tuple[tuple[slice, slice], np.ndarray, np.ndarray]:
    """The lens smudge as (region, multiplicative alpha (h, w, 1)) and the full-frame keep mask."""
    cx, cy = _to_px(*SMUDGE_CENTER, width, height)
    sigma = SMUDGE_SIGMA * min(width, height)
    r = int(np.ceil(MASK_RADIUS_SIGMAS * sigma))
    x0, x1 = max(int(cx) - r, 0), min(int(cx) + r + 1, width)
    y0, y1 = max(int(cy) - r, 0), min(int(cy) + r + 1, height)
    yy, xx = np.mgrid[y0:y1, x0:x1].astype(np.float32)
    d2 = ((xx - cx) ** 2 + (yy - cy) ** 2) / sigma**2
    alpha = (1.0 - SMUDGE_DEPTH * np.exp(-0.5 * d2))[:, :, None].astype(np.float32)
    mask = np.full((height, width), 255, dtype=np.uint8)
    cv2.circle(mask, (int(round(cx)), int(round(cy))), r, 0, thickness=-1)
    return (slice(y0, y1), slice(x0, x1)), alpha, mask


def _to_px(u: float, v: float, width: int, height: int) -> tuple[float, float]:
    """Pixel position of scene point (u, v), given in units of the frame's centre square."""
    square = min(width, height)
    return width / 2 + (u - 0.5) * square, height / 2 + (v - 0.5) * square


_SUB = 16  # cv2 sub-pixel drawing: coordinates in 1/16 px (shift=4)


def _poly(img: np.ndarray, pts: list[tuple[float, float]], color: tuple[int, int, int]) -> None:
    arr = np.round(np.array(pts) * _SUB).astype(np.int32)
    cv2.fillPoly(img, [arr], color, lineType=cv2.LINE_AA, shift=4)


def _draw_object(img: np.ndarray, g: Grasp, cx: float, cy: float, w_px: float, h_px: float,
                 shadow: bool = True) -> None:
    if shadow:  # a hard drop shadow on the table, down and to the right
        _draw_object(img, dataclasses.replace(g, color_rgb=SHADOW_RGB), cx + 0.12 * w_px, cy + 0.15 * h_px,
                     w_px, h_px, shadow=False)
    color = g.color_rgb
    dark = tuple(int(c * 0.6) for c in color) if shadow else color
    if g.shape == "cylinder":
        center = (int(round(cx * _SUB)), int(round(cy * _SUB)))
        axes = (max(int(round(w_px / 2 * _SUB)), 1), max(int(round(h_px / 2 * _SUB)), 1))
        cv2.ellipse(img, center, axes, 0, 0, 360, dark, -1, cv2.LINE_AA, 4)
        inner = (max(int(axes[0] * 0.82), 1), max(int(axes[1] * 0.82), 1))
        cv2.ellipse(img, center, inner, 0, 0, 360, color, -1, cv2.LINE_AA, 4)
        return
    if g.shape == "box":
        pts = [(cx - w_px / 2, cy - h_px / 2), (cx + w_px / 2, cy - h_px / 2),
               (cx + w_px / 2, cy + h_px / 2), (cx - w_px / 2, cy + h_px / 2)]
    else:  # triangle: flat side towards one finger, apex towards the other
        flat_x = cx + g.flat_side * w_px / 2
        pts = [(flat_x, cy - h_px / 2), (flat_x, cy + h_px / 2), (cx - g.flat_side * w_px / 2, cy)]
    _poly(img, pts, dark)
    c = np.mean(pts, axis=0)
    _poly(img, [tuple(c + 0.8 * (np.array(p) - c)) for p in pts], color)


def _draw_fingers(img: np.ndarray, width_m: float, w: int, h: int) -> None:
    square = min(w, h)
    half_gap = width_m / 2 * SCENE_PX_PER_M * square
    tip = _to_px(0.5, FINGERTIP_V, w, h)[1]
    chamfer = 0.03 * square
    for side, color in ((-1, LEFT_FINGER_RGB), (1, RIGHT_FINGER_RGB)):
        inner = w / 2 + side * half_gap
        top_w, bot_w = 0.13 * square, 0.21 * square  # perspective: the finger widens towards the camera
        outer_top, outer_bot = inner + side * top_w, inner + side * bot_w
        _poly(img, [(inner, h + 2), (inner, tip + chamfer), (inner + side * chamfer, tip),
                    (outer_top, tip), (outer_bot, h + 2)], color)
        shadow = tuple(int(c * 0.78) for c in color)
        _poly(img, [(inner + side * 0.55 * top_w, tip), (outer_top, tip), (outer_bot, h + 2),
                    (inner + side * 0.55 * bot_w, h + 2)], shadow)


def render_frames(episode: PhysicalEpisode, config: DemoConfig) -> Iterator[np.ndarray]:
    """Yield the RGB frames (H, W, 3) uint8 of the episode, one per physical frame time."""
    plan = episode.plan
    w, h = config.width, config.height
    rng = np.random.default_rng([config.seed, plan.index, 3])
    square = min(w, h)
    margin = int(0.16 * square)
    texture = _table_texture(rng, h + 2 * margin, w + 2 * margin)
    _draw_tags(texture, plan, w, h, margin)
    texture_u8 = np.clip(texture, 0, 255).astype(np.uint8)
    noise_bank = [np.clip(128 + 2.5 * rng.standard_normal((h, w, 3)), 0, 255).astype(np.uint8)
                  for _ in range(6)]
    region, alpha, _ = smudge_alpha(w, h)
    t = episode.rgb_t
    state = scene_state(plan, t)
    pos, _ = robot_pose(plan, t)
    shake = np.zeros((len(t), 2))
    for axis in range(2):
        for _ in range(3):
            shake[:, axis] += 0.6 * np.sin(2 * np.pi * rng.uniform(2.0, 9.0) * t + rng.uniform(0, 2 * np.pi))
    shake *= square / 480  # the shake amplitudes above are for a 480 px square
    shift_x = np.clip(-(pos[:, 1] - pos[0, 1]) * 2.0 * square, -0.9 * margin, 0.9 * margin) + shake[:, 0]
    shift_y = np.clip((pos[:, 0] - pos[0, 0]) * 1.5 * square, -0.9 * margin, 0.9 * margin) + shake[:, 1]
    gain = (1.0 + 0.04 * np.sin(2 * np.pi * 0.3 * t + rng.uniform(0, 2 * np.pi))
            + 0.01 * rng.standard_normal(len(t)))
    ppm = SCENE_PX_PER_M * square
    tip = _to_px(0.5, FINGERTIP_V, w, h)[1]
    pad_px = PAD_LENGTH_M * ppm
    for k in range(len(t)):
        ox, oy = int(round(shift_x[k])), int(round(shift_y[k]))
        frame = texture_u8[margin + oy:margin + oy + h, margin + ox:margin + ox + w].copy()
        g = plan.grasps[int(state["grasp_index"][k])]
        s = state["object_scale"][k]
        w_px = min(g.size_m, state["gripper_width"][k]) * ppm * s
        cx = w / 2 + state["object_offset_m"][k] * ppm * s + (0 if s >= 1.0 else shake[k, 0])
        cy = tip + pad_px * state["object_u"][k]
        _draw_object(frame, g, cx, cy, w_px, state["object_length_m"][k] * ppm * s)
        _draw_fingers(frame, float(state["gripper_width"][k]), w, h)
        frame = cv2.addWeighted(frame, float(gain[k]), noise_bank[k % len(noise_bank)], 1.0, -128.0)
        frame[region] = (frame[region].astype(np.float32) * alpha).astype(np.uint8)
        yield frame


def estimate_gripper_opening(frame_rgb: np.ndarray) -> float:
    """The visible gap between the two fingers as a fraction of the frame's width (NaN if not visible).

    Works on a full frame and on a centre-cropped, resized one. On a full W-wide frame the gap is
    ``SCENE_PX_PER_M * gripper_width_m * min(W, H) / W``; on the centre square crop (any size) it is
    ``SCENE_PX_PER_M * gripper_width_m``; see :func:`opening_to_gripper_width_m`.
    The fingers are pure magenta (left) and cyan (right), colours nothing else in the scene comes close
    to, so a chroma threshold survives H.264 compression, lighting changes and the lens smudge.
    """
    img = np.asarray(frame_rgb).astype(np.int16)
    r, g, b = img[..., 0], img[..., 1], img[..., 2]
    left = (r - g > 70) & (b - g > 70)
    right = (g - r > 70) & (b - r > 70)
    rows = left.any(axis=1) & right.any(axis=1)
    if rows.sum() < 3:
        return float("nan")
    col_left = left[rows].mean(axis=0)
    col_right = right[rows].mean(axis=0)
    width = img.shape[1]
    mid = width / 2

    def crossing(profile: np.ndarray, from_left: bool) -> float:
        """Sub-pixel column where the finger's column profile crosses 0.5 on its inner face."""
        idx = np.flatnonzero(profile >= 0.5)
        if idx.size == 0:
            return float("nan")
        if from_left:  # left finger: last column >= 0.5, then interpolate into the next one
            i = idx[idx <= mid + 0.25 * width].max(initial=-1)
            if i < 0:
                return float("nan")
            nxt = profile[i + 1] if i + 1 < width else 0.0
            return i + 0.5 + (profile[i] - 0.5) / max(profile[i] - nxt, 1e-6)
        i = idx[idx >= mid - 0.25 * width].min(initial=width)
        if i >= width:
            return float("nan")
        prv = profile[i - 1] if i > 0 else 0.0
        return i + 0.5 - (profile[i] - 0.5) / max(profile[i] - prv, 1e-6)

    gap_px = crossing(col_right, from_left=False) - crossing(col_left, from_left=True)
    return float(gap_px / width)


def opening_to_gripper_width_m(opening: float | np.ndarray, video_width: int, video_height: int,
                               center_cropped: bool) -> float | np.ndarray:
    """Gripper width (m) from :func:`estimate_gripper_opening` of a full frame or of its centre square
    crop (the largest centred square, resized to any size)."""
    square = min(video_width, video_height)
    frame_width = square if center_cropped else video_width
    return np.asarray(opening) * frame_width / (SCENE_PX_PER_M * square)


# ----------------------------------------------------------------------------------------------------
# Writing the files.


def write_video(path: Path, frames: Iterable[np.ndarray], config: DemoConfig, encoder: str,
                 clock: VideoClockTags | None = None) -> int:
    rate = video_rate(config.fps)
    options = {"crf": "20", "preset": "veryfast"}
    if encoder == "libx265":
        options["x265-params"] = "log-level=error"
    n = 0
    with av.open(str(path), "w") as container:
        if clock is not None:
            container.metadata["creation_time"] = clock.creation_time
        stream = container.add_stream(encoder, rate=rate, options=options)
        stream.width, stream.height, stream.pix_fmt = config.width, config.height, "yuv420p"
        if clock is not None:
            stream.metadata["timecode"] = clock.timecode  # PyAV writes it as a tmcd track too
        for frame_rgb in frames:
            frame = av.VideoFrame.from_ndarray(frame_rgb, format="rgb24")
            frame.pts = n
            frame.time_base = 1 / rate
            container.mux(stream.encode(frame))
            n += 1
        container.mux(stream.encode(None))
    return n

