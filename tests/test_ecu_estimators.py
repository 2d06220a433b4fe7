"""§2.2 estimators: the O(T²) discrete estimator and the equivalent-control trade-off."""

from __future__ import annotations

import math

import numpy as np
import pytest

from ecu.estimators import (
    DerivativeEstimator,
    DiscreteDisturbanceEstimator,
    EquivalentControlEstimator,
    LowPass,
    sign,
    smooth_sign,
)


def disturbance(t: float) -> float:
    """A smooth δ(t) (plant-parameters.md's quick simulation)."""
    return math.sin(2 * math.pi * t) + 0.3 * math.cos(7 * t)


def disturbance_integral(a: float, b: float) -> float:
    def prim(t: float) -> float:
        return -math.cos(2 * math.pi * t) / (2 * math.pi) + 0.3 * math.sin(7 * t) / 7
    return prim(b) - prim(a)


def peak_regulation_error(period: float, compensate: bool, duration: float = 3.0,
                          input_gain: float = 1.0) -> float:
    """ẋ = g·u + δ under ZOH (exact), law (19); peak |x_k| after the first second."""
    est = DiscreteDisturbanceEstimator(period, input_gain)
    x = 0.3
    peak = 0.0
    for k in range(round(duration / period)):
        t = k * period
        u = est.regulate(x, compensate=compensate)
        x = x + period * input_gain * u + disturbance_integral(t, t + period)
        if t >= 1.0:
            peak = max(peak, abs(x))
    return peak


@pytest.mark.parametrize("period", [8e-3, 4e-3, 2e-3, 1e-3])
def test_discrete_estimator_is_second_order(period: float) -> None:
    """(20): halving T divides the peak error by ≥ 3.5 with δ̃; without it only by ≈ 2."""
    with_est = peak_regulation_error(period, True) / peak_regulation_error(period / 2, True)
    without = peak_regulation_error(period, False) / peak_regulation_error(period / 2, False)
    assert with_est >= 3.5
    assert 1.8 <= without <= 2.2


def test_discrete_estimator_beats_uncompensated_by_order_of_magnitude() -> None:
    assert peak_regulation_error(1e-3, True) < 0.02 * peak_regulation_error(1e-3, False)


def test_discrete_estimator_with_input_gain_and_reference() -> None:
    """A known input gain g and a reference: x_k tracks x_ref with the same O(T²) error."""
    period, gain = 1e-3, 2.5
    est = DiscreteDisturbanceEstimator(period, gain)
    x, ref, worst = 0.0, 0.7, 0.0
    for k in range(3000):
        t = k * period
        u = est.regulate(x, x_ref=ref)
        x = x + period * gain * u + disturbance_integral(t, t + period)
        if t > 0.5:
            worst = max(worst, abs(x - ref))
    assert worst < 2e-5
    assert peak_regulation_error(1e-3, True, input_gain=gain) == pytest.approx(
        peak_regulation_error(1e-3, True), rel=1e-6)


def test_estimate_equals_one_step_old_mean_disturbance() -> None:
    """(17): δ̃_k is exactly δ_{k−1}, the mean of δ over the previous period."""
    period = 2e-3
    est = DiscreteDisturbanceEstimator(period)
    x = 0.0
    est.update(x)
    est.applied(0.4)
    x = x + period * 0.4 + disturbance_integral(0.0, period)
    estimate = est.update(x)
    assert estimate == pytest.approx(disturbance_integral(0.0, period) / period, rel=1e-9)


def equivalent_control_errors(taus: np.ndarray, period: float = 1e-4, gain: float = 3.0,
                              duration: float = 3.0) -> np.ndarray:
    errors = []
    for tau in taus:
        est = EquivalentControlEstimator(gain, float(tau), period)
        x = 0.0
        sq = 0.0
        count = 0
        for k in range(round(duration / period)):
            t = k * period
            d = disturbance(t)
            v = est.update(x, 0.0)
            x += period * d
            if t > 1.0:
                sq += (v - d) ** 2
                count += 1
        errors.append(math.sqrt(sq / count))
    return np.array(errors)


def test_equivalent_control_tradeoff_curve() -> None:
    """(9): v = δ + O(τ) + O(ε/τ): the error falls ∝ 1/τ, bottoms out, then grows ∝ τ."""
    taus = np.logspace(-4, -1, 13)
    errors = equivalent_control_errors(taus)
    best = int(np.argmin(errors))
    assert 2 <= best <= len(taus) - 4
    slope_small = np.polyfit(np.log(taus[:3]), np.log(errors[:3]), 1)[0]
    right = slice(best + 1, best + 4)
    slope_large = np.polyfit(np.log(taus[right]), np.log(errors[right]), 1)[0]
    assert slope_small < -0.7   # the ε/τ (switching ripple) branch
    assert slope_large > 0.7    # the τ (filter lag) branch
    assert errors[best] < 0.1 * errors[0]
    assert errors[best] < 0.2 * errors[-1]


def test_equivalent_control_error_shrinks_with_period() -> None:
    """ε ∝ T: the optimum improves with a shorter sampling period."""
    tau = np.array([3e-3])
    coarse = equivalent_control_errors(tau, period=4e-4)[0]
    fine = equivalent_control_errors(tau, period=1e-4)[0]
    assert fine < 0.6 * coarse


def test_derivative_estimator_recovers_rate() -> None:
    """(12): the second equivalent value ≈ δ̇ (δ̇ up to 2π + 2.1)."""
    period = 1e-4
    est = EquivalentControlEstimator(3.0, 5e-3, period)
    deriv = DerivativeEstimator(15.0, 1e-2, period)
    x = 0.0
    errs = []
    for k in range(30000):
        t = k * period
        v = est.update(x, 0.0)
        rate = deriv.update(v)
        x += period * disturbance(t)
        if t > 1.0:
            true_rate = 2 * math.pi * math.cos(2 * math.pi * t) - 2.1 * math.sin(7 * t)
            errs.append(rate - true_rate)
    rms = float(np.sqrt(np.mean(np.square(errs))))
    assert rms < 0.15 * 2 * math.pi


def test_low_pass_is_the_exact_discretization() -> None:
    f = LowPass(0.01, 1e-3)
    for _ in range(10):
        f.update(1.0)
    assert f.value == pytest.approx(1.0 - math.exp(-1.0), rel=1e-12)


def test_signs() -> None:
    assert sign(0.0) == 0.0 and sign(-2.0) == -1.0 and sign(3.0) == 1.0
    assert smooth_sign(1e6, 1.0) == pytest.approx(1.0, abs=1e-6)
    assert smooth_sign(0.0, 5.0) == 0.0
    assert smooth_sign(0.1, 10.0) == pytest.approx(0.5)


@pytest.mark.parametrize("make, match", [
    (lambda: LowPass(0.0, 1e-3), "tau_s"),
    (lambda: EquivalentControlEstimator(0.0, 1e-2, 1e-3), "gain"),
    (lambda: DerivativeEstimator(-1.0, 1e-2, 1e-3), "gain"),
    (lambda: DiscreteDisturbanceEstimator(0.0), "period_s"),
    (lambda: DiscreteDisturbanceEstimator(1e-3, 0.0), "input_gain"),
])
def test_bad_parameters(make: object, match: str) -> None:
    with pytest.raises(ValueError, match=match):
        make()  # type: ignore[operator]
