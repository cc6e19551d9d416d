"""Per-pad tactile latencies: each pad timed on its own pressure, and the report says when they differ."""

from __future__ import annotations

from pathlib import Path

import pytest

import feltcli.latency.run as latency_run
from feltcli.latency.estimate import PAD_DIFFERENCE_S, PadDifference, Pooled, pads_differ
from feltcli.latency.report import LatencyReport
from feltcli.latency.run import LatencySettings, measure_latencies
from feltcli.raw.demo import DemoConfig, generate_raw_dataset
from helpers.cli import run_felt
from helpers.latency_recordings import Recordings, forget_latencies

LEFT_S, RIGHT_S = 0.015, 0.050  # the right pad 35 ms behind the left


@pytest.fixture(scope="module")
def delayed_right_pad(tmp_path_factory: pytest.TempPathFactory) -> Path:
    raw = tmp_path_factory.mktemp("pads") / "raw"
    config = DemoConfig(
        n_episodes=4, duration_s=5.0, width=160, height=120, rgb_latency_s=0.25, tactile_latency_s=LEFT_S,
        tactile_latency_right_s=RIGHT_S, tactile_format="npz", robot_format="npz", with_mask=False, seed=3,
    )  # fmt: skip
    generate_raw_dataset(raw, config)
    forget_latencies(raw)
    return raw


@pytest.fixture(scope="module")
def delayed_report(delayed_right_pad: Path) -> LatencyReport:
    """``measure_latencies`` of the takes with a delayed right pad, measured once (read only)."""
    return measure_latencies(delayed_right_pad)


def test_a_delayed_right_pad_is_reported_as_differing_with_both_pads_near_the_truth(
    delayed_report: LatencyReport,
) -> None:
    report = delayed_report
    left, right, difference = (report.pads[k] for k in ("left", "right", "right_minus_left"))
    assert left.episodes_used == right.episodes_used == 4
    assert abs(left.estimate_s - LEFT_S) <= 0.010 and left.ci95_s[0] <= LEFT_S <= left.ci95_s[1]
    assert abs(right.estimate_s - RIGHT_S) <= 0.010 and right.ci95_s[0] <= RIGHT_S <= right.ci95_s[1]
    assert abs(difference.estimate_s - (RIGHT_S - LEFT_S)) <= 0.010
    assert report.pads_differ
    assert all(e.pads is not None and e.pads.differ for e in report.episodes)
    detail = report.to_dict()["detail"]
    assert detail["pads"]["differ"] is True
    assert all(e["pads_differ"] is True for e in detail["episodes"])


def test_pads_with_one_latency_are_not_flagged(recordings: Recordings) -> None:
    report = recordings.report("above")
    truth = 0.045
    for side in ("left", "right"):
        assert abs(report.pads[side].estimate_s - truth) <= 0.010
    assert not report.pads_differ
    assert not any(e.pads is not None and e.pads.differ for e in report.episodes)
    assert report.to_dict()["detail"]["pads"]["differ"] is False


def test_an_episodes_pads_differ_beyond_three_standard_errors_and_five_ms() -> None:
    assert PadDifference(0.030, 0.005).differ
    assert not PadDifference(0.012, 0.005).differ  # 2.4 standard errors
    assert not PadDifference(PAD_DIFFERENCE_S * 0.8, 0.0001).differ  # sure, but too small to matter
    assert PadDifference(-0.030, 0.005).differ  # the left pad may be the late one


def test_pooled_pads_differ_when_the_interval_of_right_minus_left_excludes_zero() -> None:
    assert pads_differ(Pooled(0.030, (0.025, 0.035), 4))
    assert pads_differ(Pooled(-0.030, (-0.035, -0.025), 4))
    assert not pads_differ(Pooled(0.010, (-0.002, 0.020), 4))
    assert not pads_differ(Pooled(0.004, (0.002, 0.006), 4))  # excludes 0, under 5 ms
    assert not pads_differ(Pooled(None, None, 0))


def test_felt_latency_says_the_pads_differ_in_lines_that_fit_80_columns(
    delayed_right_pad: Path,
    delayed_report: LatencyReport,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    monkeypatch.setenv("COLUMNS", "80")
    asked = []

    def measured(raw: Path, settings: LatencySettings, **kwargs: object) -> LatencyReport:
        asked.append((Path(raw), settings, kwargs["workers"]))
        return delayed_report  # what the command measures on these takes, measured once

    monkeypatch.setattr(latency_run, "measure_latencies", measured)
    code, out, _ = run_felt(["latency", str(delayed_right_pad), "-q", "-w", "1"], capsys)
    assert code == 0
    assert "the pads DIFFER: right − left +3" in out  # +30..+39 ms
    assert "felt sync applies one tactile latency to both pads" in out
    assert max(len(line) for line in out.splitlines()) <= 80
    assert asked == [(delayed_right_pad, LatencySettings(), 1)]  # the takes, with the defaults
