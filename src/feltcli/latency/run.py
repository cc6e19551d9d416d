"""`felt latency RAW_DIR`: every episode's RGB and tactile latency, relative to the robot log, pooled.

Episodes are read through :func:`feltcli.sync.episode.read_episode`, the very call `felt sync`
makes: the same readers, the same frame clock, the same latencies (meta.json's over the command's;
none for RGB under a capture clock) and the session's shared streams for an episode without its own
(parsed once into a temporary folder, never into RAW_DIR). Each search is centred on the latency
sync would apply, and fits only the frames sync stores (a QR clock's lead-in left out). A bimanual
take's further cameras (``camera1/`` …) are measured each against its own robot log, with its own
clock and latencies (:func:`measure_cameras`). Episodes run in parallel worker processes
(``workers``), one at a time in this process when there is one worker.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
import tempfile
import time
from collections.abc import Callable, Iterator
from concurrent.futures import ProcessPoolExecutor
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from feltcli.base.cores import usable_cores
from feltcli.base.defaults import FRAME_CLOCKS, RGB_LATENCY_S, ROBOT_LATENCY_S, TACTILE_LATENCY_S
from feltcli.base.errors import ConfigError, FeltError, StoreError
from feltcli.frames.video import VideoInfo
from feltcli.latency.estimate import Reference, pad_latency, rgb_latency, tactile_latency
from feltcli.latency.features import FeatureSettings, frame_features
from feltcli.latency.report import EpisodeLatency, LatencyReport, RgbClock
from feltcli.latency.search import Acceptance, LagFit, LagWindow
from feltcli.lerobot.input_kind import require_kind
from feltcli.raw.cameras import camera_folder_name, further_cameras
from feltcli.raw.episode import EpisodeMeta, RawEpisode, RobotLog, TactileStreams, find_episodes
from feltcli.raw.session import SharedStreams, needs_shared_streams
from feltcli.sync.episode import SyncSettings, read_episode
from feltcli.sync.frame_clock import ClockOptions, FrameClock
from feltcli.sync.further_cameras import read_camera
from feltcli.sync.timeline import check_stream_times

NO_PADS = "no pads (this camera's gripper has no tactile pads)"


@dataclass(frozen=True)
class LatencySettings:
    """The configured latencies (the search centres; the robot's is the reference) and the search."""

    rgb_latency_s: float = RGB_LATENCY_S
    tactile_latency_s: float = TACTILE_LATENCY_S
    robot_latency_s: float = ROBOT_LATENCY_S
    search_s: float = 0.5
    features: FeatureSettings = FeatureSettings()
    clock: ClockOptions = ClockOptions()  # how frames are timed, as felt sync --clock
    cameras: dict | None = None  # camera1..'s own settings, as SyncSettings.cameras (--config)

    def validate(self) -> LatencySettings:
        for name in ("rgb_latency_s", "tactile_latency_s", "robot_latency_s"):
            value = getattr(self, name)
            if not np.isfinite(value) or value < 0:
                raise ConfigError(f"{name} must be a finite number of seconds >= 0, got {value}")
        if self.clock.clock not in FRAME_CLOCKS:
            choices = ", ".join(FRAME_CLOCKS)
            raise ConfigError(f"unknown --clock {self.clock.clock!r}", hint=f"choose one of {choices}")
        if not 0.02 <= self.search_s <= 5.0:
            raise ConfigError(f"--search must be 0.02..5 s, got {self.search_s}")
        return self

    def sync_settings(self) -> SyncSettings:
        """The settings `felt sync` would read the episodes with (latencies and clocks)."""
        return SyncSettings(
            rgb_latency_s=self.rgb_latency_s,
            tactile_latency_s=self.tactile_latency_s,
            robot_latency_s=self.robot_latency_s,
            clock=self.clock.clock,
            camera_clock_offset_s=self.clock.camera_clock_offset_s,
            qr_latency_s=self.clock.qr_latency_s,
            qr_search_s=self.clock.qr_search_s,
            cameras=self.cameras,
        )


def measure_episode(
    raw: RawEpisode, settings: LatencySettings, shared: SharedStreams | None = None
) -> EpisodeLatency:
    """One episode's fits; a file that cannot be read makes the episode undetermined, with its reason."""
    try:
        return _measure(raw, settings, shared)
    except FeltError as exc:
        if isinstance(exc, StoreError):
            raise
        why = LagFit.undetermined(f"unreadable: {exc.one_line()}")
        return EpisodeLatency(raw.name, why, why, why, why)


@dataclass(frozen=True)
class _CameraStreams:
    """One camera's streams as sync reads them: camera0's from :func:`read_episode`, a further
    camera's from :func:`~feltcli.sync.further_cameras.read_camera`."""

    name: str
    meta: EpisodeMeta
    video: VideoInfo
    clock: FrameClock
    latencies: dict[str, float]
    tactile: TactileStreams | None  # None: a gripper without pads
    robot: RobotLog
    shared: tuple[str, ...] = ()


def measure_cameras(
    raw: RawEpisode, settings: LatencySettings, shared: SharedStreams | None = None
) -> list[tuple[int, EpisodeLatency]]:
    """Every camera's fits, ``(camera, fits)``: camera0's (:func:`measure_episode`), then each
    further camera's (``camera1/`` …), its RGB and its gripper's pads against its own robot log,
    read with its own clock and latencies as sync reads it (named ``<episode>/camera{i}``)."""
    measured = [(0, measure_episode(raw, settings, shared))]
    try:
        cameras = further_cameras(raw)
    except FeltError:
        return measured  # sync rejects the episode for its camera folders; camera0 is still measured
    sync = settings.sync_settings()
    for index, camera_raw in enumerate(cameras, start=1):
        camera_sync = sync.for_camera(index)
        try:
            read = read_camera(camera_raw, index, camera_sync, shared)
            camera = _CameraStreams(
                camera_raw.name, read.meta, read.video, read.clock, read.latencies, read.tactile, read.robot
            )
            measured.append((index, _fit(camera, camera_sync, settings)))
        except FeltError as exc:
            if isinstance(exc, StoreError):
                raise
            why = LagFit.undetermined(f"unreadable: {exc.one_line()}")
            measured.append((index, EpisodeLatency(camera_raw.name, why, why, why, why)))
    return measured


def _measure(raw: RawEpisode, settings: LatencySettings, shared: SharedStreams | None) -> EpisodeLatency:
    sync = settings.sync_settings()
    inputs = read_episode(raw, sync, shared)
    streams = inputs.streams
    camera = _CameraStreams(
        raw.name, inputs.meta, inputs.video, inputs.clock, inputs.latencies, streams.tactile, streams.robot,
        tuple(streams.shared),
    )  # fmt: skip
    return _fit(camera, sync, settings)


def _fit(camera: _CameraStreams, sync: SyncSettings, settings: LatencySettings) -> EpisodeLatency:
    """One camera's fits: its RGB against its own robot log, its pads against the same log."""
    tactile, robot, received = camera.tactile, camera.robot, camera.clock.times
    streams = [(received, "video frames"), (robot.times, "robot log")]
    if tactile is not None:
        streams[1:1] = [(tactile.left.times, "tactile left pad"), (tactile.right.times, "tactile right pad")]
    for times, stream in streams:
        check_stream_times(times, stream)
    latencies = camera.latencies
    reference = Reference(
        robot.times - latencies["robot"], robot.gripper_width, robot.eef_pos, robot.eef_rot_axis_angle
    )
    tactile_window = LagWindow(latencies["tactile"], settings.search_s)
    if tactile is None:
        tactile_fit = left = right = LagFit.undetermined(NO_PADS)
    else:
        tactile_fit = tactile_latency(
            tactile.left.times, tactile.left.values, tactile.right.times, tactile.right.values,
            reference, tactile_window,
        )  # fmt: skip
        left = pad_latency(tactile.left.times, tactile.left.values, reference, tactile_window)
        right = pad_latency(tactile.right.times, tactile.right.values, reference, tactile_window)
    clock = _rgb_clock(camera, sync)
    rgb_window = LagWindow(latencies["rgb"], settings.search_s)
    # only the frames sync stores: a QR clock's lead-in (the filmed clock, the covered lens) shows
    # no gripper, and its frames would be fitted as if the camera filmed the grasp
    lead_in = camera.clock.lead_in_frames
    stored = received[lead_in:]
    if reference.stillness():
        rgb_fit = LagFit.undetermined(reference.stillness())
    else:
        # decode only up to the last frame that can meet the robot log (at the window's highest lag)
        needed = lead_in + int(
            np.searchsorted(stored, reference.times_s[-1] + rgb_window.high_s, side="right")
        )
        features = frame_features(camera.video, min(needed, camera.video.n_frames), settings.features)
        features = features[lead_in:]
        # a capture clock's residual offset has either sign: a best fit below 0 is a measurement there
        accept = Acceptance(negative_tolerance_s=np.inf) if clock.family != "receive" else Acceptance()
        rgb_fit = rgb_latency(features, stored, reference, rgb_window, accept)
    return EpisodeLatency(
        camera.name,
        rgb_fit,
        tactile_fit,
        left,
        right,
        clock,
        camera.shared,
        tactile_applied_s=latencies["tactile"],
        tactile_set_in_meta=camera.meta.tactile_latency_s is not None,
    )


def _rgb_clock(inputs: _CameraStreams, sync: SyncSettings) -> RgbClock:
    """What sync applies to this camera's frame times, and what a flag can still change there."""
    name, meta = inputs.clock.name, inputs.meta
    options = sync.clock_options(meta)
    if name == "timecode":
        setting, in_meta = options.camera_clock_offset_s, meta.camera_clock_offset_s is not None
    elif name == "qr":
        setting, in_meta = options.qr_latency_s, meta.qr_latency_s is not None
    else:
        setting, in_meta = inputs.latencies["rgb"], meta.rgb_latency_s is not None
    return RgbClock(name, inputs.latencies["rgb"], setting, in_meta)


def select_episodes(raw_dir: str | Path, names: list[str] | None) -> list[RawEpisode]:
    episodes = find_episodes(raw_dir)
    if not names:
        return episodes
    known = {e.name: e for e in episodes}
    missing = [n for n in names if n not in known]
    if missing:
        raise ConfigError(
            f"no such episodes {missing}", path=raw_dir, hint=f"found {', '.join(sorted(known))}"
        )
    return [known[n] for n in names]


@contextmanager
def _single_threaded_blas() -> Iterator[None]:
    """Worker processes inherit one BLAS thread each: the fits' matrices are small, and several
    processes each running a pool of BLAS threads on the same cores slow down many times over."""
    keys = ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS", "MKL_NUM_THREADS")
    saved = {k: os.environ.get(k) for k in keys}
    for k in keys:
        os.environ.setdefault(k, "1")
    try:
        yield
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)


def measure_latencies(
    raw_dir: str | Path,
    settings: LatencySettings = LatencySettings(),
    *,
    episodes: list[str] | None = None,
    workers: int = 1,
    on_episode: Callable[[int, int, str], None] | None = None,
) -> LatencyReport:
    """Measure every episode (in sorted name order) and pool the ``ok`` ones.

    ``on_episode(done, total, name)`` is called as each episode finishes.
    """
    settings = settings.validate()
    if workers < 1:
        raise ConfigError(f"--workers must be >= 1, got {workers}")
    started = time.perf_counter()
    require_kind(raw_dir, ("raw",), "a raw-data folder")  # a store's data/ and meta/ are no episodes
    todo = select_episodes(raw_dir, episodes)
    with tempfile.TemporaryDirectory(prefix="felt-latency-session-") as cache:
        # the session's shared streams, parsed once as sync does (outside RAW_DIR)
        shared = None
        if needs_shared_streams(raw_dir, [raw.folder for raw in todo]):
            shared = SharedStreams.prepare(raw_dir, cache)
        ordered = _measure_all(todo, settings, shared, workers, on_episode)
    by_camera: dict[int, list[EpisodeLatency]] = {}
    for measured in ordered:
        for index, fits in measured:
            by_camera.setdefault(index, []).append(fits)
    sync = settings.sync_settings()
    cameras = {}
    for index in sorted(i for i in by_camera if i > 0):
        camera_sync = sync.for_camera(index)
        configured = {
            "rgb": camera_sync.rgb_latency_s,
            "tactile": camera_sync.tactile_latency_s,
            "robot": camera_sync.robot_latency_s,
        }
        cameras[camera_folder_name(index)] = LatencyReport.pool(configured, by_camera[index])
    report = LatencyReport.pool(
        {
            "rgb": settings.rgb_latency_s,
            "tactile": settings.tactile_latency_s,
            "robot": settings.robot_latency_s,
        },
        by_camera.get(0, []),
        seconds=time.perf_counter() - started,
    )
    return dataclasses.replace(report, cameras=cameras) if cameras else report


def _measure_all(
    todo: list[RawEpisode],
    settings: LatencySettings,
    shared: SharedStreams | None,
    workers: int,
    on_episode: Callable[[int, int, str], None] | None,
) -> list[list[tuple[int, EpisodeLatency]]]:
    results: dict[str, list[tuple[int, EpisodeLatency]]] = {}
    workers = min(workers, len(todo))
    if workers <= 1:
        for raw in todo:
            results[raw.name] = measure_cameras(raw, settings, shared)
            if on_episode is not None:
                on_episode(len(results), len(todo), raw.name)
        return [results[raw.name] for raw in todo]
    features = dataclasses.replace(
        settings.features,
        decode_threads=settings.features.decode_threads or max(1, usable_cores() // workers),
    )
    settings = dataclasses.replace(settings, features=features)
    with (
        _single_threaded_blas(),
        ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool,
    ):
        futures = {pool.submit(measure_cameras, raw, settings, shared): raw.name for raw in todo}
        for future, name in futures.items():
            results[name] = future.result()
            if on_episode is not None:
                on_episode(len(results), len(todo), name)
    return [results[raw.name] for raw in todo]
