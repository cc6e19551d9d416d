"""The example dataset's physical episodes: a schedule of grasps, the scene state as a pure function of
time, and the sampled (latency-free) RGB, tactile and robot streams. Nothing here knows a file format:
the same seed gives bit-identical streams whatever the formats, resolution or codec.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from fractions import Fraction

import cv2
import numpy as np
from scipy.spatial.transform import Rotation

from feltcli.raw.demo_config import (
    DROPOUT_S,
    EPISODE_CLOCK_SPACING_S,
    PAD_COLS,
    PAD_ROWS,
    DemoConfig,
)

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
    across_row: float = PAD_ROWS / 2  # contact centre across the pad (12 axis); off_centre_touch: an edge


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
    pressure: str = "width"  # DemoConfig.pressure: how the pads' pressure follows the width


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
    """Draw the physical episode ``index``: depends only on seed, index, duration and stream rates
    (and its host clock on ``host_clock_base_s``)."""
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
    if config.off_centre_touch:
        grasps = [_off_centre(g) for g in grasps]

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
    clock = config.host_clock_base_s + EPISODE_CLOCK_SPACING_S * index + float(rng.uniform(0.0, 1.0))
    plan = EpisodePlan(
        index=index, clock_s=clock, duration_s=duration, grasps=tuple(grasps),
        pose_knots_s=knots_t_arr, pose_knots_pos=knots_p_arr, pose_knots_rpy=rpy, wobble=wobble,
        stream_spans_s=spans, aruco_ids=ids, aruco_centers=centers, pressure=config.pressure,
    )
    return _already_grasping(plan) if config.start_grasping else plan


def _off_centre(g: Grasp) -> Grasp:
    """The object far to one side (the near pad touches, and pushes, well before the other) and
    against the pads' top edge (the contact starts at an off-centre row)."""
    free = (GRIPPER_OPEN_M - g.size_m) / 2.0 - 0.004
    return dataclasses.replace(g, offset0_m=float(np.copysign(0.95 * free, g.offset0_m)), across_row=2.5)


_GRASP_TIMES = ("approach_s", "close_s", "touch_s", "squeezed_s", "release_s", "open_s", "retreat_s")


def _already_grasping(plan: EpisodePlan) -> EpisodePlan:
    """The same episode, started a third into its first hold: the take never sees that object's
    closing (its first contact has no onset)."""
    first = plan.grasps[0]
    shift = first.squeezed_s + 0.3 * (first.release_s - first.squeezed_s)
    grasps = tuple(
        dataclasses.replace(g, visible_s=(g.visible_s[0] - shift, g.visible_s[1] - shift),
                            **{name: getattr(g, name) - shift for name in _GRASP_TIMES})
        for g in plan.grasps
    )
    return dataclasses.replace(plan, grasps=grasps, pose_knots_s=plan.pose_knots_s - shift)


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
    knots_t, knots_w = [min(0.0, plan.grasps[0].close_s) - 1.0], [GRIPPER_OPEN_M]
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
    felt = _felt_squeeze(plan, t, squeeze, grasp_index)
    level = (touch_level + (peak - touch_level) * felt) * (1.0 + 0.03 * np.sin(2 * np.pi * 1.3 * t))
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


def _felt_squeeze(plan: EpisodePlan, t: np.ndarray, squeeze: np.ndarray,
                  grasp_index: np.ndarray) -> np.ndarray:
    """The squeeze the pads feel: the compression itself (``width``), or a pressure that is no
    function of the width: ``hysteresis`` (the pads let go late, higher while opening than while
    closing at the same width), ``compliant`` (the object yields: pressure creeps up while the width
    holds still, and the opening starts from there)."""
    if plan.pressure == "width":
        return squeeze
    release = np.array([g.release_s for g in plan.grasps])[grasp_index]
    if plan.pressure == "hysteresis":
        return np.where(t >= release, squeeze**0.35, squeeze)
    squeezed = np.array([g.squeezed_s for g in plan.grasps])[grasp_index]
    held = np.clip(t, squeezed, release) - squeezed
    return squeeze * (1.0 + 0.5 * (1.0 - np.exp(-held / 0.6)))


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
    c_across = np.array([g.across_row for g in plan.grasps])[gi]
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


def _peak_normalised(values: np.ndarray) -> np.ndarray:
    """Each contact frame (peak above the noise) divided by its peak, as Touch-in-the-Wild's driver
    writes it: every contact frame peaks at exactly 1.0 and absolute pressure is lost."""
    peak = values.reshape(len(values), -1).max(axis=1)
    contact = peak > 0.05  # the noise stays under 0.02
    out = values.copy()
    out[contact] = np.round(values[contact] / peak[contact, None, None], 4)
    return out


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
        values = np.round(np.clip(clean * gain + noise, 0.0, 1.0), 4).astype(np.float32)
        pads[name] = (t, _peak_normalised(values) if config.normalised_tactile else values)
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

