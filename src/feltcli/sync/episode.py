"""Synchronizing one episode (paper supplement, "Timestamp Alignment and Sensor Synchronization").

The per-episode work of `felt sync`, with no store, process or thread of its own: read the tactile
streams, the robot log and the frame times (:mod:`feltcli.raw.episode`); align them
(:mod:`feltcli.sync.timeline`); then decode the kept frames, crop and resize them, paint out the fixed
mask, inpaint ArUco tags (:mod:`feltcli.frames.video`, :mod:`feltcli.frames.cleanup`) and hand out blocks of
``block_frames`` rows with every output key (:func:`prepare_episode`, :func:`episode_blocks`).
:func:`sync_episode` does all of it for one episode and hands the plan, the blocks and the outcome
to an :class:`EpisodeSink`: the one-process writer thread (:mod:`feltcli.sync.in_process`) and the
worker processes (:mod:`feltcli.sync.workers`) are the two sinks. A bimanual take's further cameras
(``camera1/`` …) are read and put on camera0's rows by :mod:`feltcli.sync.further_cameras`; their
frames are decoded here beside camera0's, into ``camera{i}_rgb`` / ``camera{i}_tactile`` / ``robot{i}_*``.
"""

from __future__ import annotations

import contextlib
import dataclasses
import datetime
import math
import threading
import time
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal, Protocol

import numpy as np

from feltcli.base.defaults import (
    ARUCO_DETECT_WIDTH,
    ARUCO_DICT,
    BLOCK_FRAMES,
    FRAME_CLOCKS,
    IMAGE_CODEC,
    INPAINT_METHOD,
    MAX_CAMERA_MISS_SHARE,
    MAX_ROBOT_GAP_S,
    MAX_TACTILE_GAP_S,
    OUTPUT_SIZE,
    QR_LATENCY_S,
    QR_SEARCH_S,
    RGB_LATENCY_S,
    ROBOT_LATENCY_S,
    TACTILE_LATENCY_S,
)
from feltcli.base.errors import ConfigError, FeltError, InputError, StoreError
from feltcli.base.settings import reject_unknown
from feltcli.frames.cleanup import (
    INPAINT_METHODS,
    TAG_ENLARGE,
    CropBox,
    FrameCleaner,
    TagDetector,
    TagSearch,
    aruco_dictionary,
    detection_factor,
)
from feltcli.frames.video import DecodedFrame, FrameReader, VideoInfo, probe_video
from feltcli.raw.cameras import further_cameras
from feltcli.raw.episode import (
    EpisodeMeta,
    RawEpisode,
    RobotLog,
    TactileStreams,
    read_mask,
    read_meta,
    read_robot,
    read_tactile,
)
from feltcli.raw.session import SharedStreams
from feltcli.store.chunk_writer import EncodedRows, encode_row
from feltcli.store.compressors import IMAGE_CODECS, make_compressor
from feltcli.sync.frame_clock import ClockOptions, FrameClock, applied_latencies, read_frame_clock
from feltcli.sync.further_cameras import (
    CameraInputs,
    CameraRows,
    align_camera,
    check_camera_frames,
    read_camera,
)
from feltcli.sync.timeline import (
    Alignment,
    EpisodeRejected,
    RobotState,
    align_frames,
    common_span,
    resample_robot,
)

OUTPUT_KEYS = (
    "camera0_rgb",
    "camera0_tactile",
    "robot0_eef_pos",
    "robot0_eef_rot_axis_angle",
    "robot0_gripper_width",
    "robot0_demo_start_pose",
    "robot0_demo_end_pose",
    "timestamp",
)

ROBOT_KEYS = ("eef_pos", "eef_rot_axis_angle", "gripper_width", "demo_start_pose", "demo_end_pose")
"""UMI's keys of each robot: ``robot{i}_<key>``."""


def stored_keys(raw: RawEpisode) -> tuple[str, ...] | None:
    """The keys an episode writes (sorted), told from its folder alone: camera0's
    (:data:`OUTPUT_KEYS`) and each further camera's; ``None`` when the folder cannot tell (its sync
    rejects it with the reason)."""
    try:
        cameras = further_cameras(raw)
        pads = [camera.own_tactile() is not None for camera in cameras]
    except InputError:
        return None
    keys = list(OUTPUT_KEYS)
    for i, has_pads in enumerate(pads, 1):
        keys += [f"camera{i}_rgb", *([f"camera{i}_tactile"] if has_pads else [])]
        keys += [f"robot{i}_{key}" for key in ROBOT_KEYS]
    return tuple(sorted(keys))


LATENCY_FLAGS = {
    "rgb_latency_s": "--rgb-latency",
    "tactile_latency_s": "--tactile-latency",
    "robot_latency_s": "--robot-latency",
}


@dataclass(frozen=True)
class SyncSettings:
    """Everything that decides the stored data; saved as the store's ``sync_settings`` attribute.

    Latency defaults are the paper's (supplement, "Timestamp Alignment"); a per-episode ``meta.json``
    overrides the latencies and the mask for its episode.
    """

    rgb_latency_s: float = RGB_LATENCY_S
    tactile_latency_s: float = TACTILE_LATENCY_S
    robot_latency_s: float = ROBOT_LATENCY_S
    max_tactile_gap_s: float = MAX_TACTILE_GAP_S
    max_robot_gap_s: float = MAX_ROBOT_GAP_S
    size: int = OUTPUT_SIZE
    mask: str | None = None  # a mask image for episodes whose meta.json names none (absolute path)
    inpaint: bool = True
    aruco_dict: str = ARUCO_DICT
    aruco_detect_width: int = ARUCO_DETECT_WIDTH
    tag_enlarge: float = TAG_ENLARGE
    inpaint_method: str = INPAINT_METHOD
    image_codec: str = IMAGE_CODEC
    # Frame clocks (feltcli.sync.frame_clock); meta.json's clock, camera_clock_offset_s and
    # qr_latency_s override them for their episode.
    clock: str = "auto"
    camera_clock_offset_s: float = 0.0
    qr_latency_s: float = QR_LATENCY_S
    qr_search_s: float = QR_SEARCH_S
    keep_lead_in: bool = False  # QR clock: store the lead-in (QR frames, black stretch) too
    # Several cameras (docs/raw-format.md, "Several cameras"): the share of camera0's frames a further
    # camera may miss, and per-camera overrides {"camera1": {"clock": "timecode", ...}} of the
    # latencies and clock settings above (CAMERA_SETTINGS); a camera folder's meta.json still wins.
    max_camera_miss_share: float = MAX_CAMERA_MISS_SHARE
    cameras: dict | None = None

    def validate(self) -> SyncSettings:
        kinds = {
            "float": (int, float),
            "int": (int,),
            "bool": (bool,),
            "str": (str,),
            "str | None": (str, type(None)),
            "dict | None": (dict, type(None)),
        }
        for f in dataclasses.fields(self):
            value = getattr(self, f.name)
            wrong_bool = isinstance(value, bool) and f.type != "bool"
            if wrong_bool or not isinstance(value, kinds[str(f.type)]):
                raise ConfigError(f"setting {f.name} must be {f.type}, got {value!r}")
        for name, flag in LATENCY_FLAGS.items():
            value = getattr(self, name)
            if not math.isfinite(value) or value < 0:
                # corrected = received - latency: a negative latency would move the stream the wrong
                # way by twice its size without a word
                raise ConfigError(
                    f"{flag} must be a finite number of seconds >= 0, got {value}",
                    hint="a latency is how long after the event the host received the sample",
                )
        if not self.max_tactile_gap_s > 0:
            raise ConfigError(f"the maximum tactile gap must be > 0 s, got {self.max_tactile_gap_s}")
        if not (math.isfinite(self.max_robot_gap_s) and self.max_robot_gap_s > 0):
            raise ConfigError(
                f"--max-robot-gap must be a finite number of seconds > 0, got {self.max_robot_gap_s}"
            )
        if not 8 <= self.size <= 4096:
            raise ConfigError(f"the output size must be 8..4096 px, got {self.size}")
        if self.image_codec not in IMAGE_CODECS:
            raise ConfigError(
                f"unknown image codec {self.image_codec!r}", hint=f"choose one of {', '.join(IMAGE_CODECS)}"
            )
        if self.aruco_detect_width < 64:
            raise ConfigError(f"the ArUco detection width must be >= 64 px, got {self.aruco_detect_width}")
        if not 1.0 <= self.tag_enlarge <= 3.0:
            raise ConfigError(f"the tag enlargement must be 1..3, got {self.tag_enlarge}")
        aruco_dictionary(self.aruco_dict)
        if self.inpaint_method not in INPAINT_METHODS:
            raise ConfigError(
                f"unknown inpaint method {self.inpaint_method!r}",
                hint=f"choose one of {', '.join(INPAINT_METHODS)}",
            )
        self._validate_clock()
        self._validate_cameras()
        if self.mask is not None and not Path(self.mask).is_file():
            raise InputError("mask file does not exist", path=self.mask)
        return self

    def _validate_clock(self) -> None:
        if self.clock not in FRAME_CLOCKS:
            choices = ", ".join(FRAME_CLOCKS)
            raise ConfigError(f"unknown --clock {self.clock!r}", hint=f"choose one of {choices}")
        if not math.isfinite(self.camera_clock_offset_s):
            offset = self.camera_clock_offset_s
            raise ConfigError(f"--camera-clock-offset must be a finite number, got {offset}")
        if not (math.isfinite(self.qr_latency_s) and self.qr_latency_s >= 0):
            latency = self.qr_latency_s
            raise ConfigError(f"--qr-latency must be a finite number of seconds >= 0, got {latency}")
        if not self.qr_search_s > 0:
            raise ConfigError(f"--qr-search must be > 0 s, got {self.qr_search_s}")

    def _validate_cameras(self) -> None:
        if not 0.0 <= self.max_camera_miss_share < 1.0:
            share = self.max_camera_miss_share
            raise ConfigError(f"the camera miss share must be in [0, 1), got {share}")
        for name, overrides in (self.cameras or {}).items():
            if name not in CAMERA_NAMES:
                raise ConfigError(
                    f"cameras: unknown camera {name!r}",
                    hint=f"per-camera settings are for {', '.join(CAMERA_NAMES)}; camera0's are the "
                    "top-level ones",
                )
            if not isinstance(overrides, dict):
                raise ConfigError(f"cameras: {name} must map settings to values, got {overrides!r}")
            reject_unknown(overrides, set(CAMERA_SETTINGS), what=f"{name} settings", error=ConfigError)
            self.for_camera(int(name.removeprefix("camera"))).validate()

    def for_camera(self, index: int) -> SyncSettings:
        """The settings camera ``index`` is synced with: these, with its ``cameras`` overrides."""
        overrides = (self.cameras or {}).get(f"camera{index}", {})
        return dataclasses.replace(self, cameras=None, **overrides)

    def to_dict(self) -> dict[str, Any]:
        """The settings as stored. The settings newer than felt 0.1 (the handheld clocks, the robot
        gap limit) appear only where they differ from their defaults, so a store of recordings that
        never needed them is byte for byte what felt 0.1 wrote (and such a store resumes with
        today's defaults)."""
        values = dataclasses.asdict(self)
        for name in _STORED_WHEN_CHANGED:
            if values[name] == _DEFAULTS_OF_NEWER_SETTINGS[name]:
                del values[name]
        return values

    def clock_options(self, meta: EpisodeMeta) -> ClockOptions:
        """The clock settings of one episode: its ``meta.json``'s where given, else these."""
        options = ClockOptions(
            self.clock, self.camera_clock_offset_s, self.qr_latency_s, self.qr_search_s, self.keep_lead_in
        )
        return options.for_episode(meta)


_STORED_WHEN_CHANGED = (
    "clock",
    "camera_clock_offset_s",
    "qr_latency_s",
    "qr_search_s",
    "max_robot_gap_s",
    "keep_lead_in",
    "max_camera_miss_share",
    "cameras",
)
CAMERA_NAMES = ("camera1", "camera2", "camera3")
"""The cameras ``SyncSettings.cameras`` may set (camera0's settings are the top-level ones)."""
CAMERA_SETTINGS = (
    "rgb_latency_s",
    "tactile_latency_s",
    "robot_latency_s",
    "clock",
    "camera_clock_offset_s",
    "qr_latency_s",
)
"""The settings a camera may set for itself (``--config``'s ``cameras``, or its folder's meta.json)."""
_DEFAULTS_OF_NEWER_SETTINGS = {name: getattr(SyncSettings, name) for name in _STORED_WHEN_CHANGED}


Status = Literal["kept", "rejected", "skipped"]


@dataclass
class EpisodeReport:
    """What happened to one episode. ``fps`` is frames kept per second of processing."""

    name: str
    status: Status
    reason: str = ""
    frames_total: int = 0
    frames_kept: int = 0
    max_tactile_gap_ms: float | None = None
    tags_inpainted: int = 0
    frames_with_tags: int = 0
    seconds: float = 0.0
    latencies_s: dict[str, float] = field(default_factory=dict)
    clock: str = ""  # the frame clock that timed the episode (feltcli.sync.frame_clock)
    clock_detail: str = ""
    shared_streams: list[str] = field(default_factory=list)  # "tactile" / "robot" read from the session's
    lead_in_frames: int = 0  # QR clock: frames before the demonstration, not stored
    camera_clock_offset_s: float | None = None  # QR clock over a timecode: QR host time − camera clock
    cameras: list[dict[str, Any]] = field(default_factory=list)  # camera1..: clock, latencies, gaps

    @property
    def fps(self) -> float | None:
        return self.frames_kept / self.seconds if self.seconds > 0 and self.frames_kept else None

    def to_dict(self) -> dict[str, Any]:
        """The report as JSON; ``cameras`` only for an episode with several (a single-camera
        report holds the keys it always did)."""
        values = {**dataclasses.asdict(self), "fps": self.fps}
        if not values["cameras"]:
            del values["cameras"]
        return values

    def provenance(self) -> dict[str, Any]:
        """The entry of the store's ``sync_episodes``: :meth:`to_dict` without the QR lead-in and the
        camera clock offset where an episode has none, so a store of recordings without a QR clock
        holds the keys it always did."""
        values = self.to_dict()
        for name in ("lead_in_frames", "camera_clock_offset_s"):
            if values[name] == getattr(EpisodeReport, name):
                del values[name]
        return values

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> EpisodeReport:
        names = {f.name for f in dataclasses.fields(cls)}
        return cls(**{k: v for k, v in data.items() if k in names})


@dataclass
class PreparedEpisode:
    """An aligned episode before its frames are decoded: everything but the images, in memory."""

    raw: RawEpisode
    video: VideoInfo
    alignment: Alignment
    left_values: np.ndarray  # (T_l, 12, 32) float32
    right_values: np.ndarray
    lowdim: dict[str, np.ndarray]  # every non-image output key, (N, ...) for the kept frames
    cleaner: FrameCleaner
    tag_search: TagSearch | None  # where tags are detected (None: no inpainting)
    report: EpisodeReport
    cameras: list[PreparedCamera] = field(default_factory=list)  # camera1.. of a bimanual take


def prepare_episode(
    raw: RawEpisode, settings: SyncSettings, shared: SharedStreams | None = None
) -> PreparedEpisode:
    """Read and align one episode; raises a :class:`FeltError` (naming the file) when it must be rejected.

    ``shared``: the session's streams (:mod:`feltcli.raw.session`) for an episode without its own.
    """
    started = time.perf_counter()
    inputs = read_episode(raw, settings, shared)
    meta, video, clock = inputs.meta, inputs.video, inputs.clock
    latencies, streams = inputs.latencies, inputs.streams
    cameras = [read_camera(c, i, settings.for_camera(i)) for i, c in enumerate(further_cameras(raw), 1)]
    alignment, state, rows = _align(raw, clock, streams, latencies, settings, cameras)
    cleaner, tag_search = _frame_cleaner(raw, meta, video, settings)
    prepared_cameras = [_prepared_camera(camera_rows, settings) for camera_rows in rows]
    report = EpisodeReport(
        name=raw.name,
        status="kept",
        frames_total=video.n_frames,
        frames_kept=alignment.n_frames,
        max_tactile_gap_ms=round(alignment.max_tactile_gap_s * 1000.0, 3),
        latencies_s=latencies,
        seconds=time.perf_counter() - started,
        clock=clock.name,
        clock_detail=clock.detail,
        shared_streams=streams.shared,
        lead_in_frames=clock.lead_in_frames,
        camera_clock_offset_s=clock.camera_clock_offset_s,
        cameras=[camera_rows.report() for camera_rows in rows],
    )
    lowdim = _lowdim_rows(state, alignment)
    for camera_rows in rows:
        lowdim.update(_robot_rows(camera_rows.state, alignment.n_frames, camera_rows.camera.index))
    return PreparedEpisode(
        raw=raw,
        video=video,
        alignment=alignment,
        left_values=streams.tactile.left.values,
        right_values=streams.tactile.right.values,
        lowdim=lowdim,
        cleaner=cleaner,
        tag_search=tag_search,
        report=report,
        cameras=prepared_cameras,
    )


@dataclass
class PreparedCamera:
    """A further camera of an aligned episode: its rows, and what cleans its frames."""

    rows: CameraRows
    cleaner: FrameCleaner
    tag_search: TagSearch | None

    @property
    def name(self) -> str:
        return self.rows.camera.name

    def tactile(self, lo: int, hi: int) -> np.ndarray | None:
        """Rows ``lo:hi`` of the camera's tactile key (left | right), ``None`` for a gripper without pads."""
        pads, rows = self.rows.camera.tactile, self.rows
        if pads is None or rows.left_index is None or rows.right_index is None:
            return None
        left, right = pads.left.values[rows.left_index[lo:hi]], pads.right.values[rows.right_index[lo:hi]]
        return np.concatenate([left, right], axis=2).astype(np.float32, copy=False)


def _prepared_camera(rows: CameraRows, settings: SyncSettings) -> PreparedCamera:
    camera = rows.camera
    cleaner, tag_search = _frame_cleaner(camera.raw, camera.meta, camera.video, settings)
    return PreparedCamera(rows, cleaner, tag_search)


@dataclass(frozen=True)
class EpisodeInputs:
    """What sync reads of one episode before aligning it: its meta.json, the video, the frame clock,
    the latencies it applies (meta.json's over the run's; no RGB latency for a capture clock) and the
    tactile and robot samples (its own, or cut from the session's shared streams)."""

    meta: EpisodeMeta
    video: VideoInfo
    clock: FrameClock
    latencies: dict[str, float]  # rgb, tactile, robot
    streams: EpisodeStreams


def read_episode(
    raw: RawEpisode, settings: SyncSettings, shared: SharedStreams | None = None
) -> EpisodeInputs:
    """Read one episode as sync does (`felt latency` reads through this too); raises a
    :class:`FeltError` naming the file that cannot be read."""
    raw.check_folder()
    meta = read_meta(raw.meta)
    own = _OwnStreams.read(raw, shared)
    video = probe_video(raw.video)
    clock = read_frame_clock(raw, meta, video, settings.clock_options(meta))
    latencies = _latencies(meta, settings, capture_times=clock.gives_capture_times)
    return EpisodeInputs(meta, video, clock, latencies, own.completed(shared, clock, latencies))


SHARED_MARGIN_S = 1.0
"""A session's shared streams are cut to the episode's frame span widened by this much each side
(`felt latency` searches lags around the frames). Those outside samples never cover the episode:
it needs samples within its frames (:mod:`feltcli.raw.session`), and the gap rules
(:func:`~feltcli.sync.timeline.align_frames`) let an outside sample serve only as the partner of a
frame within the gap limit of it."""


@dataclass(frozen=True)
class EpisodeStreams:
    """An episode's tactile and robot samples, the files they came from, and which were shared."""

    tactile: TactileStreams
    robot: RobotLog
    tactile_file: Path
    robot_file: Path
    shared: list[str]


@dataclass(frozen=True)
class _OwnStreams:
    """The episode's own tactile / robot data (read before the video, as always), ``None`` where the
    session's shared stream stands in."""

    tactile: TactileStreams | None
    robot: RobotLog | None
    tactile_file: Path | None
    robot_file: Path | None

    @classmethod
    def read(cls, raw: RawEpisode, shared: SharedStreams | None) -> _OwnStreams:
        tactile_file, robot_file = raw.own_tactile(), raw.own_robot()
        if tactile_file is None and (shared is None or shared.tactile_source is None):
            raw.tactile()  # raises "missing tactile.json or tactile.npz"
        if robot_file is None and (shared is None or shared.robot_source is None):
            raw.robot()
        return cls(
            read_tactile(tactile_file) if tactile_file else None,
            read_robot(robot_file) if robot_file else None,
            tactile_file,
            robot_file,
        )

    def completed(
        self, shared: SharedStreams | None, clock: FrameClock, latencies: dict[str, float]
    ) -> EpisodeStreams:
        """Own streams, the missing ones cut from the session's around the frames' corrected span
        (an :class:`InputError` naming the session's file when it has no sample within the frames)."""
        first, last = float(clock.times[0]) - latencies["rgb"], float(clock.times[-1]) - latencies["rgb"]
        used: list[str] = []
        tactile, robot = self.tactile, self.robot
        tactile_file, robot_file = self.tactile_file, self.robot_file
        if tactile is None:
            assert shared is not None and shared.tactile_source is not None
            lag = latencies["tactile"]
            tactile = shared.cut_tactile(first + lag, last + lag, margin_s=SHARED_MARGIN_S)
            tactile_file = shared.tactile_source
            used.append("tactile")
        if robot is None:
            assert shared is not None and shared.robot_source is not None
            lag = latencies["robot"]
            robot = shared.cut_robot(first + lag, last + lag, margin_s=SHARED_MARGIN_S)
            robot_file = shared.robot_source
            used.append("robot")
        assert tactile_file is not None and robot_file is not None
        return EpisodeStreams(tactile, robot, tactile_file, robot_file, used)


def _align(
    raw: RawEpisode,
    clock: FrameClock,
    streams: EpisodeStreams,
    latencies: dict[str, float],
    settings: SyncSettings,
    cameras: list[CameraInputs] | None = None,
) -> tuple[Alignment, RobotState, list[CameraRows]]:
    """The frames matched to the tactile samples and the robot state resampled at the frame times,
    and each further camera on those rows (:mod:`feltcli.sync.further_cameras`); a rejection names
    the file its stream came from, and a video clock that misses every stream says so."""
    tactile, robot = streams.tactile, streams.robot
    if clock.gives_capture_times:
        _check_clock_meets_streams(clock, streams, latencies)
    files = {
        "video frames": clock.source,
        "tactile left pad": streams.tactile_file,
        "tactile right pad": streams.tactile_file,
        "robot log": streams.robot_file,
    }
    cameras = cameras or []
    for camera in cameras:
        files.update(camera.files())
    try:
        shares = _camera_miss_shares(clock, streams, latencies, settings, cameras)
        also_cover = {name: t for camera in cameras for name, t in camera.streams_s().items()}
        alignment = align_frames(
            clock.times,
            tactile.left.times,
            tactile.right.times,
            robot.times,
            rgb_latency_s=latencies["rgb"],
            tactile_latency_s=latencies["tactile"],
            robot_latency_s=latencies["robot"],
            max_tactile_gap_s=settings.max_tactile_gap_s,
            max_robot_gap_s=settings.max_robot_gap_s,
            first_frame=clock.lead_in_frames,
            also_cover=also_cover or None,
        )
        state = resample_robot(
            robot.times - latencies["robot"],
            robot.eef_pos,
            robot.eef_rot_axis_angle,
            robot.gripper_width,
            alignment.frame_times,
        )
    except EpisodeRejected as exc:
        raise EpisodeRejected(
            exc.problem, stream=exc.stream, path=files.get(exc.stream or "", raw.folder), hint=exc.hint
        ) from exc
    zero = float(clock.times[0]) - latencies["rgb"]
    rows = [
        align_camera(
            camera,
            alignment.frame_times,
            missed_share=share,
            max_tactile_gap_s=settings.max_tactile_gap_s,
            max_robot_gap_s=settings.max_robot_gap_s,
            first_frame_s=zero,
            first_index=alignment.frame_start,
        )
        for camera, share in zip(cameras, shares, strict=True)
    ]
    return alignment, state, rows


def _camera_miss_shares(
    clock: FrameClock,
    streams: EpisodeStreams,
    latencies: dict[str, float],
    settings: SyncSettings,
    cameras: list[CameraInputs],
) -> list[float]:
    """Each further camera's share of camera0's frames it has no frame for (within half a frame
    period), over the frames in the span every pad and robot log covers; a camera over
    ``max_camera_miss_share`` rejects the episode
    (:func:`~feltcli.sync.further_cameras.check_camera_frames`)."""
    if not cameras:
        return []
    frames = clock.times[clock.lead_in_frames :] - latencies["rgb"]
    pads, lag = streams.tactile, latencies["tactile"]
    covering = {
        "tactile left pad": pads.left.times - lag,
        "tactile right pad": pads.right.times - lag,
        "robot log": streams.robot.times - latencies["robot"],
    }
    for camera in cameras:
        covering.update(camera.streams_s(frames=False))
    lo, hi = common_span(covering)
    timeline = frames[(frames >= lo) & (frames <= hi)]
    zero = float(clock.times[0]) - latencies["rgb"]
    return [
        check_camera_frames(
            timeline, camera, max_miss_share=settings.max_camera_miss_share, first_frame_s=zero
        )
        for camera in cameras
    ]


def _check_clock_meets_streams(
    clock: FrameClock, streams: EpisodeStreams, latencies: dict[str, float]
) -> None:
    """A timecode or QR clock that places the video where no tactile or robot sample is: a named
    rejection (a wrong camera clock offset, a wrong QR, a video of another session), not a guess."""
    first, last = float(clock.times[0]) - latencies["rgb"], float(clock.times[-1]) - latencies["rgb"]
    pads = streams.tactile
    spans = {
        "tactile": np.concatenate([pads.left.times, pads.right.times]) - latencies["tactile"],
        "robot": streams.robot.times - latencies["robot"],
    }
    missed = [name for name, times in spans.items() if times.max() < first or times.min() > last]
    if missed:
        covered = "; ".join(f"{name} {_utc(t.min())}..{_utc(t.max())}" for name, t in spans.items())
        raise EpisodeRejected(
            f"the {clock.name} clock puts the video at {_utc(first)}..{_utc(last)}, outside the "
            f"{' and '.join(missed)} span ({covered}; {clock.detail})",
            stream="video frames",
            path=clock.source,
            hint="check the camera clock offset (--camera-clock-offset, meta.json camera_clock_offset_s)"
            if clock.name == "timecode"
            else "check the QR clock's phone and --qr-latency",
        )


def _utc(epoch_s: float) -> str:
    stamp = datetime.datetime.fromtimestamp(epoch_s, tz=datetime.UTC)
    return stamp.strftime("%Y-%m-%d %H:%M:%S.%f")[:-3] + " UTC"


def _latencies(meta: EpisodeMeta, settings: SyncSettings, *, capture_times: bool = False) -> dict[str, float]:
    """The episode's latencies: its ``meta.json``'s where it gives them, else the run's settings
    (:func:`~feltcli.sync.frame_clock.applied_latencies`)."""
    return applied_latencies(
        meta,
        settings.rgb_latency_s,
        settings.tactile_latency_s,
        settings.robot_latency_s,
        capture_times=capture_times,
    )


def _lowdim_rows(state: RobotState, alignment: Alignment) -> dict[str, np.ndarray]:
    """The episode's robot and time keys, one row per kept frame."""
    return {
        **_robot_rows(state, alignment.n_frames, 0),
        "timestamp": alignment.frame_times.astype(np.float64),
    }


def _robot_rows(state: RobotState, n: int, robot: int) -> dict[str, np.ndarray]:
    """UMI's keys of robot ``robot`` (the gripper camera ``robot`` films), one row per kept frame."""
    pose = np.concatenate([state.eef_pos, state.eef_rot_axis_angle], axis=1).astype(np.float32)
    return {  # ROBOT_KEYS
        f"robot{robot}_eef_pos": state.eef_pos.astype(np.float32),
        f"robot{robot}_eef_rot_axis_angle": state.eef_rot_axis_angle.astype(np.float32),
        f"robot{robot}_gripper_width": state.gripper_width.astype(np.float32).reshape(n, 1),
        # As UMI: the episode's first / last pose, repeated over its rows.
        f"robot{robot}_demo_start_pose": np.repeat(pose[:1], n, axis=0),
        f"robot{robot}_demo_end_pose": np.repeat(pose[-1:], n, axis=0),
    }


def _frame_cleaner(
    raw: RawEpisode, meta: EpisodeMeta, video: VideoInfo, settings: SyncSettings
) -> tuple[FrameCleaner, TagSearch | None]:
    """What cleans the episode's frames (its mask: ``meta.json``'s, else the run's), and where tags
    are detected (None: no inpainting)."""
    mask_path = (
        raw.folder / meta.mask if meta.mask is not None else (Path(settings.mask) if settings.mask else None)
    )
    keep = None if mask_path is None else read_mask(mask_path, (video.width, video.height))
    crop = CropBox.centered(video.width, video.height)
    search = (
        TagSearch.around(
            crop, video.width, video.height, detection_factor(video.width, settings.aruco_detect_width)
        )
        if settings.inpaint
        else None
    )
    cleaner = FrameCleaner(
        crop,
        settings.size,
        keep_mask=keep,
        detector=TagDetector(settings.aruco_dict, search) if search is not None else None,
        enlarge=settings.tag_enlarge,
        method=settings.inpaint_method,
    )
    return cleaner, search


def episode_blocks(
    episode: PreparedEpisode,
    *,
    block_frames: int = BLOCK_FRAMES,
    decode_threads: int = 0,
    image_codec: str | None = None,
) -> Iterator[dict[str, Any]]:
    """Decode and clean the kept frames; yield blocks with every output key (``OUTPUT_KEYS``, and
    ``camera{i}_rgb``, ``camera{i}_tactile``, ``robot{i}_*`` of each further camera).

    The crop + resize, tag detection and inpainting run in ``decode_threads`` worker threads
    beside the decoder (one thread when 0); each thread has its own cleaner. With an
    ``image_codec`` (a replay-buffer codec name) the frames are also encoded there, as they come,
    and ``camera0_rgb`` comes as :class:`~feltcli.store.chunk_writer.EncodedRows`: worker processes send
    a third of the bytes, and the writer only stores chunk files (so an episode's last block is
    not encoded after its last frame, while the next episode waits; 1080p bench, 6 alternating
    rounds: ratio median 0.489 → 0.529). Updates ``episode.report`` (tags inpainted, seconds) as it goes.
    Memory: one block (and each further camera's decoder a frame or so ahead).
    """
    al = episode.alignment
    size = episode.cleaner.size
    report = episode.report
    started = time.perf_counter() - report.seconds
    compressor = None if image_codec is None else make_compressor(image_codec)
    workers = max(1, decode_threads)
    with contextlib.ExitStack() as stack:
        reader = stack.enter_context(
            FrameReader(episode.video, size=size, luma_search=episode.tag_search, threads=decode_threads)
        )
        cleaned = reader.map_frames(
            al.frame_start, al.frame_stop, _FrameCleaning(episode.cleaner, compressor), workers=workers
        )
        further = [
            _camera_rows(stack, camera, size, compressor, decode_threads) for camera in episode.cameras
        ]
        for lo in range(0, al.n_frames, block_frames):
            hi = min(lo + block_frames, al.n_frames)
            block: dict[str, Any] = {
                "camera0_rgb": _rgb_rows(cleaned, hi - lo, size, compressor, report),
                "camera0_tactile": np.concatenate(
                    [episode.left_values[al.left_index[lo:hi]], episode.right_values[al.right_index[lo:hi]]],
                    axis=2,
                ).astype(np.float32, copy=False),
            }
            block.update({key: value[lo:hi] for key, value in episode.lowdim.items()})
            for camera, rows in zip(episode.cameras, further, strict=True):
                block[f"{camera.name}_rgb"] = _rgb_rows(rows, hi - lo, size, compressor, report)
                tactile = camera.tactile(lo, hi)
                if tactile is not None:
                    block[f"{camera.name}_tactile"] = tactile
            report.seconds = time.perf_counter() - started
            yield block
        cleaned.close()
    report.seconds = time.perf_counter() - started


class _FrameCleaning:
    """Cleans (and with a compressor, encodes) one decoded frame; each thread has its own cleaner."""

    def __init__(self, cleaner: FrameCleaner, compressor: Any):
        self.cleaner, self.compressor = cleaner, compressor
        self.local = threading.local()

    def __call__(self, frame: DecodedFrame) -> tuple[np.ndarray, int, bytes | None]:
        cleaner = getattr(self.local, "cleaner", None)
        if cleaner is None:
            cleaner = self.local.cleaner = self.cleaner.copy()
        tags = cleaner.clean(frame.image, frame.luma)
        chunk = None if self.compressor is None else encode_row(self.compressor, frame.image)
        return frame.image, tags, chunk


def _rgb_rows(
    cleaned: Iterator[tuple[np.ndarray, int, bytes | None]],
    n: int,
    size: int,
    compressor: Any,
    report: EpisodeReport,
) -> np.ndarray | EncodedRows:
    """The next ``n`` cleaned frames as one block's RGB rows (counting their tags in ``report``)."""
    images = None if compressor is not None else np.empty((n, size, size, 3), dtype=np.uint8)
    chunks: list[bytes] = []
    for k in range(n):
        image, tags, chunk = next(cleaned)
        report.tags_inpainted += tags
        report.frames_with_tags += tags > 0
        if chunk is not None:
            chunks.append(chunk)
        else:
            images[k] = image
    return (
        images if compressor is None else EncodedRows.of(tuple(chunks), compressor, (size, size, 3), np.uint8)
    )


def _camera_rows(
    stack: contextlib.ExitStack, camera: PreparedCamera, size: int, compressor: Any, decode_threads: int
) -> Iterator[tuple[np.ndarray, int, bytes | None]]:
    """A further camera's cleaned frame for each stored row, in row order: its frames are decoded
    once, in order, and a frame two rows share is handed out twice (its tags counted once)."""
    index = camera.rows.frame_index
    reader = stack.enter_context(
        FrameReader(
            camera.rows.camera.video, size=size, luma_search=camera.tag_search, threads=decode_threads
        )
    )
    first, stop = (int(index[0]), int(index[-1]) + 1) if len(index) else (0, 0)
    cleaned = reader.map_frames(
        first, stop, _FrameCleaning(camera.cleaner, compressor), workers=max(1, decode_threads)
    )
    stack.callback(cleaned.close)

    def rows() -> Iterator[tuple[np.ndarray, int, bytes | None]]:
        current, frame = first - 1, None
        for wanted in index:
            while current < wanted:
                frame, current = next(cleaned), current + 1
            assert frame is not None
            image, tags, chunk = frame
            yield image, tags, chunk
            frame = (image, 0, chunk)

    return rows()


def rejected_report(raw: RawEpisode, exc: FeltError, seconds: float = 0.0) -> EpisodeReport:
    return EpisodeReport(name=raw.name, status="rejected", reason=exc.one_line(), seconds=seconds)


@dataclass(frozen=True)
class RunOptions:
    """How a sync runs (not what it stores): processes, rows per block, decoder threads."""

    workers: int = 1
    block_frames: int = BLOCK_FRAMES
    decode_threads: int = 1
    shared: SharedStreams | None = None  # the session's streams, parsed once (feltcli.raw.session)

    def validate(self) -> RunOptions:
        if self.workers < 1:
            raise ConfigError(f"--workers must be >= 1, got {self.workers}")
        if self.block_frames < 1:
            raise ConfigError(f"the block size must be >= 1 frame, got {self.block_frames}")
        return self


class EpisodeSink(Protocol):
    """Where :func:`sync_episode` hands one episode: its plan, its blocks, then its outcome."""

    def plan(self, name: str, kept: int) -> None: ...

    def block(self, name: str, block: dict[str, Any]) -> None: ...

    def done(self, report: EpisodeReport) -> None: ...

    def rejected(self, report: EpisodeReport) -> None: ...


def sync_episode(
    raw: RawEpisode,
    settings: SyncSettings,
    options: RunOptions,
    sink: EpisodeSink,
    *,
    prepared: PreparedEpisode | EpisodeReport | None = None,
) -> EpisodeReport:
    """One episode from its raw files to ``sink``; returns its report (kept or rejected).

    ``prepared`` is the episode already read and aligned (or its rejection), when the caller did
    that ahead. A user error in the episode's files rejects it (the sink drops what it was handed);
    a :class:`~feltcli.base.errors.StoreError` is the store's, not the episode's, and is raised.
    """
    started = time.perf_counter()
    try:
        episode = prepare_episode(raw, settings, options.shared) if prepared is None else prepared
        if isinstance(episode, EpisodeReport):  # rejected while it was prepared ahead
            sink.rejected(episode)
            return episode
        sink.plan(raw.name, episode.report.frames_kept)
        blocks = episode_blocks(
            episode,
            block_frames=options.block_frames,
            decode_threads=options.decode_threads,
            image_codec=settings.image_codec,
        )
        for block in blocks:
            sink.block(raw.name, block)
    except FeltError as exc:
        if isinstance(exc, StoreError):
            raise
        report = rejected_report(raw, exc, time.perf_counter() - started)
        sink.rejected(report)
        return report
    sink.done(episode.report)
    return episode.report


def prepare_or_reject(
    raw: RawEpisode, settings: SyncSettings, shared: SharedStreams | None = None
) -> PreparedEpisode | EpisodeReport:
    """:func:`prepare_episode`, or the episode's rejection report (a store error is raised)."""
    started = time.perf_counter()
    try:
        return prepare_episode(raw, settings, shared)
    except FeltError as exc:
        if isinstance(exc, StoreError):
            raise
        return rejected_report(raw, exc, time.perf_counter() - started)


__all__ = [
    "OUTPUT_KEYS",
    "ROBOT_KEYS",
    "EpisodeReport",
    "EpisodeSink",
    "PreparedCamera",
    "PreparedEpisode",
    "RunOptions",
    "SyncSettings",
    "episode_blocks",
    "prepare_episode",
    "prepare_or_reject",
    "rejected_report",
    "stored_keys",
    "sync_episode",
]
