"""Contact events in time (issue 28): runs, one-to-one matching, timing errors, precision / recall,
coverage; through the store scoring and `felt metrics`."""

from __future__ import annotations

import json
import math
from pathlib import Path

import numpy as np
import pytest

from feltcli.base.errors import ConfigError
from feltcli.eval.events import contact_runs, match_events, pad_events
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


def test_matching_is_one_to_one_closest_first_within_the_window() -> None:
    # GT 1.0 and 1.3 both want the prediction at 1.2; 1.3 is closer, so 1.0 takes 0.7 (inside 0.5 s).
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
