"""Pneumatic throttle actuator (the paper's Section 5: a 1992 Accord cruise actuator).

A vacuum cylinder pulls the throttle cable; two solenoid valves connect its
chamber to intake-manifold vacuum or to atmosphere. The paper identifies two
second-order linear models, one per open valve; with both valves closed
(HOLD) the actuator follows the unforced vacuum model. The numbers are
guesses (plant-parameters.md gives no public ones), in degrees of throttle:

* VACUUM: ``theta'' = -2 zeta_vac w_vac theta' + w_vac^2 (85 deg - theta)``
* VENT:   ``theta'' = -2 zeta_vent w_vent theta' + w_vent^2 (7 deg - theta)``
* HOLD:   ``theta'' = -2 zeta_vac w_vac theta' + 2 zeta_vac w_vac k_leak (7 deg - theta)``,
  the unforced vacuum model plus a small leak: the chamber slowly loses
  vacuum and the throttle drifts closed at about ``k_leak (theta - 7 deg)``
  deg/s.

The travel is limited by stops at 7 and 85 deg (inelastic contact; the
throttle leaves a stop when its model's acceleration there points away).

Each model is linear, so it is integrated exactly for any step length ``h``
with the closed form of the 2x2 matrix exponential (Putzer's formula, which
also covers the critically damped vent model's double pole):
``X(h) = X + Phi_1(h) (A X + b)`` with ``Phi_1(h) = int_0^h e^{A s} ds``.
"""

from __future__ import annotations

import cmath
from dataclasses import dataclass
from typing import Final

from plant_emulator._common import event_time, parameter, require

NS: Final = 1e-9
HOLD: Final = 0
VACUUM: Final = 1
VENT: Final = 2
VALVE_NAMES: Final = {HOLD: "HOLD", VACUUM: "VACUUM", VENT: "VENT"}
VALVE_CODES = {name: code for code, name in VALVE_NAMES.items()}
ROOT_TOL: Final = 1e-10
STEP_CACHE_SIZE: Final = 1024
"""Step lengths whose matrices are kept per valve state (virtual time repeats a few)."""


@dataclass(frozen=True)
class PtaParams:
    """Parameters of the pneumatic throttle actuator (all guesses, plant-parameters.md)."""

    vacuum_natural_freq_rad_s: float = parameter(10.0, "rad/s", "[G]", doc="w_vac")
    vacuum_damping_ratio: float = parameter(0.8, "-", "[G]", doc="zeta_vac")
    vacuum_target_deg: float = parameter(85.0, "deg", "[G]", doc="VACUUM model's rest angle")
    vent_natural_freq_rad_s: float = parameter(14.0, "rad/s", "[G]", doc="w_vent")
    vent_damping_ratio: float = parameter(1.0, "-", "[G]", doc="zeta_vent")
    vent_target_deg: float = parameter(7.0, "deg", "[G]", doc="VENT model's rest angle")
    hold_leak_rate_per_s: float = parameter(
        0.01, "1/s", "[G]", doc="HOLD drift rate towards the vent angle (k_leak)")
    lower_stop_deg: float = parameter(7.0, "deg", "[G]", doc="closed stop")
    upper_stop_deg: float = parameter(85.0, "deg", "[G]", doc="open stop")
    initial_angle_deg: float = parameter(7.0, "deg", "[G]", doc="start angle, at rest")
    position_noise_deg: float = parameter(0.2, "deg", "plant-parameters.md", doc="sensor noise")
    max_substep_s: float = parameter(0.01, "s", "-", doc="longest step between stop checks")

    def __post_init__(self) -> None:
        for name in ("vacuum_natural_freq_rad_s", "vacuum_damping_ratio", "vent_natural_freq_rad_s",
                     "vent_damping_ratio", "max_substep_s"):
            require(getattr(self, name) > 0, f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("hold_leak_rate_per_s", "position_noise_deg"):
            require(getattr(self, name) >= 0, f"{name} must be >= 0, got {getattr(self, name)}")
        require(self.lower_stop_deg < self.upper_stop_deg,
                f"lower_stop_deg {self.lower_stop_deg} must be below upper_stop_deg "
                f"{self.upper_stop_deg}")
        require(self.lower_stop_deg <= self.initial_angle_deg <= self.upper_stop_deg,
                f"initial_angle_deg {self.initial_angle_deg} is outside the stops")

    def model(self, valve: int) -> tuple[tuple[tuple[float, float], tuple[float, float]],
                                          tuple[float, float]]:
        """``(A, b)`` of ``X' = A X + b`` for a valve state, ``X = (theta [deg], theta' [deg/s])``."""
        if valve == VACUUM:
            w, z, target = self.vacuum_natural_freq_rad_s, self.vacuum_damping_ratio, \
                self.vacuum_target_deg
            stiffness = w * w
        elif valve == VENT:
            w, z, target = self.vent_natural_freq_rad_s, self.vent_damping_ratio, \
                self.vent_target_deg
            stiffness = w * w
        elif valve == HOLD:
            w, z, target = self.vacuum_natural_freq_rad_s, self.vacuum_damping_ratio, \
                self.vent_target_deg
            stiffness = 2.0 * z * w * self.hold_leak_rate_per_s
        else:
            raise ValueError(f"valve state {valve!r} is not HOLD (0), VACUUM (1) or VENT (2)")
        return ((0.0, 1.0), (-stiffness, -2.0 * z * w)), (0.0, stiffness * target)


class AffineFlow2:
    """Exact flow of a 2x2 affine system ``X' = A X + b`` for any step length.

    Putzer's formula: with the eigenvalues ``l1, l2`` of ``A``,
    ``e^{A s} = r1(s) I + r2(s) (A - l1 I)``, ``r1 = e^{l1 s}``,
    ``r2 = (e^{l1 s} - e^{l2 s})/(l1 - l2)`` (``s e^{l1 s}`` for a double pole).
    Integrating once gives ``Phi_1``; complex poles are handled in complex
    arithmetic and the real part taken.
    """

    def __init__(self, A: tuple[tuple[float, float], tuple[float, float]],
                 b: tuple[float, float]) -> None:
        (a11, a12), (a21, a22) = A
        self.A = A
        self.b = b
        half_trace = 0.5 * (a11 + a22)
        det = a11 * a22 - a12 * a21
        disc = half_trace * half_trace - det
        root = cmath.sqrt(disc)
        self.l1: complex = half_trace + root
        self.l2: complex = half_trace - root
        scale = max(abs(self.l1), abs(self.l2), 1.0)
        self.double = abs(self.l1 - self.l2) < 1e-7 * scale
        self._cache: dict[float, tuple[float, float, float, float, float, float]] = {}

    def _coefficients(self, t: float) -> tuple[complex, complex, complex, complex]:
        """``(r1, r2, R1, R2)`` at ``t``: ``e^{At}`` and ``Phi_1(t)`` coefficients."""
        l1, l2 = self.l1, self.l2
        e1 = cmath.exp(l1 * t)
        big_r1 = (e1 - 1.0) / l1 if l1 != 0 else complex(t)
        if self.double:
            r2 = t * e1
            big_r2 = ((e1 * (l1 * t - 1.0) + 1.0) / (l1 * l1)) if l1 != 0 else complex(0.5 * t * t)
        else:
            e2 = cmath.exp(l2 * t)
            big_r1_2 = (e2 - 1.0) / l2 if l2 != 0 else complex(t)
            r2 = (e1 - e2) / (l1 - l2)
            big_r2 = (big_r1 - big_r1_2) / (l1 - l2)
        return e1, r2, big_r1, big_r2

    def flow(self, x: float, v: float, t: float) -> tuple[float, float, float, float]:
        """State and its derivative after ``t`` seconds from ``(x, v)``: ``(x, v, x', v')``."""
        (a11, a12), (a21, a22) = self.A
        b1, b2 = self.b
        f1 = a11 * x + a12 * v + b1
        f2 = a21 * x + a22 * v + b2
        r1, r2, big_r1, big_r2 = self._coefficients(t)
        l1 = self.l1
        # (A - l1 I) f
        g1 = (a11 - l1) * f1 + a12 * f2
        g2 = a21 * f1 + (a22 - l1) * f2
        xt = x + (big_r1 * f1 + big_r2 * g1).real
        vt = v + (big_r1 * f2 + big_r2 * g2).real
        dx = (r1 * f1 + r2 * g1).real
        dv = (r1 * f2 + r2 * g2).real
        return xt, vt, dx, dv

    def step_matrices(self, t: float) -> tuple[float, float, float, float, float, float]:
        """``Phi(t)`` and ``Gamma(t)`` with ``X(t) = Phi X + Gamma``, as six floats (cached).

        ``Phi = I + Phi_1 A`` and ``Gamma = Phi_1 b``.
        """
        cached = self._cache.get(t)
        if cached is not None:
            return cached
        (a11, a12), (a21, a22) = self.A
        b1, b2 = self.b
        _, _, big_r1, big_r2 = self._coefficients(t)
        l1 = self.l1
        # Phi_1 = R1 I + R2 (A - l1 I)
        p11 = (big_r1 + big_r2 * (a11 - l1)).real
        p12 = (big_r2 * a12).real
        p21 = (big_r2 * a21).real
        p22 = (big_r1 + big_r2 * (a22 - l1)).real
        out = (1.0 + p11 * a11 + p12 * a21, p11 * a12 + p12 * a22,
               p21 * a11 + p22 * a21, 1.0 + p21 * a12 + p22 * a22,
               p11 * b1 + p12 * b2, p21 * b1 + p22 * b2)
        if len(self._cache) >= STEP_CACHE_SIZE:
            self._cache.clear()
        self._cache[t] = out
        return out


class PneumaticActuator:
    """The actuator, advanced lazily to the instants the node asks for.

    Parameters
    ----------
    params
        Parameters.

    Notes
    -----
    :meth:`set_valve` holds a valve state (``HOLD``, ``VACUUM``, ``VENT``) from
    the current time on; :meth:`advance_to` integrates exactly up to an
    absolute time in integer nanoseconds.
    """

    def __init__(self, params: PtaParams | None = None) -> None:
        p = self.params = params if params is not None else PtaParams()
        self._flows = {valve: AffineFlow2(*p.model(valve)) for valve in VALVE_NAMES}
        self._lo = p.lower_stop_deg
        self._hi = p.upper_stop_deg
        self._hmax = p.max_substep_s
        self.t_ns = 0
        self.valve = VENT
        self._flow = self._flows[VENT]
        self.angle_deg = p.initial_angle_deg
        """Throttle angle (deg)."""
        self.rate_deg_s = 0.0
        """Throttle rate (deg/s)."""
        self.at_stop = 0
        """-1 resting on the lower stop, +1 on the upper stop, 0 free."""
        self.stop_events = 0
        if self.angle_deg <= self._lo:
            self.at_stop = -1
        elif self.angle_deg >= self._hi:
            self.at_stop = 1

    def set_valve(self, valve: int) -> None:
        """Hold a valve state (``HOLD``=0, ``VACUUM``=1, ``VENT``=2) from the current time on."""
        if valve not in self._flows:
            raise ValueError(f"valve state {valve!r} is not HOLD (0), VACUUM (1) or VENT (2)")
        self.valve = valve
        self._flow = self._flows[valve]

    def _acceleration_at_rest(self) -> float:
        (_, _), (a21, _) = self._flow.A
        return a21 * self.angle_deg + self._flow.b[1]

    def _contact_time(self, stop: float, side: float, h: float) -> float:
        """Time within the next ``h`` at which the throttle reaches ``stop`` (``side`` +-1)."""
        x_start, v_start, flow = self.angle_deg, self.rate_deg_s, self._flow

        def distance(t: float) -> tuple[float, float]:
            xt, _, dx, _ = flow.flow(x_start, v_start, t)
            return side * (stop - xt), -side * dx

        return event_time(distance, h, ROOT_TOL)

    def advance_to(self, t_ns: int) -> None:
        """Integrate up to the absolute time ``t_ns`` (no-op for a time not in the future)."""
        if t_ns <= self.t_ns:
            return
        remaining = (t_ns - self.t_ns) * NS
        while remaining > 0.0:
            if self.at_stop:
                # resting on a stop: leave it when the model pulls away from it
                if self.at_stop * self._acceleration_at_rest() >= 0.0:
                    break
                self.at_stop = 0
            h = min(remaining, self._hmax)
            f11, f12, f21, f22, g1, g2 = self._flow.step_matrices(h)
            x0, v0 = self.angle_deg, self.rate_deg_s
            x = f11 * x0 + f12 * v0 + g1
            v = f21 * x0 + f22 * v0 + g2
            if self._lo <= x <= self._hi:
                self.angle_deg, self.rate_deg_s = x, v
                remaining -= h
                continue
            stop, side = (self._hi, 1.0) if x > self._hi else (self._lo, -1.0)
            tau = self._contact_time(stop, side, h)
            self.angle_deg, self.rate_deg_s = stop, 0.0
            self.at_stop = int(side)
            self.stop_events += 1
            remaining -= tau
        self.t_ns = t_ns
