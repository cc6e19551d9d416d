"""The lag search at any width `felt latency --search` allows (docs/latency.md): each lag is judged on
the samples the robot log covers at that lag, so a wide window neither starves every lag of data nor
pools a fit from its edge.

Three 6 s takes as `examples/make_demo_raw.py --rgb-latency 0.262 --tactile-latency 0.047 --duration 6`
writes them (searched around meta.json's latencies), and three whose clocks are seconds off (searched
around the paper's latencies, as on a rig nobody measured). At the widest window's edge, 3 s, the
robot log covers half of a take."""

from __future__ import annotations

from pathlib import Path

import pytest

from feltcli.latency.report import LatencyReport
from feltcli.latency.run import LatencySettings, measure_latencies
from feltcli.raw.demo import DemoConfig, generate_raw_dataset
from helpers.latency_recordings import forget_latencies

EXAMPLE = (0.262, 0.047)  # (rgb, tactile) s
CLOCKS_OFF = (2.5, 1.2)  # (rgb, tactile) s: far outside the default ±0.5 s of the paper's 0.315 / 0.020


class Takes:
    def __init__(self, root: Path):
        self.root = root
        self.reports: dict[tuple[str, float], LatencyReport] = {}

    def raw(self, setting: str) -> Path:
        folder = self.root / setting
        if not folder.exists():
            rgb, tactile = EXAMPLE if setting == "example" else CLOCKS_OFF
            config = DemoConfig(
                n_episodes=3, duration_s=6.0, width=160, height=120, rgb_latency_s=rgb,
                tactile_latency_s=tactile, tactile_format="npz", robot_format="npz", with_mask=False,
            )  # fmt: skip
            generate_raw_dataset(folder, config)
            if setting == "clocks_off":
                forget_latencies(folder)
        return folder

    def report(self, setting: str, search_s: float) -> LatencyReport:
        key = (setting, search_s)
        if key not in self.reports:
            self.reports[key] = measure_latencies(self.raw(setting), LatencySettings(search_s=search_s))
        return self.reports[key]


@pytest.fixture(scope="module")
def takes(tmp_path_factory: pytest.TempPathFactory) -> Takes:
    return Takes(tmp_path_factory.mktemp("search_window"))


def test_the_default_window_finds_the_example_latencies(takes: Takes) -> None:
    report = takes.report("example", 0.5)
    for stream, truth in zip(("rgb", "tactile"), EXAMPLE, strict=True):
        pooled = report.pooled[stream]
        assert pooled.episodes_used == 3
        assert pooled.ci95_s[0] <= truth <= pooled.ci95_s[1]


@pytest.mark.slow
@pytest.mark.parametrize("search_s", [1.5, 3.0])
def test_a_wider_window_suggests_what_the_default_one_does(takes: Takes, search_s: float) -> None:
    """Stays slow: each wide window is a search of its own over every lag in it, on all three takes."""
    narrow, wide = takes.report("example", 0.5), takes.report("example", search_s)
    for stream in ("rgb", "tactile"):
        assert wide.pooled[stream].episodes_used == 3, [e.reason for e in wide.episodes]
        lo, hi = narrow.pooled[stream].ci95_s
        assert lo <= wide.pooled[stream].estimate_s <= hi


@pytest.mark.slow
def test_clocks_seconds_off_are_found_by_a_window_that_reaches_them(takes: Takes) -> None:
    """Stays slow: the clocks-off takes written and searched over ±3 s (a window that reaches 2.5 s)."""
    report = takes.report("clocks_off", 3.0)
    for stream, truth in zip(("rgb", "tactile"), CLOCKS_OFF, strict=True):
        pooled = report.pooled[stream]
        assert pooled.episodes_used >= 2, [e.reason for e in report.episodes]
        assert abs(pooled.estimate_s - truth) <= 0.010
        assert pooled.ci95_s[0] <= truth <= pooled.ci95_s[1]


def test_a_window_that_reaches_one_stream_finds_it_and_suggests_nothing_for_the_other(takes: Takes) -> None:
    report = takes.report("clocks_off", 1.5)  # tactile 1.2 s lies inside 0.020 ± 1.5, rgb 2.5 s outside
    tactile = report.pooled["tactile"]
    assert tactile.episodes_used >= 2 and abs(tactile.estimate_s - CLOCKS_OFF[1]) <= 0.010
    assert report.pooled["rgb"].episodes_used == 0
    assert all(e.rgb.status == "undetermined" for e in report.episodes)


def test_a_window_that_reaches_neither_stream_suggests_nothing(takes: Takes) -> None:
    report = takes.report("clocks_off", 0.5)
    assert report.pooled["rgb"].episodes_used == 0 and report.pooled["tactile"].episodes_used == 0
