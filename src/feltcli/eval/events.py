"""Contact events in time: when contact starts and ends on each pad, ground truth against prediction.

The paper's metrics score each frame on its own; a prediction 100 ms late scores well per frame and
is useless for closing a grasp. These figures score *when* (docs/metrics.md, "Contact events"):

- A frame is in contact on a pad by the paper's rule (:func:`~feltcli.eval.frame_metrics.pad_contact`:
  at least ``n_min`` cells above ``tau``).
- A **contact event** is a run of at least ``min_contact`` consecutive contact frames of one pad in
  one episode. Its **onset** is the time of its first frame, its **release** the time of the frame
  after its last; a run still in contact at the episode's last frame has no release (the recording
  ended first).
- Each GT onset is matched to a predicted onset of the same pad and episode at most ``window_s``
  away, one to one, closest pairs first (ties: the earlier GT, then the earlier prediction).
  Releases are matched the same way, separately.
- **Onset / release error**: predicted minus GT time of a matched pair (late is positive).
- **Precision** = matched onsets / predicted events, **recall** = matched onsets / GT events,
  **F1** = 2 · matched / (GT events + predicted events).
- **Coverage**: the share of GT event time during which the prediction is in contact, each frame
  weighted by its duration (the time to the next frame; the last frame of an episode gets the
  episode's median step).

Everything here is a pure function of arrays. :class:`ContactTimeline` gathers per-row contact
states block by block; :meth:`ContactTimeline.result` scores every episode and pools them with
bootstrap CIs over episodes (:mod:`feltcli.eval.bootstrap`), like the other metrics.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from feltcli.base.errors import ConfigError
from feltcli.eval.bootstrap import MetricValue, bootstrap_median_ci, bootstrap_ratio_ci

DEFAULT_MIN_CONTACT = 3
DEFAULT_EVENT_WINDOW_S = 0.5
PADS = ("left", "right")


# ---------------------------------------------------------------------------------------- one pad
def contact_runs(
    contact: np.ndarray, min_contact: int = DEFAULT_MIN_CONTACT
) -> tuple[np.ndarray, np.ndarray]:
    """``(starts, stops)`` of the runs of at least ``min_contact`` True values of a 1-D array.

    ``stops`` are exclusive: the index after a run's last frame (``len(contact)`` for a run that
    lasts to the end).
    """
    if min_contact < 1:
        raise ConfigError(f"the minimum contact run must be at least 1 frame, got {min_contact}")
    on = np.asarray(contact, dtype=bool).astype(np.int8)
    edges = np.diff(np.concatenate([[0], on, [0]]))
    starts, stops = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1)
    keep = stops - starts >= min_contact
    return starts[keep], stops[keep]


def event_frames(contact: np.ndarray, min_contact: int = DEFAULT_MIN_CONTACT) -> np.ndarray:
    """Which frames of a 1-D contact array belong to a contact event (a run of >= ``min_contact``)."""
    on = np.zeros(len(contact), dtype=bool)
    for lo, hi in zip(*contact_runs(contact, min_contact), strict=True):
        on[lo:hi] = True
    return on


def match_events(
    gt_times: np.ndarray, pred_times: np.ndarray, window_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """One-to-one matching of GT to predicted event times at most ``window_s`` apart, closest first.

    Returns the indices ``(gt, pred)`` of the matched pairs, in GT order. Ties in distance go to
    the earlier GT event, then the earlier prediction.
    """
    gt_times = np.asarray(gt_times, dtype=np.float64)
    pred_times = np.asarray(pred_times, dtype=np.float64)
    if len(gt_times) == 0 or len(pred_times) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros(0, dtype=np.int64)
    distance = np.abs(pred_times[None, :] - gt_times[:, None])
    # A pair exactly ``window_s`` apart is inside the window despite float rounding of the times.
    gi, pj = np.nonzero(distance <= window_s * (1 + 1e-9) + 1e-12)
    order = np.lexsort((pj, gi, distance[gi, pj]))
    gt_used = np.zeros(len(gt_times), dtype=bool)
    pred_used = np.zeros(len(pred_times), dtype=bool)
    pairs = []
    for k in order:
        g, p = gi[k], pj[k]
        if not gt_used[g] and not pred_used[p]:
            gt_used[g] = pred_used[p] = True
            pairs.append((g, p))
    pairs.sort()
    matched = np.array(pairs, dtype=np.int64).reshape(-1, 2)
    return matched[:, 0], matched[:, 1]


def frame_durations(times: np.ndarray) -> np.ndarray:
    """Each frame's duration: the time to the next frame; the last frame gets the median step."""
    times = np.asarray(times, dtype=np.float64)
    if len(times) < 2:
        return np.zeros(len(times))
    steps = np.diff(times)
    return np.concatenate([steps, [float(np.median(steps))]])


@dataclass
class PadEvents:
    """One pad of one episode: its events and what matched (times in seconds)."""

    gt_events: int = 0
    pred_events: int = 0
    matched_onsets: int = 0
    onset_errors_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    release_errors_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    gt_contact_s: float = 0.0
    covered_s: float = 0.0


def pad_events(
    times: np.ndarray,
    gt_contact: np.ndarray,
    pred_contact: np.ndarray,
    *,
    min_contact: int = DEFAULT_MIN_CONTACT,
    window_s: float = DEFAULT_EVENT_WINDOW_S,
) -> PadEvents:
    """Events of one pad in one episode (1-D contact states at ``times``), matched GT to prediction."""
    times = np.asarray(times, dtype=np.float64)
    gt_contact, pred_contact = np.asarray(gt_contact, bool), np.asarray(pred_contact, bool)
    gt_on, gt_off = contact_runs(gt_contact, min_contact)
    pred_on, pred_off = contact_runs(pred_contact, min_contact)
    g, p = match_events(times[gt_on], times[pred_on], window_s)
    onset_errors = times[pred_on[p]] - times[gt_on[g]]
    # A run lasting to the episode's last frame has no release inside the recording.
    gt_rel, pred_rel = gt_off[gt_off < len(times)], pred_off[pred_off < len(times)]
    g, p = match_events(times[gt_rel], times[pred_rel], window_s)
    release_errors = times[pred_rel[p]] - times[gt_rel[g]]
    in_gt_event = event_frames(gt_contact, min_contact)
    duration = frame_durations(times)
    return PadEvents(
        gt_events=len(gt_on),
        pred_events=len(pred_on),
        matched_onsets=len(onset_errors),
        onset_errors_s=onset_errors,
        release_errors_s=release_errors,
        gt_contact_s=float(duration[in_gt_event].sum()),
        covered_s=float(duration[in_gt_event & pred_contact].sum()),
    )


# ---------------------------------------------------------------------------------------- results
@dataclass
class EventTiming:
    """Signed timing errors of matched boundaries (ms): mean signed and median absolute, with CIs."""

    mean_signed: MetricValue
    median_abs: MetricValue

    def to_dict(self) -> dict[str, Any]:
        mean, median = self.mean_signed.to_dict(), self.median_abs.to_dict()
        return {
            "mean_signed": mean["value"],
            "mean_signed_ci": [mean["ci_low"], mean["ci_high"]],
            "median_abs": median["value"],
            "median_abs_ci": [median["ci_low"], median["ci_high"]],
            "count": mean["count"],
        }


@dataclass
class EventsReport:
    """The contact-event figures pooled over episodes, per episode, and the timelines for the report."""

    onset_ms: EventTiming
    release_ms: EventTiming
    precision: MetricValue
    recall: MetricValue
    f1: MetricValue
    coverage: MetricValue
    settings: dict[str, Any]
    per_episode: list[dict[str, float]]
    timeline: ContactTimeline | None = None  # per-row contact states, for the report's figure
    times: np.ndarray | None = None  # each GT row's time (s)

    def episode_timeline(self, index: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(times, gt_contact, pred_contact)`` of episode ``index``: seconds, ``(n, 2)`` bool."""
        if self.timeline is None or self.times is None:
            return np.zeros(0), np.zeros((0, 2), bool), np.zeros((0, 2), bool)
        return self.timeline.episode(index, self.times)

    def to_dict(self) -> dict[str, Any]:
        return {
            "onset_ms": self.onset_ms.to_dict(),
            "release_ms": self.release_ms.to_dict(),
            "precision": self.precision.to_dict(),
            "recall": self.recall.to_dict(),
            "f1": self.f1.to_dict(),
            "coverage": self.coverage.to_dict(),
            "settings": self.settings,
        }


class _EpisodeSums:
    """Per-episode sums of every event figure (both pads), plus each matched error and its episode."""

    def __init__(self, n_episodes: int):
        e = n_episodes
        self.gt_events, self.pred_events, self.matched = np.zeros(e), np.zeros(e), np.zeros(e)
        self.gt_contact_s, self.covered_s = np.zeros(e), np.zeros(e)
        self.errors_ms: dict[str, list[np.ndarray]] = {"onset": [], "release": []}
        self.error_episode: dict[str, list[np.ndarray]] = {"onset": [], "release": []}

    def add(self, episode: int, pad: PadEvents) -> None:
        self.gt_events[episode] += pad.gt_events
        self.pred_events[episode] += pad.pred_events
        self.matched[episode] += pad.matched_onsets
        self.gt_contact_s[episode] += pad.gt_contact_s
        self.covered_s[episode] += pad.covered_s
        for kind, errors in (("onset", pad.onset_errors_s), ("release", pad.release_errors_s)):
            self.errors_ms[kind].append(1000.0 * errors)
            self.error_episode[kind].append(np.full(len(errors), episode, dtype=np.int64))

    def errors(self, kind: str) -> tuple[np.ndarray, np.ndarray]:
        """Every matched error of ``kind`` (ms) and the episode of each."""
        if not self.errors_ms[kind]:
            return np.zeros(0), np.zeros(0, dtype=np.int64)
        return np.concatenate(self.errors_ms[kind]), np.concatenate(self.error_episode[kind])


def _ratio(
    num: np.ndarray, den: np.ndarray, weights: np.ndarray, confidence: float, count: float
) -> MetricValue:
    total = den.sum()
    low, high = bootstrap_ratio_ci(num, den, weights, confidence)
    return MetricValue(float(num.sum() / total) if total > 0 else math.nan, low, high, int(count))


def _timing(
    errors_ms: np.ndarray, episode: np.ndarray, n_episodes: int, weights: np.ndarray, confidence: float
) -> EventTiming:
    sums = np.bincount(episode, weights=errors_ms, minlength=n_episodes)
    counts = np.bincount(episode, minlength=n_episodes).astype(np.float64)
    mean = _ratio(sums, counts, weights, confidence, len(errors_ms))
    absolute = np.abs(errors_ms)
    low, high = bootstrap_median_ci(absolute, episode, weights, confidence)
    median = float(np.median(absolute)) if len(absolute) else math.nan
    return EventTiming(mean, MetricValue(median, low, high, len(errors_ms)))


def _episode_means(errors_ms: np.ndarray, episode: np.ndarray, n_episodes: int) -> np.ndarray:
    """Mean error per episode (NaN where an episode has no matched pair)."""
    sums = np.bincount(episode, weights=errors_ms, minlength=n_episodes)
    counts = np.bincount(episode, minlength=n_episodes)
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(counts > 0, sums / np.maximum(counts, 1), math.nan)


def _safe_ratio(num: float, den: float) -> float:
    return num / den if den > 0 else math.nan


# ---------------------------------------------------------------------------------------- streaming
class ContactTimeline:
    """Per-row contact states of both pads, GT and prediction, gathered block by block in row order.

    ``rows`` are GT rows (the prediction's state is that of its aligned row); frames left out of the
    scoring (non-finite values) are simply absent, so a run continues across them.
    """

    def __init__(self, n_episodes: int):
        self.n_episodes = n_episodes
        self._rows: list[np.ndarray] = []
        self._episode: list[np.ndarray] = []
        self._gt: list[np.ndarray] = []
        self._pred: list[np.ndarray] = []

    def add(
        self, rows: np.ndarray, episode: np.ndarray, gt_contact: np.ndarray, pred_contact: np.ndarray
    ) -> None:
        """``gt_contact`` / ``pred_contact``: ``(N, 2)`` bool per row, pad 0 = left."""
        self._rows.append(np.asarray(rows, dtype=np.int64))
        self._episode.append(np.asarray(episode, dtype=np.int64))
        self._gt.append(np.asarray(gt_contact, dtype=bool))
        self._pred.append(np.asarray(pred_contact, dtype=bool))

    def arrays(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """``(rows, episode, gt_contact, pred_contact)`` of every row added."""
        if not self._rows:
            empty = np.zeros(0, dtype=np.int64)
            return empty, empty, np.zeros((0, 2), bool), np.zeros((0, 2), bool)
        return (
            np.concatenate(self._rows),
            np.concatenate(self._episode),
            np.concatenate(self._gt),
            np.concatenate(self._pred),
        )

    def episode(self, index: int, times: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(times, gt_contact, pred_contact)`` of one episode's rows (the report's timeline)."""
        rows, episode, gt, pred = self.arrays()
        mine = episode == index
        return times[rows[mine]], gt[mine], pred[mine]

    def result(
        self,
        times: np.ndarray,
        *,
        min_contact: int = DEFAULT_MIN_CONTACT,
        window_s: float = DEFAULT_EVENT_WINDOW_S,
        weights: np.ndarray,
        confidence: float = 0.95,
        settings: dict[str, Any] | None = None,
    ) -> EventsReport:
        """Score every episode and pad at the GT rows' ``times`` (seconds), pool with bootstrap CIs."""
        if window_s <= 0:
            raise ConfigError(f"the event window must be positive, got {window_s} s")
        rows, episode, gt, pred = self.arrays()
        sums = _EpisodeSums(self.n_episodes)
        starts = np.flatnonzero(np.r_[True, episode[1:] != episode[:-1]]) if len(episode) else []
        for lo, hi in zip(starts, np.r_[starts[1:], len(episode)], strict=True):
            t = times[rows[lo:hi]]
            for pad in range(2):
                found = pad_events(
                    t, gt[lo:hi, pad], pred[lo:hi, pad], min_contact=min_contact, window_s=window_s
                )
                sums.add(int(episode[lo]), found)
        report = self._pooled(sums, weights, confidence, settings or {})
        report.times = np.asarray(times, dtype=np.float64)
        return report

    def _pooled(
        self, sums: _EpisodeSums, weights: np.ndarray, confidence: float, settings: dict[str, Any]
    ) -> EventsReport:
        e = self.n_episodes
        onset = _timing(*sums.errors("onset"), e, weights, confidence)
        release = _timing(*sums.errors("release"), e, weights, confidence)
        both = sums.gt_events + sums.pred_events
        mean_ms = {kind: _episode_means(*sums.errors(kind), e) for kind in ("onset", "release")}
        per_episode = [self._episode_values(sums, i, mean_ms) for i in range(e)]
        return EventsReport(
            onset_ms=onset,
            release_ms=release,
            precision=_ratio(sums.matched, sums.pred_events, weights, confidence, sums.pred_events.sum()),
            recall=_ratio(sums.matched, sums.gt_events, weights, confidence, sums.gt_events.sum()),
            f1=_ratio(2 * sums.matched, both, weights, confidence, both.sum()),
            coverage=_ratio(sums.covered_s, sums.gt_contact_s, weights, confidence, sums.gt_events.sum()),
            settings=settings,
            per_episode=per_episode,
            timeline=self,
        )

    @staticmethod
    def _episode_values(sums: _EpisodeSums, i: int, mean_ms: dict[str, np.ndarray]) -> dict[str, float]:
        return {
            "gt_events": float(sums.gt_events[i]),
            "pred_events": float(sums.pred_events[i]),
            "matched_onsets": float(sums.matched[i]),
            "onset_ms": float(mean_ms["onset"][i]),
            "release_ms": float(mean_ms["release"][i]),
            "event_precision": _safe_ratio(sums.matched[i], sums.pred_events[i]),
            "event_recall": _safe_ratio(sums.matched[i], sums.gt_events[i]),
            "event_f1": _safe_ratio(2 * sums.matched[i], sums.gt_events[i] + sums.pred_events[i]),
            "contact_coverage": _safe_ratio(sums.covered_s[i], sums.gt_contact_s[i]),
        }
