"""The example dataset's bimanual takes (``DemoConfig.cameras`` > 1): camera1.. of each episode.

Each further camera films its own gripper, with its own objects, pads and robot log (a physical
episode drawn from its own seed), on the same host clock as camera0. Its frames lie a fixed share of
a frame period (``extra_camera_phase``) after camera0's, so the frame sync must pick is never in
doubt, and it is timed by its own clock (``extra_camera_clock``): a GoPro timecode whose camera
clock runs ``extra_camera_clock_offset_s`` behind the host by default (written to its meta.json, as
a user who measured it would). The folder layout is docs/raw-format.md, "Several cameras"; each
camera folder gets its own ``truth.npz``.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import numpy as np

from feltcli.raw.demo_clocks import timecode_tags
from feltcli.raw.demo_config import DemoConfig
from feltcli.raw.demo_scene import PhysicalEpisode, sample_episode, video_rate

CAMERA_SEED_STEP = 7919
"""camera i's physical episode is drawn with seed ``seed + i × this`` (a gripper of its own)."""


@dataclass(frozen=True)
class FurtherCamera:
    """One further camera of a take: its sub-folder, its physical episode, the settings it is written with."""

    folder_name: str
    episode: PhysicalEpisode
    config: DemoConfig


def further_cameras(config: DemoConfig, index: int, camera0: PhysicalEpisode) -> list[FurtherCamera]:
    """camera1 .. camera{cameras - 1} of episode ``index`` (empty for a single-camera dataset)."""
    return [_camera(config, index, camera0, i) for i in range(1, config.cameras)]


def _camera(config: DemoConfig, index: int, camera0: PhysicalEpisode, camera: int) -> FurtherCamera:
    own = dataclasses.replace(
        config,
        seed=config.seed + CAMERA_SEED_STEP * camera,
        cameras=1,
        clock=config.extra_camera_clock,
        write_rgb_timestamps=True,
        camera_clock_offset_s=0.0,
        dropout_episodes=(),
        shared_tactile_episodes=(),
        shared_robot_episodes=(),
        qr_timecode=False,
    )
    drawn = sample_episode(own, index)
    plan = dataclasses.replace(drawn.plan, clock_s=camera0.plan.clock_s)  # one host clock for the rig
    rate = float(video_rate(config.fps))
    first = float(camera0.rgb_t[0]) + config.extra_camera_phase / rate
    start, stop = plan.stream_spans_s["rgb"]
    k = np.arange(math.ceil((start - first) * rate), math.floor((stop - first) * rate) + 1)
    rgb_t = first + k / rate
    jitter = 0.0003 * np.random.default_rng([own.seed, index, 3]).standard_normal(len(rgb_t))
    episode = dataclasses.replace(drawn, plan=plan, rgb_t=rgb_t, rgb_receive_jitter_s=jitter)
    if own.clock == "timecode":
        own = dataclasses.replace(own, camera_clock_offset_s=_grid_offset(config, episode))
    return FurtherCamera(f"camera{camera}", episode, own)


def _grid_offset(config: DemoConfig, episode: PhysicalEpisode) -> float:
    """The camera clock offset near ``extra_camera_clock_offset_s`` that puts the first frame exactly
    on the camera's timecode grid: the generator then keeps the frames' host times (and their phase
    to camera0's) as drawn, where it would otherwise move them by up to half a frame."""
    nominal = config.extra_camera_clock_offset_s
    camera_first = episode.plan.clock_s + float(episode.rgb_t[0]) - nominal
    _, on_grid = timecode_tags(camera_first, config.fps)
    return nominal + (camera_first - on_grid)
