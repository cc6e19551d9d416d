"""One dead pad (all zeros): the live pad alone gives the tactile latency; the report names the dead one."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from feltcli.latency.run import measure_latencies
from feltcli.raw.demo import DemoConfig, generate_raw_dataset

TACTILE_TRUTH = 0.047


def _takes(root: Path) -> Path:
    config = DemoConfig(
        n_episodes=2, duration_s=6.0, width=160, height=120, rgb_latency_s=0.262,
        tactile_latency_s=TACTILE_TRUTH, tactile_format="npz", robot_format="npz", with_mask=False, seed=5,
    )  # fmt: skip
    generate_raw_dataset(root, config)
    return root


def _kill_right_pad(raw: Path) -> None:
    for path in raw.glob("*/tactile.npz"):
        pads = dict(np.load(path))
        pads["right"] = np.zeros_like(pads["right"])
        np.savez(path, **pads)


@pytest.mark.slow
def test_a_dead_right_pad_leaves_the_left_pad_to_time_the_tactile_stream(tmp_path: Path) -> None:
    """Stays slow: the takes measured twice, healthy and with the right pad dead (the left pad's fit
    must be the same in both)."""
    raw = _takes(tmp_path / "raw")
    healthy = measure_latencies(raw)
    _kill_right_pad(raw)
    report = measure_latencies(raw)
    tactile = report.pooled["tactile"]
    assert tactile.episodes_used == 2
    assert abs(tactile.estimate_s - TACTILE_TRUTH) <= 0.005
    assert tactile.ci95_s[0] <= TACTILE_TRUTH <= tactile.ci95_s[1]
    # the left pad's own fit, the same as on the healthy takes
    assert abs(tactile.estimate_s - healthy.pads["left"].estimate_s) <= 0.0005
    for episode in report.episodes:
        assert episode.tactile.status == "ok"
        assert "tactile: right pad feels nothing (dead?): timed on the left pad alone" in episode.reason
    assert [e["dead_pad"] for e in report.detail()["episodes"]] == ["right", "right"]
    assert [e["dead_pad"] for e in healthy.detail()["episodes"]] == [None, None]
