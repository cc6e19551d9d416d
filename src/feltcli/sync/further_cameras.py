"""camera1.. of a bimanual take on camera0's timeline (docs/sync.md, "Several cameras").

camera0's corrected frame times are the timeline. Every further camera (its folder:
:mod:`feltcli.raw.cameras`) is read with its own clock and latencies (:func:`read_camera`), and:

- contributes, to each stored row, its frame nearest in corrected time; the episode is rejected,
  naming the camera, when for more than ``max_camera_miss_share`` of camera0's frames within the
  span its pads and robot logs cover that frame is more than half a frame period away — a camera
  that dropped frames, or whose clock is wrong (:func:`check_camera_frames`);
- bounds the common span with its frames, pads and robot log (every stream must cover a row);
- has its pads matched to the rows by the same nearest rule and gap limit as camera0's, and its
  robot log interpolated at the rows' times as camera0's (:func:`align_camera`).

A camera folder without a tactile file takes its pads from the session's bag when the bag carries
that camera's topics (:mod:`feltcli.raw.session`), cut to the camera's own frames as camera0's are;
else its gripper has no pads. A camera folder without a robot log takes robot i's stream from the
session's robot log the same way, and is rejected, naming the missing ``robot{i}`` stream, when the
log does not carry it.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np

from feltcli.base.errors import InputError
from feltcli.frames.video import VideoInfo, probe_video
from feltcli.raw.cameras import camera_folder_name
from feltcli.raw.episode import (
    EpisodeMeta,
    RawEpisode,
    RobotLog,
    TactileStreams,
    read_meta,
    read_robot,
    read_tactile,
)
from feltcli.raw.session import SHARED_MARGIN_S, SharedStreams
from feltcli.sync.frame_clock import ClockOptions, FrameClock, applied_latencies, read_frame_clock
from feltcli.sync.timeline import (
    STAMP_RESOLUTION_S,
    EpisodeRejected,
    RobotState,
    check_robot_holes,
    check_stream_times,
    match_pad,
    nearest_samples,
    resample_robot,
)


class CameraSettings(Protocol):
    """What reading a camera needs of the run's settings (``SyncSettings.for_camera(i)``)."""

    rgb_latency_s: float
    tactile_latency_s: float
    robot_latency_s: float

    def clock_options(self, meta: EpisodeMeta) -> ClockOptions: ...


@dataclass(frozen=True)
class CameraInputs:
    """What sync reads of one further camera: its folder's meta.json, video, frame clock, the
    latencies it applies, its pads (``None``: a gripper without pads) and its robot log."""

    index: int
    raw: RawEpisode
    meta: EpisodeMeta
    video: VideoInfo
    clock: FrameClock
    latencies: dict[str, float]
    tactile: TactileStreams | None
    robot: RobotLog
    tactile_file: Path | None
    robot_file: Path
    shared: tuple[str, ...] = ()  # "tactile" / "robot" cut from the session's streams

    @property
    def name(self) -> str:
        return camera_folder_name(self.index)

    @property
    def frames_s(self) -> np.ndarray:
        """Corrected times of the frames that may be stored (after a QR clock's lead-in)."""
        return self.clock.times[self.clock.lead_in_frames :] - self.latencies["rgb"]

    def pads_s(self) -> dict[str, np.ndarray]:
        """Each pad's corrected sample times (none without pads)."""
        if self.tactile is None:
            return {}
        lag = self.latencies["tactile"]
        return {"left": self.tactile.left.times - lag, "right": self.tactile.right.times - lag}

    def robot_s(self) -> np.ndarray:
        return self.robot.times - self.latencies["robot"]

    def streams_s(self, *, frames: bool = True) -> dict[str, np.ndarray]:
        """The camera's streams by name, in corrected time: what the common span must lie within."""
        streams = {f"{self.name} video frames": self.frames_s} if frames else {}
        streams.update({f"{self.name} tactile {pad} pad": t for pad, t in self.pads_s().items()})
        streams[f"{self.name} robot log"] = self.robot_s()
        return streams

    def files(self) -> dict[str, Path]:
        """The file a rejection of each stream names."""
        files = {f"{self.name} video frames": self.clock.source, f"{self.name} robot log": self.robot_file}
        if self.tactile_file is not None:
            files.update({f"{self.name} tactile {pad} pad": self.tactile_file for pad in ("left", "right")})
        return files


def read_camera(
    raw: RawEpisode, index: int, settings: CameraSettings, shared: SharedStreams | None = None
) -> CameraInputs:
    """Read camera ``index`` of an episode from its folder (its pads from ``shared``, the session's
    bag, when the folder has none and the bag carries them); raises a :class:`FeltError` naming the
    file that cannot be read or whose times are unusable."""
    raw.check_folder()
    meta = read_meta(raw.meta)
    tactile_file, robot_file = raw.own_tactile(), _robot_file(raw, index, shared)
    tactile = read_tactile(tactile_file) if tactile_file is not None else None
    robot = read_robot(robot_file) if robot_file == raw.own_robot() else None
    shared_streams = []
    video = probe_video(raw.video)
    clock = read_frame_clock(raw, meta, video, settings.clock_options(meta))
    latencies = applied_latencies(
        meta,
        settings.rgb_latency_s,
        settings.tactile_latency_s,
        settings.robot_latency_s,
        capture_times=clock.gives_capture_times,
    )
    if tactile is None and shared is not None and index in shared.tactile_cameras:
        first, last = (float(clock.times[i]) - latencies["rgb"] + latencies["tactile"] for i in (0, -1))
        tactile = shared.cut_tactile(first, last, margin_s=SHARED_MARGIN_S, camera=index)
        tactile_file = shared.tactile_source
        shared_streams.append("tactile")
    if robot is None:  # robot{index} from the session's log, cut to the camera's frames
        assert shared is not None
        first, last = (float(clock.times[i]) - latencies["rgb"] + latencies["robot"] for i in (0, -1))
        robot = shared.cut_robot(first, last, margin_s=SHARED_MARGIN_S, camera=index)
        shared_streams.append("robot")
    camera = CameraInputs(
        index,
        raw,
        meta,
        video,
        clock,
        latencies,
        tactile,
        robot,
        tactile_file,
        robot_file,
        tuple(shared_streams),
    )
    files = camera.files()
    received = {f"{camera.name} video frames": clock.times, f"{camera.name} robot log": robot.times}
    if tactile is not None:
        received[f"{camera.name} tactile left pad"] = tactile.left.times
        received[f"{camera.name} tactile right pad"] = tactile.right.times
    for stream, times in received.items():
        try:
            check_stream_times(times, stream)
        except EpisodeRejected as exc:
            raise EpisodeRejected(exc.problem, stream=stream, path=files[stream]) from exc
    return camera


def _robot_file(raw: RawEpisode, index: int, shared: SharedStreams | None) -> Path:
    """The camera folder's robot log, else the session's when it carries robot ``index``'s stream;
    an :class:`InputError` naming the missing ``robot{index}`` stream otherwise."""
    own = raw.own_robot()
    if own is not None:
        return own
    if shared is None or shared.robot_source is None:
        return raw.robot()  # raises: missing robot.csv or robot.npz
    if index not in shared.robot_cameras:
        carried = ", ".join(f"robot{i}" for i in shared.robot_cameras)
        raise InputError(
            f"missing robot.csv or robot.npz, and the session robot log {shared.robot_source} carries no "
            f"robot{index} stream (it carries {carried})",
            path=raw.folder,
            hint=f"add {raw.folder.name}/robot.csv, or robot{index}_timestamp,robot{index}_x,… columns "
            f"(robot{index}_ arrays in a robot.npz) to the session log",
        )
    return shared.robot_source


def frame_period_s(frames_s: np.ndarray) -> float:
    """A video's frame period: the median step of its frame times."""
    steps = np.diff(np.asarray(frames_s, dtype=np.float64))
    return float(np.median(steps)) if len(steps) else float("inf")


def missed_frames(timeline_s: np.ndarray, camera_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each timeline frame, whether the camera has no frame within half of the timeline's frame
    period (exactly half is a frame), and the gap to its nearest frame (corrected times, increasing)."""
    _, gap = nearest_samples(camera_s, timeline_s)
    return gap > frame_period_s(timeline_s) / 2 + STAMP_RESOLUTION_S, gap


def check_camera_frames(
    timeline_s: np.ndarray, camera: CameraInputs, *, max_miss_share: float, first_frame_s: float
) -> float:
    """The share of ``timeline_s`` (camera0's frames within the span the pads and robot logs cover)
    with no frame of ``camera`` within half of camera0's frame period; rejects the episode, naming
    the camera and its clock's file, when it exceeds ``max_miss_share``."""
    timeline = np.asarray(timeline_s, dtype=np.float64)
    if not len(timeline):
        return 0.0
    frames = camera.frames_s
    half = frame_period_s(timeline) / 2
    missed, gap = missed_frames(timeline, frames)
    share = float(missed.mean())
    if share > max_miss_share:
        name = camera.name
        covered = f"{frames[0] - first_frame_s:.3f}..{frames[-1] - first_frame_s:.3f} s"
        needed = f"{timeline[0] - first_frame_s:.3f}..{timeline[-1] - first_frame_s:.3f} s"
        raise EpisodeRejected(
            f"{name}: {int(missed.sum())} of camera0's {len(timeline)} frames ({share:.0%}, limit "
            f"{max_miss_share:.0%}) have no {name} frame within half a frame period "
            f"({half * 1000:.1f} ms; the farthest is {float(gap.max()) * 1000:.1f} ms away); {name}'s "
            f"frames lie at {covered}, camera0's at {needed} into camera0's video: dropped frames or "
            f"a wrong clock ({camera.clock.name}: {camera.clock.detail or 'no detail'})",
            stream=f"{name} video frames",
            path=camera.clock.source,
            hint=f"check {name}'s clock ({name}/meta.json clock, camera_clock_offset_s, latencies)",
        )
    return share


@dataclass(frozen=True)
class CameraRows:
    """A further camera on the stored rows: which of its decoded frames, pad samples and robot
    state each row gets."""

    camera: CameraInputs
    frame_index: np.ndarray  # (N,) int64 index into the camera's decoded frames (non-decreasing)
    frame_gap_s: np.ndarray  # (N,) |row time − the frame's corrected time|
    left_index: np.ndarray | None  # (N,) into the left pad's samples (None: no pads)
    right_index: np.ndarray | None
    max_tactile_gap_s: float | None
    state: RobotState
    missed_share: float

    def report(self) -> dict[str, object]:
        """The camera's entry in its episode's report and the store's ``sync_episodes``."""
        camera = self.camera
        gap = None if self.max_tactile_gap_s is None else round(self.max_tactile_gap_s * 1000.0, 3)
        return {
            "camera": camera.name,
            "clock": camera.clock.name,
            "clock_detail": camera.clock.detail,
            "latencies_s": camera.latencies,
            "frames_total": camera.video.n_frames,
            "max_frame_gap_ms": round(float(self.frame_gap_s.max(initial=0.0)) * 1000.0, 3),
            "missed_share": round(self.missed_share, 4),
            "max_tactile_gap_ms": gap,
            "shared_streams": list(camera.shared),
        }


def align_camera(
    camera: CameraInputs,
    rows_s: np.ndarray,
    *,
    missed_share: float,
    max_tactile_gap_s: float,
    max_robot_gap_s: float,
    first_frame_s: float,
    first_index: int,
) -> CameraRows:
    """camera's frame, pad samples and robot state at each stored row's time (``rows_s``: camera0's
    kept corrected frame times, within the common span); rejections name the camera's files."""
    try:
        index, frame_gap = nearest_samples(camera.frames_s, rows_s)
        pads = camera.pads_s()
        matched = {
            pad: match_pad(
                times,
                rows_s,
                max_tactile_gap_s,
                pad=pad,
                first_frame_s=first_frame_s,
                first_index=first_index,
                camera=camera.name,
            )
            for pad, times in pads.items()
        }
        robot_s = camera.robot_s()
        check_robot_holes(
            robot_s, rows_s, max_robot_gap_s, first_frame_s=first_frame_s, first_index=first_index
        )
        robot = camera.robot
        state = resample_robot(robot_s, robot.eef_pos, robot.eef_rot_axis_angle, robot.gripper_width, rows_s)
    except EpisodeRejected as exc:
        stream = exc.stream or ""
        if stream and not stream.startswith(camera.name):
            stream = f"{camera.name} {stream}"
        files = camera.files()
        problem = exc.problem if exc.problem.startswith(camera.name) else f"{camera.name}: {exc.problem}"
        raise EpisodeRejected(problem, stream=stream, path=files.get(stream, camera.raw.folder)) from exc
    gaps = [gap for _, gap in matched.values()]
    return CameraRows(
        camera=camera,
        frame_index=index + camera.clock.lead_in_frames,
        frame_gap_s=frame_gap,
        left_index=matched["left"][0] if matched else None,
        right_index=matched["right"][0] if matched else None,
        max_tactile_gap_s=float(max(g.max(initial=0.0) for g in gaps)) if gaps else None,
        state=state,
        missed_share=missed_share,
    )
