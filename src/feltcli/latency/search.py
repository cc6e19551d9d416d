"""The lag search every latency estimator shares: a cost curve over candidate latencies, its minimum
refined well below a frame, a standard error from the curve's curvature, and the checks that turn a
weak or ambiguous curve into "undetermined" instead of a number (docs/latency.md).

A *cost* is any object with ``n_samples``, ``__call__(lags) -> costs`` (a normalised error, 0 = the
lag explains everything, about 1 = it explains nothing) and ``residuals(lag)`` (in sample order).
Pure numpy; no files.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
from typing import Literal, Protocol

import numpy as np

Status = Literal["ok", "undetermined"]


class LagCost(Protocol):
    n_samples: int

    def __call__(self, lags_s: np.ndarray) -> np.ndarray: ...

    def residuals(self, lag_s: float) -> np.ndarray: ...


@dataclass(frozen=True)
class LagWindow:
    """Candidate latencies: ``centre_s ± search_s``, scanned then refined.

    Lags below 0 are searched too: a best fit there is physically impossible and says so (a wrong
    robot latency or clock), where a window cut at 0 would report its edge as a measurement.
    """

    centre_s: float
    search_s: float = 0.5
    coarse_step_s: float = 0.01
    fine_half_width_s: float = 0.015
    fine_step_s: float = 0.0005

    @property
    def low_s(self) -> float:
        return self.centre_s - self.search_s

    @property
    def high_s(self) -> float:
        return self.centre_s + self.search_s

    def coarse(self) -> np.ndarray:
        n = int(round((self.high_s - self.low_s) / self.coarse_step_s)) + 1
        return np.linspace(self.low_s, self.high_s, n)

    def fine(self, around_s: float) -> np.ndarray:
        lo = max(self.low_s, around_s - self.fine_half_width_s)
        hi = min(self.high_s, around_s + self.fine_half_width_s)
        n = int(round((hi - lo) / self.fine_step_s)) + 1
        return np.linspace(lo, hi, max(n, 3))


@dataclass(frozen=True)
class Acceptance:
    """When a curve's minimum counts as a measurement (docs/latency.md, "When it says undetermined")."""

    min_explained: float = 0.5  # 1 - cost at the best lag: the stream must follow the reference at all
    min_confidence: float = 0.2  # see LagFit.confidence
    max_standard_error_s: float = 0.010
    rival_distance_s: float = 0.05  # confidence compares the best fit with the best this far away
    negative_tolerance_s: float = 0.005  # a latency this little below 0 (or 3 standard errors) is noise
    edge_margin_s: float = 0.010  # a minimum this close to the edge (or one refine step) may lie outside


@dataclass(frozen=True)
class LagFit:
    """One stream's latency from one episode, or why there is none.

    ``confidence`` is ``1 - cost(best) / cost(best lag ≥ rival_distance away)``: the share of the
    error left 50 ms off the estimate that the estimate removes (0 = as good a fit elsewhere).
    ``standard_error_s`` comes from the curvature of the cost at its minimum, inflated for the
    residuals' autocorrelation.
    """

    status: Status
    reason: str = ""
    latency_s: float | None = None
    standard_error_s: float | None = None
    confidence: float = 0.0
    explained: float = 0.0  # 1 - cost at the best lag (R² for the frames)
    resolution_s: float = 0.0  # the finest shift the samples can time (:func:`sampling_resolution`)

    def resolved(self, resolution_s: float) -> LagFit:
        """This fit with ``resolution_s`` stated and added to its standard error (in quadrature: the
        curve's noise and the samples' quantisation are independent), so that its interval is never
        narrower than what the samples can time."""
        if self.status != "ok" or self.standard_error_s is None:
            return self
        se = float(np.hypot(self.standard_error_s, resolution_s))
        return dataclasses.replace(self, standard_error_s=se, resolution_s=float(resolution_s))

    @classmethod
    def undetermined(cls, reason: str, *, confidence: float = 0.0, explained: float = 0.0) -> LagFit:
        return cls(status="undetermined", reason=reason, confidence=confidence, explained=explained)


def sampling_resolution(gaps_s: np.ndarray, events: int) -> float:
    """The standard error of a timing read from ``events`` moments (contact edges, gripper moves) that
    samples with the intervals ``gaps_s`` between them catch only to within the interval they fall in.

    A moment at a uniformly random time falls in a gap ``g`` with probability ``g / Σg`` and is then
    off by a uniform error of variance ``g² / 12``: its variance is ``Σg³ / (12 Σg)`` (``T² / 12`` for
    a regular period ``T``; more for uneven gaps, e.g. two pads sampled almost together). The events'
    errors are independent, so their mean's variance is that over ``events``.
    """
    gaps = np.asarray(gaps_s, dtype=np.float64)
    gaps = gaps[gaps > 0]
    if len(gaps) == 0 or events < 1:
        return 0.0
    return float(np.sqrt((gaps**3).sum() / (12.0 * gaps.sum()) / events))


def _refine(lags: np.ndarray, costs: np.ndarray) -> tuple[float, float, float]:
    """Least-squares parabola through the fine curve: (lag at its vertex, cost there, curvature)."""
    centre = lags[int(np.argmin(costs))]
    x = lags - centre
    design = np.stack([np.ones_like(x), x, x * x], axis=1)
    (c, b, a), *_ = np.linalg.lstsq(design, costs, rcond=None)
    if not a > 0:
        return float(centre), float(costs.min()), 0.0
    vertex = float(np.clip(-b / (2 * a), x[0], x[-1]))
    return float(centre + vertex), float(c + b * vertex + a * vertex * vertex), float(a)


def _autocorrelation(residuals: np.ndarray) -> float:
    r = residuals - residuals.mean()
    denom = float(r @ r)
    if len(r) < 3 or denom <= 0:
        return 0.0
    return float(np.clip((r[1:] @ r[:-1]) / denom, 0.0, 0.95))


def _rival(lags: np.ndarray, costs: np.ndarray, best: float, distance_s: float) -> tuple[float, float | None]:
    """The lowest cost ``distance_s`` or more from ``best``, and the lag of the lowest separate local
    minimum there (None when the curve only rises away from ``best``)."""
    far = np.abs(lags - best) >= distance_s
    floor = float(costs[far].min()) if far.any() else float(costs.max())
    inner = (costs[1:-1] < costs[:-2]) & (costs[1:-1] <= costs[2:])
    minima = np.flatnonzero(inner) + 1
    minima = minima[far[minima]]
    if not len(minima):
        return floor, None
    k = minima[int(np.argmin(costs[minima]))]
    return floor, float(lags[k])


def search_lag(cost: LagCost, window: LagWindow, accept: Acceptance = Acceptance()) -> LagFit:
    """Scan ``window``, refine the minimum, and accept it or say why not."""
    coarse = window.coarse()
    curve = cost(coarse)
    if not np.isfinite(curve).any():
        return LagFit.undetermined("too few samples inside the robot log at every lag of the search window")
    k = int(np.argmin(curve))
    best, best_cost = float(coarse[k]), float(curve[k])
    explained = 1.0 - best_cost
    floor, rival = _rival(coarse, curve, best, accept.rival_distance_s)
    confidence = float(np.clip(1.0 - best_cost / floor, 0.0, 1.0)) if floor > 0 else 0.0
    if explained < accept.min_explained:
        return LagFit.undetermined(
            f"too weak a fit (explains {explained:.0%} at best)", confidence=confidence, explained=explained
        )
    if confidence < accept.min_confidence:
        if rival is not None:
            return LagFit.undetermined(
                f"ambiguous fit ({best:.3f} s and {rival:.3f} s fit about as well)",
                confidence=confidence,
                explained=explained,
            )
        return LagFit.undetermined(
            f"flat fit (confidence {confidence:.2f})", confidence=confidence, explained=explained
        )
    fine = window.fine(best)
    fine_costs = cost(fine)
    if not np.isfinite(fine_costs).all():
        return LagFit.undetermined("too few samples inside the robot log around the best lag")
    latency, _, curvature = _refine(fine, fine_costs)
    cost0 = float(fine_costs.min())  # the parabola's own minimum can dip below what any lag reaches
    # within one refine step of the edge the curve may still fall outside the window: its minimum
    # there is the window's, not the stream's
    edge = max(accept.edge_margin_s, min(window.fine_half_width_s, window.search_s / 4))
    if min(best, latency) - window.low_s < edge or window.high_s - max(best, latency) < edge:
        return LagFit.undetermined(
            f"at the edge of the search window ({latency:.3f} s of ±{window.search_s:g}): widen --search",
            confidence=confidence,
            explained=explained,
        )
    if curvature <= 0:
        return LagFit.undetermined("flat fit (no curvature at the minimum)", confidence=confidence)
    rho = _autocorrelation(cost.residuals(latency))
    se = float(np.sqrt(max(cost0, 0.0) / (cost.n_samples * curvature) * (1 + rho) / (1 - rho)))
    if latency < -max(accept.negative_tolerance_s, 3 * se):
        return LagFit.undetermined(
            f"best fit at a negative latency ({latency * 1000:.0f} ms): check --robot-latency and the clocks",
            confidence=confidence,
            explained=explained,
        )
    if se > accept.max_standard_error_s:
        return LagFit.undetermined(
            f"flat fit (standard error {se * 1000:.0f} ms)", confidence=confidence, explained=explained
        )
    return LagFit(
        status="ok",
        latency_s=latency,
        standard_error_s=se,
        confidence=confidence,
        explained=float(1.0 - cost0),
    )
