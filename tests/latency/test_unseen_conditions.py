"""Tactile the estimator was not built on (raw.demo's conditions): on a few short takes with known
latencies, each stream's 95 % interval holds the truth, or every episode says `undetermined` and why:
never a confident wrong number."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from feltcli.latency.estimate import (
    NORMALISED,
    STARTS_IN_CONTACT,
    Pooled,
    Reference,
    branch_disagreement,
    edge_lags,
    held_creep,
    normalised_pad,
    tactile_latency,
)
from feltcli.latency.report import LatencyReport
from feltcli.latency.run import measure_latencies
from feltcli.latency.search import LagFit, LagWindow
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


@pytest.mark.slow
def test_hysteresis_over_more_takes_still_holds_the_truth(tmp_path: Path) -> None:
    """Eight takes (≈ 12 s: three are too few to narrow the interval past the truth): the monotone
    fit's interval, [0.050, 0.055] s, misses 0.047 s and every lag at which the contacts start and
    end at one width (0.0291–0.0496 s), so no take is pooled and each says why."""
    report = _measured(tmp_path / "raw", n_episodes=8, seed=11, pressure="hysteresis")
    _holds_or_says_why(report, "tactile")
    assert report.pooled["tactile"].episodes_used == 0
    for episode in report.episodes:
        assert episode.tactile.reason.startswith(
            "closing and opening give different lags (contact edges: 29.1–49.6 ms;"
        )
        assert episode.tactile.reason.endswith("pressure is not a function of width (hysteresis?)")
    assert report.pooled["rgb"].episodes_used == 8  # the frames still time the camera


# ----------------------------------------------------------------------------------------------------
# The same checks on arrays built from formulas.


def _width(t: np.ndarray) -> np.ndarray:
    """Open 0.08 m, closes to 0.03 m between 1 and 2 s, holds, opens between 3 and 4 s."""
    return 0.08 - 0.05 * (np.clip(t - 1.0, 0.0, 1.0) - np.clip(t - 3.0, 0.0, 1.0))


def _reference() -> Reference:
    t = np.arange(0.0, 5.0, 1 / 60)
    return Reference(t, _width(t), np.zeros((len(t), 3)), np.zeros((len(t), 3)))


def _pads(latency_s: float, creep: float = 0.0, normalise: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """A pad's sample times and values: pressure in proportion to how far the fingers close past
    0.045 m, growing by ``creep`` of itself over the hold (2–3 s) where asked, each contact frame
    divided by its peak where asked."""
    t = np.arange(0.0, 5.0, 1 / 23) + latency_s
    physical = t - latency_s
    squeeze = np.clip((0.045 - _width(physical)) / 0.015, 0.0, 1.0)
    squeeze = squeeze * (1.0 + creep * np.clip(physical - 2.0, 0.0, 1.0))
    values = np.zeros((len(t), 12, 32), dtype=np.float32)
    values[:, 3:9, 10:20] = 0.5 * squeeze[:, None, None]
    values += np.random.default_rng(1).uniform(0, 0.002, values.shape).astype(np.float32)
    if normalise:
        peaks = values.reshape(len(t), -1).max(axis=1)
        touching = peaks > 0.05
        values[touching] /= peaks[touching, None, None]
    return t, values


def test_normalised_pad_tells_scaled_frames_from_a_pressure_that_saturates() -> None:
    _, plain = _pads(0.047)
    _, scaled = _pads(0.047, normalise=True)
    assert not normalised_pad(plain) and normalised_pad(scaled)
    saturated = np.minimum(plain * 3.0, 1.0)  # the hold's cells clipped at 1.0, the ramps' below it
    assert not normalised_pad(saturated)
    t, _ = _pads(0.047)
    fit = tactile_latency(t, scaled, t, plain, _reference(), LagWindow(0.02))
    assert fit.status == "undetermined" and fit.reason == NORMALISED


def test_held_creep_measures_a_pressure_that_moves_while_the_width_holds() -> None:
    reference = _reference()
    t, plain = _pads(0.047)
    _, creeping = _pads(0.047, creep=0.4)
    flat = plain.reshape(len(t), -1).sum(axis=1)
    rising = creeping.reshape(len(t), -1).sum(axis=1)
    assert held_creep(t, flat / flat.max(), reference, 0.047) < 0.01
    # the hold is physical 2–3 s (the width at its narrowest): a running median of 5 over a rising
    # sequence is its middle sample, so the change is from the hold's 3rd sample to its 3rd-last
    signal = rising / rising.max()
    hold = signal[(t - 0.047 >= 2.0) & (t - 0.047 <= 3.0)]
    assert held_creep(t, signal, reference, 0.047) == pytest.approx(hold[-3] - hold[2], abs=1e-6)
    assert hold[-3] - hold[2] > 0.2  # most of the 0.4 / 1.4 that the pressure grows by
    assert tactile_latency(t, plain, t, plain, reference, LagWindow(0.02)).status == "ok"
    # (on these straight-line ramps a creeping pressure already makes the fit flat; the generator's
    # compliant objects, above, are where the hold check is what refuses them)
    assert tactile_latency(t, creeping, t, creeping, reference, LagWindow(0.02)).status == "undetermined"


def test_edge_lags_hold_the_latency_that_makes_each_contact_start_and_end_at_one_width() -> None:
    reference = _reference()
    t, plain = _pads(0.047)
    signal = plain.reshape(len(t), -1).sum(axis=1)
    signal = (signal - signal.min()) / np.ptp(signal)
    low, high = edge_lags([(t, signal)], reference, 0.047)
    assert low <= 0.047 <= high
    # the width closes and opens at one speed: the onset and the release each pin the lag to within
    # a pad sample period, so the two edges together to within one
    assert 0.0 < high - low <= 1 / 23 + 0.001
    # the same pressure letting go one sample later (as a pad that holds on would): the edges then
    # allow later lags than the true one
    late = signal.copy()
    release = int(np.flatnonzero(signal > 0.05)[-1])
    late[release + 1] = late[release]
    assert edge_lags([(t, late)], reference, 0.047)[1] > high
    assert edge_lags([(t[: release - 5], signal[: release - 5])], reference, 0.047) is None  # no release


def _ok(edges_s: tuple[float, float] | None) -> LagFit:
    return LagFit(status="ok", latency_s=0.05, standard_error_s=0.002, edge_lags_s=edges_s)


def test_branch_disagreement_when_the_pooled_interval_misses_every_edge_lag() -> None:
    fits = [_ok((0.040, 0.050)), _ok((0.0446, 0.060)), _ok(None), LagFit.undetermined("x")]
    assert branch_disagreement(fits, Pooled(0.046, (0.043, 0.048), 2)) == ""
    assert branch_disagreement(fits, Pooled(0.051, (0.0503, 0.055), 2)) == ""  # within the grid step
    why = branch_disagreement(fits, Pooled(0.052, (0.0506, 0.055), 2))
    assert why == (
        "closing and opening give different lags (contact edges: 44.6–50.0 ms; pressure fit: 52.0 ms, "
        "95 % [50.6, 55.0]): pressure is not a function of width (hysteresis?)"
    )
    assert branch_disagreement([_ok((0.040, 0.045)), _ok((0.050, 0.06))], Pooled(0.046, (0.04, 0.05), 2))
    assert branch_disagreement([_ok(None)], Pooled(0.046, (0.04, 0.05), 1)) == ""
