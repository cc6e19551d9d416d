"""The example dataset's settings (:class:`DemoConfig`) and their checks: what `examples/make_demo_raw.py`'s
flags set. The paper's stream rates are the defaults (supplement, "Collection Hardware").
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import av

from feltcli.base.defaults import PAD_SHAPE, QR_LATENCY_S, RGB_LATENCY_S, ROBOT_LATENCY_S, TACTILE_LATENCY_S
from feltcli.base.errors import ConfigError

# Paper constants (supplement, "Collection Hardware" table; the latencies of "Timestamp Alignment"
# are base.defaults').
TACTILE_HZ = 23.0
ROBOT_HZ = 60.0
RGB_FPS = 60.0
PAD_ROWS, PAD_COLS = PAD_SHAPE  # FlexiTac pad: 12 across the finger x 32 along it (paper, "Hardware")

TRUTH_HZ = 240.0  # rate of the regular ground-truth grid in truth.npz
HOST_CLOCK_BASE_S = 1.7e9  # Unix-like host clock; episode i starts near base + 1000 i
EPISODE_CLOCK_SPACING_S = 1000.0

EPISODE_NAME = re.compile(r"^episode_\d+$")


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
    qr_shown_s: float = 0.5  # qr: how long the phone's QR clock is filmed at the start
    qr_black_s: float = 0.0  # qr: then the lens is covered this long (Touch-in-the-Wild's cut marker)
    qr_timecode: bool = False  # qr: the MP4 also carries a GoPro timecode (camera_clock_offset_s off)
    iso_times: bool = False  # tactile.json times as ISO-8601 UTC text instead of epoch numbers
    shared_tactile_episodes: tuple[int, ...] = ()  # their pads (every camera's) go to one root session bag
    shared_robot_episodes: tuple[int, ...] = ()  # their robot logs (every camera's) go to one root log
    creation_time_at: str = "first_frame"  # timecode: creation_time of the "first_frame" or "last_frame"
    host_clock_base_s: float = HOST_CLOCK_BASE_S  # episode i starts near this + 1000 i (host clock)
    frame_code: bool = False  # draw each frame's index into it (raw.demo_frame_code: tests read it)
    # Tactile the latency estimator was not built on (docs/latency.md, "Data the estimator cannot time").
    pressure: str = "width"  # width (a function of it) | hysteresis (higher while opening) | compliant
    normalised_tactile: bool = False  # each contact frame scaled to peak 1.0 (Touch-in-the-Wild's driver)
    start_grasping: bool = False  # each take starts holding its first object (it never closes on it)
    off_centre_touch: bool = False  # first objects far off-centre: one pad touches first, at an edge row
    # Bimanual takes (raw.demo_cameras): camera1.. in camera{i}/, each with its own gripper's pads and
    # robot log, timed by its own clock.
    cameras: int = 1  # wrist cameras per take (1..4)
    extra_camera_clock: str = "timecode"  # camera1..'s clock: timestamps | meta | timecode
    extra_camera_clock_offset_s: float = -1.25  # timecode: camera1..'s clock is this far behind the host
    extra_camera_phase: float = 0.3  # camera1..'s frames lie this share of a frame period after camera0's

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
PRESSURE_MODELS = ("width", "hysteresis", "compliant")


def check_config(config: DemoConfig) -> str:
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
    for name in ("dropout_episodes", "shared_tactile_episodes", "shared_robot_episodes"):
        bad = [i for i in getattr(config, name) if not 0 <= i < config.n_episodes]
        if bad:
            raise ConfigError(f"{name} {bad} are outside 0..{config.n_episodes - 1}")
    if config.clock not in ("timestamps", "meta", "timecode", "qr"):
        raise ConfigError(f"clock must be timestamps, meta, timecode or qr, got {config.clock!r}")
    if not (config.qr_shown_s > 0 and config.qr_black_s >= 0):
        raise ConfigError(f"qr_shown_s must be > 0 and qr_black_s >= 0, got {config.qr_shown_s}, "
                          f"{config.qr_black_s}")
    if config.creation_time_at not in ("first_frame", "last_frame"):
        raise ConfigError("creation_time_at must be 'first_frame' or 'last_frame', "
                          f"got {config.creation_time_at!r}")
    if config.pressure not in PRESSURE_MODELS:
        raise ConfigError(f"pressure must be one of {', '.join(PRESSURE_MODELS)}, got {config.pressure!r}")
    if config.qr_text not in ("epoch", "iso"):
        raise ConfigError(f"qr_text must be 'epoch' or 'iso', got {config.qr_text!r}")
    if config.shared_tactile_episodes and config.tactile_format != "json":
        raise ConfigError("a session's shared tactile bag is a tactile.json: use tactile_format 'json'")
    if not 1 <= config.cameras <= 4:
        raise ConfigError(f"cameras must be 1..4, got {config.cameras}")
    if config.extra_camera_clock not in ("timestamps", "meta", "timecode"):
        raise ConfigError("extra_camera_clock must be timestamps, meta or timecode, "
                          f"got {config.extra_camera_clock!r}")
    if not 0.0 <= config.extra_camera_phase < 1.0:
        raise ConfigError(f"extra_camera_phase must be in [0, 1), got {config.extra_camera_phase}")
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

