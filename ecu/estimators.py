"""Disturbance and derivative estimators of §2.2, discretized at the ECU period.

Pure numerics (plain floats, no bus code). Three estimators:

* :class:`EquivalentControlEstimator`: the continuous equivalent-control
  estimator (6)–(9) run with period ``T``: a model copy with a discontinuous
  injection (ρ + η)·sgn(x − x̂), whose equivalent value (8) is recovered by the
  first-order low-pass filter (9). Its error is O(τ) + O(ε/τ): a trade-off in τ.
* :class:`DerivativeEstimator`: the recursive step (12) for δ̇.
* :class:`DiscreteDisturbanceEstimator`: the discrete-time estimator (17),
  δ̃_k = (x_k − x_{k−1})/T − f_{k−1} − g·u_{k−1}, and the compensated
  regulation law (19) that gives an O(T²) error (20).
"""

from __future__ import annotations

import math


def sign(value: float) -> float:
    """sgn with sgn(0) = 0."""
    return 1.0 if value > 0.0 else (-1.0 if value < 0.0 else 0.0)


def smooth_sign(value: float, k: float) -> float:
    """sgn_k(x) = (2/π)·arctan(k·x), the smooth signum of §2.4."""
    return 0.6366197723675814 * math.atan(k * value)


class LowPass:
    """Exact discretization of the equivalent-value filter τ·v̇ + v = input (9).

    ``v_{k+1} = v_k + (1 − e^{−T/τ})·(input_k − v_k)`` (input held over the period).
    """

    __slots__ = ("gain", "value")

    def __init__(self, tau_s: float, period_s: float, initial: float = 0.0) -> None:
        if tau_s <= 0.0 or period_s <= 0.0:
            raise ValueError(f"LowPass: tau_s={tau_s} and period_s={period_s} must be positive")
        self.gain = -math.expm1(-period_s / tau_s)
        self.value = initial

    def update(self, sample: float) -> float:
        self.value += self.gain * (sample - self.value)
        return self.value


class EquivalentControlEstimator:
    """Equivalent-control disturbance estimator (6)–(9) for ẋ = f + g·u + δ.

    Parameters
    ----------
    gain
        ρ + η in (6): larger than the disturbance bound ρ.
    tau_s
        Time constant τ of the equivalent-value filter (9).
    period_s
        ECU period T: the injection is held over each period (sampled
        sliding mode, so ``|x − x̂|`` settles in a layer ε = O(gain·T)).

    Notes
    -----
    Per step (explicit Euler of (6), exact filter (9)):
    ``e_k = x_k − x̂_k``; ``ν_k = gain·sgn(e_k)``;
    ``x̂_{k+1} = x_k − e_k + T·(f_k + g_k·u_k + ν_k)``; ``v_{k+1} = LowPass(ν_k)``.
    The estimate ``v`` is δ + O(τ·|δ̇|) + O(ε/τ): shrinking τ reduces the lag
    until the switching ripple, ε/τ, takes over (the trade-off the tests show).
    """

    __slots__ = ("gain", "period_s", "x_hat", "filter", "_started")

    def __init__(self, gain: float, tau_s: float, period_s: float) -> None:
        if gain <= 0.0:
            raise ValueError(f"EquivalentControlEstimator: gain={gain} must be positive (ρ + η)")
        self.gain = gain
        self.period_s = period_s
        self.x_hat = 0.0
        self.filter = LowPass(tau_s, period_s)
        self._started = False

    @property
    def estimate(self) -> float:
        """The current disturbance estimate v ≈ δ (9)."""
        return self.filter.value

    def update(self, x: float, model_rate: float) -> float:
        """Advance one period with the measured state ``x`` and ``f + g·u`` of the model.

        Returns the disturbance estimate after the step.
        """
        if not self._started:
            self.x_hat = x
            self._started = True
        error = x - self.x_hat
        injection = self.gain if error > 0.0 else (-self.gain if error < 0.0 else 0.0)
        self.x_hat += self.period_s * (model_rate + injection)
        return self.filter.update(injection)


class DerivativeEstimator:
    """Derivative of the disturbance by the recursive step (12).

    δ̂̇ = K·sgn(v − δ̂) with K = ρ̄ + κ > |δ̇|; in sliding δ̂ follows v and the
    equivalent value [K·sgn(v − δ̂)]_eq = δ̇ is recovered by a second filter (9).

    Parameters
    ----------
    gain
        K = ρ̄ + κ, larger than the bound on |δ̇|.
    tau_s
        Time constant of the second equivalent-value filter.
    period_s
        ECU period T.
    """

    __slots__ = ("gain", "period_s", "delta_hat", "filter", "_started")

    def __init__(self, gain: float, tau_s: float, period_s: float) -> None:
        if gain <= 0.0:
            raise ValueError(f"DerivativeEstimator: gain={gain} must be positive (ρ̄ + κ)")
        self.gain = gain
        self.period_s = period_s
        self.delta_hat = 0.0
        self.filter = LowPass(tau_s, period_s)
        self._started = False

    @property
    def derivative(self) -> float:
        return self.filter.value

    def update(self, v: float) -> float:
        """Advance one period with the (filtered) disturbance estimate ``v``; returns δ̇ estimate."""
        if not self._started:
            self.delta_hat = v
            self._started = True
        diff = v - self.delta_hat
        injection = self.gain if diff > 0.0 else (-self.gain if diff < 0.0 else 0.0)
        self.delta_hat += self.period_s * injection
        return self.filter.update(injection)


class DiscreteDisturbanceEstimator:
    """Discrete-time disturbance estimator (17) and compensated control (19).

    For ``x_{k+1} = x_k + T·(f_k + g·u_k) + T·δ_k`` (15)–(16), where δ_k is the
    mean of δ over the period (ZOH control):
    ``δ̃_k = (x_k − x_{k−1})/T − f_{k−1} − g·u_{k−1} = δ_{k−1}`` (17), and
    ``|δ_k − δ̃_k| = O(T)`` for smooth δ (18).

    Parameters
    ----------
    period_s
        T.
    input_gain
        g (constant), 1 in the paper's ẋ = u + δ.

    Notes
    -----
    :meth:`regulate` is (19) generalized to a reference and to a known drift:
    ``u_k = (−(x_k − x_ref)/T − f_k − δ̃_k)/g``, so that
    ``x_{k+1} − x_ref = T·(δ_k − δ̃_k) = O(T²)`` (20). Without the estimate
    (``compensate=False``) the error is ``T·δ_k = O(T)``.
    """

    __slots__ = ("period_s", "input_gain", "_x_prev", "_drive_prev", "estimate")

    def __init__(self, period_s: float, input_gain: float = 1.0) -> None:
        if period_s <= 0.0:
            raise ValueError(f"DiscreteDisturbanceEstimator: period_s={period_s} must be positive")
        if input_gain == 0.0:
            raise ValueError("DiscreteDisturbanceEstimator: input_gain must be nonzero")
        self.period_s = period_s
        self.input_gain = input_gain
        self._x_prev: float | None = None
        self._drive_prev = 0.0
        self.estimate = 0.0
        """δ̃_k after the latest :meth:`update` (0 before two samples)."""

    def reset(self) -> None:
        self._x_prev = None
        self._drive_prev = 0.0
        self.estimate = 0.0

    def update(self, x: float) -> float:
        """Take the sample x_k; return δ̃_k (17)."""
        if self._x_prev is not None:
            self.estimate = (x - self._x_prev) / self.period_s - self._drive_prev
        self._x_prev = x
        return self.estimate

    def applied(self, u: float, drift: float = 0.0) -> None:
        """Record the control u_k (and known drift f_k) applied over the coming period."""
        self._drive_prev = drift + self.input_gain * u

    def regulate(self, x: float, x_ref: float = 0.0, drift: float = 0.0,
                 compensate: bool = True) -> float:
        """(19): update with x_k and return the deadbeat control u_k (recorded as applied)."""
        delta = self.update(x)
        if not compensate:
            delta = 0.0
        u = (-(x - x_ref) / self.period_s - drift - delta) / self.input_gain
        self.applied(u, drift)
        return u
