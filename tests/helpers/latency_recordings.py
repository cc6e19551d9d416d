"""Recordings for the latency tests: example episodes with latencies unlike the paper's, and a
static take (nothing moves, nothing touches). The session-wide fixture is in tests/latency/conftest.py."""

from __future__ import annotations

import json
from pathlib import Path

import av
import numpy as np
import pytest

from feltcli.latency.report import LatencyReport
from feltcli.latency.run import measure_latencies
from feltcli.raw.demo import DemoConfig, generate_raw_dataset
from helpers.shared_inputs import built_once

TRUTHS = {"below": (0.22, 0.008), "above": (0.42, 0.045)}  # (rgb, tactile) s; the paper's: 0.315, 0.020


def forget_latencies(raw_dir: Path) -> None:
    """Drop the true latencies the generator writes into meta.json, so that the search starts from
    the paper's defaults, as on a rig nobody measured."""
    for meta_path in raw_dir.glob("*/meta.json"):
        meta = json.loads(meta_path.read_text())
        for key in ("rgb_latency_s", "tactile_latency_s", "robot_latency_s"):
            meta.pop(key, None)
        meta_path.write_text(json.dumps(meta))


class Recordings:
    """Example datasets by truth setting, generated on first use once a run (every xdist worker reads
    the same folders) and measured once a session by each worker that asks."""

    def __init__(self, tmp_path_factory: pytest.TempPathFactory):
        self.tmp_path_factory = tmp_path_factory
        self.made: dict[str, Path] = {}
        self.reports: dict[str, LatencyReport] = {}

    def report(self, setting: str) -> LatencyReport:
        """``measure_latencies`` of a setting's recordings with its defaults, measured once a session
        (tests read the report, none changes it)."""
        if setting not in self.reports:
            self.reports[setting] = measure_latencies(self.raw(setting))
        return self.reports[setting]

    def raw(self, setting: str) -> Path:
        if setting not in self.made:
            rgb, tactile = TRUTHS[setting]
            config = DemoConfig(
                n_episodes=4, duration_s=5.0, width=160, height=120, rgb_latency_s=rgb,
                tactile_latency_s=tactile, tactile_format="npz", robot_format="npz", with_mask=False, seed=3,
            )  # fmt: skip

            def build(folder: Path) -> None:
                generate_raw_dataset(folder / setting, config)
                forget_latencies(folder / setting)

            self.made[setting] = built_once(self.tmp_path_factory, f"latency_{setting}", build) / setting
        return self.made[setting]


def write_static_take(folder: Path, *, seconds: float = 4.0, fps: int = 30) -> None:
    """An episode in which nothing moves: a still (slightly noisy) scene, an idle gripper, pads at rest."""
    folder.mkdir(parents=True)
    rng = np.random.default_rng(0)
    n = int(seconds * fps)
    with av.open(str(folder / "rgb.mp4"), "w") as container:
        stream = container.add_stream("libx264", rate=fps)
        stream.width, stream.height, stream.pix_fmt = 64, 64, "yuv420p"
        scene = rng.integers(0, 255, size=(64, 64, 3), dtype=np.uint8)
        for _ in range(n):
            noisy = np.clip(scene + rng.normal(0, 2, scene.shape), 0, 255).astype(np.uint8)
            container.mux(stream.encode(av.VideoFrame.from_ndarray(noisy, format="rgb24")))
        container.mux(stream.encode(None))
    start = 1.7e9
    np.save(folder / "rgb_timestamps.npy", start + 0.315 + np.arange(n) / fps)
    pad_t = start + 0.02 + np.arange(0.0, seconds, 1 / 23)
    rest = np.abs(rng.normal(0, 0.002, size=(len(pad_t), 12, 32))).astype(np.float32)
    np.savez(folder / "tactile.npz", left_times=pad_t, left=rest, right_times=pad_t + 0.01, right=rest)
    robot_t = start + 0.001 + np.arange(0.0, seconds, 1 / 60)
    r = len(robot_t)
    np.savez(
        folder / "robot.npz",
        timestamp=robot_t,
        eef_pos=np.tile([0.4, 0.0, 0.25], (r, 1)),
        eef_rot_axis_angle=np.tile([3.1, 0.0, 0.0], (r, 1)),
        gripper_width=np.full(r, 0.078),
    )
