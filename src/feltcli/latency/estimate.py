"""The latency estimators (docs/latency.md): pure numpy on arrays, relative to the robot log.

- **RGB**: the lag that makes the robot's gripper width best predictable from the frames: a ridge
  regression from small frames to the width at ``frame time − lag``, scored by blocked
  cross-validation (contiguous folds, so neighbouring frames do not leak), over the lag window.
- **Tactile**: the lag that best aligns what both pads feel with the squeeze implied by the width:
  in each contact, pressure must be a non-increasing function of the width (the harder the fingers
  close, the harder they press); the isotonic fit's residual is the cost. A wrong lag opens a loop
  between the closing and the opening branch that no monotone function fits.
- **Each pad**: the same fit on one pad's own pressure (:func:`pad_latency`), and whether the two
  pads differ (:class:`PadDifference`, :func:`pads_differ`).

All go through :func:`feltcli.latency.search.search_lag`. Before fitting, each checks that the
data can say anything (a grasp, a contact, enough samples) and says why not otherwise.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np
from scipy.optimize import isotonic_regression

from feltcli.base.contact import peak_normalised
from feltcli.latency.search import Acceptance, LagCost, LagFit, LagWindow, sampling_resolution, search_lag

MIN_WIDTH_RANGE_M = 0.003
"""Below this the gripper width does not change enough to time anything (no grasp)."""
MIN_TRAVEL_M = 0.005
MIN_TURN_RAD = 0.02
MIN_FRAMES = 90
MIN_TACTILE_SAMPLES = 40
FOLDS = 5
RIDGE_LAMBDAS = (1e-4, 1e-3, 1e-2)
"""Ridge penalties tried, relative to the mean eigenvalue of the frames' covariance."""
CONTACT_LEVEL = 0.05
"""A pad is in contact above this share of its pressure range (baseline to peak)."""
CONTACT_JOIN_S = 0.3
CONTACT_MARGIN_S = 0.4
"""Each contact is fitted with this much of the contact-free time around it: the moment the pressure
starts (and stops) is the sharpest cue."""
MIN_CONTACT_NOISE_RATIO = 20.0


@dataclass(frozen=True)
class Reference:
    """The robot log in corrected time (received − the configured robot latency): the reference."""

    times_s: np.ndarray  # (R,) strictly increasing
    gripper_width_m: np.ndarray  # (R,)
    eef_pos_m: np.ndarray  # (R, 3)
    eef_rot_axis_angle: np.ndarray  # (R, 3)

    def width_at(self, times_s: np.ndarray) -> np.ndarray:
        return np.interp(times_s, self.times_s, self.gripper_width_m)

    def covers(self, received_s: np.ndarray, low_s: float, high_s: float) -> np.ndarray:
        """Samples whose corrected time lies inside the log for every lag from ``low_s`` to ``high_s``."""
        return (received_s - high_s >= self.times_s[0]) & (received_s - low_s <= self.times_s[-1])

    def meets(self, received_s: np.ndarray, window: LagWindow) -> np.ndarray:
        """Samples whose corrected time lies inside the log for some lag of ``window``."""
        return self.covers(received_s, window.high_s, window.low_s)

    def stillness(self) -> str:
        """Why the log cannot time anything ('' when the gripper moves): no grasp, no motion."""
        width = np.ptp(self.gripper_width_m) if len(self.gripper_width_m) else 0.0
        if width >= MIN_WIDTH_RANGE_M:
            return ""
        travel = float(np.ptp(self.eef_pos_m, axis=0).max()) if len(self.eef_pos_m) else 0.0
        turn = float(np.ptp(self.eef_rot_axis_angle, axis=0).max()) if len(self.eef_pos_m) else 0.0
        motion = "no motion" if travel < MIN_TRAVEL_M and turn < MIN_TURN_RAD else "motion alone"
        return f"no grasp (gripper width range {width * 1000:.1f} mm), {motion}"


# ----------------------------------------------------------------------------------------------------
# Each lag judged on the samples the log covers at that lag.

MIN_OVERLAP = 0.5
"""A lag is judged only where the log covers at least this share of the stream's samples: on fewer its
score rests on a different, smaller part of the take than its rivals' (and a wide window's far lags
would win on a sliver)."""
COVERAGE_STEP_S = 1.0
"""The coarse scan is judged in blocks of lags this wide, each on the samples the log covers for every
lag of its block (so a block's costs share one fit's setup): a lag loses at most what the default
±0.5 s window costs it, whatever ``--search``, and the default window is one block."""
REFINE_SPAN_S = 0.1
"""A scan of lags no wider than this is a refine (the fine grids span 30 and 60 ms): one block."""
REFINE_MARGIN_S = 0.5
"""A refine is judged on the samples the log covers for every lag within this of it (the default
window's reach): the samples where the log starts and stops pull the fit (measured: they moved the
RGB estimate of tests/latency/test_capture_clocks.py's takes by −1.5 ms, outside its interval)."""


class CoveredLagCost:
    """A cost judged, at each lag, on the samples the robot log covers there, not on those it covers
    for every lag of the window (which starves every lag as the window widens).

    ``make(indices)`` builds the cost of the samples ``indices`` (sorted), or None when they cannot be
    fitted; a lag whose block has fewer than ``MIN_OVERLAP`` of the samples costs ``inf`` (not judged).
    Each cost is a normalised error (a share of the samples' own variance), so blocks compare.
    """

    def __init__(
        self,
        received_s: np.ndarray,
        reference: Reference,
        make: Callable[[np.ndarray], LagCost | None],
        step_s: float = COVERAGE_STEP_S,
        min_overlap: float = MIN_OVERLAP,
        refine_margin_s: float = REFINE_MARGIN_S,
    ):
        self.received_s = np.asarray(received_s, dtype=np.float64)
        self.reference = reference
        self.make = make
        self.step_s = step_s
        self.refine_margin_s = refine_margin_s
        self.min_samples = min_overlap * len(self.received_s)
        self._costs: dict[tuple[int, ...], LagCost | None] = {}
        self.refined: LagCost | None = None  # the last refine's cost: its samples and residuals

    def _block(self, low_s: float, high_s: float) -> LagCost | None:
        idx = np.flatnonzero(self.reference.covers(self.received_s, low_s, high_s))
        key = (int(idx[0]), int(idx[-1])) if len(idx) else ()
        if key not in self._costs:
            self._costs[key] = self.make(idx) if len(idx) >= max(self.min_samples, 1) else None
        return self._costs[key]

    def __call__(self, lags_s: np.ndarray) -> np.ndarray:
        lags = np.asarray(lags_s, dtype=np.float64)
        out = np.full(len(lags), np.inf)
        if np.ptp(lags) <= REFINE_SPAN_S:  # a refine: one set of samples, so the curve is smooth
            margin = self.refine_margin_s
            self.refined = self._block(float(lags.min()) - margin, float(lags.max()) + margin)
            if self.refined is not None:
                out[:] = self.refined(lags)
            return out
        n_blocks = max(1, int(np.ceil(np.ptp(lags) / self.step_s - 1e-9)))
        blocks = np.minimum(np.floor((lags - lags.min()) / self.step_s + 1e-9).astype(int), n_blocks - 1)
        for b in np.unique(blocks):
            sel = blocks == b
            cost = self._block(float(lags[sel].min()), float(lags[sel].max()))
            if cost is not None:
                out[sel] = cost(lags[sel])
        return out

    @property
    def n_samples(self) -> int:
        return self.refined.n_samples if self.refined is not None else 0

    def residuals(self, lag_s: float) -> np.ndarray:
        cost = self.refined if self.refined is not None else self._block(lag_s, lag_s)
        return cost.residuals(lag_s) if cost is not None else np.zeros(0)


# ----------------------------------------------------------------------------------------------------
# RGB: frames → gripper width, blocked cross-validated ridge over the lag grid.


@dataclass(frozen=True)
class _Fold:
    train: np.ndarray
    test: np.ndarray
    # ridge prediction on the test block = test_basis @ diag(1 / (eigenvalues + λ)) @ project @ y_train
    project: np.ndarray  # (k, n_train)
    test_basis: np.ndarray  # (n_test, k)
    eigenvalues: np.ndarray  # (k,)


def _fold(x: np.ndarray, train: np.ndarray, test: np.ndarray, gram: np.ndarray | None) -> _Fold:
    """One fold's eigenbasis, centred on the training frames' mean. ``gram`` (all frames' X Xᵀ) is
    given when there are fewer frames than features: each fold's kernel is then a centred slice of
    it (the dual form), so the frames are multiplied once, not once per fold."""
    if gram is not None:
        m = gram[:, train].mean(axis=1)
        c = float(m[train].mean())
        centred = gram - m[:, None] - m[None, :] + c
        e, u = np.linalg.eigh(centred[np.ix_(train, train)])
        return _Fold(train, test, u.T, centred[np.ix_(test, train)] @ u, np.clip(e, 0.0, None))
    mean = x[train].mean(axis=0)
    xt, xv = x[train] - mean, x[test] - mean
    e, v = np.linalg.eigh(xt.T @ xt)
    return _Fold(train, test, (xt @ v).T, xv @ v, np.clip(e, 0.0, None))


def frames_gram(x: np.ndarray) -> np.ndarray | None:
    """X Xᵀ when there are fewer frames than features (the ridge's dual form), else None."""
    return x @ x.T if len(x) <= x.shape[1] else None


class RidgeLagCost:
    """1 − cross-validated R² of the gripper width at ``frame time − lag`` predicted from the frames.

    The folds' bases are computed once; each lag only changes the targets, so a whole grid of lags
    costs a few matrix products. The ridge penalty is chosen once, on the coarse grid.
    """

    def __init__(
        self,
        features: np.ndarray,
        received_s: np.ndarray,
        reference: Reference,
        folds: int = FOLDS,
        gram: np.ndarray | None = None,
    ):
        """``gram``: the frames' X Xᵀ where already computed (:func:`frames_gram`)."""
        self.x = np.asarray(features, dtype=np.float64)
        self.received_s = np.asarray(received_s, dtype=np.float64)
        self.reference = reference
        self.n_samples = len(self.x)
        blocks = np.array_split(np.arange(self.n_samples), folds)
        if gram is None:
            gram = frames_gram(self.x)
        self.folds = [
            _fold(self.x, np.concatenate(blocks[:i] + blocks[i + 1 :]), b, gram) for i, b in enumerate(blocks)
        ]
        scale = float(np.mean([f.eigenvalues.mean() for f in self.folds])) or 1.0
        self.lambdas = [scale * r for r in RIDGE_LAMBDAS]
        self.lam: float | None = None

    def _targets(self, lags_s: np.ndarray) -> np.ndarray:
        return self.reference.width_at(self.received_s[:, None] - np.asarray(lags_s)[None, :])

    def _errors(self, y: np.ndarray, lam: float) -> np.ndarray:
        """Cross-validated prediction errors (n, lags)."""
        err = np.empty_like(y)
        for f in self.folds:
            mean = y[f.train].mean(axis=0)
            coef = (f.project @ (y[f.train] - mean)) / (f.eigenvalues + lam)[:, None]
            err[f.test] = y[f.test] - mean - f.test_basis @ coef
        return err

    def __call__(self, lags_s: np.ndarray) -> np.ndarray:
        y = self._targets(lags_s)
        total = ((y - y.mean(axis=0)) ** 2).sum(axis=0)
        total = np.where(total > 0, total, np.inf)
        if self.lam is None:  # choose the penalty on the first (coarse) grid: best minimum over lags
            curves = {lam: (self._errors(y, lam) ** 2).sum(axis=0) / total for lam in self.lambdas}
            self.lam = min(curves, key=lambda lam: float(curves[lam].min()))
            return curves[self.lam]
        return (self._errors(y, self.lam) ** 2).sum(axis=0) / total

    def residuals(self, lag_s: float) -> np.ndarray:
        y = self._targets(np.array([lag_s]))
        return self._errors(y, self.lam if self.lam is not None else self.lambdas[1])[:, 0]


def rgb_latency(
    features: np.ndarray,
    received_s: np.ndarray,
    reference: Reference,
    window: LagWindow,
    accept: Acceptance = Acceptance(),
) -> LagFit:
    """RGB latency from ``features`` (n, p) of the frames received at ``received_s`` (n,)."""
    still = reference.stillness()
    if still:
        return LagFit.undetermined(still)
    received_s = np.asarray(received_s, dtype=np.float64)[: len(features)]
    usable = reference.meets(received_s, window)
    n = int(usable.sum())
    if n < MIN_FRAMES:
        return LagFit.undetermined(f"too few samples ({n} frames inside the robot log at any lag)")
    widths = reference.width_at(received_s[usable] - window.centre_s)
    if np.ptp(widths) < MIN_WIDTH_RANGE_M:
        return LagFit.undetermined("no grasp while the camera films (gripper width does not change)")
    x, times = np.asarray(features, dtype=np.float64)[usable], received_s[usable]
    gram = frames_gram(x)  # each block's is a slice of it

    def ridge(idx: np.ndarray) -> RidgeLagCost | None:
        if len(idx) < MIN_FRAMES:
            return None
        sliced = gram[np.ix_(idx, idx)] if gram is not None else None
        return RidgeLagCost(x[idx], times[idx], reference, gram=sliced)

    fit = search_lag(CoveredLagCost(times, reference, ridge), window, accept)
    if fit.latency_s is None:
        return fit
    return fit.resolved(rgb_resolution(times, reference.width_at(times - fit.latency_s)))


def gripper_moves(width_m: np.ndarray, min_travel_m: float = MIN_WIDTH_RANGE_M) -> int:
    """How many closings and openings of at least ``min_travel_m`` the width makes: a move counts once
    the width has gone that far from its extreme since the last move (the other way)."""
    widths = np.asarray(width_m, dtype=np.float64)
    if not len(widths):
        return 0
    moves, direction, low, high = 0, 0, float(widths[0]), float(widths[0])
    for w in widths.tolist():
        low, high = min(low, w), max(high, w)
        if direction != 1 and w - low >= min_travel_m:  # an opening
            moves, direction, high = moves + 1, 1, w
        elif direction != -1 and high - w >= min_travel_m:  # a closing
            moves, direction, low = moves + 1, -1, w
    return moves


def rgb_resolution(received_s: np.ndarray, width_m: np.ndarray) -> float:
    """The RGB estimate's resolution: a frame shows the fingers at one instant, so each gripper move
    (a closing, an opening: what the fit times) is caught to within the frame interval it falls in
    (:func:`~feltcli.latency.search.sampling_resolution`). Measured on the example takes, H.264's
    prediction from earlier frames alone moves the estimate by ≈ +1 ms (docs/latency.md)."""
    return sampling_resolution(np.diff(received_s), max(gripper_moves(width_m), 1))


# ----------------------------------------------------------------------------------------------------
# Tactile: pad pressure against the squeeze implied by the gripper width.


def pad_pressure(values: np.ndarray) -> np.ndarray:
    """Total pressure of each sample of one pad, (T, 12, 32) → (T,)."""
    return np.asarray(values, dtype=np.float64).reshape(len(values), -1).sum(axis=1)


NO_CONTACT = "no contact on the pads"


def _normalised(pressure: np.ndarray) -> tuple[np.ndarray, str]:
    """Pressure mapped to 0 (baseline) .. 1 (peak), or why this pad shows no contact."""
    if len(pressure) < MIN_TACTILE_SAMPLES:
        return pressure, f"too few samples ({len(pressure)} tactile samples)"
    base = float(np.percentile(pressure, 5))
    span = float(pressure.max()) - base
    noise = float(np.median(np.abs(np.diff(pressure)))) + 1e-9
    if span < MIN_CONTACT_NOISE_RATIO * noise or (pressure > base + 0.5 * span).sum() < 3:
        return pressure, NO_CONTACT
    return (pressure - base) / span, ""


def normalised_pad(values: np.ndarray) -> bool:
    """Whether one pad's contact samples (total pressure above CONTACT_LEVEL of its range) all peak at
    one value: each scaled to its own peak (Touch-in-the-Wild's driver), so their pressure is lost.
    A pad's light first touches peak low on any sensor that keeps its pressure."""
    values = np.asarray(values)
    pressure = pad_pressure(values)
    if len(pressure) < MIN_TACTILE_SAMPLES:
        return False
    base = float(np.percentile(pressure, 5))
    touching = pressure > base + CONTACT_LEVEL * (float(pressure.max()) - base)
    peaks = values.reshape(len(values), -1).max(axis=1)[touching]
    return bool(len(peaks)) and peak_normalised(float(peaks.min()), float(peaks.max()), len(peaks))


NORMALISED = (
    "peak-normalised pads (every contact sample scaled to its own peak, as Touch-in-the-Wild's driver "
    "writes): pressure is lost, and contact edges alone resolve no better than a tactile sample period"
)
STARTS_IN_CONTACT = "the take starts in contact: its first grasp has no onset"


def squeeze_signal(
    left_s: np.ndarray, left: np.ndarray, right_s: np.ndarray, right: np.ndarray
) -> tuple[np.ndarray, np.ndarray, str]:
    """What both pads feel at once: at every sample of either pad, the lower of the two normalised
    pressures (the other pad interpolated). One finger pushing an off-centre object before the other
    touches it is not a squeeze; ``min`` keeps only what both fingers feel."""
    pl, why_l = _normalised(pad_pressure(left))
    pr, why_r = _normalised(pad_pressure(right))
    if why_l or why_r:
        return np.zeros(0), np.zeros(0), why_l or why_r
    times = np.concatenate([left_s, right_s])
    both = np.concatenate(
        [np.minimum(pl, np.interp(left_s, right_s, pr)), np.minimum(pr, np.interp(right_s, left_s, pl))]
    )
    order = np.argsort(times, kind="stable")
    return times[order], both[order], ""


def contact_segments(times_s: np.ndarray, squeeze: np.ndarray) -> list[np.ndarray]:
    """Sample indices of each contact (squeeze above CONTACT_LEVEL, gaps under CONTACT_JOIN_S joined)
    with CONTACT_MARGIN_S of contact-free samples either side (at most half-way to the next one)."""
    on = np.flatnonzero(squeeze > CONTACT_LEVEL)
    if not len(on):
        return []
    breaks = np.flatnonzero(np.diff(times_s[on]) > CONTACT_JOIN_S)
    starts = times_s[on[np.concatenate([[0], breaks + 1])]]
    stops = times_s[on[np.concatenate([breaks, [len(on) - 1]])]]
    segments = []
    for i, (t0, t1) in enumerate(zip(starts, stops, strict=True)):
        lo = t0 - CONTACT_MARGIN_S if i == 0 else max(t0 - CONTACT_MARGIN_S, (stops[i - 1] + t0) / 2)
        hi = (
            t1 + CONTACT_MARGIN_S
            if i == len(starts) - 1
            else min(t1 + CONTACT_MARGIN_S, (t1 + starts[i + 1]) / 2)
        )
        segments.append(np.flatnonzero((times_s >= lo) & (times_s <= hi)))
    return segments


class IsotonicLagCost:
    """Residual share of the best non-increasing fit of squeeze on width, summed over the contacts."""

    def __init__(
        self, received_s: np.ndarray, squeeze: np.ndarray, segments: list[np.ndarray], reference: Reference
    ):
        self.received_s = received_s
        self.squeeze = squeeze
        self.segments = segments
        self.reference = reference
        self.n_samples = int(sum(len(s) for s in segments))
        self.total = sum(float(((squeeze[s] - squeeze[s].mean()) ** 2).sum()) for s in segments) or 1.0

    def _residuals(self, lag_s: float) -> np.ndarray:
        out = []
        for seg in self.segments:
            width = self.reference.width_at(self.received_s[seg] - lag_s)
            order = np.argsort(width, kind="stable")
            fit = np.empty(len(seg))
            fit[order] = isotonic_regression(self.squeeze[seg][order], increasing=False).x
            out.append(self.squeeze[seg] - fit)
        return np.concatenate(out)

    def __call__(self, lags_s: np.ndarray) -> np.ndarray:
        return np.array([float((self._residuals(lag) ** 2).sum()) / self.total for lag in lags_s])

    def residuals(self, lag_s: float) -> np.ndarray:
        return self._residuals(lag_s)


TACTILE_WINDOW_FINE_S = 0.03


def dead_pad(left: np.ndarray, right: np.ndarray) -> str:
    """``"left"`` or ``"right"`` when that pad shows no contact while the other does, else ''."""
    why_left, why_right = (_normalised(pad_pressure(v))[1] for v in (left, right))
    if why_left == NO_CONTACT and not why_right:
        return "left"
    if why_right == NO_CONTACT and not why_left:
        return "right"
    return ""


def tactile_latency(
    left_s: np.ndarray,
    left: np.ndarray,
    right_s: np.ndarray,
    right: np.ndarray,
    reference: Reference,
    window: LagWindow,
    accept: Acceptance = Acceptance(max_standard_error_s=0.015),
) -> LagFit:
    """Tactile latency (both pads) from the pads' received times and (T, 12, 32) values."""
    still = reference.stillness()
    if still:
        return LagFit.undetermined(still)
    if normalised_pad(left) or normalised_pad(right):
        return LagFit.undetermined(NORMALISED)
    dead = dead_pad(left, right)
    if dead:  # the live pad alone times the tactile stream (both pads share one clock)
        live_s, live, other = (right_s, right, "right") if dead == "left" else (left_s, left, "left")
        fit = pad_latency(live_s, live, reference, window, accept)
        note = f"{dead} pad feels nothing (dead?): timed on the {other} pad alone"
        pressure = _normalised(pad_pressure(live))[0]
        fit = fit.resolved(contact_resolution(np.asarray(live_s), pressure, reference, window))
        return replace(fit, reason=f"{note}; {fit.reason}" if fit.reason else note)
    times, squeeze, why = squeeze_signal(left_s, left, right_s, right)
    if why:
        return LagFit.undetermined(why)
    fit = _isotonic_fit(times, squeeze, reference, window, accept, "no squeeze felt by both pads")
    return fit.resolved(contact_resolution(times, squeeze, reference, window))


def contact_resolution(
    times_s: np.ndarray, signal: np.ndarray, reference: Reference, window: LagWindow
) -> float:
    """The tactile estimate's resolution: each contact's start and stop (where the pressure jumps) is
    caught only to within the sampling interval it falls in (:func:`~feltcli.latency.search.
    sampling_resolution`, the intervals inside the fitted contacts: both pads' samples, interleaved,
    for the squeeze). This also carries the squeeze's own bias: the other pad, interpolated between
    its samples across a contact's start and stop, moves the estimate by ≈ −1 ms at 23 Hz
    (docs/latency.md)."""
    keep = reference.meets(times_s, window)
    times, signal = times_s[keep], signal[keep]
    segments = contact_segments(times, signal)
    gaps = np.concatenate([np.diff(times[seg]) for seg in segments]) if segments else np.zeros(0)
    return sampling_resolution(gaps, 2 * len(segments))


def _isotonic_fit(
    times: np.ndarray,
    signal: np.ndarray,
    reference: Reference,
    window: LagWindow,
    accept: Acceptance,
    no_contact: str,
) -> LagFit:
    """The lag at which ``signal`` (normalised pressure at ``times``) is a monotone function of the
    width, over its contacts; undetermined (``no_contact`` …) without enough of them, saying so when
    the stream starts in contact (there was no onset to time), and when the pressure changes while
    the width holds still (it is then no function of the width, and the fit's lag is biased)."""
    fit = _isotonic_search(times, signal, reference, window, accept, no_contact)
    if fit.status != "ok" and len(signal) and signal[0] > CONTACT_LEVEL:
        return replace(fit, reason=f"{fit.reason} ({STARTS_IN_CONTACT})")
    if fit.status == "ok" and fit.latency_s is not None:
        creep = held_creep(times, signal, reference, fit.latency_s)
        if creep > MAX_HELD_CREEP:
            return LagFit.undetermined(
                f"pressure moves {creep:.0%} of its range while the width holds still (a compliant "
                "object?): it is no function of the width",
                confidence=fit.confidence,
                explained=fit.explained,
            )
    return fit


HOLD_WIDTH_M = 1e-4
"""A contact's samples whose width (at the fitted lag) lies within this of the contact's narrowest
are its hold: the fingers do not move (a twentieth of the smallest squeeze the example makes)."""
MAX_HELD_CREEP = 0.12
"""Pressure may move this share of its range during a hold (a sensor's wobble, the arm carrying
the object) before it counts as changing with no change of width. The example data's pads move
0.056 of it (their ±3 % wobble); its compliant objects (`--pressure compliant`) 0.21 to 0.26."""
MIN_HOLD_SAMPLES = 5


def held_creep(times: np.ndarray, signal: np.ndarray, reference: Reference, lag_s: float) -> float:
    """The largest change of ``signal`` (running median of 5, so one noisy sample does not count)
    over any contact's hold at ``lag_s``; 0 where no hold has MIN_HOLD_SAMPLES samples."""
    creep = 0.0
    for segment in contact_segments(times, signal):
        width = reference.width_at(times[segment] - lag_s)
        held = segment[width <= width.min() + HOLD_WIDTH_M]
        if len(held) < MIN_HOLD_SAMPLES:
            continue
        values = signal[held]
        windows = np.lib.stride_tricks.sliding_window_view(values, 5)
        creep = max(creep, float(np.ptp(np.median(windows, axis=1))))
    return creep


def _isotonic_search(
    times: np.ndarray,
    signal: np.ndarray,
    reference: Reference,
    window: LagWindow,
    accept: Acceptance,
    no_contact: str,
) -> LagFit:
    keep = reference.meets(times, window)
    times, signal = times[keep], signal[keep]
    segments = contact_segments(times, signal)
    n = int(sum(len(s) for s in segments))
    if not segments:
        return LagFit.undetermined(f"{no_contact} inside the robot log")
    if n < MIN_TACTILE_SAMPLES:
        return LagFit.undetermined(f"too few samples ({n} tactile samples around contacts)")

    def isotonic(idx: np.ndarray) -> IsotonicLagCost | None:
        contacts = contact_segments(times[idx], signal[idx])
        if sum(len(c) for c in contacts) < MIN_TACTILE_SAMPLES:
            return None
        return IsotonicLagCost(times[idx], signal[idx], contacts, reference)

    fine = replace(window, fine_half_width_s=TACTILE_WINDOW_FINE_S, fine_step_s=0.001)
    return search_lag(CoveredLagCost(times, reference, isotonic), fine, accept)


def pad_latency(
    pad_s: np.ndarray,
    pad: np.ndarray,
    reference: Reference,
    window: LagWindow,
    accept: Acceptance = Acceptance(max_standard_error_s=0.015),
) -> LagFit:
    """One pad's latency: :func:`tactile_latency`'s isotonic fit on that pad's own normalised
    pressure instead of the squeeze both feel (so a pad that lags the other is timed on its own)."""
    still = reference.stillness()
    if still:
        return LagFit.undetermined(still)
    if normalised_pad(pad):
        return LagFit.undetermined(NORMALISED)
    pressure, why = _normalised(pad_pressure(pad))
    if why:
        return LagFit.undetermined(why)
    return _isotonic_fit(np.asarray(pad_s), pressure, reference, window, accept, "no contact on this pad")


PAD_DIFFERENCE_S = 0.005
"""Pads whose latencies differ by less than this are reported as agreeing, however sure the
difference: below a tactile sample period's quarter it changes no pairing that matters."""
PAD_DIFFERENCE_SE = 3.0
"""An episode's pads differ when right − left is more than this many standard errors from 0."""


@dataclass(frozen=True)
class PadDifference:
    """right − left pad latency of one episode, its standard error, and whether the pads differ."""

    difference_s: float
    standard_error_s: float

    @property
    def differ(self) -> bool:
        d = abs(self.difference_s)
        return d >= PAD_DIFFERENCE_S and d > PAD_DIFFERENCE_SE * self.standard_error_s


def pad_difference(left: LagFit, right: LagFit) -> PadDifference | None:
    """right − left of two determined pad fits (their standard errors added in quadrature), or None."""
    if left.status != "ok" or right.status != "ok":
        return None
    assert left.latency_s is not None and right.latency_s is not None
    se = float(np.hypot(left.standard_error_s or 0.0, right.standard_error_s or 0.0))
    return PadDifference(right.latency_s - left.latency_s, se)


# ----------------------------------------------------------------------------------------------------
# Pooling over episodes.


@dataclass(frozen=True)
class Pooled:
    """One stream's latency over the ``ok`` episodes: the mean and a 95 % bootstrap interval."""

    estimate_s: float | None
    ci95_s: tuple[float, float] | None
    episodes_used: int


Z95 = 1.959964
"""The normal distribution's two-sided 95 % quantile."""


def pool_latencies(
    estimates_s: list[float],
    standard_errors_s: list[float],
    *,
    floor_s: float | None = 0.0,
    draws: int = 4000,
    seed: int = 0,
) -> Pooled:
    """Mean of the episodes' estimates (at least ``floor_s``; None for a signed quantity such as a
    pad difference or a clock offset); the interval resamples episodes (with replacement) and, in
    each draw, moves each episode's estimate by its own standard error, so one episode or a few
    that agree by chance still get an honest width; and it is never narrower than ``mean ± 1.96
    √Σse² / n``, the mean's own standard error (each episode's includes what its samples can
    resolve, :meth:`~feltcli.latency.search.LagFit.resolved`)."""
    n = len(estimates_s)
    if n == 0:
        return Pooled(None, None, 0)
    est = np.asarray(estimates_s, dtype=np.float64)
    se = np.asarray(standard_errors_s, dtype=np.float64)
    rng = np.random.default_rng(seed)
    pick = rng.integers(0, n, size=(draws, n))
    means = (est[pick] + se[pick] * rng.standard_normal((draws, n))).mean(axis=1)
    lo, hi = np.percentile(means, [2.5, 97.5])
    # never narrower than the episodes' own errors allow: their mean's standard error is √Σse² / n
    # (a few episodes that agree by chance, or by a bias they share, leave the bootstrap narrow)
    half = Z95 * float(np.sqrt((se**2).sum())) / n
    lo, hi = min(float(lo), float(est.mean()) - half), max(float(hi), float(est.mean()) + half)
    if floor_s is None:
        return Pooled(float(est.mean()), (float(lo), float(hi)), n)
    # a latency is >= 0; a near-zero one measured a little below 0 (noise) is reported as 0
    f = floor_s
    return Pooled(max(float(est.mean()), f), (max(float(lo), f), max(float(hi), f)), n)


def pads_differ(pooled_difference: Pooled) -> bool:
    """Whether the pads differ over the episodes: the 95 % interval of the pooled right − left
    excludes 0 and the difference is at least PAD_DIFFERENCE_S."""
    if pooled_difference.ci95_s is None or pooled_difference.estimate_s is None:
        return False
    lo, hi = pooled_difference.ci95_s
    return (lo > 0 or hi < 0) and abs(pooled_difference.estimate_s) >= PAD_DIFFERENCE_S
