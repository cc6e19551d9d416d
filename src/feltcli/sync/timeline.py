"""Timestamp alignment of one demonstration: pure numpy, no files.

The rules are the paper's supplement, "Timestamp Alignment and Sensor Synchronization":

- every stream's received times are corrected by subtracting that stream's capture latency
  (RGB 0.315 s, GoPro→HDMI, calibrated with a QR-code timing procedure; tactile 20 ms; robot 1 ms);
- RGB frames are the reference timeline, trimmed to the span every other stream covers;
- each pad's tactile sample is the one *nearest* in corrected time to the frame (at an exact tie,
  the earlier sample);
- robot state is resampled at the frame times, linearly for position and gripper width and by
  spherical linear interpolation for orientation, never extrapolated;
- an episode whose largest frame-to-tactile gap exceeds 100 ms is excluded;
- the same rule holds for the robot log: a frame is interpolated only between robot samples at most
  ``max_robot_gap_s`` (100 ms) apart, and a frame inside a wider hole excludes the episode (never
  invent data: a straight line through a hole is a trajectory nobody performed).

Problems in the streams (no samples, NaN or infinite stamps, stamps that go backwards or repeat,
streams that do not overlap) raise :class:`EpisodeRejected` with a reason a user can act on.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

# the paper's latencies and gap (supplement, "Timestamp Alignment"), also shown by `felt sync --help`
from feltcli.base.defaults import (
    MAX_ROBOT_GAP_S,
    MAX_TACTILE_GAP_S,
    RGB_LATENCY_S,
    ROBOT_LATENCY_S,
    TACTILE_LATENCY_S,
)
from feltcli.base.errors import InputError


class EpisodeRejected(InputError):
    """The streams of one episode cannot be synchronized; ``problem`` says why.

    ``stream`` names the stream at fault (one of the names :func:`align_frames` uses), so that the
    caller, which knows the files, can name the file (:func:`feltcli.sync.episode.prepare_episode` does).
    """

    def __init__(self, problem: str, *, stream: str | None = None, **kwargs: object):
        self.stream = stream
        super().__init__(problem, **kwargs)  # type: ignore[arg-type]


@dataclass(frozen=True)
class Alignment:
    """Which frames are kept and which tactile sample each pad contributes to each kept frame.

    Kept frames are the contiguous range ``frame_start:frame_stop`` of the decoded frames.
    """

    frame_start: int
    frame_stop: int
    frame_times: np.ndarray  # (N,) float64 corrected times of the kept frames
    left_index: np.ndarray  # (N,) int64 index into the left pad's samples
    right_index: np.ndarray  # (N,) int64
    left_gap_s: np.ndarray  # (N,) float64 |frame time - matched sample time|
    right_gap_s: np.ndarray  # (N,) float64
    span_s: tuple[float, float]  # corrected-time span covered by every tactile pad and the robot log
    n_frames_total: int

    @property
    def n_frames(self) -> int:
        return self.frame_stop - self.frame_start

    @property
    def max_tactile_gap_s(self) -> float:
        return float(max(self.left_gap_s.max(initial=0.0), self.right_gap_s.max(initial=0.0)))


def corrected_times(received_s: np.ndarray, latency_s: float) -> np.ndarray:
    """Corrected time = received time − latency (each stream lags the physical event by its latency)."""
    return np.asarray(received_s, dtype=np.float64) - float(latency_s)


def check_stream_times(times: np.ndarray, stream: str) -> None:
    """Raise :class:`EpisodeRejected` unless ``times`` is a non-empty, finite, strictly increasing array."""
    times = np.asarray(times)
    if times.ndim != 1:
        raise EpisodeRejected(
            f"{stream}: timestamps have shape {times.shape}, expected one value per sample", stream=stream
        )
    if times.size == 0:
        raise EpisodeRejected(f"{stream}: no samples", stream=stream)
    bad = ~np.isfinite(times)
    if bad.any():
        first = int(np.flatnonzero(bad)[0])
        raise EpisodeRejected(
            f"{stream}: {int(bad.sum())} timestamps are NaN or infinite (first at sample {first})",
            stream=stream,
        )
    steps = np.diff(times)
    if (steps < 0).any():
        i = int(np.flatnonzero(steps < 0)[0])
        raise EpisodeRejected(
            f"{stream}: timestamps go backwards at sample {i + 1} "
            f"({times[i + 1]:.6f} s after {times[i]:.6f} s)",
            stream=stream,
        )
    if (steps == 0).any():
        i = int(np.flatnonzero(steps == 0)[0])
        raise EpisodeRejected(
            f"{stream}: duplicated timestamp {times[i]:.6f} s at samples {i} and {i + 1}", stream=stream
        )


def nearest_samples(sample_times: np.ndarray, query_times: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Index of the sample nearest to each query time and the absolute gap to it.

    ``sample_times`` must be strictly increasing. At an exact tie the earlier sample wins. This is
    nearest-neighbour matching, not "latest sample before the frame".
    """
    samples = np.asarray(sample_times, dtype=np.float64)
    queries = np.asarray(query_times, dtype=np.float64)
    after = np.searchsorted(samples, queries, side="left").clip(0, len(samples) - 1)
    before = (after - 1).clip(0, None)
    gap_after = np.abs(samples[after] - queries)
    gap_before = np.abs(queries - samples[before])
    use_before = gap_before <= gap_after
    index = np.where(use_before, before, after).astype(np.int64)
    return index, np.where(use_before, gap_before, gap_after)


def common_span(streams: Mapping[str, np.ndarray]) -> tuple[float, float]:
    """The corrected-time span every stream covers: latest first sample to earliest last sample.

    Raises :class:`EpisodeRejected` when the streams do not overlap.
    """
    lo = max(float(t[0]) for t in streams.values())
    hi = min(float(t[-1]) for t in streams.values())
    if hi < lo:
        spans = ", ".join(f"{name} [{t[0]:.3f}, {t[-1]:.3f}]" for name, t in streams.items())
        raise EpisodeRejected(f"streams do not overlap in corrected time: {spans}")
    return lo, hi


def align_frames(
    frame_received_s: np.ndarray,
    left_received_s: np.ndarray,
    right_received_s: np.ndarray,
    robot_received_s: np.ndarray,
    *,
    rgb_latency_s: float = RGB_LATENCY_S,
    tactile_latency_s: float = TACTILE_LATENCY_S,
    robot_latency_s: float = ROBOT_LATENCY_S,
    max_tactile_gap_s: float = MAX_TACTILE_GAP_S,
    max_robot_gap_s: float = MAX_ROBOT_GAP_S,
    first_frame: int = 0,
    also_cover: Mapping[str, np.ndarray] | None = None,
) -> Alignment:
    """Trim the frames to the common span and match each pad's nearest tactile sample to every frame.

    Frames before ``first_frame`` (a QR clock's lead-in: not demonstration) are never kept.
    ``also_cover``: more streams (corrected times, by name) the common span must lie within: the
    further cameras of a bimanual take, their pads and robot logs.

    Rejects the episode (:class:`EpisodeRejected`) when any stream is malformed, the streams do not
    overlap, no frame falls inside the common span, any kept frame is more than
    ``max_tactile_gap_s`` from its matched sample on either pad (a dropout inside the recording), or
    any kept frame falls between two robot samples more than ``max_robot_gap_s`` apart (a hole in
    the robot log: :func:`check_robot_holes`).
    """
    received = {
        "video frames": frame_received_s,
        "tactile left pad": left_received_s,
        "tactile right pad": right_received_s,
        "robot log": robot_received_s,
    }
    for stream, times in received.items():
        check_stream_times(times, stream)
    frames = corrected_times(frame_received_s, rgb_latency_s)
    left = corrected_times(left_received_s, tactile_latency_s)
    right = corrected_times(right_received_s, tactile_latency_s)
    robot = corrected_times(robot_received_s, robot_latency_s)
    lo, hi = common_span(
        {"tactile left pad": left, "tactile right pad": right, "robot log": robot, **(also_cover or {})}
    )
    start = max(int(np.searchsorted(frames, lo, side="left")), first_frame)
    stop = int(np.searchsorted(frames, hi, side="right"))
    if first_frame and stop <= start:
        shown = frames[min(first_frame, len(frames) - 1)] - frames[0]
        raise EpisodeRejected(
            f"no frame after the {first_frame}-frame QR lead-in ({shown:.3f} s) falls in the span all "
            f"streams cover ([{lo:.3f}, {hi:.3f}] s corrected)",
            stream="video frames",
        )
    if stop <= start:
        raise EpisodeRejected(
            f"no video frame falls in the span all streams cover ([{lo:.3f}, {hi:.3f}] s corrected; "
            f"frames cover [{frames[0]:.3f}, {frames[-1]:.3f}] s)",
            hint="check the latencies and the video start time",
        )
    kept = frames[start:stop]
    zero = float(frames[0])
    left_index, left_gap = match_pad(
        left, kept, max_tactile_gap_s, pad="left", first_frame_s=zero, first_index=start
    )
    right_index, right_gap = match_pad(
        right, kept, max_tactile_gap_s, pad="right", first_frame_s=zero, first_index=start
    )
    check_robot_holes(robot, kept, max_robot_gap_s, first_frame_s=float(frames[0]), first_index=start)
    return Alignment(
        frame_start=start,
        frame_stop=stop,
        frame_times=kept,
        left_index=left_index,
        right_index=right_index,
        left_gap_s=left_gap,
        right_gap_s=right_gap,
        span_s=(lo, hi),
        n_frames_total=len(frames),
    )


def match_pad(
    pad_s: np.ndarray,
    frames_s: np.ndarray,
    max_gap_s: float,
    *,
    pad: str,
    first_frame_s: float,
    first_index: int,
    camera: str = "",
) -> tuple[np.ndarray, np.ndarray]:
    """Each frame's nearest sample of one pad (corrected times) and the gap to it; raises
    :class:`EpisodeRejected` (stream ``"[camera ]tactile <pad> pad"``) when a gap exceeds
    ``max_gap_s``, naming the frame (numbered from ``first_index``, timed from ``first_frame_s``)."""
    index, gap = nearest_samples(pad_s, frames_s)
    worst = int(np.argmax(gap))
    if gap[worst] > max_gap_s:
        whose = f"{camera} " if camera else ""
        raise EpisodeRejected(
            f"{whose}tactile dropout: frame {first_index + worst} ({frames_s[worst] - first_frame_s:.3f} s "
            f"into the video) is {gap[worst] * 1000:.1f} ms from the nearest {pad}-pad sample "
            f"(limit {max_gap_s * 1000:g} ms)",
            stream=f"{whose}tactile {pad} pad",
        )
    return index, gap


STAMP_RESOLUTION_S = 1e-6
"""A hole is wider than the robot gap limit only by more than this: the difference of two Unix-time
stamps (≈ 1.7e9 s) carries ≈ 2e-7 s of float64 rounding, so a 10 Hz log's 100 ms steps must not
read as 100.0000002 ms."""


def robot_hole_s(robot_times_s: np.ndarray, query_times_s: np.ndarray) -> np.ndarray:
    """For each query, the length of the robot-log interval it is interpolated across (0 where a
    sample lies exactly at the query). Queries must lie within the log's span."""
    times = np.asarray(robot_times_s, dtype=np.float64)
    queries = np.asarray(query_times_s, dtype=np.float64)
    after = np.searchsorted(times, queries, side="left").clip(0, len(times) - 1)  # first sample >= query
    before = (after - 1).clip(0, None)
    exact = times[after] == queries
    return np.where(exact, 0.0, times[after] - times[before])


def check_robot_holes(
    robot_s: np.ndarray,
    frames_s: np.ndarray,
    max_gap_s: float = MAX_ROBOT_GAP_S,
    *,
    first_frame_s: float | None = None,
    first_index: int = 0,
) -> None:
    """Raise :class:`EpisodeRejected` when a frame's robot pose and gripper width would be
    interpolated across a hole wider than ``max_gap_s`` (corrected times, frames within the log's
    span). The reason names the widest such hole, its length and where it falls in the video
    (seconds after ``first_frame_s``, the video's first frame; frame numbers from ``first_index``)."""
    frames = np.asarray(frames_s, dtype=np.float64)
    robot = np.asarray(robot_s, dtype=np.float64)
    if frames.size == 0:
        return
    hole = robot_hole_s(robot, frames)
    over = hole > max_gap_s + STAMP_RESOLUTION_S
    if not over.any():
        return
    after = np.searchsorted(robot, frames, side="left")
    worst = int(np.argmax(hole))
    inside = np.flatnonzero(over & (after == after[worst]))  # every frame in the widest hole
    zero = frames[0] if first_frame_s is None else first_frame_s
    a, b = robot[after[worst] - 1] - zero, robot[after[worst]] - zero
    f0, f1 = first_index + int(inside[0]), first_index + int(inside[-1])
    which = f"frame {f0}" if f0 == f1 else f"frames {f0}..{f1}"
    holes = len(np.unique(after[over]))
    more = f"; {holes - 1} more such hole{'s' if holes > 2 else ''}" if holes > 1 else ""
    raise EpisodeRejected(
        f"robot log hole: no robot pose / gripper width sample for {hole[worst]:.3f} s "
        f"({a:.3f}..{b:.3f} s into the video); {which} would be interpolated across it "
        f"(limit {max_gap_s * 1000:g} ms{more})",
        stream="robot log",
    )


@dataclass(frozen=True)
class RobotState:
    """Robot state at the kept frame times (float64; the writer stores float32)."""

    eef_pos: np.ndarray  # (N, 3) m
    eef_rot_axis_angle: np.ndarray  # (N, 3) rad, rotation vector with angle in [0, π]
    gripper_width: np.ndarray  # (N,) m


def resample_robot(
    robot_times_s: np.ndarray,
    eef_pos: np.ndarray,
    eef_rot_axis_angle: np.ndarray,
    gripper_width: np.ndarray,
    query_times_s: np.ndarray,
) -> RobotState:
    """Robot state at ``query_times_s`` (corrected robot times): linear position and width, slerp orientation.

    Never extrapolates: a query outside the robot log's span raises :class:`EpisodeRejected`.
    """
    times = np.asarray(robot_times_s, dtype=np.float64)
    queries = np.asarray(query_times_s, dtype=np.float64)
    check_stream_times(times, "robot log")
    if queries.size and (queries[0] < times[0] or queries[-1] > times[-1] or np.any(np.diff(queries) < 0)):
        raise EpisodeRejected(
            f"robot state requested at [{queries.min():.3f}, {queries.max():.3f}] s, outside the log's "
            f"[{times[0]:.3f}, {times[-1]:.3f}] s (robot state is never extrapolated)"
        )
    pos = np.asarray(eef_pos, dtype=np.float64)
    width = np.asarray(gripper_width, dtype=np.float64).reshape(-1)
    pos_out = np.stack([np.interp(queries, times, pos[:, k]) for k in range(3)], axis=1)
    width_out = np.interp(queries, times, width)
    if len(times) == 1:  # a single sample: every query equals its time (checked above)
        rot_out = np.repeat(np.asarray(eef_rot_axis_angle, dtype=np.float64)[:1], len(queries), axis=0)
        rot_out = Rotation.from_rotvec(rot_out).as_rotvec() if len(queries) else rot_out
    else:
        slerp = Slerp(times, Rotation.from_rotvec(np.asarray(eef_rot_axis_angle, dtype=np.float64)))
        rot_out = slerp(queries).as_rotvec() if len(queries) else np.zeros((0, 3))
    return RobotState(eef_pos=pos_out, eef_rot_axis_angle=rot_out.reshape(-1, 3), gripper_width=width_out)
