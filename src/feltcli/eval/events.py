"""Contact events in time: when contact starts and ends on each pad, ground truth against prediction.

The paper's metrics score each frame on its own; a prediction 100 ms late scores well per frame and
is useless for closing a grasp. These figures score *when* (docs/metrics.md, "Contact events"):

- A frame is in contact on a pad by the paper's rule (:func:`~feltcli.eval.frame_metrics.pad_contact`:
  at least ``n_min`` cells above ``tau``).
- **Dropouts** of at most ``join_gap`` frames out of contact between two contact frames are closed
  (counted in contact) first, so a one-frame flicker does not split a contact in two.
- A **contact event** is a run of at least ``min_contact`` consecutive contact frames of one pad in
  one episode. Its **onset** is the time of its first frame, its **release** the time of the frame
  after its last; a run still in contact at the episode's last frame has no release (the recording
  ended first). Frames left out of the scoring (non-finite values) end a run like the episode's
  end: the run before them has no release, the one after has its onset at its first frame, and no
  dropout is closed across them.
- Each GT onset is matched to a predicted onset of the same pad and episode at most ``window_s``
  away, one to one: a maximum matching (as many pairs as possible), of those the one with the least
  total ``|predicted - GT|`` (:func:`match_events`). Releases are matched the same way, separately.
- **Onset / release error**: predicted minus GT time of a matched pair (late is positive).
- **Precision** = matched onsets / predicted events, **recall** = matched onsets / GT events,
  **F1** = 2 · matched / (GT events + predicted events).
- **Coverage**: the share of GT event time during which the prediction is in contact, each frame
  weighted by its duration (the time to the next frame; the last frame of an episode, and the last
  before frames left out, gets the episode's median step).

Everything here is a pure function of arrays. :class:`ContactTimeline` gathers per-row contact
states block by block; :meth:`ContactTimeline.result` scores every episode and pools them with
bootstrap CIs over episodes (:mod:`feltcli.eval.bootstrap`), like the other metrics; an interval
that cannot hold its point is left out with the reason (:func:`~feltcli.eval.bootstrap.covering_interval`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from feltcli.base.errors import ConfigError
from feltcli.eval.bootstrap import MetricValue, bootstrap_median_ci, bootstrap_ratio_ci, covering_interval

DEFAULT_MIN_CONTACT = 3
DEFAULT_EVENT_WINDOW_S = 0.5
DEFAULT_JOIN_GAP = 1  # frames: a dropout of one frame out of contact does not split a contact
TIE_S = 1e-9  # matchings whose total differences are this close are equally good (float rounding)
PADS = ("left", "right")


# ---------------------------------------------------------------------------------------- one pad
def segments(n: int, after_missing: np.ndarray | None = None) -> list[tuple[int, int]]:
    """``[lo, hi)`` of the stretches of ``n`` frames between frames left out of the scoring.

    ``after_missing[i]`` is True where frames were left out just before frame ``i`` (None: none).
    """
    if after_missing is None or not np.any(after_missing):
        return [(0, n)]
    cuts = np.flatnonzero(np.asarray(after_missing, dtype=bool)[1:]) + 1
    bounds = np.concatenate([[0], cuts, [n]])
    return [(int(lo), int(hi)) for lo, hi in zip(bounds[:-1], bounds[1:], strict=True)]


def contact_runs(
    contact: np.ndarray,
    min_contact: int = DEFAULT_MIN_CONTACT,
    *,
    join_gap: int = DEFAULT_JOIN_GAP,
    after_missing: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """``(starts, stops)`` of the runs of at least ``min_contact`` True values of a 1-D array.

    First every dropout of at most ``join_gap`` False values between two True values is closed (0:
    none); the frames closed count toward ``min_contact``. A run never crosses a frame left out
    (``after_missing``, :func:`segments`), and no dropout is closed across one. ``stops`` are
    exclusive: the index after a run's last frame (the stretch's end for a run that lasts to it).
    """
    if min_contact < 1:
        raise ConfigError(f"the minimum contact run must be at least 1 frame, got {min_contact}")
    if join_gap < 0:
        raise ConfigError(f"--join-gap must be at least 0 frames, got {join_gap}")
    on = np.asarray(contact, dtype=bool)
    found_starts, found_stops = [], []
    for lo, hi in segments(len(on), after_missing):
        edges = np.diff(np.concatenate([[0], on[lo:hi].astype(np.int8), [0]]))
        starts, stops = np.flatnonzero(edges == 1) + lo, np.flatnonzero(edges == -1) + lo
        if len(starts):  # close the dropouts: a run starts only after more than join_gap frames off
            new_run = np.concatenate([[True], starts[1:] - stops[:-1] > join_gap])
            starts, stops = starts[new_run], stops[np.concatenate([new_run[1:], [True]])]
        keep = stops - starts >= min_contact
        found_starts.append(starts[keep])
        found_stops.append(stops[keep])
    empty = np.zeros(0, dtype=np.int64)
    return (
        np.concatenate(found_starts).astype(np.int64) if found_starts else empty,
        np.concatenate(found_stops).astype(np.int64) if found_stops else empty,
    )


def event_frames(
    contact: np.ndarray,
    min_contact: int = DEFAULT_MIN_CONTACT,
    *,
    join_gap: int = DEFAULT_JOIN_GAP,
    after_missing: np.ndarray | None = None,
) -> np.ndarray:
    """Which frames of a 1-D contact array belong to a contact event (:func:`contact_runs`)."""
    on = np.zeros(len(contact), dtype=bool)
    runs = contact_runs(contact, min_contact, join_gap=join_gap, after_missing=after_missing)
    for lo, hi in zip(*runs, strict=True):
        on[lo:hi] = True
    return on


def match_events(
    gt_times: np.ndarray, pred_times: np.ndarray, window_s: float
) -> tuple[np.ndarray, np.ndarray]:
    """One-to-one matching of GT to predicted event times at most ``window_s`` apart.

    A maximum matching: as many pairs as possible; of those, the least total ``|pred - gt|`` (what
    ``scipy.optimize.linear_sum_assignment`` gives on the differences with pairs beyond the window
    forbidden). In one dimension an optimal matching never crosses (pairs can be uncrossed without
    leaving the window or adding distance), so a dynamic programme over the sorted times finds it
    exactly (:class:`_WindowMatching`). Ties (totals within :data:`TIE_S`) leave the later events
    out: the last GT event, then the last prediction, so a prediction midway between two GT events
    goes to the earlier one.

    Returns the indices ``(gt, pred)`` of the matched pairs, in GT order.
    """
    gt_times = np.asarray(gt_times, dtype=np.float64)
    pred_times = np.asarray(pred_times, dtype=np.float64)
    none = np.zeros(0, dtype=np.int64)
    if len(gt_times) == 0 or len(pred_times) == 0:
        return none, none
    # A pair exactly ``window_s`` apart is inside the window despite float rounding of the times.
    limit = window_s * (1 + 1e-9) + 1e-12
    gt_order, pred_order = np.argsort(gt_times, kind="stable"), np.argsort(pred_times, kind="stable")
    pairs = _WindowMatching(gt_times[gt_order], pred_times[pred_order], limit).pairs()
    matched = sorted((int(gt_order[i]), int(pred_order[j])) for i, j in pairs)
    found = np.array(matched, dtype=np.int64).reshape(-1, 2)
    return found[:, 0], found[:, 1]


class _WindowMatching:
    """The dynamic programme of :func:`match_events` over sorted ``gt`` and ``pred`` times.

    ``best(i, j)``: the best matching of the first ``i`` GT events with the first ``j`` predictions,
    as ``(pairs, total difference)``; better = more pairs, then a total smaller by more than
    :data:`TIE_S`. GT event ``i`` (1-based) can pair only with the predictions ``first[i] ..
    last[i]`` inside its window, so row ``i`` is kept only on ``j = first[i] - 1 .. last[i]``: left
    of it ``best(i, j) = best(i - 1, j)``, right of it ``best(i, j) = best(i, last[i])`` (later
    predictions pair with no GT event up to ``i``). Work and memory: GT events x predictions within
    a window of each, not GT x predictions.
    """

    def __init__(self, gt: np.ndarray, pred: np.ndarray, limit: float):
        self.gt, self.pred = gt, pred
        first = np.searchsorted(pred, gt - limit, side="left") + 1
        last = np.searchsorted(pred, gt + limit, side="right")
        # Per row i >= 1: (j0, pairs, total, move) on j = j0 .. j0 + len - 1; move 0: leave GT i out,
        # 1: leave prediction j out, 2: pair them.
        self.rows: list[tuple[int, np.ndarray, np.ndarray, np.ndarray]] = []
        for i in range(1, len(gt) + 1):
            self.rows.append(self._row(i, int(first[i - 1]) - 1, int(last[i - 1])))

    def best(self, i: int, j: int) -> tuple[int, float]:
        while i > 0 and j < self.rows[i - 1][0]:
            i -= 1  # left of row i's window: GT i has nothing to pair with
        if i == 0:
            return 0, 0.0
        j0, pairs, total, _ = self.rows[i - 1]
        k = min(j - j0, len(pairs) - 1)
        return int(pairs[k]), float(total[k])

    def _row(self, i: int, j0: int, j1: int) -> tuple[int, np.ndarray, np.ndarray, np.ndarray]:
        width = j1 - j0 + 1
        pairs, total = np.zeros(width, dtype=np.int64), np.zeros(width)
        move = np.zeros(width, dtype=np.int8)
        pairs[0], total[0] = self.best(i - 1, j0)
        for k in range(1, width):
            j = j0 + k
            # Preference on ties, in this order: leave GT i out, leave prediction j out, pair them.
            best = (*self.best(i - 1, j), 0)
            before = self.best(i - 1, j - 1)
            gap = abs(self.pred[j - 1] - self.gt[i - 1])  # inside the window by construction
            for option in ((pairs[k - 1], total[k - 1], 1), (before[0] + 1, before[1] + gap, 2)):
                if option[0] > best[0] or (option[0] == best[0] and option[1] < best[1] - TIE_S):
                    best = option
            pairs[k], total[k], move[k] = best
        return j0, pairs, total, move

    def pairs(self) -> list[tuple[int, int]]:
        """The matched ``(gt, pred)`` indices of ``best(len(gt), len(pred))``."""
        found = []
        i, j = len(self.gt), len(self.pred)
        while i > 0 and j > 0:
            j0, pairs, _, move = self.rows[i - 1]
            if j < j0:
                i -= 1
            elif j > j0 + len(pairs) - 1:
                j = j0 + len(pairs) - 1  # later predictions pair with no GT event up to i
            elif move[j - j0] == 2:
                found.append((i - 1, j - 1))
                i, j = i - 1, j - 1
            elif move[j - j0] == 1:
                j -= 1
            else:
                i -= 1
        return found


def frame_durations(times: np.ndarray, after_missing: np.ndarray | None = None) -> np.ndarray:
    """Each frame's duration: the time to the next frame; the last frame, and the last before
    frames left out (``after_missing``, :func:`segments`), get the median step between frames that
    follow each other."""
    times = np.asarray(times, dtype=np.float64)
    if len(times) < 2:
        return np.zeros(len(times))
    steps = np.diff(times)
    across = (
        np.zeros(len(steps), dtype=bool) if after_missing is None else np.asarray(after_missing, bool)[1:]
    )
    typical = float(np.median(steps[~across])) if (~across).any() else float(np.median(steps))
    return np.concatenate([np.where(across, typical, steps), [typical]])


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
    join_gap: int = DEFAULT_JOIN_GAP,
    after_missing: np.ndarray | None = None,
) -> PadEvents:
    """Events of one pad in one episode (1-D contact states at ``times``), matched GT to prediction.

    ``after_missing[i]``: frames were left out just before frame ``i`` (:func:`segments`).
    """
    times = np.asarray(times, dtype=np.float64)
    gt_contact, pred_contact = np.asarray(gt_contact, bool), np.asarray(pred_contact, bool)
    rule = {"join_gap": join_gap, "after_missing": after_missing}
    gt_on, gt_off = contact_runs(gt_contact, min_contact, **rule)
    pred_on, pred_off = contact_runs(pred_contact, min_contact, **rule)
    g, p = match_events(times[gt_on], times[pred_on], window_s)
    onset_errors = times[pred_on[p]] - times[gt_on[g]]
    # A run lasting to the episode's last frame, or to frames left out, has no release we saw.
    ends = np.array([hi for _, hi in segments(len(times), after_missing)])
    gt_rel, pred_rel = gt_off[~np.isin(gt_off, ends)], pred_off[~np.isin(pred_off, ends)]
    g, p = match_events(times[gt_rel], times[pred_rel], window_s)
    release_errors = times[pred_rel[p]] - times[gt_rel[g]]
    in_gt_event = event_frames(gt_contact, min_contact, **rule)
    pred_on_frames = event_frames(pred_contact, 1, **rule)  # in contact, dropouts closed
    duration = frame_durations(times, after_missing)
    return PadEvents(
        gt_events=len(gt_on),
        pred_events=len(pred_on),
        matched_onsets=len(onset_errors),
        onset_errors_s=onset_errors,
        release_errors_s=release_errors,
        gt_contact_s=float(duration[in_gt_event].sum()),
        covered_s=float(duration[in_gt_event & pred_on_frames].sum()),
    )


# ---------------------------------------------------------------------------------------- results
@dataclass
class EventTiming:
    """Signed timing errors of matched boundaries (ms): mean signed and median absolute, with CIs."""

    mean_signed: MetricValue
    median_abs: MetricValue

    def to_dict(self) -> dict[str, Any]:
        """The figures; ``<figure>_ci_note`` says why an interval is missing, where there is a reason."""
        mean, median = self.mean_signed.to_dict(), self.median_abs.to_dict()
        notes = {
            f"{name}_ci_note": v["ci_note"]
            for name, v in (("mean_signed", mean), ("median_abs", median))
            if "ci_note" in v
        }
        return {
            "mean_signed": mean["value"],
            "mean_signed_ci": [mean["ci_low"], mean["ci_high"]],
            "median_abs": median["value"],
            "median_abs_ci": [median["ci_low"], median["ci_high"]],
            "count": mean["count"],
            **notes,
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


def _checked(
    point: float, bounds: tuple[float, float], episodes: int, weights: np.ndarray, count: float
) -> MetricValue:
    """The figure with its interval where that holds the point, else with the reason there is none."""
    low, high, note = covering_interval(point, *bounds, episodes_counted=episodes, resamples=weights.shape[0])
    return MetricValue(point, low, high, int(count), note)


def _ratio(
    num: np.ndarray, den: np.ndarray, weights: np.ndarray, confidence: float, count: float
) -> MetricValue:
    total = den.sum()
    point = float(num.sum() / total) if total > 0 else math.nan
    bounds = bootstrap_ratio_ci(num, den, weights, confidence)
    return _checked(point, bounds, int((den > 0).sum()), weights, count)


def _timing(
    errors_ms: np.ndarray, episode: np.ndarray, n_episodes: int, weights: np.ndarray, confidence: float
) -> EventTiming:
    sums = np.bincount(episode, weights=errors_ms, minlength=n_episodes)
    counts = np.bincount(episode, minlength=n_episodes).astype(np.float64)
    mean = _ratio(sums, counts, weights, confidence, len(errors_ms))
    absolute = np.abs(errors_ms)
    bounds = bootstrap_median_ci(absolute, episode, weights, confidence)
    median = float(np.median(absolute)) if len(absolute) else math.nan
    return EventTiming(mean, _checked(median, bounds, len(np.unique(episode)), weights, len(errors_ms)))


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
    scoring (non-finite values) are absent, and a run ends at them (:func:`contact_runs`).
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
        join_gap: int = DEFAULT_JOIN_GAP,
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
            after_missing = np.concatenate([[False], np.diff(rows[lo:hi]) > 1])
            for pad in range(2):
                found = pad_events(
                    t,
                    gt[lo:hi, pad],
                    pred[lo:hi, pad],
                    min_contact=min_contact,
                    window_s=window_s,
                    join_gap=join_gap,
                    after_missing=after_missing,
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
