"""Electronic throttle body: the detailed plant of the paper's Section 4 (57-62).

State: plate angle ``x`` (rad), motor speed ``omega`` (rad/s, ``x' = omega/K_g``)
and motor current ``z`` (A); input: the motor voltage ``u``, saturated to the
supply (+-12 V). Torques are referred to the plate (the Loh et al. numbers):

.. math::

    J\\,\\ddot x &= K_t z - B\\dot x - K_s (x - x_0) - T_{pl}\\,\\mathrm{sgn}(x - x_0)
                  - T_f\\,\\mathrm{sgn}(\\dot x) \\\\
    L\\,\\dot z &= u - R z - K_t \\dot x

which is (57-62) with ``h(x, z) = K_t z - [f_2(x) + K (x - x_0)]`` (gear
factors moved to the plate side): ``f_2`` the limp-home preload step at
``x_0``, ``f_3`` the Coulomb friction with its stick/slip switch, and the
mechanical stops at about 7 and 85 degrees.

Friction and limp-home preload as events (the Karnopp model, exactly)
-----------------------------------------------------------------------
The paper's ``f_1``/``f_3`` are a Karnopp stick band of width ``+-delta``
around zero speed. Here the band is taken to its limit and handled as
events, which is both exact and free of chatter:

* *slip* (``omega != 0`` in direction ``d``): the dynamics are affine-linear
  with ``T_f sgn(x') = T_f d`` and the preload sign ``s`` fixed, i.e.
  ``X' = A X + b_u u + b_g g(s, d)``;
* the speed reaching zero is an event: the plate sticks if the net torque
  ``|K_t z - K_s (x - x_0) - T_pl s| <= T_s`` (static friction), else it
  reverses;
* *stuck*: ``x`` and ``omega`` are fixed, only the current moves
  (``L z' = u - R z``); the plate breaks away when the current crosses the
  threshold at which the net torque exceeds the static friction, a crossing
  time that is computed in closed form;
* reaching the limp-home angle ``x_0``: the preload changes sign, so unless
  the motor pushes on through it the plate decelerates, turns and crosses
  back, slower each time (a Zeno series). A crossing slower than the Karnopp
  band ``delta`` (``limp_home_capture_speed_deg_s``) with the torque inside
  the stick band at ``x_0`` (``|K_t z| <= T_pl + T_s``) ends it: the plate is
  stuck at ``x_0`` until ``|K_t z| > T_pl + T_s``. This is the stiction on the
  system-induced manifold ``x = x_0`` of (36-42), reached in a few events;
* reaching a stop: inelastic contact; the plate stays until the net torque
  pulls it off the stop by more than the static friction.

Integration
-----------
Between events the plant is linear, so it is integrated *exactly*: the slip
matrix ``A`` is diagonalised once (``A = V diag(lambda) V^-1``) and the state is
kept in modal coordinates ``q = V^-1 X``, in which a step of any length ``h``
is ``q_i <- q_i e^{lambda_i h} + beta_i (e^{lambda_i h} - 1)/lambda_i``: three
exponentials and a few products in plain floats, for any ``h`` (so the node
can advance to arbitrary frame arrival instants). Events are located by
safeguarded Newton iteration on the same closed form. Sub-steps are capped
at ``max_substep_s`` (1 ms, the electrical time constant ``L/R``) only
so that a speed reversal is not missed between two checks.
"""

from __future__ import annotations

import cmath
import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Final

import numpy as np

from plant_emulator._common import event_time, parameter, require

DEG: Final = math.pi / 180.0
NS: Final = 1e-9

SLIP: Final = 0
STUCK: Final = 1
ROOT_TOL: Final = 1e-12
"""Event times are located to about this many seconds."""

FREE: Final = "stuck"
LIMP_HOME: Final = "limp_home"
UPPER_STOP: Final = "upper_stop"
LOWER_STOP: Final = "lower_stop"

LOH = "Loh et al. 2013 (Bosch DV-E5), referred to the plate"


@dataclass(frozen=True)
class EtcParams:
    """Parameters of the electronic throttle body (torques referred to the plate)."""

    plate_inertia_kg_m2: float = parameter(0.0021, "kg m^2", LOH, doc="J, plate-side inertia")
    viscous_friction_nm_s_per_rad: float = parameter(0.0088, "N m s/rad", LOH, doc="B")
    torque_constant_nm_per_a: float = parameter(
        0.383, "N m/A", LOH, doc="K_t incl. gear; also the back-EMF constant (V s/rad)")
    armature_resistance_ohm: float = parameter(1.5, "Ohm", LOH, doc="R")
    armature_inductance_h: float = parameter(1.5e-3, "H", LOH, doc="L")
    spring_stiffness_nm_per_rad: float = parameter(0.087, "N m/rad", LOH, doc="K_s, return spring")
    spring_preload_nm: float = parameter(0.396, "N m", LOH, doc="T_pl, limp-home preload (kappa)")
    coulomb_friction_nm: float = parameter(0.284, "N m", LOH, doc="T_f, sliding friction (mu)")
    static_friction_nm: float = parameter(
        0.284, "N m", "[G] = Coulomb (Loh gives one value)", doc="T_s, breakaway (>= T_f)")
    gear_ratio: float = parameter(20.0, "-", "[G] plant-parameters.md", doc="K_g, motor/plate")
    limp_home_angle_deg: float = parameter(11.0, "deg", "[G] plant-parameters.md", doc="theta_0")
    lower_stop_deg: float = parameter(7.0, "deg", "paper Section 4", doc="closed stop")
    upper_stop_deg: float = parameter(85.0, "deg", "paper Section 4", doc="open stop")
    supply_voltage_v: float = parameter(12.0, "V", "plant-parameters.md",
                                        doc="supply limit on u (+-)")
    initial_angle_deg: float = parameter(
        math.nan, "deg", "-", doc="start angle, at rest, no current (NaN: limp-home)")
    limp_home_capture_speed_deg_s: float = parameter(
        1.0, "deg/s", "[G] Karnopp band (paper's delta)",
        doc="a slower crossing of theta_0 sticks there")
    max_substep_s: float = parameter(
        1e-3, "s", "L/R", doc="longest step between event checks")
    tps_noise_deg: float = parameter(0.05, "deg", "[G]", doc="sensor 1 noise (1 sigma)")
    tps2_noise_v: float = parameter(0.002, "V", "[G] (0.05 deg)", doc="sensor 2 noise (1 sigma)")
    current_noise_a: float = parameter(0.01, "A", "[G]", doc="current sense noise (1 sigma)")

    def __post_init__(self) -> None:
        for name in ("plate_inertia_kg_m2", "torque_constant_nm_per_a", "armature_resistance_ohm",
                     "armature_inductance_h", "gear_ratio", "supply_voltage_v", "max_substep_s"):
            require(getattr(self, name) > 0, f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("viscous_friction_nm_s_per_rad", "spring_stiffness_nm_per_rad",
                     "limp_home_capture_speed_deg_s",
                     "spring_preload_nm", "coulomb_friction_nm", "tps_noise_deg", "tps2_noise_v",
                     "current_noise_a"):
            require(getattr(self, name) >= 0, f"{name} must be >= 0, got {getattr(self, name)}")
        require(self.static_friction_nm >= self.coulomb_friction_nm,
                f"static_friction_nm ({self.static_friction_nm}) must be >= coulomb_friction_nm "
                f"({self.coulomb_friction_nm})")
        require(self.lower_stop_deg < self.limp_home_angle_deg < self.upper_stop_deg,
                f"stops and limp-home must satisfy lower_stop_deg < limp_home_angle_deg < "
                f"upper_stop_deg, got {self.lower_stop_deg}, {self.limp_home_angle_deg}, "
                f"{self.upper_stop_deg}")
        if not math.isnan(self.initial_angle_deg):
            require(self.lower_stop_deg <= self.initial_angle_deg <= self.upper_stop_deg,
                    f"initial_angle_deg {self.initial_angle_deg} is outside the stops")

    # -- derived quantities used by tests and scenario authors -------------

    @property
    def limp_home_rad(self) -> float:
        return self.limp_home_angle_deg * DEG

    def stall_torque(self, volts: float) -> float:
        """Motor torque at rest with a constant voltage: ``K_t u / R`` (N m)."""
        u = max(-self.supply_voltage_v, min(self.supply_voltage_v, volts))
        return self.torque_constant_nm_per_a * u / self.armature_resistance_ohm

    def breakaway_voltage_from_limp_home(self) -> float:
        """Smallest constant voltage that moves the plate off limp-home (V)."""
        return ((self.spring_preload_nm + self.static_friction_nm) * self.armature_resistance_ohm
                / self.torque_constant_nm_per_a)

    def static_angle_deg(self, volts: float, opening: bool = True) -> float:
        """Rest angle of the plate driven by a constant voltage (static balance).

        ``K_t u/R = K_s (x - x_0) + T_pl +- T_f`` for a plate that slid there
        opening (``+T_f``) or closing (``-T_f``); clipped to the stops.
        """
        friction = self.coulomb_friction_nm if opening else -self.coulomb_friction_nm
        torque = self.stall_torque(volts)
        delta = (torque - self.spring_preload_nm - friction) / self.spring_stiffness_nm_per_rad
        angle = self.limp_home_angle_deg + delta / DEG
        return max(self.lower_stop_deg, min(self.upper_stop_deg, angle))

    def slip_matrices(self) -> tuple[np.ndarray, np.ndarray]:
        """``(A, B)`` of the slip dynamics ``X' = A X + B [u, g]`` with ``X = (x, omega, z)``.

        ``g = K_s x_0 - T_pl s - T_f d`` is the constant plate torque of the
        region (preload sign ``s``) and the direction of motion ``d``.
        """
        J = self.plate_inertia_kg_m2
        Kg = self.gear_ratio
        Kt = self.torque_constant_nm_per_a
        L = self.armature_inductance_h
        A = np.array([
            [0.0, 1.0 / Kg, 0.0],
            [-Kg * self.spring_stiffness_nm_per_rad / J, -self.viscous_friction_nm_s_per_rad / J,
             Kg * Kt / J],
            [0.0, -Kt / (Kg * L), -self.armature_resistance_ohm / L],
        ])
        B = np.array([[0.0, 0.0], [0.0, Kg / J], [1.0 / L, 0.0]])
        return A, B


def _complex_expm1(value: complex) -> complex:
    return cmath.exp(value) - 1.0


class _ModalFlow:
    """Exact flow of ``X' = A X + B w`` (constant ``w``) in modal coordinates."""

    def __init__(self, A: np.ndarray, B: np.ndarray) -> None:
        lam, V = np.linalg.eig(A)
        scale = float(np.max(np.abs(lam))) or 1.0
        gaps = [abs(lam[i] - lam[j]) for i in range(len(lam)) for j in range(i)]
        if min(gaps) < 1e-9 * scale or np.linalg.cond(V) > 1e12:
            raise ValueError("throttle parameters give (nearly) repeated poles; perturb them")
        self.real = bool(np.all(np.abs(lam.imag) <= 1e-12 * scale))
        W = np.linalg.inv(V)
        WB = W @ B
        # plain floats when the poles are real (the usual case), complex otherwise;
        # the annotations say complex, which includes float
        cast: Callable[[complex], complex] = (lambda c: float(c.real)) if self.real else complex
        self.lam: list[complex] = [cast(v) for v in lam]
        self.V: list[list[complex]] = [[cast(v) for v in row] for row in V]
        self.W: list[list[complex]] = [[cast(v) for v in row] for row in W]
        self.WB: list[list[complex]] = [[cast(v) for v in row] for row in WB]
        self.expm1: Callable[[complex], complex] = (
            math.expm1 if self.real else _complex_expm1  # type: ignore[assignment]
        )
        self.inv_lam: list[complex] = [1.0 / v if v != 0 else 0.0 for v in self.lam]


class ElectronicThrottle:
    """The throttle body, advanced lazily to the instants the node asks for.

    Parameters
    ----------
    params
        Parameters (plate-referred).

    Notes
    -----
    Usage: :meth:`set_voltage` holds a voltage from the current time on (zero-
    order hold); :meth:`advance_to` integrates exactly up to an absolute time
    in integer nanoseconds. Read :attr:`angle_deg`, :attr:`plate_speed_deg_s`,
    :attr:`current_a`, :attr:`mode`.
    """

    def __init__(self, params: EtcParams | None = None) -> None:
        p = self.params = params if params is not None else EtcParams()
        A, B = p.slip_matrices()
        self._flow = _ModalFlow(A, B)
        self._Kt = p.torque_constant_nm_per_a
        self._Ks = p.spring_stiffness_nm_per_rad
        self._Tpl = p.spring_preload_nm
        self._Tf = p.coulomb_friction_nm
        self._Ts = p.static_friction_nm
        self._R = p.armature_resistance_ohm
        self._R_over_L = p.armature_resistance_ohm / p.armature_inductance_h
        self._Kg = p.gear_ratio
        self._x0 = p.limp_home_rad
        self._xmin = p.lower_stop_deg * DEG
        self._xmax = p.upper_stop_deg * DEG
        self._umax = p.supply_voltage_v
        self._hmax = p.max_substep_s
        self._capture = p.limp_home_capture_speed_deg_s * DEG * p.gear_ratio  # as motor speed
        flow = self._flow
        self._lam = tuple(flow.lam)
        self._inv = tuple(flow.inv_lam)
        self._fast = all(v != 0 for v in flow.lam)
        self._expm1 = flow.expm1
        self._Vx, self._Vw, self._Vz = (tuple(row) for row in flow.V)
        self._WB = tuple(tuple(row) for row in flow.WB)
        self.t_ns = 0
        self._u = 0.0
        self.events: dict[str, int] = {"stick": 0, "reverse": 0, "breakaway": 0, "limp_home": 0,
                                       "pass_limp_home": 0, "stop": 0}
        # slip state
        self._q: list[complex] = [0.0, 0.0, 0.0]  # modal coordinates (floats for real poles)
        self._beta: list[complex] = [0.0, 0.0, 0.0]
        self._d = 1.0
        self._s = 1.0
        # stuck state
        self._x = self._x0
        self._z = 0.0
        self._kind = LIMP_HOME
        self._zlo = -math.inf
        self._zhi = math.inf
        self._mode = STUCK
        start = p.initial_angle_deg
        if math.isnan(start) or start * DEG == self._x0:
            self._stick(self._x0, 0.0, LIMP_HOME)
        elif start * DEG >= self._xmax:
            self._stick(self._xmax, 0.0, UPPER_STOP)
        elif start * DEG <= self._xmin:
            self._stick(self._xmin, 0.0, LOWER_STOP)
        else:
            self._stick(start * DEG, 0.0, FREE)

    # -- inputs -------------------------------------------------------------

    @property
    def voltage(self) -> float:
        """The applied (saturated) motor voltage."""
        return self._u

    def set_voltage(self, volts: float) -> None:
        """Apply ``volts`` (saturated to the supply) from the current time on."""
        u = max(-self._umax, min(self._umax, float(volts)))
        if u == self._u:
            return
        self._u = u
        if self._mode == SLIP:
            self._set_forcing()

    # -- outputs ------------------------------------------------------------

    @property
    def angle_rad(self) -> float:
        if self._mode == SLIP:
            V = self._flow.V[0]
            q = self._q
            return float((V[0] * q[0] + V[1] * q[1] + V[2] * q[2]).real)
        return self._x

    @property
    def angle_deg(self) -> float:
        """Plate angle (deg)."""
        return self.angle_rad / DEG

    @property
    def motor_speed_rad_s(self) -> float:
        """Motor speed ``omega`` (rad/s); the plate turns ``omega / K_g``."""
        if self._mode == SLIP:
            V = self._flow.V[1]
            q = self._q
            return float((V[0] * q[0] + V[1] * q[1] + V[2] * q[2]).real)
        return 0.0

    @property
    def plate_speed_deg_s(self) -> float:
        """Plate speed (deg/s)."""
        return self.motor_speed_rad_s / self._Kg / DEG

    @property
    def current_a(self) -> float:
        """Motor current (A)."""
        if self._mode == SLIP:
            V = self._flow.V[2]
            q = self._q
            return float((V[0] * q[0] + V[1] * q[1] + V[2] * q[2]).real)
        return self._z

    @property
    def state(self) -> tuple[float, float, float]:
        """``(x [rad], omega [rad/s], z [A])``."""
        return self.angle_rad, self.motor_speed_rad_s, self.current_a

    @property
    def mode(self) -> str:
        """``"slip_open"``, ``"slip_close"``, ``"stuck"``, ``"limp_home"``, ``"upper_stop"``, ``"lower_stop"``."""
        if self._mode == SLIP:
            return "slip_open" if self._d > 0 else "slip_close"
        return self._kind

    # -- mode changes -------------------------------------------------------

    def _set_forcing(self) -> None:
        g = self._Ks * self._x0 - self._Tpl * self._s - self._Tf * self._d
        u = self._u
        (a0, c0), (a1, c1), (a2, c2) = self._WB
        self._beta = [a0 * u + c0 * g, a1 * u + c1 * g, a2 * u + c2 * g]

    def _slide(self, x: float, omega: float, z: float, d: float, s: float) -> None:
        """Enter slip in direction ``d`` with preload sign ``s`` from the physical state."""
        W = self._flow.W
        self._q = [W[i][0] * x + W[i][1] * omega + W[i][2] * z for i in range(3)]
        self._d = d
        self._s = s
        self._mode = SLIP
        self._set_forcing()

    def _stick(self, x: float, z: float, kind: str) -> None:
        """Enter the stuck mode at ``x`` (free, limp-home or a stop), with the breakaway currents."""
        Kt, Ts = self._Kt, self._Ts
        self._mode = STUCK
        self._x = x
        self._z = z
        self._kind = kind
        if kind == LIMP_HOME:
            self._zhi = (self._Tpl + Ts) / Kt
            self._zlo = -self._zhi
            return
        s = 1.0 if x > self._x0 else -1.0
        held = self._Ks * (x - self._x0) + self._Tpl * s  # spring + preload torque to overcome
        self._zhi = math.inf if kind == UPPER_STOP else (held + Ts) / Kt
        self._zlo = -math.inf if kind == LOWER_STOP else (held - Ts) / Kt

    # -- integration --------------------------------------------------------

    def advance_to(self, t_ns: int) -> None:
        """Integrate up to the absolute time ``t_ns`` (no-op for a time not in the future)."""
        if t_ns <= self.t_ns:
            return
        remaining = (t_ns - self.t_ns) * NS
        hmax = self._hmax
        if self._mode == SLIP and remaining <= hmax and self._fast:
            # the common case, inlined: one exact step and no event
            lam0, lam1, lam2 = self._lam
            i0, i1, i2 = self._inv
            q0, q1, q2 = self._q
            b0, b1, b2 = self._beta
            expm1 = self._expm1
            q0 += (q0 * lam0 + b0) * expm1(lam0 * remaining) * i0
            q1 += (q1 * lam1 + b1) * expm1(lam1 * remaining) * i1
            q2 += (q2 * lam2 + b2) * expm1(lam2 * remaining) * i2
            vx0, vx1, vx2 = self._Vx
            vw0, vw1, vw2 = self._Vw
            if self._d * (vw0 * q0 + vw1 * q1 + vw2 * q2).real >= 0.0:
                x = (vx0 * q0 + vx1 * q1 + vx2 * q2).real
                if self._s * (x - self._x0) >= 0.0 and self._xmin <= x <= self._xmax:
                    self._q = [q0, q1, q2]
                    self.t_ns = t_ns
                    return
        elif self._mode == STUCK and remaining <= hmax:
            # stuck: only the current moves, towards u/R; done unless it crosses a breakaway level
            zss = self._u / self._R
            z = zss + (self._z - zss) * math.exp(-self._R_over_L * remaining)
            if self._zlo <= z <= self._zhi:
                self._z = z
                self.t_ns = t_ns
                return
        guard = 0
        while remaining > 0.0:
            h = hmax if remaining > hmax else remaining
            used = self._slip_step(h) if self._mode == SLIP else self._stuck_step(h)
            if used < h:
                guard += 1
                if guard > 10_000:
                    raise RuntimeError("throttle plant: too many events in one step (chatter)")
            remaining -= used
        self.t_ns = t_ns

    def sample(self) -> tuple[float, float, float]:
        """``(angle [deg], plate speed [deg/s], current [A])`` now, in one call."""
        if self._mode != SLIP:
            return self._x / DEG, 0.0, self._z
        q0, q1, q2 = self._q
        vx0, vx1, vx2 = self._Vx
        vw0, vw1, vw2 = self._Vw
        vz0, vz1, vz2 = self._Vz
        return ((vx0 * q0 + vx1 * q1 + vx2 * q2).real / DEG,
                (vw0 * q0 + vw1 * q1 + vw2 * q2).real / (self._Kg * DEG),
                float((vz0 * q0 + vz1 * q1 + vz2 * q2).real))

    def _stuck_step(self, h: float) -> float:
        a = self._R_over_L
        zss = self._u / self._R
        z = self._z
        dz = z - zss
        zend = zss + dz * math.exp(-a * h)
        if zend > self._zhi:
            d, zb = 1.0, self._zhi
        elif zend < self._zlo:
            d, zb = -1.0, self._zlo
        else:
            self._z = zend
            return h
        # breakaway: the current crosses zb (monotonic exponential) at tau
        ratio = (zb - zss) / dz if dz != 0.0 else 0.0
        tau = 0.0 if (z - zb) * d >= 0.0 or ratio <= 0.0 else min(h, -math.log(ratio) / a)
        zb_now = zss + dz * math.exp(-a * tau)
        kind = self._kind
        if kind == LIMP_HOME:
            s = d
        elif kind == UPPER_STOP:
            s = 1.0
        elif kind == LOWER_STOP:
            s = -1.0
        else:
            s = 1.0 if self._x > self._x0 else -1.0
        self.events["breakaway"] += 1
        self._slide(self._x, 0.0, zb_now, d, s)
        return tau

    def _modal_at(self, t: float) -> list[complex]:
        flow = self._flow
        expm1 = flow.expm1
        lam = flow.lam
        inv = flow.inv_lam
        q = self._q
        b = self._beta
        out: list[complex] = []
        for i in range(3):
            if inv[i] == 0.0:
                out.append(q[i] + b[i] * t)
            else:
                em = expm1(lam[i] * t)
                out.append(q[i] + (q[i] * lam[i] + b[i]) * em * inv[i])
        return out

    def _row_at(self, row: int, t: float) -> tuple[float, float]:
        """Value and time derivative of physical component ``row`` at ``t`` after now."""
        flow = self._flow
        Vr = flow.V[row]
        lam = flow.lam
        qt = self._modal_at(t)
        b = self._beta
        value = Vr[0] * qt[0] + Vr[1] * qt[1] + Vr[2] * qt[2]
        rate = (Vr[0] * (lam[0] * qt[0] + b[0]) + Vr[1] * (lam[1] * qt[1] + b[1])
                + Vr[2] * (lam[2] * qt[2] + b[2]))
        return float(value.real), float(rate.real)

    def _root(self, row: int, target: float, sign: float, t_hi: float) -> float:
        """A time in ``(0, t_hi]`` at which ``sign*(X[row] - target)`` has just reached 0."""

        def fn(t: float) -> tuple[float, float]:
            value, rate = self._row_at(row, t)
            return sign * (value - target), sign * rate

        return event_time(fn, t_hi, ROOT_TOL)

    def _slip_step(self, h: float) -> float:
        flow = self._flow
        expm1 = flow.expm1
        lam = flow.lam
        inv = flow.inv_lam
        q = self._q
        b = self._beta
        e0 = expm1(lam[0] * h)
        e1 = expm1(lam[1] * h)
        e2 = expm1(lam[2] * h)
        q0 = q[0] + (q[0] * lam[0] + b[0]) * e0 * inv[0] if inv[0] else q[0] + b[0] * h
        q1 = q[1] + (q[1] * lam[1] + b[1]) * e1 * inv[1] if inv[1] else q[1] + b[1] * h
        q2 = q[2] + (q[2] * lam[2] + b[2]) * e2 * inv[2] if inv[2] else q[2] + b[2] * h
        Vx, Vw = flow.V[0], flow.V[1]
        d = self._d
        omega = (Vw[0] * q0 + Vw[1] * q1 + Vw[2] * q2).real
        x = (Vx[0] * q0 + Vx[1] * q1 + Vx[2] * q2).real
        reversal = d * omega < 0.0
        s = self._s
        x0 = self._x0
        if not reversal and s * (x - x0) >= 0.0 and self._xmin <= x <= self._xmax:
            self._q = [q0, q1, q2]
            return h
        t_end = self._root(1, 0.0, d, h) if reversal else h
        if reversal:
            x = self._row_at(0, t_end)[0]
        # plate position events come first: x is monotonic while omega keeps its sign
        if s * (x - x0) < 0.0:
            tau = self._root(0, x0, s, t_end)
            self._q = self._modal_at(tau)
            self._limp_home_contact()
            return tau
        if x > self._xmax:
            tau = self._root(0, self._xmax, -1.0, t_end)
            self._q = self._modal_at(tau)
            self.events["stop"] += 1
            self._stick(self._xmax, self.current_a, UPPER_STOP)
            return tau
        if x < self._xmin:
            tau = self._root(0, self._xmin, 1.0, t_end)
            self._q = self._modal_at(tau)
            self.events["stop"] += 1
            self._stick(self._xmin, self.current_a, LOWER_STOP)
            return tau
        # the speed reached zero: stick (Karnopp) or reverse
        self._q = self._modal_at(t_end)
        x, z = self.angle_rad, self.current_a
        net = self._Kt * z - self._Ks * (x - x0) - self._Tpl * s
        direction = 1.0 if net > 0 else -1.0
        if abs(net) <= self._Ts or direction == self._d:
            # (the same direction again can only be a marginal, rounding-level case: stuck)
            self.events["stick"] += 1
            self._stick(x, z, FREE)
        else:
            self.events["reverse"] += 1
            self._slide(x, 0.0, z, direction, s)
        return t_end

    def _limp_home_contact(self) -> None:
        """The plate reached ``x_0`` moving in direction ``d``: cross, or be caught.

        The preload changes sign, so the plate decelerates on the far side
        unless the motor pushes it through; if it comes back it crosses again
        slower (a geometric, Zeno-like series). A crossing slower than the
        Karnopp band ``limp_home_capture_speed`` with a torque inside the stick
        band at ``x_0`` (``|K_t z| <= T_pl + T_s``) ends the series: stuck.
        """
        z = self.current_a
        omega = self.motor_speed_rad_s
        if abs(omega) <= self._capture and abs(self._Kt * z) <= self._Tpl + self._Ts:
            self.events["limp_home"] += 1
            self._stick(self._x0, z, LIMP_HOME)
        else:
            self.events["pass_limp_home"] += 1
            self._slide(self._x0, omega, z, self._d, self._d)
