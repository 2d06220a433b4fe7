"""Numbers the verdicts are made of, computed from sampled signals."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class StepMetrics:
    """Response to one setpoint step held from ``t_step`` to ``t_end``."""

    target: float
    settle_time: float
    """Time from the step until the response stays within the band (inf if never)."""
    overshoot: float
    """Largest excursion past the target in the step's direction (>= 0)."""
    steady_error: float
    """Mean absolute error over the last ``steady_fraction`` of the hold."""
    ripple: float
    """Peak-to-peak of the response over that same final stretch (a limit cycle shows here)."""


def step_metrics(
    t: np.ndarray, y: np.ndarray, t_step: float, t_end: float, target: float, start: float,
    band: float = 0.5, steady_fraction: float = 0.3,
) -> StepMetrics:
    """Settle time, overshoot, steady error and ripple of a step from ``start`` to ``target``.

    Parameters
    ----------
    t, y
        Sample times (s) and response.
    t_step, t_end
        The step is applied at ``t_step`` and held until ``t_end``.
    target, start
        Setpoint after and before the step (the direction of overshoot).
    band
        Settling band, ± (same unit as ``y``).
    steady_fraction
        Final fraction of the hold used for the steady error and ripple.
    """
    sel = (t >= t_step) & (t < t_end)
    ts, ys = t[sel], y[sel]
    if ts.size == 0:
        nan = float("nan")
        return StepMetrics(target, nan, nan, nan, nan)
    outside = np.abs(ys - target) > band
    if not outside.any():
        settle = 0.0
    elif outside[-1]:
        settle = float("inf")
    else:
        last_out = int(np.nonzero(outside)[0][-1])
        settle = float(ts[last_out + 1] - t_step)
    direction = 1.0 if target >= start else -1.0
    overshoot = max(0.0, float(np.max(direction * (ys - target))))
    tail = ts >= t_end - steady_fraction * (t_end - t_step)
    steady = float(np.mean(np.abs(ys[tail] - target))) if tail.any() else float("nan")
    ripple = float(np.ptp(ys[tail])) if tail.any() else float("nan")
    return StepMetrics(target, settle, overshoot, steady, ripple)


def rms(x: np.ndarray) -> float:
    return float(np.sqrt(np.mean(np.square(x)))) if np.size(x) else float("nan")


def first_time(t: np.ndarray, condition: np.ndarray, after: float = 0.0) -> float:
    """First time at or after ``after`` where ``condition`` holds (inf if never)."""
    idx = np.nonzero(condition & (t >= after))[0]
    return float(t[idx[0]]) if idx.size else float("inf")
