"""Contact events in time (issue 28): runs, one-to-one matching, timing errors, precision / recall,
coverage; through the store scoring and `felt metrics`."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from feltcli.base.errors import ConfigError
from feltcli.eval.bootstrap import episode_resample_weights
from feltcli.eval.events import ContactTimeline, contact_runs, match_events, pad_events
from feltcli.eval.metrics import MetricsConfig, evaluate_stores
from helpers.cli import run_felt
from helpers.tactile_stores import write_store

FPS = 10.0
PERIOD_MS = 1000.0 / FPS


def pressed(contact: np.ndarray) -> np.ndarray:
    """Tactile frames ``(N, 12, 64)`` from per-pad contact states ``(N, 2)``: 16 cells at 0.8 per pad."""
    tactile = np.zeros((len(contact), 12, 64), dtype=np.float32)
    for pad in range(2):
        tactile[contact[:, pad], :4, 32 * pad : 32 * pad + 4] = 0.8
    return tactile


def runs(n: int, spans: list[tuple[int, int]]) -> np.ndarray:
    """A 1-D contact array of length ``n``, True on each ``[start, stop)``."""
    on = np.zeros(n, dtype=bool)
    for lo, hi in spans:
        on[lo:hi] = True
    return on


def both_pads(left: np.ndarray, right: np.ndarray) -> np.ndarray:
    return np.stack([left, right], axis=1)


GT_LEFT = [(5, 12), (20, 26), (34, 40)]
GT_RIGHT = [(8, 15), (28, 33)]
N = 50


def gt_contact() -> np.ndarray:
    return both_pads(runs(N, GT_LEFT), runs(N, GT_RIGHT))


def stores(
    tmp_path: Path, gt: list[np.ndarray], pred: list[np.ndarray], **kwargs: object
) -> tuple[Path, Path]:
    gt_path = write_store(tmp_path / "gt.zarr", [pressed(c) for c in gt], **kwargs)  # type: ignore[arg-type]
    pred_path = write_store(tmp_path / "pred.zarr", [pressed(c) for c in pred], **kwargs)  # type: ignore[arg-type]
    return gt_path, pred_path


def uniform_times(lengths: list[int]) -> list[np.ndarray]:
    return [np.arange(n) / FPS for n in lengths]


# ------------------------------------------------------------------------------------------- pure functions
def test_runs_shorter_than_min_contact_are_not_events() -> None:
    contact = runs(20, [(0, 2), (4, 7), (9, 10), (12, 20)])
    starts, stops = contact_runs(contact, 3)
    assert starts.tolist() == [4, 12] and stops.tolist() == [7, 20]  # release = the frame after the last
    assert contact_runs(contact, 1)[0].tolist() == [0, 4, 9, 12]
    with pytest.raises(ConfigError):
        contact_runs(contact, 0)


def test_matching_is_one_to_one_within_the_window() -> None:
    # GT 1.0 and 1.3 both reach the prediction at 1.2; only 1.0 reaches 0.7 (inside 0.5 s), so the
    # maximum matching pairs 1.0-0.7 and 1.3-1.2 (issue 36: the same pairs as the old closest-first
    # rule here, for another reason); 5.0 has nothing inside the window.
    gt_index, pred_index = match_events([1.0, 1.3, 5.0], [0.7, 1.2, 6.0], 0.5)
    assert gt_index.tolist() == [0, 1] and pred_index.tolist() == [0, 1]
    gt_index, _ = match_events([1.0], [1.5], 0.5)  # exactly the window apart: a match
    assert gt_index.tolist() == [0]
    assert match_events([1.0], [1.6], 0.5)[0].tolist() == []


def test_a_short_run_in_the_prediction_is_neither_an_event_nor_a_match() -> None:
    times = np.arange(30) / FPS
    gt = runs(30, [(10, 20)])
    pred = runs(30, [(10, 12)])  # two frames: below --min-contact 3
    found = pad_events(times, gt, pred, min_contact=3, window_s=0.5)
    assert (found.gt_events, found.pred_events, found.matched_onsets) == (1, 0, 0)
    assert found.covered_s == pytest.approx(0.2) and found.gt_contact_s == pytest.approx(1.0)


# ------------------------------------------------------------------------------------------- through stores
@pytest.mark.parametrize("k", [1, 2, 3])
def test_a_prediction_delayed_by_k_frames_is_k_periods_late_with_f1_one(tmp_path: Path, k: int) -> None:
    gt = gt_contact()
    delayed = np.zeros_like(gt)
    delayed[k:] = gt[:-k]
    gt_path, pred_path = stores(tmp_path, [gt], [delayed], timestamps=uniform_times([N]))
    events = evaluate_stores(pred_path, gt_path, config=MetricsConfig(bootstrap_resamples=0)).events
    assert events is not None
    assert events.onset_ms.mean_signed.value == pytest.approx(k * PERIOD_MS)
    assert events.onset_ms.median_abs.value == pytest.approx(k * PERIOD_MS)
    assert events.release_ms.mean_signed.value == pytest.approx(k * PERIOD_MS)
    assert events.onset_ms.mean_signed.count == 5 and events.release_ms.mean_signed.count == 5
    assert events.f1.value == 1.0 and events.precision.value == 1.0 and events.recall.value == 1.0
    covered = sum(hi - lo - k for lo, hi in GT_LEFT + GT_RIGHT) / sum(
        hi - lo for lo, hi in GT_LEFT + GT_RIGHT
    )
    assert events.coverage.value == pytest.approx(covered)


def test_an_early_prediction_has_negative_errors(tmp_path: Path) -> None:
    gt = gt_contact()
    early = np.zeros_like(gt)
    early[:-2] = gt[2:]
    gt_path, pred_path = stores(tmp_path, [gt], [early], timestamps=uniform_times([N]))
    events = evaluate_stores(pred_path, gt_path).events
    assert events is not None and events.onset_ms.mean_signed.value == pytest.approx(-2 * PERIOD_MS)


def test_half_the_events_removed_gives_recall_one_half(tmp_path: Path) -> None:
    gt = both_pads(
        runs(N, [(2, 6), (10, 14), (20, 25), (30, 34)]), runs(N, [(3, 8), (15, 19), (27, 31), (40, 45)])
    )
    pred = gt.copy()
    pred[10:14, 0] = pred[30:34, 0] = False  # two of the four left events
    pred[15:19, 1] = pred[40:45, 1] = False  # two of the four right events
    gt_path, pred_path = stores(tmp_path, [gt], [pred], timestamps=uniform_times([N]))
    events = evaluate_stores(pred_path, gt_path).events
    assert events is not None
    assert events.recall.value == 0.5 and events.precision.value == 1.0
    assert events.f1.value == pytest.approx(2 * 4 / (8 + 4))
    assert events.onset_ms.mean_signed.value == 0.0 and events.onset_ms.mean_signed.count == 4


def test_spurious_events_give_the_matching_precision(tmp_path: Path) -> None:
    gt = gt_contact()
    pred = gt.copy()
    pred[44:49, 0] = True  # 3 spurious events, far (> 0.5 s) from every GT onset
    pred[0:4, 1] = True
    pred[40:46, 1] = True
    gt_path, pred_path = stores(tmp_path, [gt], [pred], timestamps=uniform_times([N]))
    events = evaluate_stores(pred_path, gt_path).events
    assert events is not None
    assert events.precision.value == pytest.approx(5 / 8) and events.recall.value == 1.0
    assert events.precision.count == 8 and events.recall.count == 5


def test_events_never_match_across_pads_or_episodes(tmp_path: Path) -> None:
    n = 30
    gt_a = both_pads(runs(n, [(5, 12)]), runs(n, []))
    gt_b = both_pads(runs(n, []), runs(n, []))
    # The prediction puts the event on the other pad of episode a, and on the left pad of episode b.
    pred_a = both_pads(runs(n, []), runs(n, [(5, 12)]))
    pred_b = both_pads(runs(n, [(5, 12)]), runs(n, []))
    gt_path, pred_path = stores(tmp_path, [gt_a, gt_b], [pred_a, pred_b], timestamps=uniform_times([n, n]))
    report = evaluate_stores(pred_path, gt_path, config=MetricsConfig(bootstrap_resamples=0))
    events = report.events
    assert events is not None
    assert events.recall.value == 0.0 and events.precision.value == 0.0 and events.f1.value == 0.0
    assert events.onset_ms.mean_signed.count == 0 and math.isnan(events.onset_ms.mean_signed.value)
    assert [e.values["gt_events"] for e in report.per_episode] == [1, 0]
    assert [e.values["pred_events"] for e in report.per_episode] == [1, 1]


def test_jittered_timestamps_give_the_real_times(tmp_path: Path) -> None:
    rng = np.random.default_rng(4)
    times = np.cumsum(rng.uniform(0.07, 0.13, N))  # steps of 70-130 ms
    gt = gt_contact()
    delayed = np.zeros_like(gt)
    delayed[1:] = gt[:-1]
    gt_path, pred_path = stores(tmp_path, [gt], [delayed], timestamps=[times])
    events = evaluate_stores(pred_path, gt_path).events
    assert events is not None
    onsets = [lo for lo, _ in GT_LEFT + GT_RIGHT]
    releases = [hi for _, hi in GT_LEFT + GT_RIGHT]
    expected_onset = np.mean([times[i + 1] - times[i] for i in onsets]) * 1000
    expected_release = np.mean([times[i + 1] - times[i] for i in releases]) * 1000
    assert events.onset_ms.mean_signed.value == pytest.approx(expected_onset)
    assert events.release_ms.mean_signed.value == pytest.approx(expected_release)
    assert events.onset_ms.mean_signed.value != pytest.approx(PERIOD_MS)  # not the nominal period


def test_a_run_lasting_to_the_episode_end_has_no_release(tmp_path: Path) -> None:
    gt = both_pads(runs(20, [(10, 20)]), runs(20, []))
    gt_path, pred_path = stores(tmp_path, [gt], [gt.copy()], timestamps=uniform_times([20]))
    events = evaluate_stores(pred_path, gt_path).events
    assert events is not None
    assert events.onset_ms.mean_signed.count == 1 and events.release_ms.mean_signed.count == 0


def test_without_timestamps_fps_gives_the_times_and_no_rate_leaves_events_out(tmp_path: Path) -> None:
    gt = gt_contact()
    delayed = np.zeros_like(gt)
    delayed[2:] = gt[:-2]
    gt_path, pred_path = stores(tmp_path, [gt], [delayed])
    report = evaluate_stores(pred_path, gt_path)
    assert report.events is None and "--fps" in report.events_status
    assert report.to_dict()["events"] is None
    events = evaluate_stores(pred_path, gt_path, config=MetricsConfig(event_fps=20.0)).events
    assert events is not None and events.onset_ms.mean_signed.value == pytest.approx(2 * 50.0)
    assert events.settings["time_source"] == "--fps 20"


def test_bootstrap_ci_over_episodes_brackets_the_pooled_onset_error(tmp_path: Path) -> None:
    lengths = [N] * 4
    gts = [gt_contact() for _ in lengths]
    preds = []
    for k in (1, 1, 2, 3):  # episodes late by different amounts
        delayed = np.zeros((N, 2), bool)
        delayed[k:] = gts[0][:-k]
        preds.append(delayed)
    gt_path, pred_path = stores(tmp_path, gts, preds, timestamps=uniform_times(lengths))
    events = evaluate_stores(pred_path, gt_path, config=MetricsConfig(bootstrap_resamples=200)).events
    assert events is not None
    onset = events.onset_ms
    assert onset.mean_signed.value == pytest.approx(np.mean([1, 1, 2, 3]) * PERIOD_MS)
    assert (
        PERIOD_MS <= onset.mean_signed.ci_low <= onset.mean_signed.value <= onset.mean_signed.ci_high <= 300
    )
    assert PERIOD_MS <= onset.median_abs.ci_low <= onset.median_abs.ci_high <= 300
    # Issue 36: the median's interval holds the median (150 ms: the mean of the middle 100 and 200).
    assert onset.median_abs.value == pytest.approx(150.0)
    assert onset.median_abs.ci_low <= onset.median_abs.value <= onset.median_abs.ci_high


# ------------------------------------------------------------------------------------------- felt metrics


def test_felt_metrics_reports_events_in_table_json_per_episode_and_report(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    gt = gt_contact()
    delayed = np.zeros_like(gt)
    delayed[2:] = gt[:-2]
    gt_path, pred_path = stores(tmp_path, [gt, gt], [delayed, gt], timestamps=uniform_times([N, N]))
    out_json, report_dir = tmp_path / "m.json", tmp_path / "report"
    args = [
        "metrics", str(pred_path), str(gt_path), "--no-lpips", "--json", str(out_json), "--per-episode",
        "--report", str(report_dir), "--samples", "2", "--bootstrap", "50",
    ]  # fmt: skip
    code, out, err = run_felt(args, capsys)
    assert code == 0, err
    assert "Onset ms (late +)" in out and "Event F1" in out and "contact events per episode" in out
    assert max(len(line) for line in out.splitlines() if "late +" in line or "Event" in line) <= 80
    events = json.loads(out_json.read_text())["events"]
    assert set(events) >= {"onset_ms", "release_ms", "precision", "recall", "f1", "coverage"}
    assert events["onset_ms"]["mean_signed"] == pytest.approx(100.0)  # 5 events 200 ms late, 5 on time
    assert events["f1"]["value"] == 1.0 and events["settings"]["min_contact_frames"] == 3
    per_episode = json.loads(out_json.read_text())["per_episode"]
    assert [e["onset_ms"] for e in per_episode] == pytest.approx([200.0, 0.0])
    assert (report_dir / "events.png").is_file() and "events.png" in (report_dir / "index.html").read_text()


def test_felt_metrics_flags_set_the_event_rule_and_no_events_skips_them(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    gt = both_pads(runs(N, [(5, 9), (20, 30)]), runs(N, []))
    gt_path, pred_path = stores(tmp_path, [gt], [gt.copy()])  # no timestamps: --fps gives the times
    out_json = tmp_path / "m.json"
    base = ["metrics", str(pred_path), str(gt_path), "--no-lpips", "--json", str(out_json), "--overwrite"]
    code, _, err = run_felt([*base, "--fps", "10", "--min-contact", "5", "--event-window", "0.2"], capsys)
    assert code == 0, err
    events = json.loads(out_json.read_text())["events"]
    assert events["recall"]["count"] == 1  # the 4-frame run is no event at --min-contact 5
    assert events["settings"]["window_s"] == 0.2 and events["settings"]["time_source"] == "--fps 10"
    code, out, err = run_felt([*base, "--no-events"], capsys)
    assert code == 0, err
    data = json.loads(out_json.read_text())
    assert data["events"] is None and data["events_status"] == "skipped (--no-events)"
    assert "Onset ms" not in out
    code, _, err = run_felt([*base, "--min-contact", "0"], capsys)
    assert code == 2 and "--min-contact" in err


# ------------------------------------------------------------------------------------------- issue 36
def test_matching_finds_the_most_pairs_not_the_closest_pair_first() -> None:
    # Closest-first pairs 0.45 with 0.44 and leaves GT 0 with nothing inside 0.5 s (0.90 is 0.90 away);
    # the maximum matching pairs 0 with 0.44 and 0.45 with 0.90: two pairs.
    gt_index, pred_index = match_events([0.0, 0.45], [0.44, 0.90], 0.5)
    assert gt_index.tolist() == [0, 1] and pred_index.tolist() == [0, 1]
    # The same through the events of one pad at 100 fps: onsets at frames 0 / 45 against 44 / 90.
    times = np.arange(120) / 100.0
    found = pad_events(times, runs(120, [(0, 10), (45, 55)]), runs(120, [(44, 50), (90, 100)]))
    assert (found.gt_events, found.pred_events, found.matched_onsets) == (2, 2, 2)
    assert found.onset_errors_s.tolist() == pytest.approx([0.44, 0.45])


def test_among_maximum_matchings_the_smallest_total_difference_wins() -> None:
    # GT 1.0 / 1.4 and predictions 1.1 / 1.5: both pairings are maximum (two pairs); 1.0-1.1 and
    # 1.4-1.5 total 0.2 s, the crossed one 1.0-1.5 and 1.4-1.1 totals 0.8 s.
    gt_index, pred_index = match_events([1.0, 1.4], [1.1, 1.5], 0.5)
    assert gt_index.tolist() == [0, 1] and pred_index.tolist() == [0, 1]


def test_matching_ties_go_to_the_earlier_events() -> None:
    # One prediction exactly between two GT onsets: the earlier GT gets it; and the other way round.
    assert [a.tolist() for a in match_events([1.0, 2.0], [1.5], 0.5)] == [[0], [0]]
    assert [a.tolist() for a in match_events([1.5], [1.0, 2.0], 0.5)] == [[0], [0]]


def test_matching_is_a_maximum_matching_with_the_least_total_difference_on_random_cases() -> None:
    from scipy.optimize import linear_sum_assignment

    rng = np.random.default_rng(36)
    for _ in range(300):
        gt = np.sort(rng.choice(np.arange(0, 4.0, 0.05), rng.integers(0, 7), replace=False))
        pred = np.sort(rng.choice(np.arange(0, 4.0, 0.05), rng.integers(0, 7), replace=False))
        window = float(rng.choice([0.1, 0.3, 0.5, 1.0]))
        g, p = match_events(gt, pred, window)
        assert len(set(g.tolist())) == len(g) and len(set(p.tolist())) == len(p)  # one to one
        assert np.all(np.abs(gt[g] - pred[p]) <= window + 1e-9)
        if len(gt) == 0 or len(pred) == 0:
            assert len(g) == 0
            continue
        # Reference: pairs beyond the window forbidden, as many pairs as possible, then the least total.
        distance = np.abs(pred[None, :] - gt[:, None])
        allowed = distance <= window + 1e-9
        bonus = 10.0 * window * (min(len(gt), len(pred)) + 1)
        rows, cols = linear_sum_assignment(np.where(allowed, distance - bonus, 0.0))
        ok = allowed[rows, cols]
        assert len(g) == ok.sum()
        assert np.abs(gt[g] - pred[p]).sum() == pytest.approx(distance[rows[ok], cols[ok]].sum(), abs=1e-9)


def test_a_one_frame_dropout_does_not_split_a_contact_by_default() -> None:
    contact = runs(30, [(5, 12), (13, 20)])  # frame 12 drops out
    assert contact_runs(contact, 3)[0].tolist() == [5] and contact_runs(contact, 3)[1].tolist() == [20]
    times = np.arange(30) / FPS
    found = pad_events(times, contact, runs(30, [(5, 20)]))
    assert (found.gt_events, found.pred_events, found.matched_onsets) == (1, 1, 1)
    assert found.release_errors_s.tolist() == [0.0]


def test_join_gap_n_closes_dropouts_of_at_most_n_frames() -> None:
    contact = runs(40, [(2, 6), (7, 11), (13, 17), (20, 24)])  # dropouts of 1, 2 and 3 frames
    assert contact_runs(contact, 3, join_gap=0)[0].tolist() == [2, 7, 13, 20]
    assert contact_runs(contact, 3, join_gap=1)[0].tolist() == [2, 13, 20]
    assert contact_runs(contact, 3, join_gap=2)[0].tolist() == [2, 20]
    starts, stops = contact_runs(contact, 3, join_gap=3)
    assert starts.tolist() == [2] and stops.tolist() == [24]
    # The frames joined count toward --min-contact: two 1-frame touches 1 frame apart make 3 frames.
    assert contact_runs(runs(10, [(2, 3), (4, 5)]), 3, join_gap=1)[0].tolist() == [2]
    with pytest.raises(ConfigError):
        contact_runs(contact, 3, join_gap=-1)


def nan_frames(tactile: np.ndarray, frames: slice) -> np.ndarray:
    tactile = tactile.copy()
    tactile[frames] = np.nan
    return tactile


def test_nan_frames_end_a_run_rather_than_bridge_it(tmp_path: Path) -> None:
    gt = both_pads(runs(40, [(5, 25)]), runs(40, []))
    gt_path = write_store(
        tmp_path / "gt.zarr", [nan_frames(pressed(gt), slice(10, 15))], timestamps=[np.arange(40) / FPS]
    )
    pred_path = write_store(tmp_path / "pred.zarr", [pressed(gt)], timestamps=[np.arange(40) / FPS])
    report = evaluate_stores(pred_path, gt_path, allow_nonfinite=True)
    events = report.events
    assert events is not None
    # Frames 10-14 are unknown: [5, 10) and [15, 25) are two events; the first has no release (what
    # happened during the gap is not known), the second releases at frame 25.
    assert report.per_episode[0].values["gt_events"] == 2 and report.per_episode[0].values["pred_events"] == 2
    assert events.onset_ms.mean_signed.count == 2 and events.release_ms.mean_signed.count == 1
    # A one-frame NaN gap is not closed by --join-gap either.
    gt_path = write_store(
        tmp_path / "gt1.zarr", [nan_frames(pressed(gt), slice(12, 13))], timestamps=[np.arange(40) / FPS]
    )
    report = evaluate_stores(pred_path, gt_path, allow_nonfinite=True, config=MetricsConfig(event_join_gap=3))
    assert report.per_episode[0].values["gt_events"] == 2


def test_a_frame_before_nan_frames_counts_for_one_step_of_coverage(tmp_path: Path) -> None:
    gt = both_pads(runs(40, [(5, 25)]), runs(40, []))
    pred = both_pads(runs(40, [(15, 25)]), runs(40, []))
    timestamps = [np.arange(40) / FPS]
    gt_path = write_store(
        tmp_path / "gt.zarr", [nan_frames(pressed(gt), slice(10, 15))], timestamps=timestamps
    )
    pred_path = write_store(tmp_path / "pred.zarr", [pressed(pred)], timestamps=timestamps)
    events = evaluate_stores(pred_path, gt_path, allow_nonfinite=True).events
    assert events is not None
    # GT event time: frames 5-9 and 15-24, 0.1 s each (frame 9 does not last over the 0.5 s gap).
    assert events.coverage.value == pytest.approx(1.0 / 1.5)


def test_felt_metrics_join_gap_flag_reaches_the_events_and_the_json(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    gt = both_pads(runs(N, [(5, 10), (12, 20)]), runs(N, []))  # a 2-frame dropout
    gt_path, pred_path = stores(tmp_path, [gt], [both_pads(runs(N, [(5, 20)]), runs(N, []))])
    out_json = tmp_path / "m.json"
    base = [
        "metrics",
        str(pred_path),
        str(gt_path),
        "--no-lpips",
        "--fps",
        "10",
        "--json",
        str(out_json),
        "--overwrite",
    ]
    code, _, err = run_felt(base, capsys)
    assert code == 0, err
    data = json.loads(out_json.read_text())
    assert data["events"]["settings"]["join_gap_frames"] == 1 and data["events"]["recall"]["count"] == 2
    code, _, err = run_felt([*base, "--join-gap", "2"], capsys)
    assert code == 0, err
    data = json.loads(out_json.read_text())
    assert data["events"]["settings"]["join_gap_frames"] == 2 and data["events"]["recall"]["count"] == 1
    assert data["events"]["recall"]["value"] == 1.0
    assert data["settings"]["metrics"]["event_join_gap"] == 2
    code, _, err = run_felt([*base, "--join-gap", "-1"], capsys)
    assert code == 2 and "--join-gap" in err


# ------------------------------------------------------------------------------------------- intervals
def holds_its_point_or_says_why(value: object) -> bool:
    """``ci_low <= value <= ci_high``, or no interval and a reason (``ci_note``)."""
    low, point, high = value.ci_low, value.value, value.ci_high  # type: ignore[attr-defined]
    if math.isnan(low) or math.isnan(high):
        return math.isnan(point) or bool(getattr(value, "ci_note", None))
    return low <= point <= high


def event_figures(events: object) -> dict[str, object]:
    e = events
    return {
        "onset mean": e.onset_ms.mean_signed, "onset median": e.onset_ms.median_abs,  # type: ignore[attr-defined]
        "release mean": e.release_ms.mean_signed, "release median": e.release_ms.median_abs,  # type: ignore[attr-defined]
        "precision": e.precision, "recall": e.recall, "f1": e.f1, "coverage": e.coverage,  # type: ignore[attr-defined]
    }  # fmt: skip


def timeline_events(
    gts: list[np.ndarray], preds: list[np.ndarray], resamples: int = 200, seed: int = 0
) -> object:
    """The events of episodes given as ``(n, 2)`` contact states (0.1 s frames), without stores."""
    timeline = ContactTimeline(len(gts))
    offset = 0
    for i, (gt, pred) in enumerate(zip(gts, preds, strict=True)):
        rows = np.arange(offset, offset + len(gt))
        timeline.add(rows, np.full(len(gt), i), gt, pred)
        offset += len(gt)
    weights = episode_resample_weights(len(gts), resamples, seed)
    return timeline.result(np.arange(offset) / FPS, weights=weights)


def delayed_run(n: int, start: int, stop: int, k: int) -> np.ndarray:
    return both_pads(runs(n, [(start + k, stop + k)]), runs(n, []))


def test_median_interval_holds_the_median_when_one_episode_holds_every_error() -> None:
    # The real store's case: every matched pair in one episode, an even number of them (errors 100
    # and 300 ms, median 200); the lower median of each resample is 100, so the interval was [100, 100].
    n = 40
    gt = both_pads(runs(n, [(2, 8), (20, 26)]), runs(n, []))
    pred = both_pads(runs(n, [(3, 9), (23, 29)]), runs(n, []))
    empty = np.zeros((n, 2), bool)
    events = timeline_events([gt, empty], [pred, empty])
    median = events.onset_ms.median_abs  # type: ignore[attr-defined]
    assert median.value == pytest.approx(200.0)
    assert holds_its_point_or_says_why(median), (median.ci_low, median.value, median.ci_high)
    assert math.isnan(median.ci_low) and "episode" in median.ci_note


def test_median_interval_holds_the_median_of_an_even_count() -> None:
    n = 40
    gt = both_pads(runs(n, [(2, 8), (20, 26)]), runs(n, []))
    pred = both_pads(runs(n, [(3, 9), (23, 29)]), runs(n, []))
    events = timeline_events([gt, gt], [pred, pred])  # both episodes: errors 100 and 300 ms
    median = events.onset_ms.median_abs  # type: ignore[attr-defined]
    assert median.value == pytest.approx(200.0)
    assert (median.ci_low, median.ci_high) == pytest.approx((200.0, 200.0))


def test_every_event_interval_holds_its_point_over_many_small_cases() -> None:
    rng = np.random.default_rng(3600)
    for case in range(150):
        n_episodes = int(rng.integers(1, 5))
        gts, preds = [], []
        for _ in range(n_episodes):
            n = int(rng.integers(6, 30))
            gt = rng.random((n, 2)) < rng.uniform(0.2, 0.8)
            flip = rng.random((n, 2)) < rng.uniform(0.0, 0.4)
            pred = np.roll(gt ^ flip, int(rng.integers(-2, 3)), axis=0)
            gts.append(gt)
            preds.append(pred)
        events = timeline_events(gts, preds, resamples=int(rng.choice([0, 20, 200])), seed=case)
        for name, value in event_figures(events).items():
            assert holds_its_point_or_says_why(value), (case, name, value)


def test_intervals_of_one_event_of_ties_and_of_one_episode_hold_their_point() -> None:
    n = 30
    one = delayed_run(n, 5, 12, 0)
    late = delayed_run(n, 5, 12, 2)
    cases = {
        "one event": ([one], [late]),
        "one event, two episodes": ([one, np.zeros((n, 2), bool)], [late, np.zeros((n, 2), bool)]),
        "ties": ([one, one, one], [late, late, late]),
        "one episode with events": ([one, np.zeros((n, 2), bool)], [one, np.zeros((n, 2), bool)]),
    }
    for name, (gts, preds) in cases.items():
        events = timeline_events(gts, preds)
        for figure, value in event_figures(events).items():
            assert holds_its_point_or_says_why(value), (name, figure, value)
    ties = event_figures(timeline_events(*cases["ties"]))
    assert (ties["onset median"].ci_low, ties["onset median"].ci_high) == pytest.approx((200.0, 200.0))  # type: ignore[attr-defined]
    single = event_figures(timeline_events(*cases["one event"]))
    assert all(math.isnan(v.ci_low) and v.ci_note for v in single.values() if not math.isnan(v.value))  # type: ignore[attr-defined]
