"""The shared lag search on cost curves given as formulas (no files)."""

from __future__ import annotations

import numpy as np

from feltcli.latency.search import Acceptance, LagWindow, search_lag

ANY_SIGN = Acceptance(negative_tolerance_s=np.inf)  # a capture clock's offset: a fit below 0 is one too


class CurveCost:
    """A cost curve given as a function of the lag, with white residuals of n samples."""

    def __init__(self, curve, n_samples: int = 400):  # noqa: ANN001 - a numpy function
        self.curve = curve
        self.n_samples = n_samples

    def __call__(self, lags_s: np.ndarray) -> np.ndarray:
        return self.curve(np.asarray(lags_s))

    def residuals(self, lag_s: float) -> np.ndarray:
        return np.random.default_rng(0).standard_normal(self.n_samples)


def test_a_clear_minimum_is_found_well_below_the_coarse_step() -> None:
    fit = search_lag(CurveCost(lambda lag: 0.01 + 4.0 * (lag - 0.2734) ** 2), LagWindow(0.315))
    assert fit.status == "ok"
    assert abs(fit.latency_s - 0.2734) < 2e-4
    assert 0 < fit.standard_error_s < 0.005 and fit.confidence > 0.5


def test_two_equal_minima_are_ambiguous() -> None:
    fit = search_lag(
        CurveCost(lambda lag: 0.05 + np.minimum((lag - 0.2) ** 2, (lag - 0.45) ** 2) * 4), LagWindow(0.315)
    )
    assert fit.status == "undetermined" and fit.reason.startswith("ambiguous fit")
    assert fit.latency_s is None


def test_a_flat_curve_is_undetermined() -> None:
    fit = search_lag(CurveCost(lambda lag: 0.1 + 0.001 * np.cos(lag)), LagWindow(0.315))
    assert fit.status == "undetermined" and "flat fit" in fit.reason


def test_a_curve_that_explains_little_is_too_weak() -> None:
    fit = search_lag(CurveCost(lambda lag: 0.7 + (lag - 0.3) ** 2), LagWindow(0.315))
    assert fit.status == "undetermined" and fit.reason.startswith("too weak a fit")


def test_a_minimum_at_the_window_edge_is_not_a_measurement() -> None:
    fit = search_lag(CurveCost(lambda lag: 0.01 + 4.0 * (lag - 0.9) ** 2), LagWindow(0.315))
    assert fit.status == "undetermined" and "edge of the search window" in fit.reason


def test_a_clearly_negative_latency_is_not_a_measurement() -> None:
    fit = search_lag(CurveCost(lambda lag: 0.01 + 4.0 * (lag + 0.1) ** 2), LagWindow(0.02))
    assert fit.status == "undetermined" and "negative latency" in fit.reason


def test_a_minimum_within_one_refine_step_of_the_edge_is_not_a_measurement() -> None:
    window = LagWindow(0.262, 1.5)  # the edge at -1.238 s; the minimum 12 ms inside it
    fit = search_lag(CurveCost(lambda lag: 0.01 + 4.0 * (lag + 1.226) ** 2), window, ANY_SIGN)
    assert fit.status == "undetermined" and fit.latency_s is None
    assert fit.reason == "at the edge of the search window (-1.226 s of ±1.5): widen --search"


def test_a_minimum_two_refine_steps_inside_the_edge_is_a_measurement() -> None:
    fit = search_lag(CurveCost(lambda lag: 0.01 + 4.0 * (lag + 1.208) ** 2), LagWindow(0.262, 1.5), ANY_SIGN)
    assert fit.status == "ok" and abs(fit.latency_s + 1.208) < 2e-4
