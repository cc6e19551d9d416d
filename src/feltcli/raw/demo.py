"""The example raw dataset: synthetic wrist-camera demonstrations in the layout `felt sync` reads.

Each episode is a rendered wrist-camera scene (two gripper fingers closing on and releasing objects on
a textured table, printed ArUco tags, a fixed lens smudge), two 12x32 tactile pads that follow what
the video shows, and a 60 Hz robot log, all stamped with the host *receive* times of the paper's
supplement ("Timestamp Alignment": RGB lags by 0.315 s, tactile by 20 ms, robot by 1 ms). The layout
is docs/raw-format.md. Beside the contract each episode gets ``truth.npz`` (ignored by `felt sync`):
the physical, latency-free sample times and the true scene state, so tests can check synchronization.

The physical data depend only on ``seed``, the episode index, ``duration_s`` and the stream rates and
latencies: not on the file formats, the resolution or the codec, so readers can be compared format
against format. The MP4 bytes are not guaranteed to be identical between runs.
"""

from __future__ import annotations

import dataclasses
import json
import os
import re
import shutil
import tempfile
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass
from fractions import Fraction
from pathlib import Path

import av
import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from feltcli.base.defaults import QR_LATENCY_S, RGB_LATENCY_S, ROBOT_LATENCY_S, TACTILE_LATENCY_S
from feltcli.base.errors import ConfigError, FeltError
from feltcli.base.times import utc_text
from feltcli.raw.episode import PAD_SHAPE

# Paper constants (supplement, "Collection Hardware" table; the latencies of "Timestamp Alignment"
# are base.defaults').
TACTILE_HZ = 23.0
ROBOT_HZ = 60.0
RGB_FPS = 60.0
PAD_ROWS, PAD_COLS = PAD_SHAPE  # FlexiTac pad: 12 across the finger x 32 along it (paper, "Hardware")

TRUTH_HZ = 240.0  # rate of the regular ground-truth grid in truth.npz
HOST_CLOCK_BASE_S = 1.7e9  # Unix-like host clock; episode i starts near base + 1000 i
EPISODE_CLOCK_SPACING_S = 1000.0

# Scene geometry, in units of the frame's centre square (side S = min(width, height), the part that
# `felt sync` crops and resizes to 224 x 224), so every size and aspect ratio keeps the scene in the crop.
# Scene point (u, v) in square units is pixel (W/2 + (u - 0.5) S, H/2 + (v - 0.5) S).
SCENE_PX_PER_M = 10.0  # x S: pixels per metre at the fingers; a 0.078 m opening spans 78 % of the square
GRIPPER_OPEN_M = 0.078
FINGERTIP_V = 0.30  # fingertip row; the fingers run from there to the bottom edge of the frame
PAD_LENGTH_M = 0.05  # length of the tactile pad along the finger, from the fingertip
FAR_U = -0.45  # object position (pad units) while far from the gripper: above the fingertips
FAR_SCALE = 0.6

LEFT_FINGER_RGB = (255, 0, 255)  # magenta: no other scene colour is close (see estimate_gripper_opening)
RIGHT_FINGER_RGB = (0, 255, 255)  # cyan
OBJECT_PALETTE_RGB = (
    (205, 45, 40), (40, 75, 200), (50, 165, 70), (225, 200, 45), (230, 125, 35), (225, 222, 210),
    (110, 80, 55), (30, 30, 35),
)
SHADOW_RGB = (88, 68, 50)
SHAPES = ("box", "cylinder", "triangle")
ARUCO_DICTIONARY = cv2.aruco.DICT_4X4_50
ARUCO_SIDE = 1 / 6  # tag side x S (80 px at 640x480, 37 px after the 224 crop)
ARUCO_BORDER = 1 / 30  # white print border x S
SMUDGE_CENTER = (0.50, 0.14)  # fixed lens smudge, square units: between the two tags
SMUDGE_SIGMA = 0.03  # x S
SMUDGE_DEPTH = 0.55  # darkening at the smudge centre
MASK_RADIUS_SIGMAS = 3.0

_EPISODE_NAME = re.compile(r"^episode_\d+$")


@dataclass(frozen=True)
class DemoConfig:
    """Settings of the example dataset; defaults are small enough for CI and follow the paper's rates."""

    n_episodes: int = 6
    duration_s: float = 8.0
    fps: float = RGB_FPS
    width: int = 640
    height: int = 480
    codec: str = "h264"  # "h264" or "hevc" (libx265)
    tactile_format: str = "json"  # "json" | "npz"
    robot_format: str = "csv"  # "csv" | "npz"
    tactile_hz: float = TACTILE_HZ
    robot_hz: float = ROBOT_HZ
    rgb_latency_s: float = RGB_LATENCY_S
    tactile_latency_s: float = TACTILE_LATENCY_S
    robot_latency_s: float = ROBOT_LATENCY_S
    tactile_latency_right_s: float | None = None  # the right pad's, where it differs from the left's
    dropout_episodes: tuple[int, ...] = ()  # episodes that get a 250 ms tactile gap (one pad or both)
    write_rgb_timestamps: bool = True  # else only meta.json video_start_time (+ PTS)
    with_mask: bool = True
    seed: int = 0
    # Handheld recordings (docs/raw-format.md, "RGB frame times"): how the frames are timed.
    clock: str = "timestamps"  # timestamps (+ video_start_time) | meta | timecode | qr
    camera_clock_offset_s: float = 0.0  # timecode: host time = camera clock + this (in meta.json)
    qr_text: str = "epoch"  # qr: the filmed phone shows "epoch" seconds or "iso" UTC text
    qr_latency_s: float = QR_LATENCY_S  # qr: the phone shows a time this long before it is filmed
    iso_times: bool = False  # tactile.json times as ISO-8601 UTC text instead of epoch numbers
    shared_tactile_episodes: tuple[int, ...] = ()  # their pads go to one session bag at the root

    @property
    def right_pad_latency_s(self) -> float:
        """The right pad's true latency (the left pad's is ``tactile_latency_s``)."""
        right = self.tactile_latency_right_s
        return self.tactile_latency_s if right is None else right

    @property
    def frame_clock(self) -> str:
        """The clock the episodes carry (``timestamps`` without the file is ``meta``)."""
        return "meta" if self.clock == "timestamps" and not self.write_rgb_timestamps else self.clock


DROPOUT_S = 0.250


# ----------------------------------------------------------------------------------------------------
# The physical episode: a schedule of grasps and the scene state as a pure function of time.


@dataclass(frozen=True)
class Grasp:
    """One approach -> close -> squeeze -> hold -> release -> retreat of one object."""

    shape: str
    color_rgb: tuple[int, int, int]
    size_m: float  # extent across the gripper (between the fingers)
    length_m: float  # extent along the finger
    depth_cells: float  # contact extent across the pad (12 axis); wider objects are taller, so it is visible
    along_u: float  # object centre along the pad, 0 = fingertip .. 1 = pad end
    offset0_m: float  # lateral offset from the gripper centre before the fingers push it; < 0 = left
    compression_m: float  # how far the fingers close past first contact of both fingers
    peak_pressure: float  # pressure level at full squeeze, before the left/right asymmetry
    flat_side: int  # triangle only: which finger meets its flat side (-1 left, +1 right)
    visible_s: tuple[float, float]  # the object is in view (and this grasp is active) in [t0, t1)
    approach_s: float  # start of the approach
    close_s: float  # fingers start closing
    touch_s: float  # width reaches size_m (both fingers touch)
    squeezed_s: float  # full squeeze reached
    release_s: float  # fingers start opening
    open_s: float  # fingers fully open again
    retreat_s: float  # object back at the far position


@dataclass(frozen=True)
class EpisodePlan:
    """Everything physical about one episode, drawn from the seed; times relative to ``clock_s``."""

    index: int
    clock_s: float  # host clock of physical time 0
    duration_s: float
    grasps: tuple[Grasp, ...]
    pose_knots_s: np.ndarray  # (K,)
    pose_knots_pos: np.ndarray  # (K, 3) end-effector position, m
    pose_knots_rpy: np.ndarray  # (K, 3) xyz Euler angles, rad
    wobble: np.ndarray  # (3, 3) amplitude, frequency, phase of a small position wobble per axis
    stream_spans_s: dict[str, tuple[float, float]]  # rgb/left/right/robot physical start and end
    aruco_ids: np.ndarray  # (n_tags,)
    aruco_centers: np.ndarray  # (n_tags, 2) square units (u, v), at rest


def _ease(t: np.ndarray, knots_t: np.ndarray, knots_v: np.ndarray) -> np.ndarray:
    """Smoothstep interpolation between knots (C1, no overshoot); constant outside; knots_v (K,) or (K, D)."""
    t = np.asarray(t, dtype=np.float64)
    knots_v = np.asarray(knots_v, dtype=np.float64)
    seg = np.clip(np.searchsorted(knots_t, t, side="right") - 1, 0, len(knots_t) - 2)
    t0, t1 = knots_t[seg], knots_t[seg + 1]
    a = np.clip((t - t0) / np.maximum(t1 - t0, 1e-12), 0.0, 1.0)
    a = a * a * (3.0 - 2.0 * a)
    if knots_v.ndim == 2:
        a = a[:, None]
    return knots_v[seg] + (knots_v[seg + 1] - knots_v[seg]) * a


def _plan_grasp(rng: np.random.Generator, episode: int, k: int, t0: float, scale: float,
                base: np.ndarray) -> Grasp:
    shape = SHAPES[int(rng.integers(len(SHAPES)))]
    if shape == "cylinder":
        size = rng.uniform(0.026, 0.045)
        length = size
    else:
        size = rng.uniform(0.026, 0.056)
        length = rng.uniform(0.014, 0.036)
    free = (GRIPPER_OPEN_M - size) / 2.0 - 0.004
    # Even episodes start with a centred object, odd ones with a clearly off-centre one, so any dataset of
    # two or more episodes has both; later grasps are random.
    if k == 0:
        magnitude = rng.uniform(0.0, 0.15) if episode % 2 == 0 else rng.uniform(0.55, 0.95)
    else:
        magnitude = rng.uniform(0.0, 0.95)
    offset0 = float(magnitude * free * rng.choice([-1.0, 1.0]))
    d = base * scale
    approach = t0
    close = approach + d[0]
    touch = close + d[1]
    squeezed = touch + d[2]
    release = squeezed + d[3]
    opened = release + d[4]
    retreat = opened + d[5]
    return Grasp(
        shape=shape,
        color_rgb=OBJECT_PALETTE_RGB[int(rng.integers(len(OBJECT_PALETTE_RGB)))],
        size_m=float(size),
        length_m=float(length),
        depth_cells=float(np.clip(6.0 + 6.0 * (size - 0.026) / 0.030, 6.0, 12.0)),
        along_u=float(rng.uniform(0.22, 0.78)),
        offset0_m=offset0,
        compression_m=float(rng.uniform(0.002, 0.006)),
        peak_pressure=float(rng.uniform(0.55, 0.9)),
        flat_side=int(rng.choice([-1, 1])),
        visible_s=(0.0, 0.0),
        approach_s=approach,
        close_s=close,
        touch_s=touch,
        squeezed_s=squeezed,
        release_s=release,
        open_s=opened,
        retreat_s=retreat,
    )


# Phase durations at scale 1 (s): approach, close, squeeze, hold, release, retreat.
_PHASE_BASE_S = np.array([1.0, 0.6, 0.7, 1.4, 0.5, 0.6])


def plan_episode(config: DemoConfig, index: int) -> EpisodePlan:
    """Draw the physical episode ``index``: depends only on seed, index, duration and stream rates."""
    rng = np.random.default_rng([config.seed, index, 0])
    duration = config.duration_s
    n_grasps = 2 if duration >= 6.0 and rng.random() < 0.35 else 1
    bases = [_PHASE_BASE_S * rng.uniform(0.8, 1.2, size=6) for _ in range(n_grasps)]
    lead, tail = 0.10 * duration, 0.06 * duration
    scale = (duration - lead - tail) / float(sum(b.sum() for b in bases))
    grasps: list[Grasp] = []
    t = lead
    for k, base in enumerate(bases):
        g = _plan_grasp(rng, index, k, t, scale, base)
        grasps.append(g)
        t = g.retreat_s
    # Visibility windows tile [0, duration): object k is in view from the end of k-1's retreat.
    edges = [0.0] + [g.retreat_s for g in grasps[:-1]] + [duration]
    grasps = [dataclasses.replace(g, visible_s=(edges[k], edges[k + 1])) for k, g in enumerate(grasps)]

    # End-effector keyframes: fixed start pose (supplement, "Collection Hardware"), descend to each
    # object, lift and carry it during the hold, lower it, release, rise.
    start = np.array([0.40, 0.0, 0.25])
    knots_t, knots_p = [0.0], [start.copy()]
    pos = start.copy()
    for g in grasps:
        dz = rng.uniform(0.05, 0.09)
        low = pos.copy()
        low[2] = start[2] - dz
        low[0] += rng.uniform(-0.015, 0.015)
        knots_t += [g.approach_s, g.close_s]
        knots_p += [pos.copy(), low.copy()]
        hold = g.release_s - g.squeezed_s
        lifted = low + np.array([0.0, 0.0, rng.uniform(0.03, 0.05)])
        carried = lifted.copy()
        carried[1] = float(np.clip(-np.sign(low[1] + 1e-9) * rng.uniform(0.01, 0.04), -0.04, 0.04))
        placed = carried - np.array([0.0, 0.0, lifted[2] - low[2] - 0.005])
        knots_t += [g.squeezed_s, g.squeezed_s + hold / 3, g.squeezed_s + 2 * hold / 3, g.release_s]
        knots_p += [low.copy(), lifted, carried, placed]
        pos = placed.copy()
        pos[2] = start[2]
        knots_t += [g.open_s, g.retreat_s]
        knots_p += [placed.copy(), pos.copy()]
    knots_t.append(duration)
    knots_p.append(pos.copy())
    # Consecutive grasps share a knot time (one's retreat end is the next one's approach start): keep one.
    keep = np.concatenate([[True], np.diff(knots_t) > 1e-9])
    knots_t_arr = np.array(knots_t)[keep]
    knots_p_arr = np.array(knots_p)[keep]
    # Orientation: gripper pointing down, small tilts and a yaw that follows the carrying motion.
    rpy = np.zeros_like(knots_p_arr)
    rpy[:, 0] = np.pi - 0.45 + rng.uniform(-0.05, 0.05, size=len(knots_t_arr))
    rpy[:, 1] = rng.uniform(-0.06, 0.06, size=len(knots_t_arr))
    rpy[:, 2] = 0.2 + 2.0 * knots_p_arr[:, 1] + rng.uniform(-0.03, 0.03, size=len(knots_t_arr))
    wobble = np.stack([rng.uniform(0.0005, 0.002, 3), rng.uniform(0.3, 1.2, 3), rng.uniform(0, 2 * np.pi, 3)])

    ragged = min(0.2, 0.05 * duration)
    spans = {name: (float(rng.uniform(0.0, ragged)), float(duration - rng.uniform(0.0, ragged)))
             for name in ("rgb", "left", "right", "robot")}
    n_tags = int(rng.integers(1, 3))
    ids = rng.choice(50, size=n_tags, replace=False).astype(np.int64)
    sides = rng.permutation([0.25, 0.75])[:n_tags]
    centers = np.stack([sides + rng.uniform(-0.015, 0.015, n_tags), rng.uniform(0.16, 0.18, n_tags)], axis=1)
    clock = HOST_CLOCK_BASE_S + EPISODE_CLOCK_SPACING_S * index + float(rng.uniform(0.0, 1.0))
    return EpisodePlan(
        index=index, clock_s=clock, duration_s=duration, grasps=tuple(grasps),
        pose_knots_s=knots_t_arr, pose_knots_pos=knots_p_arr, pose_knots_rpy=rpy, wobble=wobble,
        stream_spans_s=spans, aruco_ids=ids, aruco_centers=centers,
    )


def scene_state(plan: EpisodePlan, t: np.ndarray) -> dict[str, np.ndarray]:
    """The true scene at physical times ``t`` (s from the episode start): a pure, vectorised function.

    Keys: gripper_width (m), grasp_index (active object, int), object_offset_m (lateral, < 0 = left),
    object_u (centre along the pad, 0 fingertip .. 1 pad end), object_scale (1 = at the fingers),
    object_length_m (extent along the finger, grows while squeezed),
    squeeze (0..1, compression past both-finger contact / the grasp's maximum), left_contact,
    right_contact (bool), left_pressure, right_pressure (peak level of each pad's contact blob).
    """
    t = np.asarray(t, dtype=np.float64)
    grasp_index = np.zeros(t.shape, dtype=np.int64)
    for k, g in enumerate(plan.grasps):
        grasp_index[(t >= g.visible_s[0])] = k
    knots_t, knots_w = [0.0], [GRIPPER_OPEN_M]
    for g in plan.grasps:
        knots_t += [g.close_s, g.touch_s, g.squeezed_s, g.release_s, g.open_s]
        knots_w += [GRIPPER_OPEN_M, g.size_m, g.size_m - g.compression_m, g.size_m - g.compression_m,
                    GRIPPER_OPEN_M]
    knots_t.append(plan.duration_s + 1.0)
    knots_w.append(GRIPPER_OPEN_M)
    width = _ease(t, np.array(knots_t), np.array(knots_w))

    size = np.array([g.size_m for g in plan.grasps])[grasp_index]
    comp = np.array([g.compression_m for g in plan.grasps])[grasp_index]
    offset0 = np.array([g.offset0_m for g in plan.grasps])[grasp_index]
    squeezed_s = np.array([g.squeezed_s for g in plan.grasps])[grasp_index]
    # The fingers push an off-centre object towards the centre; after full squeeze it stays centred.
    width_eff = np.where(t < squeezed_s, width, size - comp)
    slack = np.maximum(width_eff - size, 0.0) / 2.0
    offset = np.clip(offset0, -slack, slack)
    left_gap = offset - size / 2 + width / 2
    right_gap = width / 2 - offset - size / 2
    at_fingers = np.zeros(t.shape, dtype=bool)
    u = np.empty(t.shape)
    obj_scale = np.empty(t.shape)
    for k, g in enumerate(plan.grasps):
        sel = grasp_index == k
        kt = np.array([g.visible_s[0] - 1.0, g.approach_s, g.close_s, g.open_s, g.retreat_s,
                       plan.duration_s + 1.0])
        ku = np.array([FAR_U, FAR_U, g.along_u, g.along_u, FAR_U, FAR_U])
        ks = np.array([FAR_SCALE, FAR_SCALE, 1.0, 1.0, FAR_SCALE, FAR_SCALE])
        u[sel] = _ease(t[sel], kt, ku)
        obj_scale[sel] = _ease(t[sel], kt, ks)
        at_fingers[sel] = (t[sel] >= g.close_s) & (t[sel] <= g.open_s)
    left_contact = at_fingers & (left_gap <= 1e-7)
    right_contact = at_fingers & (right_gap <= 1e-7)
    squeeze = np.clip((size - width) / comp, 0.0, 1.0) * (left_contact & right_contact)
    # A squeezed object bulges along the finger (area kept): the visible cue of how hard it is pressed.
    length = np.array([g.length_m for g in plan.grasps])[grasp_index]
    length = length * size / np.clip(width, 0.5 * size, size)
    peak = np.array([g.peak_pressure for g in plan.grasps])[grasp_index]
    free = (GRIPPER_OPEN_M - size) / 2.0 - 0.004
    asym = np.abs(offset0) / free  # the finger nearer to the object presses harder (and touches first)
    touch_level = 0.12
    level = (touch_level + (peak - touch_level) * squeeze) * (1.0 + 0.03 * np.sin(2 * np.pi * 1.3 * t))
    left_near = offset0 < 0
    left_pressure = np.where(left_contact, level * np.where(left_near, 1 + 0.3 * asym, 1 - 0.3 * asym), 0.0)
    right_pressure = np.where(right_contact, level * np.where(left_near, 1 - 0.3 * asym, 1 + 0.3 * asym), 0.0)
    return {
        "gripper_width": width,
        "grasp_index": grasp_index,
        "object_offset_m": offset,
        "object_u": u,
        "object_scale": obj_scale,
        "squeeze": squeeze,
        "object_length_m": length,
        "left_contact": left_contact,
        "right_contact": right_contact,
        "left_pressure": np.minimum(left_pressure, 1.0),
        "right_pressure": np.minimum(right_pressure, 1.0),
    }


def robot_pose(plan: EpisodePlan, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """End-effector position (m, (N, 3)) and rotation vector (rad, (N, 3)) at physical times ``t``."""
    pos = _ease(t, plan.pose_knots_s, plan.pose_knots_pos)
    amp, freq, phase = plan.wobble
    pos = pos + amp * np.sin(2 * np.pi * freq * np.asarray(t)[:, None] + phase)
    rpy = _ease(t, plan.pose_knots_s, plan.pose_knots_rpy)
    rotvec = Rotation.from_euler("xyz", rpy).as_rotvec()
    return pos, rotvec


def _pad_footprint(plan: EpisodePlan, state: dict[str, np.ndarray], side: int) -> np.ndarray:
    """Noise-free pad images (N, 12, 32) for finger ``side`` (-1 left, +1 right)."""
    n = len(state["gripper_width"])
    gi = state["grasp_index"]
    sq = state["squeeze"]
    g_len = state["object_length_m"] / PAD_LENGTH_M * PAD_COLS
    shape = np.array([SHAPES.index(g.shape) for g in plan.grasps])[gi]
    flat = np.array([g.flat_side for g in plan.grasps])[gi] == side
    along = np.where(shape == 0, g_len,  # box: the flat face's full (bulged) length
                     np.where(shape == 1, 2.0 + 4.0 * sq,  # cylinder: a line contact that widens
                              np.where(flat, g_len, 1.5 + 3.0 * sq)))  # triangle: face or apex
    across = np.array([g.depth_cells for g in plan.grasps])[gi] + 0.5 * sq
    c_across = np.full(n, PAD_ROWS / 2)
    c_along = state["object_u"] * PAD_COLS
    level = state["left_pressure" if side < 0 else "right_pressure"]
    cols = np.arange(PAD_COLS) + 0.5
    rows = np.arange(PAD_ROWS) + 0.5
    tau = 0.6

    def soft_box(x: np.ndarray, centre: np.ndarray, extent: np.ndarray) -> np.ndarray:
        lo, hi = (centre - extent / 2)[:, None], (centre + extent / 2)[:, None]
        return 1.0 / (1.0 + np.exp(-(x[None] - lo) / tau)) / (1.0 + np.exp(-(hi - x[None]) / tau))

    f_along = soft_box(cols, c_along, along)
    f_across = soft_box(rows, c_across, across)
    out = level[:, None, None] * f_across[:, :, None] * f_along[:, None, :]
    return out.reshape(n, PAD_ROWS, PAD_COLS)


def video_rate(fps: float) -> Fraction:
    """The exact frame rate written into the MP4 (59.94 becomes 60000/1001); frame k lies at k / rate."""
    return Fraction(fps).limit_denominator(1001)


def _sample_times(rng: np.random.Generator, span: tuple[float, float], hz: float,
                  jitter: float) -> np.ndarray:
    """Physical sample times in ``span`` at ``hz`` with relative period jitter ``jitter``."""
    n_max = int((span[1] - span[0]) * hz * 1.5) + 4
    periods = np.clip(1.0 + jitter * rng.standard_normal(n_max), 0.5, 1.5) / hz
    times = span[0] + np.concatenate([[0.0], np.cumsum(periods[:-1])])
    return times[times <= span[1]]


@dataclass(frozen=True)
class PhysicalEpisode:
    """The sampled physical streams of one episode (times relative to plan.clock_s, latency-free)."""

    plan: EpisodePlan
    rgb_t: np.ndarray
    rgb_receive_jitter_s: np.ndarray
    left_t: np.ndarray
    left: np.ndarray  # (T_l, 12, 32) float32
    right_t: np.ndarray
    right: np.ndarray
    robot_t: np.ndarray
    robot_pos: np.ndarray
    robot_rotvec: np.ndarray
    robot_width: np.ndarray
    dropout_s: tuple[float, float] | None
    dropout_pads: str  # "", "left", "right" or "both"


def sample_episode(config: DemoConfig, index: int) -> PhysicalEpisode:
    """Plan and sample episode ``index``: bit-identical for the same seed whatever the file formats."""
    plan = plan_episode(config, index)
    rng = np.random.default_rng([config.seed, index, 1])
    spans = plan.stream_spans_s
    frame_rate = float(video_rate(config.fps))
    n_frames = int(np.floor((spans["rgb"][1] - spans["rgb"][0]) * frame_rate))
    rgb_t = spans["rgb"][0] + np.arange(n_frames) / frame_rate
    rgb_jitter = 0.0003 * rng.standard_normal(n_frames)
    robot_t = _sample_times(rng, spans["robot"], config.robot_hz, 0.02)
    pads = {}
    for name, side in (("left", -1), ("right", 1)):
        t = _sample_times(rng, spans[name], config.tactile_hz, 0.12)
        clean = _pad_footprint(plan, scene_state(plan, t), side)
        gain = rng.uniform(0.9, 1.1, size=(PAD_ROWS, PAD_COLS))  # fixed per-cell sensor gain
        noise = np.minimum(np.abs(rng.standard_normal(clean.shape)) * 0.002, 0.02)
        pads[name] = (t, np.round(np.clip(clean * gain + noise, 0.0, 1.0), 4).astype(np.float32))
    dropout_s, dropout_pads = None, ""
    if index in config.dropout_episodes:
        drop_rng = np.random.default_rng([config.seed, index, 2])
        start = float(drop_rng.uniform(0.4, 0.6) * plan.duration_s)
        dropout_s = (start, start + DROPOUT_S)
        dropout_pads = str(drop_rng.choice(["left", "right", "both"]))
        for name in ("left", "right"):
            if dropout_pads in (name, "both"):
                t, v = pads[name]
                keep = (t < dropout_s[0]) | (t >= dropout_s[1])
                pads[name] = (t[keep], v[keep])
    pos, rotvec = robot_pose(plan, robot_t)
    width = scene_state(plan, robot_t)["gripper_width"]
    return PhysicalEpisode(
        plan=plan, rgb_t=rgb_t, rgb_receive_jitter_s=rgb_jitter,
        left_t=pads["left"][0], left=pads["left"][1], right_t=pads["right"][0], right=pads["right"][1],
        robot_t=robot_t, robot_pos=pos, robot_rotvec=rotvec, robot_width=width,
        dropout_s=dropout_s, dropout_pads=dropout_pads,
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


def _smudge_alpha(width: int, height: int) -> tuple[tuple[slice, slice], np.ndarray, np.ndarray]:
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


def _render_frames(episode: PhysicalEpisode, config: DemoConfig) -> Iterator[np.ndarray]:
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
    region, alpha, _ = _smudge_alpha(w, h)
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


def _check_config(config: DemoConfig) -> str:
    """Validate ``config``; returns the PyAV encoder name for the codec."""
    if config.n_episodes < 1:
        raise ConfigError(f"n_episodes must be >= 1, got {config.n_episodes}")
    if not config.duration_s >= 1.0:
        raise ConfigError(f"duration_s must be >= 1.0 s (one grasp needs time), got {config.duration_s}")
    if config.width < 64 or config.height < 64 or config.width % 2 or config.height % 2:
        raise ConfigError("width and height must be even and >= 64 (yuv420p), "
                          f"got {config.width}x{config.height}")
    for name in ("fps", "tactile_hz", "robot_hz"):
        if not getattr(config, name) > 0:
            raise ConfigError(f"{name} must be > 0, got {getattr(config, name)}")
    for name in ("rgb_latency_s", "tactile_latency_s", "robot_latency_s", "right_pad_latency_s"):
        if not getattr(config, name) >= 0:
            raise ConfigError(f"{name} must be >= 0, got {getattr(config, name)}")
    if config.tactile_format not in ("json", "npz"):
        raise ConfigError(f"tactile_format must be 'json' or 'npz', got {config.tactile_format!r}")
    if config.robot_format not in ("csv", "npz"):
        raise ConfigError(f"robot_format must be 'csv' or 'npz', got {config.robot_format!r}")
    for name in ("dropout_episodes", "shared_tactile_episodes"):
        bad = [i for i in getattr(config, name) if not 0 <= i < config.n_episodes]
        if bad:
            raise ConfigError(f"{name} {bad} are outside 0..{config.n_episodes - 1}")
    if config.clock not in ("timestamps", "meta", "timecode", "qr"):
        raise ConfigError(f"clock must be timestamps, meta, timecode or qr, got {config.clock!r}")
    if config.qr_text not in ("epoch", "iso"):
        raise ConfigError(f"qr_text must be 'epoch' or 'iso', got {config.qr_text!r}")
    if config.shared_tactile_episodes and config.tactile_format != "json":
        raise ConfigError("a session's shared tactile bag is a tactile.json: use tactile_format 'json'")
    encoders = {"h264": ("libx264", "h264"), "hevc": ("libx265", "hevc")}
    if config.codec not in encoders:
        raise ConfigError(f"codec must be 'h264' or 'hevc', got {config.codec!r}")
    for name in encoders[config.codec]:
        try:
            av.codec.Codec(name, "w")
        except Exception:  # noqa: BLE001 - PyAV raises different errors for unknown and decoder-only codecs
            continue
        return name
    raise ConfigError(f"this PyAV build has no {config.codec} encoder",
                      hint="use --codec h264, or install a PyAV wheel with libx264/libx265")


def _write_video(path: Path, frames: Iterable[np.ndarray], config: DemoConfig, encoder: str,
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


@dataclass(frozen=True)
class VideoClockTags:
    """What a GoPro writes into its MP4 for the timecode clock (UMI's timecode_util reads it)."""

    timecode: str  # HH:MM:SS:FF of the first frame, frames counted at the rounded rate
    creation_time: str  # ISO-8601 UTC; its date is the timecode's day


def timecode_tags(first_frame_camera_s: float, fps: float) -> tuple[VideoClockTags, float]:
    """The timecode tags of a video whose first frame the camera clock puts at ``first_frame_camera_s``,
    and the camera time they really encode (the frame grid since midnight: at most half a frame off).

    The inverse of UMI's ``timecode_to_seconds``: seconds since midnight = frames / real rate, the
    frames written as HH:MM:SS:FF at the rounded rate (59.94 fps counts 60 a second).
    """
    rate = video_rate(fps)
    midnight = float(np.floor(first_frame_camera_s / 86400.0) * 86400.0)
    frames = int(round((first_frame_camera_s - midnight) * rate))
    per_second = round(rate)
    seconds, frame = divmod(frames, per_second)
    hours, rest = divmod(seconds, 3600)
    timecode = f"{hours:02d}:{rest // 60:02d}:{rest % 60:02d}:{frame:02d}"
    exact = midnight + float(frames / rate)
    created = utc_text(exact)
    return VideoClockTags(timecode, created), exact


QR_FRAMES_S = 0.5
"""How long the QR clock is filmed at the start of a ``clock="qr"`` episode."""


def _with_qr_clock(frames: Iterable[np.ndarray], shown_s: np.ndarray,
                   config: DemoConfig) -> Iterator[np.ndarray]:
    """The frames, the first :data:`QR_FRAMES_S` seconds showing a phone with the host time as a QR."""
    encoder = cv2.QRCodeEncoder.create()
    n_qr = max(3, int(round(QR_FRAMES_S * config.fps)))
    for k, frame in enumerate(frames):
        if k < n_qr:
            text = f"{shown_s[k]:.6f}" if config.qr_text == "epoch" else utc_text(float(shown_s[k]))
            code = encoder.encode(text)
            side = int(min(config.width, config.height) * 0.8)
            scale = max(1, side // (code.shape[0] + 4))
            big = cv2.resize(np.pad(code, 2, constant_values=255), None, fx=scale, fy=scale,
                             interpolation=cv2.INTER_NEAREST)
            y0, x0 = (config.height - big.shape[0]) // 2, (config.width - big.shape[1]) // 2
            frame = frame.copy()
            frame[y0:y0 + big.shape[0], x0:x0 + big.shape[1]] = big[..., None]
        yield frame


@dataclass(frozen=True)
class _HostClock:
    """Where an episode's physical time 0 lies on the host clock, and what the video carries."""

    clock_s: float
    video_tags: VideoClockTags | None = None


def _host_clock(episode: PhysicalEpisode, config: DemoConfig) -> _HostClock:
    """The host clock of the episode; for a timecode, moved (< half a frame) so that the first frame
    lies on the camera's frame grid, as a real camera's timecode does."""
    clock = episode.plan.clock_s
    if config.frame_clock != "timecode":
        return _HostClock(clock)
    camera_first = clock + float(episode.rgb_t[0]) - config.camera_clock_offset_s
    tags, exact = timecode_tags(camera_first, config.fps)
    return _HostClock(clock + (exact - camera_first), tags)


def _write_episode(folder: Path, episode: PhysicalEpisode, config: DemoConfig, encoder: str,
                   shared_bag: dict[str, list] | None = None) -> None:
    """One episode folder; with ``shared_bag`` its pads go into the session's bag instead."""
    folder.mkdir()
    host = _host_clock(episode, config)
    clock = host.clock_s
    frames = _render_frames(episode, config)
    if config.frame_clock == "qr":
        frames = _with_qr_clock(frames, clock + episode.rgb_t - config.qr_latency_s, config)
    n = _write_video(folder / "rgb.mp4", frames, config, encoder, host.video_tags)
    if n != len(episode.rgb_t):  # a bug, not a user error
        raise RuntimeError(f"wrote {n} frames, expected {len(episode.rgb_t)}")
    rgb_rx = clock + episode.rgb_t + config.rgb_latency_s
    if config.frame_clock == "timestamps":
        np.save(folder / "rgb_timestamps.npy", rgb_rx + episode.rgb_receive_jitter_s)
    left_rx = clock + episode.left_t + config.tactile_latency_s
    right_rx = clock + episode.right_t + config.right_pad_latency_s
    if shared_bag is not None:
        shared_bag[TACTILE_TOPICS[0]].append((left_rx, episode.left))
        shared_bag[TACTILE_TOPICS[1]].append((right_rx, episode.right))
    elif config.tactile_format == "json":
        doc = {TACTILE_TOPICS[0]: _pad_topic(left_rx, episode.left, config),
               TACTILE_TOPICS[1]: _pad_topic(right_rx, episode.right, config)}
        (folder / "tactile.json").write_text(json.dumps(doc))
    else:
        np.savez(folder / "tactile.npz", left_times=left_rx, left=episode.left,
                 right_times=right_rx, right=episode.right)
    _write_robot(folder, clock + episode.robot_t + config.robot_latency_s, episode, config)
    _write_meta(folder, float(rgb_rx[0]), config)
    _write_truth(folder / "truth.npz", episode, config, clock)


TACTILE_TOPICS = ("topic:/tactile_input_left", "topic:/tactile_input_right")


def _pad_topic(times: np.ndarray, values: np.ndarray, config: DemoConfig) -> dict[str, list]:
    rows = values.reshape(len(times), -1).astype(np.float64).round(4)
    stamps = [utc_text(float(t)) for t in times] if config.iso_times else times.tolist()
    return {"times": stamps, "values": rows.tolist()}


def _write_session_bag(path: Path, bag: dict[str, list], config: DemoConfig) -> None:
    """The session's one tactile bag (Touch-in-the-Wild records one per session), in time order."""
    doc = {}
    for topic, parts in bag.items():
        times = np.concatenate([t for t, _ in parts])
        values = np.concatenate([v for _, v in parts])
        order = np.argsort(times, kind="stable")
        doc[topic] = _pad_topic(times[order], values[order], config)
    path.write_text(json.dumps(doc))


def _write_robot(folder: Path, robot_rx: np.ndarray, episode: PhysicalEpisode, config: DemoConfig) -> None:
    if config.robot_format == "csv":
        table = np.column_stack([robot_rx, episode.robot_pos, episode.robot_rotvec, episode.robot_width])
        np.savetxt(folder / "robot.csv", table, fmt="%.17g", delimiter=",",
                   header="timestamp,x,y,z,rx,ry,rz,gripper_width", comments="")
    else:
        np.savez(folder / "robot.npz", timestamp=robot_rx, eef_pos=episode.robot_pos,
                 eef_rot_axis_angle=episode.robot_rotvec, gripper_width=episode.robot_width)


def _write_meta(folder: Path, first_frame_rx: float, config: DemoConfig) -> None:
    meta: dict[str, object] = {}
    if config.frame_clock in ("timestamps", "meta"):
        meta["video_start_time"] = first_frame_rx
    # Latencies go into meta.json only when they differ from the paper's, so that a `felt sync` latency
    # flag is not silently overridden by the per-episode file. A clock read from the video gives capture
    # times: there is no RGB streaming latency to write.
    latencies = [("tactile_latency_s", TACTILE_LATENCY_S), ("robot_latency_s", ROBOT_LATENCY_S)]
    if config.frame_clock in ("timestamps", "meta"):
        latencies.insert(0, ("rgb_latency_s", RGB_LATENCY_S))
    for key, paper in latencies:
        if getattr(config, key) != paper:
            meta[key] = getattr(config, key)
    if config.frame_clock == "timecode" and config.camera_clock_offset_s:
        meta["camera_clock_offset_s"] = config.camera_clock_offset_s
    if config.frame_clock == "qr" and config.qr_latency_s != QR_LATENCY_S:
        meta["qr_latency_s"] = config.qr_latency_s
    if config.with_mask:
        _, _, mask = _smudge_alpha(config.width, config.height)
        cv2.imwrite(str(folder / "mask.png"), mask)
        meta["mask"] = "mask.png"
    (folder / "meta.json").write_text(json.dumps(meta, indent=2) + "\n")


def _write_truth(path: Path, episode: PhysicalEpisode, config: DemoConfig, clock: float) -> None:
    plan = episode.plan
    grid = np.arange(0.0, plan.duration_s, 1.0 / TRUTH_HZ)
    state = scene_state(plan, grid)
    eef_pos, eef_rotvec = robot_pose(plan, grid)
    left_state = scene_state(plan, episode.left_t)
    right_state = scene_state(plan, episode.right_t)
    region, _, _ = _smudge_alpha(config.width, config.height)
    np.savez(
        path,
        time=clock + grid,
        **{key: value for key, value in state.items()},
        eef_pos=eef_pos,
        eef_rot_axis_angle=eef_rotvec,
        rgb_time=clock + episode.rgb_t,
        left_time=clock + episode.left_t,
        right_time=clock + episode.right_t,
        robot_time=clock + episode.robot_t,
        left_sample_contact=left_state["left_contact"],
        right_sample_contact=right_state["right_contact"],
        left_sample_pressure=left_state["left_pressure"],
        right_sample_pressure=right_state["right_pressure"],
        latency_s=np.array([config.rgb_latency_s, config.tactile_latency_s, config.robot_latency_s]),
        right_pad_latency_s=np.array(config.right_pad_latency_s),
        grasp_shapes=np.array([g.shape for g in plan.grasps]),
        grasp_size_m=np.array([g.size_m for g in plan.grasps]),
        grasp_length_m=np.array([g.length_m for g in plan.grasps]),
        grasp_offset0_m=np.array([g.offset0_m for g in plan.grasps]),
        grasp_along_u=np.array([g.along_u for g in plan.grasps]),
        grasp_times=clock + np.array([[g.close_s, g.touch_s, g.squeezed_s, g.release_s, g.open_s]
                                      for g in plan.grasps]),
        aruco_ids=plan.aruco_ids,
        aruco_centers=plan.aruco_centers,
        smudge_box_px=np.array([region[1].start, region[0].start, region[1].stop, region[0].stop]),
        dropout_time=(clock + np.array(episode.dropout_s)) if episode.dropout_s else np.zeros(0),
        dropout_pads=np.array(episode.dropout_pads),
        config_json=np.array(json.dumps(dataclasses.asdict(config))),
    )


def generate_raw_dataset(out_dir: Path, config: DemoConfig = DemoConfig(), *, overwrite: bool = False,
                         progress: Callable[[int, int], None] | None = None) -> list[Path]:
    """Writes the episodes, returns the episode folders. Refuses an existing non-empty out_dir unless
    overwrite.

    The dataset is written into a hidden sibling folder and moved into place at the end, so an
    interrupted run leaves no half-written dataset at ``out_dir``. ``overwrite`` only replaces a folder
    that holds nothing but ``episode_*`` folders (a dataset this function wrote). ``progress(done,
    total)`` is called after each episode.
    """
    out_dir = Path(out_dir)
    encoder = _check_config(config)
    if out_dir.exists():
        if not out_dir.is_dir():
            raise ConfigError("exists and is not a folder", path=out_dir)
        entries = list(out_dir.iterdir())
        if entries and not overwrite:
            raise ConfigError("folder is not empty", path=out_dir, hint="pass --overwrite to replace it")
        foreign = [e.name for e in entries
                   if not (e.is_dir() and _EPISODE_NAME.match(e.name)) and e.name != "tactile.json"]
        if foreign:
            raise ConfigError(f"refusing to overwrite: holds {foreign[:3]}, not only episode_* folders",
                              path=out_dir)
    digits = max(3, len(str(config.n_episodes - 1)))
    try:
        out_dir.parent.mkdir(parents=True, exist_ok=True)
        partial = Path(tempfile.mkdtemp(prefix=f".{out_dir.name}.partial-", dir=out_dir.parent))
    except OSError as exc:
        raise FeltError(f"cannot create the dataset here: {exc.strerror}", path=out_dir.parent) from exc
    try:
        names = []
        bag: dict[str, list] = {topic: [] for topic in TACTILE_TOPICS}
        for i in range(config.n_episodes):
            name = f"episode_{i:0{digits}d}"
            shared = bag if i in config.shared_tactile_episodes else None
            _write_episode(partial / name, sample_episode(config, i), config, encoder, shared)
            names.append(name)
            if progress is not None:
                progress(i + 1, config.n_episodes)
        if config.shared_tactile_episodes:
            _write_session_bag(partial / "tactile.json", bag, config)
        if out_dir.exists():  # swap by renames, so the old dataset is never half-deleted in place
            old = partial.with_name(partial.name + "-old")
            os.replace(out_dir, old)
            os.replace(partial, out_dir)
            shutil.rmtree(old, ignore_errors=True)
        else:
            os.replace(partial, out_dir)
    except OSError as exc:  # disk full, permissions: a user problem, and nothing half-written stays
        shutil.rmtree(partial, ignore_errors=True)
        raise FeltError(f"could not write the dataset: {exc.strerror or exc}",
                        path=exc.filename or out_dir) from exc
    except BaseException:
        shutil.rmtree(partial, ignore_errors=True)
        raise
    return [out_dir / name for name in names]
