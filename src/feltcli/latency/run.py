"""`felt latency RAW_DIR`: every episode's RGB and tactile latency, relative to the robot log, pooled.

Episodes are read with the readers `felt sync` uses (:mod:`feltcli.raw.episode`), and their frame
times come from the same calls :func:`feltcli.sync.episode.prepare_episode` makes; per-episode
``meta.json`` latencies centre that episode's search, as they would override sync's flags. Nothing
is written into RAW_DIR. Episodes run in parallel worker processes (``workers``), one at a time in
this process when there is one worker.
"""

from __future__ import annotations

import dataclasses
import multiprocessing
import os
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
from feltcli.frames.video import probe_video
from feltcli.latency.estimate import Pooled, Reference, pool_latencies, rgb_latency, tactile_latency
from feltcli.latency.features import FeatureSettings, frame_features
from feltcli.latency.report import EpisodeLatency, LatencyReport
from feltcli.latency.search import LagFit, LagWindow
from feltcli.raw.episode import (
    EpisodeMeta,
    RawEpisode,
    find_episodes,
    read_meta,
    read_robot,
    read_tactile,
)
from feltcli.sync.frame_clock import ClockOptions, read_frame_clock
from feltcli.sync.timeline import check_stream_times


@dataclass(frozen=True)
class LatencySettings:
    """The configured latencies (the search centres; the robot's is the reference) and the search."""

    rgb_latency_s: float = RGB_LATENCY_S
    tactile_latency_s: float = TACTILE_LATENCY_S
    robot_latency_s: float = ROBOT_LATENCY_S
    search_s: float = 0.5
    features: FeatureSettings = FeatureSettings()
    clock: ClockOptions = ClockOptions()  # how frames are timed, as felt sync --clock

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


def measure_episode(raw: RawEpisode, settings: LatencySettings) -> EpisodeLatency:
    """One episode's fits; a file that cannot be read makes the episode undetermined, with its reason."""
    try:
        return _measure(raw, settings)
    except FeltError as exc:
        if isinstance(exc, StoreError):
            raise
        why = LagFit.undetermined(f"unreadable: {exc.one_line()}")
        return EpisodeLatency(raw.name, why, why)


def _measure(raw: RawEpisode, settings: LatencySettings) -> EpisodeLatency:
    raw.check_folder()
    meta = read_meta(raw.meta)
    tactile = read_tactile(raw.tactile())
    robot = read_robot(raw.robot())
    # the frame-time step of prepare_episode: the same clock, chosen the same way
    video = probe_video(raw.video)
    clock = read_frame_clock(raw, meta, video, settings.clock.for_episode(meta))
    received = clock.times
    for times, stream in (
        (received, "video frames"),
        (tactile.left.times, "tactile left pad"),
        (tactile.right.times, "tactile right pad"),
        (robot.times, "robot log"),
    ):
        check_stream_times(times, stream)
    configured = _configured(meta, settings, capture_times=clock.gives_capture_times)
    reference = Reference(
        robot.times - configured["robot_latency_s"],
        robot.gripper_width,
        robot.eef_pos,
        robot.eef_rot_axis_angle,
    )
    tactile_fit = tactile_latency(
        tactile.left.times,
        tactile.left.values,
        tactile.right.times,
        tactile.right.values,
        reference,
        LagWindow(configured["tactile_latency_s"], settings.search_s),
    )
    rgb_window = LagWindow(configured["rgb_latency_s"], settings.search_s)
    if reference.stillness():
        rgb_fit = LagFit.undetermined(reference.stillness())
    else:
        # decode only up to the last frame that can meet the robot log
        needed = int(np.searchsorted(received, reference.times_s[-1] + rgb_window.low_s, side="right"))
        features = frame_features(video, min(needed, video.n_frames), settings.features)
        rgb_fit = rgb_latency(features, received, reference, rgb_window)
    return EpisodeLatency(raw.name, rgb_fit, tactile_fit)


def _configured(meta: EpisodeMeta, settings: LatencySettings, *, capture_times: bool) -> dict[str, float]:
    """The latencies sync would use for this episode: meta.json's, else the command's; a clock of
    capture times (timecode, QR) centres the RGB search on 0, as sync subtracts none."""
    keys = ("rgb_latency_s", "tactile_latency_s", "robot_latency_s")
    configured = {k: getattr(settings, k) if getattr(meta, k) is None else getattr(meta, k) for k in keys}
    if capture_times and meta.rgb_latency_s is None:
        configured["rgb_latency_s"] = 0.0
    return configured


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
    todo = select_episodes(raw_dir, episodes)
    results: dict[str, EpisodeLatency] = {}
    workers = min(workers, len(todo))
    if workers == 1:
        for raw in todo:
            results[raw.name] = measure_episode(raw, settings)
            if on_episode is not None:
                on_episode(len(results), len(todo), raw.name)
    else:
        features = dataclasses.replace(
            settings.features,
            decode_threads=settings.features.decode_threads or max(1, usable_cores() // workers),
        )
        settings = dataclasses.replace(settings, features=features)
        with (
            _single_threaded_blas(),
            ProcessPoolExecutor(workers, mp_context=multiprocessing.get_context("spawn")) as pool,
        ):
            futures = {pool.submit(measure_episode, raw, settings): raw.name for raw in todo}
            for future, name in futures.items():
                results[name] = future.result()
                if on_episode is not None:
                    on_episode(len(results), len(todo), name)
    ordered = [results[raw.name] for raw in todo]
    return LatencyReport(
        configured={
            "rgb": settings.rgb_latency_s,
            "tactile": settings.tactile_latency_s,
            "robot": settings.robot_latency_s,
        },
        episodes=ordered,
        pooled={stream: _pool(ordered, stream) for stream in ("rgb", "tactile")},
        seconds=time.perf_counter() - started,
    )


def _pool(episodes: list[EpisodeLatency], stream: str) -> Pooled:
    fits = [getattr(e, stream) for e in episodes if getattr(e, stream).status == "ok"]
    return pool_latencies([f.latency_s for f in fits], [f.standard_error_s for f in fits])
