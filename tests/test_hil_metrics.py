"""The verdict arithmetic on signals whose answers are known."""

from __future__ import annotations

import numpy as np
import pytest

from hil_tests.metrics import first_time, rms, step_metrics


def test_first_order_step() -> None:
    t = np.arange(0, 1, 1e-3)
    tau = 0.02
    y = 10 + 70 * (1 - np.exp(-np.clip(t - 0.1, 0, None) / tau))
    m = step_metrics(t, y, 0.1, 0.6, target=80, start=10, band=0.5)
    # exp(-x/tau) * 70 = 0.5  ->  x = tau * ln(140)
    assert m.settle_time == pytest.approx(tau * np.log(140), abs=1.5e-3)
    assert m.overshoot == 0.0
    assert m.steady_error < 1e-5 and m.ripple < 1e-5


def test_overshoot_and_limit_cycle_are_seen() -> None:
    t = np.arange(0, 1, 1e-3)
    y = 50 + 5 * np.exp(-t / 0.05) * np.cos(2 * np.pi * 10 * t) + 0.3 * np.sin(2 * np.pi * 40 * t)
    m = step_metrics(t, y, 0.0, 1.0, target=50, start=80, band=0.5)  # a downward step
    # coming from above, "past" the target is below it: the first trough at t = 50 ms
    assert m.overshoot == pytest.approx(5 * np.exp(-1), abs=0.4)
    assert m.ripple == pytest.approx(0.6, abs=0.05)
    never = step_metrics(t, y + 1.0, 0.0, 1.0, target=50, start=80, band=0.5)
    assert never.settle_time == float("inf")


def test_rms_and_first_time() -> None:
    assert rms(np.array([3.0, -3.0, 3.0])) == pytest.approx(3.0)
    t = np.linspace(0, 1, 11)
    assert first_time(t, t > 0.45, after=0.0) == pytest.approx(0.5)
    assert first_time(t, t > 2.0) == float("inf")
