"""`measure_latencies` on generated recordings whose true latencies are not the paper's."""

from __future__ import annotations

from pathlib import Path

import pytest

from feltcli.latency.run import measure_latencies
from helpers.latency_recordings import TRUTHS, Recordings, write_static_take


@pytest.mark.parametrize("setting", sorted(TRUTHS))
def test_pooled_estimates_land_near_the_truth_and_their_intervals_hold_it(
    recordings: Recordings, setting: str
) -> None:
    rgb_truth, tactile_truth = TRUTHS[setting]
    report = measure_latencies(recordings.raw(setting))  # searched around the paper's latencies
    rgb, tactile = report.pooled["rgb"], report.pooled["tactile"]
    assert rgb.episodes_used >= 3 and tactile.episodes_used >= 3
    assert abs(rgb.estimate_s - rgb_truth) <= 0.005
    assert abs(tactile.estimate_s - tactile_truth) <= 0.010
    assert rgb.ci95_s[0] <= rgb_truth <= rgb.ci95_s[1]
    assert tactile.ci95_s[0] <= tactile_truth <= tactile.ci95_s[1]
    assert report.exit_code == 0


def test_a_static_take_is_undetermined_and_says_why(tmp_path: Path) -> None:
    write_static_take(tmp_path / "raw" / "still")
    report = measure_latencies(tmp_path / "raw")
    (episode,) = report.episodes
    assert episode.status == "undetermined"
    assert episode.reason.startswith("no grasp") and "no motion" in episode.reason
    assert episode.to_dict()["rgb_latency_s"] is None and episode.to_dict()["tactile_latency_s"] is None
    assert report.pooled["rgb"].episodes_used == 0 and report.exit_code == 1
