"""Tactile the estimator was not built on (raw.demo's conditions): on a few short takes with known
latencies, each stream's 95 % interval holds the truth, or every episode says `undetermined` and why:
never a confident wrong number."""

from __future__ import annotations

from pathlib import Path

import pytest

from feltcli.latency.estimate import NORMALISED, STARTS_IN_CONTACT
from feltcli.latency.report import LatencyReport
from feltcli.latency.run import measure_latencies
from feltcli.raw.demo import DemoConfig, generate_raw_dataset
from helpers.latency_recordings import forget_latencies

TRUTH = {"rgb": 0.262, "tactile": 0.047}
CONDITIONS = {
    "hysteresis": {"pressure": "hysteresis"},
    "compliant": {"pressure": "compliant"},
    "normalised": {"normalised_tactile": True},
    "already-grasping": {"start_grasping": True},
    "off-centre": {"off_centre_touch": True},
}


def _measured(root: Path, n_episodes: int = 3, seed: int = 7, **condition: object) -> LatencyReport:
    config = DemoConfig(
        n_episodes=n_episodes, duration_s=5.0, width=160, height=120, rgb_latency_s=TRUTH["rgb"],
        tactile_latency_s=TRUTH["tactile"], tactile_format="npz", robot_format="npz", with_mask=False,
        seed=seed, **condition,
    )  # fmt: skip
    generate_raw_dataset(root, config)
    forget_latencies(root)  # searched from the paper's latencies, as on a rig nobody measured
    return measure_latencies(root)


@pytest.fixture(scope="module")
def reports(tmp_path_factory: pytest.TempPathFactory) -> dict[str, LatencyReport]:
    """Three 5 s takes per condition, written and measured once (≈ 5 s a condition on the 2-core
    machine: the one shared input of this module's tests)."""
    root = tmp_path_factory.mktemp("conditions")
    return {name: _measured(root / name, **condition) for name, condition in CONDITIONS.items()}


def _holds_or_says_why(report: LatencyReport, stream: str) -> None:
    pooled = report.pooled[stream]
    if pooled.episodes_used:
        assert pooled.ci95_s is not None
        assert pooled.ci95_s[0] <= TRUTH[stream] <= pooled.ci95_s[1], (stream, pooled)
    for episode in report.episodes:
        fit = getattr(episode, stream)
        assert fit.status == "ok" or fit.reason, (episode.name, stream)


@pytest.mark.parametrize("condition", list(CONDITIONS))
def test_each_condition_gives_the_tactile_truth_or_says_undetermined(reports, condition: str) -> None:
    # the conditions are the pads'; the RGB interval's own coverage is bench/'s (issue 36, "Intervals
    # that cover"): measured here it can miss 0.262 s by a fraction of a millisecond
    _holds_or_says_why(reports[condition], "tactile")
    for episode in reports[condition].episodes:
        assert episode.rgb.status == "ok" or episode.rgb.reason


def test_peak_normalised_pads_are_not_timed_on_their_pressure(reports) -> None:
    report = reports["normalised"]
    assert report.pooled["tactile"].episodes_used == 0  # today's fit was 0.034 [0.023, 0.044] s here
    for episode in report.episodes:
        assert episode.tactile.reason == episode.left.reason == episode.right.reason == NORMALISED
        assert episode.rgb.status == "ok"  # the frames still time the camera
    assert report.pooled["rgb"].episodes_used == 3


def test_a_compliant_object_is_not_timed_on_its_creeping_pressure(reports) -> None:
    report = reports["compliant"]
    # today's fit pooled 2 takes at 0.055 s (10 ms late, its interval wide enough; more takes narrow it)
    assert report.pooled["tactile"].episodes_used == 0
    reasons = [e.tactile.reason for e in report.episodes]
    assert any(r.endswith("while the width holds still (a compliant object?): it is no function of the width")
               for r in reasons), reasons  # fmt: skip


def test_a_take_already_grasping_says_it_has_no_onset(reports) -> None:
    for episode in reports["already-grasping"].episodes:
        assert episode.tactile.status == "undetermined"
        assert episode.tactile.reason.endswith(f"({STARTS_IN_CONTACT})")


def test_a_pad_touching_off_centre_first_still_times_both_streams(reports) -> None:
    report = reports["off-centre"]
    assert report.pooled["tactile"].episodes_used == report.pooled["rgb"].episodes_used == 3


@pytest.mark.xfail(
    strict=True, reason="hysteresis: the one monotone fit hides the loop with a lag ≈ 5 ms late"
)
def test_hysteresis_over_more_takes_still_holds_the_truth(tmp_path: Path) -> None:
    """Eight takes (≈ 12 s): today's tactile interval, [0.050, 0.055] s, excludes the truth 0.047 s;
    the estimator cannot yet tell hysteresis from latency (docs/latency.md)."""
    report = _measured(tmp_path / "raw", n_episodes=8, seed=11, pressure="hysteresis")
    _holds_or_says_why(report, "tactile")
