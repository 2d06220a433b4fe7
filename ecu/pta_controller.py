"""Pneumatic throttle actuator control (§5): switching SMC with a switched Kalman filter.

The actuator has three valve states: VACUUM (the cylinder pulls the throttle
open), VENT (the return spring closes it) and HOLD (both valves closed, the
chamber pressure held). The sliding variable is s = ė + k·e with
e = θ − θ_des; the law picks VENT for s > +band, VACUUM for s < −band and HOLD
in between. θ̇ is not measured: a Kalman filter with one linear model per
valve state (:class:`~ecu.observers.SwitchedKalmanFilter`), switched with the
valve command, estimates it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

from ecu.nominal import PtaNominal
from ecu.observers import AffineModel, SwitchedKalmanFilter

HOLD: Final = "HOLD"
VACUUM: Final = "VACUUM"
VENT: Final = "VENT"
VALVE_STATES = (HOLD, VACUUM, VENT)


def pta_kalman_filter(nominal: PtaNominal, period_s: float) -> SwitchedKalmanFilter:
    """The switched Kalman filter of §5 from the nominal identified models."""
    vacuum = AffineModel(nominal.vacuum_wn, nominal.vacuum_zeta, nominal.vacuum_target_deg)
    vent = AffineModel(nominal.vent_wn, nominal.vent_zeta, nominal.vent_target_deg)
    hold = AffineModel(nominal.vacuum_wn, nominal.vacuum_zeta, 0.0, stiffness=False)
    return SwitchedKalmanFilter({VACUUM: vacuum, VENT: vent, HOLD: hold}, period_s,
                                nominal.angle_noise_deg, nominal.process_noise)


class _FilteredValveLoop:
    """What both PTA controllers share: the switched Kalman filter, advanced with the valve
    command of the last period and corrected with the measured angle."""

    nominal: PtaNominal
    period_s: float

    def _reset_filter(self) -> None:
        self.filter = pta_kalman_filter(self.nominal, self.period_s)
        self.valve = HOLD
        self.angle = 0.0
        self.rate = 0.0
        self._started = False

    @property
    def rate_estimate(self) -> float:
        """θ̇ estimate, deg/s."""
        return self.rate

    def _estimate(self, angle_deg: float) -> tuple[float, float]:
        """Predict with last period's valve state, correct with ``angle_deg``: (θ, θ̇) estimates."""
        kf = self.filter
        if self._started:
            kf.predict(self.valve)
        self._started = True
        angle, rate = kf.correct(angle_deg)
        self.angle, self.rate = angle, rate
        return angle, rate


@dataclass(frozen=True)
class PtaSmcGains:
    """Gains of the switching controller of §5."""

    k: float | None = None
    """k of s = ė + k·e, 1/s. Default 2·ζ·ω_n of the vacuum (hold) model: then HOLD keeps
    s constant (it is the equivalent control on s = 0: holding now stops the plate on
    target), VACUUM raises s and VENT lowers it, so s = 0 is reachable from both sides
    wherever the valves have authority."""
    hold_band: float = 6.0
    """HOLD while |s| < this, deg/s."""
    settle_band_deg: float = 0.0
    """Inside this |e| and with a small rate, HOLD (a 10 ms valve pulse moves the plate by
    about ω²·|target − θ|·T²·…: finer positioning than that is not available)."""
    settle_rate: float = 8.0
    """deg/s."""
    predictive: bool = True
    """Choose the valve state whose one-step prediction of s (on the nominal models) is
    nearest 0 — the discrete-time form of sgn(s) with a finite input set — instead of
    the plain sign law with the HOLD band."""
    hold_preference: float = 5.0
    """A valve is opened only when it brings s this much (deg/s) closer to 0 than HOLD."""


class PtaSlidingModeController(_FilteredValveLoop):
    """s = ė + k·e with u ∈ {VACUUM, VENT} and a HOLD band; ė from the switched Kalman filter.

    Parameters
    ----------
    nominal
        The identified models (:class:`~ecu.nominal.PtaNominal`).
    period_s
        ECU period (10 ms).
    gains
        :class:`PtaSmcGains`.
    """

    def __init__(self, nominal: PtaNominal | None = None, period_s: float = 0.01,
                 gains: PtaSmcGains | None = None) -> None:
        self.nominal = nominal or PtaNominal()
        self.period_s = period_s
        self.gains = gains or PtaSmcGains()
        g = self.gains
        self.k = g.k if g.k is not None else 2.0 * self.nominal.vacuum_zeta * self.nominal.vacuum_wn
        self.reset()

    def reset(self) -> None:
        self._reset_filter()
        self.surface = 0.0

    def _predicted_surface(self, valve: str, angle: float, rate: float, target: float) -> float:
        f00, f01, f10, f11, c0, c1 = self.filter.discrete[valve][:6]
        angle_next = f00 * angle + f01 * rate + c0
        rate_next = f10 * angle + f11 * rate + c1
        return rate_next + self.k * (angle_next - target)

    def step(self, angle_deg: float, setpoint_deg: float) -> str:
        """One period: measured angle and setpoint (deg) → the valve state for the next period."""
        angle, rate = self._estimate(angle_deg)
        lo, hi = self.nominal.min_angle_deg, self.nominal.max_angle_deg
        target = min(max(setpoint_deg, lo), hi)
        e = angle - target
        g = self.gains
        s = rate + self.k * e
        self.surface = s
        if -g.settle_band_deg < e < g.settle_band_deg and -g.settle_rate < rate < g.settle_rate:
            valve = HOLD
        elif g.predictive:
            valve = HOLD
            best = abs(self._predicted_surface(HOLD, angle, rate, target)) - g.hold_preference
            for candidate in (VACUUM, VENT):
                value = abs(self._predicted_surface(candidate, angle, rate, target))
                if value < best:
                    best, valve = value, candidate
        elif s > g.hold_band:
            valve = VENT
        elif s < -g.hold_band:
            valve = VACUUM
        else:
            valve = HOLD
        self.valve = valve
        return valve


@dataclass(frozen=True)
class PtaPidGains:
    """PID baseline: the PID output through a three-level quantizer (units deg, s)."""

    kp: float = 1.0
    ki: float = 0.5
    kd: float = 0.08
    deadband: float = 1.2
    integrator_limit: float = 2.0


class PtaPidController(_FilteredValveLoop):
    """PID baseline on the same inputs: c = Kp·e + Ki·∫e + Kd·ė (ė from the same Kalman filter),
    VENT for c > deadband, VACUUM for c < −deadband, HOLD otherwise."""

    def __init__(self, nominal: PtaNominal | None = None, period_s: float = 0.01,
                 gains: PtaPidGains | None = None) -> None:
        self.nominal = nominal or PtaNominal()
        self.period_s = period_s
        self.gains = gains or PtaPidGains()
        self.reset()

    def reset(self) -> None:
        self._reset_filter()
        self.integral = 0.0

    def step(self, angle_deg: float, setpoint_deg: float) -> str:
        angle, rate = self._estimate(angle_deg)
        g = self.gains
        target = min(max(setpoint_deg, self.nominal.min_angle_deg), self.nominal.max_angle_deg)
        e = angle - target
        self.integral = min(max(self.integral + g.ki * e * self.period_s, -g.integrator_limit),
                            g.integrator_limit)
        c = g.kp * e + self.integral + g.kd * rate
        valve = VENT if c > g.deadband else (VACUUM if c < -g.deadband else HOLD)
        self.valve = valve
        return valve
