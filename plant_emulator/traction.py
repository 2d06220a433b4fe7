"""Traction vehicle: the paper's Section 3 plant (48) with Burckhardt tires.

State ``(V, w, Psi, n)`` as in (48), plus the distance travelled:

.. math::

    m \\dot V &= F_d - c_d V |V| \\\\
    J_w \\dot w &= K_g T_s - r_e F_d - B_w w \\\\
    \\dot\\Psi &= n - K_g w \\\\
    J_e \\dot n &= u\\,T_e(n, \\Theta) - T_s - B_e n,
    \\qquad T_s = K_T \\Psi + C_T (n - K_g w)

``V`` vehicle speed (m/s), ``w`` driven-wheel speed (rad/s), ``Psi`` the
driveline twist referred to the engine (rad), ``n`` engine speed (rad/s),
``K_g`` the overall first-gear ratio. With ``K_T = k_s/K_g^2`` (half-shaft
stiffness referred to the engine) and ``C_T = 0`` this is exactly (48):
``a_1 = c_d/m``, ``b_1 = 1/m``, ``a_2 = B_w/J_w``, ``a_3 = K_T K_g/J_w``,
``b_2 = -r_e/J_w``, ``a_4 = 1``, ``a_5 = K_g``, ``a_6 = B_e/J_e``,
``a_7 = K_T/J_e``, ``b_3 = 1/J_e`` (``V`` here in m/s rather than as an
equivalent wheel speed). The half-shaft damping ``C_T = c_s/K_g^2`` is the
one addition (plant-parameters.md gives it; set it to 0 for the paper's model).

* Tire force ``F_d = N mu(lambda)``, Burckhardt ``mu = c1 (1 - e^{-c2 lambda}) - c3 lambda``
  per surface, odd in ``lambda``, with the traction slip
  ``lambda = (r w - V)/max(r w, V, v_floor)`` (the DBC's ``(r w - V)/(r w)``
  while the wheel drives; the floor keeps it finite at a standstill).
  The paper's ratio is ``sigma = w/V = 1/(r (1 - lambda))``.
* Engine torque: a static map ``T_e(n, Theta)`` computed from the
  Crossley-Cook (1991) mean-value model in steady state (manifold filling in
  balance, best spark, stoichiometric mixture), scaled x2 for a 2.2 L engine,
  with a fuel cut above the rev limit. ``u`` in ``[u_min, 1]`` is the
  spark-retard torque multiplier.
* Throttle ``Theta`` from the driver's pedal (``Driver_Cmd.PedalPosition``).

Integration
-----------
The tire makes the wheel equation stiff (``r N mu'/(J_w w)`` is ~10^3-10^4
1/s at low speed) while everything else is slow, so the plant uses the
two-stage Rosenbrock-W method ROS2 (Verwer et al. 1999), which is second
order for *any* matrix in its linear solves. The matrix is the tire-force
Jacobian of the ``(V, w)`` block, so the solve is a closed-form 2x2 inverse
and the step may be much longer than the slip time constant; the step is
capped at ``max_substep_s``. Surface changes are events: a time schedule
splits the step at the change, a distance schedule re-steps to the
(interpolated) crossing.
"""

from __future__ import annotations

import bisect
import functools
import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Final

import numpy as np

from plant_emulator._common import parameter, require

NS: Final = 1e-9
RPM: Final = 30.0 / math.pi
"""rpm per rad/s."""
GAMMA: Final = 1.0 + 1.0 / math.sqrt(2.0)
"""ROS2's gamma (L-stable choice)."""
SURFACES: Final = ("DRY", "WET", "SNOW", "ICE", "CONCRETE")
"""Surface names in the order of the DBC value table ``Plant_Truth.Surface``."""
SURFACE_CODES = {name: code for code, name in enumerate(SURFACES)}


# -- tires ------------------------------------------------------------------

@dataclass(frozen=True)
class TireCurve:
    """Burckhardt force/slip curve ``mu(lambda) = c1 (1 - e^{-c2 lambda}) - c3 lambda``.

    Defined for ``lambda`` in ``[0, 1]`` and extended as an odd function.
    """

    c1: float
    c2: float
    c3: float

    def mu(self, slip: float) -> float:
        """Friction coefficient at traction slip ``slip`` (odd in ``slip``)."""
        a = min(abs(slip), 1.0)
        mu = self.c1 * (1.0 - math.exp(-self.c2 * a)) - self.c3 * a
        return mu if slip >= 0 else -mu

    def slope(self, slip: float) -> float:
        """``d mu / d lambda`` at ``slip`` (even in ``slip``)."""
        a = min(abs(slip), 1.0)
        return self.c1 * self.c2 * math.exp(-self.c2 * a) - self.c3

    @property
    def peak_slip(self) -> float:
        """Slip of the maximum of ``mu``.

        For a curve without an interior maximum on ``(0, 1)`` (ice:
        ``c3 = 0``, monotonic), the slip at which ``mu`` reaches 99 % of its
        value at ``lambda = 1``.
        """
        if self.c3 > 0 and self.c1 * self.c2 > self.c3:
            return min(1.0, math.log(self.c1 * self.c2 / self.c3) / self.c2)
        top = self.mu(1.0)
        # mu(l) = 0.99 top  <=>  c1 (1 - e^{-c2 l}) = 0.99 top (c3 = 0)
        return min(1.0, -math.log(1.0 - 0.99 * top / self.c1) / self.c2)

    @property
    def peak_mu(self) -> float:
        """The largest ``mu`` on ``[0, 1]``."""
        if self.c3 > 0 and self.c1 * self.c2 > self.c3:
            return self.mu(self.peak_slip)
        return self.mu(1.0)


TIRE_CURVES: Final[dict[str, TireCurve]] = {
    "DRY": TireCurve(1.2801, 23.99, 0.52),
    "WET": TireCurve(0.857, 33.822, 0.347),
    "SNOW": TireCurve(0.1946, 94.129, 0.0646),
    "ICE": TireCurve(0.05, 306.39, 0.0),
    "CONCRETE": TireCurve(1.1973, 25.168, 0.5373),
}
"""Burckhardt coefficients per surface (plant-parameters.md; snow, ice, concrete are [G])."""


def surface_name(surface: str) -> str:
    """The canonical (upper-case) name of a surface; ``ValueError`` for an unknown one."""
    name = surface.strip().upper()
    if name not in TIRE_CURVES:
        raise ValueError(f"unknown surface {surface!r}; valid: {', '.join(SURFACES)}")
    return name


def tire_force_max(surface: str, params: TractionParams | None = None) -> float:
    """Peak tire force of a surface, ``TireForceMax = mu_peak N`` (N)."""
    p = params if params is not None else TractionParams()
    return TIRE_CURVES[surface_name(surface)].peak_mu * p.normal_load_n


@dataclass(frozen=True)
class SurfaceSchedule:
    """Road surface over time or over distance travelled: piecewise constant.

    Parameters
    ----------
    changes
        ``(start, surface)`` pairs with increasing starts; the first start
        must be 0. Starts in seconds (``basis="time"``) or metres
        (``basis="distance"``).
    basis
        ``"time"`` or ``"distance"``.

    Examples
    --------
    ``SurfaceSchedule([(0.0, "WET"), (2.0, "ICE"), (4.0, "DRY")])``: wet,
    ice from 2 s, dry from 4 s. ``SurfaceSchedule.parse("WET,ICE@2,DRY@4")``
    is the same.
    """

    changes: tuple[tuple[float, str], ...] = ((0.0, "DRY"),)
    basis: str = "time"

    def __post_init__(self) -> None:
        if self.basis not in ("time", "distance"):
            raise ValueError(f"schedule basis must be 'time' or 'distance', got {self.basis!r}")
        if not self.changes:
            raise ValueError("a surface schedule needs at least one surface")
        changes = tuple((float(start), surface_name(name)) for start, name in self.changes)
        if changes[0][0] != 0.0:
            raise ValueError(f"the first surface must start at 0, got {changes[0][0]}")
        starts = [start for start, _ in changes]
        if any(b <= a for a, b in zip(starts, starts[1:], strict=False)):
            raise ValueError(f"surface change points must increase, got {starts}")
        object.__setattr__(self, "changes", changes)

    @classmethod
    def constant(cls, surface: str) -> SurfaceSchedule:
        return cls(((0.0, surface),))

    @classmethod
    def parse(cls, text: str, basis: str = "time") -> SurfaceSchedule:
        """``"WET,ICE@2,DRY@4.5"``: a surface, then ``SURFACE@start`` changes."""
        changes: list[tuple[float, str]] = []
        for index, item in enumerate(part.strip() for part in text.split(",")):
            name, at, start = item.partition("@")
            if not at:
                if index:
                    raise ValueError(f"surface {item!r}: expected SURFACE@start after the first")
                changes.append((0.0, name))
                continue
            try:
                changes.append((float(start), name))
            except ValueError:
                raise ValueError(f"surface {item!r}: {start!r} is not a number") from None
        return cls(tuple(changes), basis)

    @property
    def starts(self) -> list[float]:
        return [start for start, _ in self.changes]

    def surface_at(self, position: float) -> str:
        """Surface at a time (s) or distance (m), per the basis."""
        index = bisect.bisect_right(self.starts, position) - 1
        return self.changes[max(index, 0)][1]


# -- engine -----------------------------------------------------------------

def _crossley_cook_throttle_flow(theta_deg: np.ndarray) -> np.ndarray:
    """Air flow through the throttle at choked flow (g/s), Crossley & Cook (1991)."""
    return 2.821 - 0.05231 * theta_deg + 0.10299 * theta_deg**2 - 0.00063 * theta_deg**3


def _crossley_cook_pumping(speed: np.ndarray, pressure: np.ndarray) -> np.ndarray:
    """Air flow into the cylinders (g/s) at engine speed (rad/s) and manifold pressure (bar)."""
    return (-0.366 + 0.08979 * speed * pressure - 0.0337 * speed * pressure**2
            + 0.0001 * speed**2 * pressure)


def crossley_cook_torque(speed_rad_s: np.ndarray, throttle_deg: np.ndarray,
                         spark_retard_deg: float = 0.0, air_fuel_ratio: float = 14.6) -> np.ndarray:
    """Steady-state torque of the Crossley-Cook (1991) 4-cylinder engine (N m).

    Parameters
    ----------
    speed_rad_s
        Engine speed ``N`` in rad/s (the model's unit; plant-parameters.md
        writes rpm, but the coefficients only give a sensible torque curve,
        peak about 95 N m, with rad/s).
    throttle_deg
        Throttle angle.
    spark_retard_deg
        Retard from best (MBT) spark.
    air_fuel_ratio
        Mixture.

    Notes
    -----
    Steady state: the manifold pressure ``P_m`` balances the throttle flow
    ``f(theta) g(P_m)`` (``g = 1`` below 0.5 bar, else ``2 sqrt(P_m - P_m^2)``)
    against the pumping flow; solved by bisection. The air charge per
    intake event is ``m_a = m_out pi/N`` (g), and the spark advance is the
    one that maximizes the torque polynomial.
    """
    speed = np.asarray(speed_rad_s, dtype=float)
    theta = np.asarray(throttle_deg, dtype=float)
    speed, theta = np.broadcast_arrays(speed, theta)
    inflow_max = _crossley_cook_throttle_flow(theta)
    lo = np.full(speed.shape, 1e-6)
    hi = np.ones(speed.shape)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        g = np.where(mid < 0.5, 1.0, 2.0 * np.sqrt(np.clip(mid - mid * mid, 0.0, None)))
        excess = inflow_max * g - _crossley_cook_pumping(speed, mid)
        lo = np.where(excess > 0, mid, lo)
        hi = np.where(excess > 0, hi, mid)
    pressure = 0.5 * (lo + hi)
    charge = _crossley_cook_pumping(speed, pressure) * np.pi / speed
    best = (0.26 + 0.00048 * speed + 2.55 * charge) / (0.0056 + 0.1 * charge)
    spark = best - spark_retard_deg
    afr = air_fuel_ratio
    return (-181.3 + 379.36 * charge + 21.91 * afr - 0.85 * afr**2 + 0.26 * spark
            - 0.0028 * spark**2 + 0.027 * speed - 0.000107 * speed**2 + 0.00048 * speed * spark
            + 2.55 * spark * charge - 0.05 * spark**2 * charge)


MAP_SPEEDS_RPM: Final = tuple(float(v) for v in range(500, 8001, 100))
MAP_THROTTLES_DEG: Final = tuple(float(v) for v in range(0, 91))


class EngineTorqueMap:
    """Static engine map ``T_e(n, Theta)``: a grid from the Crossley-Cook model.

    Bilinear interpolation on 100 rpm x 1 deg cells, clamped at the grid's
    edges (500-8000 rpm, 0-90 deg), the model's torque times ``scale``. Above
    ``rev_limit_rpm`` the fuel is cut: the torque blends over one 100 rpm cell
    into the closed-throttle (motoring) torque.

    Parameters
    ----------
    scale
        Torque scale (2 for a 2.2 L engine from the 1.1 L-class model).
    rev_limit_rpm
        Fuel-cut speed.
    """

    def __init__(self, scale: float = 2.0, rev_limit_rpm: float = 6500.0) -> None:
        self.scale = scale
        self.rev_limit_rpm = rev_limit_rpm
        self.speeds_rpm = np.array(MAP_SPEEDS_RPM)
        self.throttles_deg = np.array(MAP_THROTTLES_DEG)
        grid = _base_grid() * scale
        cut = self.speeds_rpm > rev_limit_rpm
        grid[cut, :] = grid[cut, :1]
        self.grid = grid
        """Torque (N m), rows: speeds, columns: throttle angles."""
        self._rows = grid.tolist()
        self._n0 = MAP_SPEEDS_RPM[0] / RPM
        self._dn = (MAP_SPEEDS_RPM[1] - MAP_SPEEDS_RPM[0]) / RPM
        self._count = len(MAP_SPEEDS_RPM)

    def column(self, throttle_deg: float) -> list[float]:
        """Torques along the speed grid at one throttle angle (linear in throttle)."""
        th = min(max(throttle_deg, MAP_THROTTLES_DEG[0]), MAP_THROTTLES_DEG[-1])
        j = min(int(th - MAP_THROTTLES_DEG[0]), len(MAP_THROTTLES_DEG) - 2)
        f = th - MAP_THROTTLES_DEG[j]
        return [row[j] + (row[j + 1] - row[j]) * f for row in self._rows]

    def torque(self, speed_rad_s: float, throttle_deg: float) -> float:
        """``T_e(n, Theta)`` in N m for an engine speed in rad/s."""
        return self.at(self.column(throttle_deg), speed_rad_s)

    def at(self, column: list[float], speed_rad_s: float) -> float:
        """Linear interpolation of a :meth:`column` at an engine speed (rad/s)."""
        pos = (speed_rad_s - self._n0) / self._dn
        if pos <= 0.0:
            return column[0]
        i = int(pos)
        if i >= self._count - 1:
            return column[-1]
        return column[i] + (column[i + 1] - column[i]) * (pos - i)


@functools.lru_cache(maxsize=1)
def _base_grid() -> np.ndarray:
    speeds = np.array(MAP_SPEEDS_RPM)[:, None] / RPM
    throttles = np.array(MAP_THROTTLES_DEG)[None, :]
    return np.asarray(crossley_cook_torque(speeds, throttles))


@functools.lru_cache(maxsize=8)
def engine_map(scale: float, rev_limit_rpm: float) -> EngineTorqueMap:
    """The (cached) engine map for a scale and rev limit."""
    return EngineTorqueMap(scale, rev_limit_rpm)


# -- parameters ---------------------------------------------------------------

@dataclass(frozen=True)
class TractionParams:
    """Parameters of the traction vehicle (front-wheel drive, first gear)."""

    vehicle_mass_kg: float = parameter(1450.0, "kg", "[G] plant-parameters.md", doc="m")
    wheel_radius_m: float = parameter(0.30, "m", "plant-parameters.md", doc="r_e")
    wheel_inertia_kg_m2: float = parameter(2.0, "kg m^2", "plant-parameters.md",
                                           doc="J_w, driven axle")
    drag_coefficient_kg_m: float = parameter(0.40, "kg/m", "[G] plant-parameters.md",
                                             doc="c_d = rho C_d A / 2")
    normal_load_n: float = parameter(8500.0, "N", "[G] plant-parameters.md",
                                     doc="N, driven-axle load")
    shaft_stiffness_nm_per_rad: float = parameter(4600.0, "N m/rad", "plant-parameters.md",
                                                  doc="k_s, both half-shafts, wheel side")
    shaft_damping_nm_s_per_rad: float = parameter(46.0, "N m s/rad", "plant-parameters.md",
                                                  doc="c_s, both half-shafts (0: paper's (48))")
    gear_ratio: float = parameter(12.0, "-", "[G] plant-parameters.md (1st; 2nd is 7)",
                                  doc="K_g, engine/wheel")
    engine_inertia_kg_m2: float = parameter(0.14, "kg m^2", "plant-parameters.md", doc="J_e")
    wheel_viscous_nm_s_per_rad: float = parameter(
        1.0, "N m s/rad", "[G] stands in for rolling resistance", doc="B_w")
    engine_viscous_nm_s_per_rad: float = parameter(
        0.0, "N m s/rad", "[G] friction is in the map", doc="B_e")
    engine_torque_scale: float = parameter(2.0, "-", "plant-parameters.md (2.2 L)",
                                           doc="x Crossley-Cook torque")
    rev_limit_rpm: float = parameter(6500.0, "rpm", "[G]", doc="fuel cut")
    spark_multiplier_min: float = parameter(0.6, "-", "[G] plant-parameters.md",
                                            doc="u_min (below: ignition cut)")
    throttle_closed_deg: float = parameter(0.0, "deg", "[G]", doc="Theta at 0 % pedal")
    throttle_open_deg: float = parameter(85.0, "deg", "[G]", doc="Theta at 100 % pedal")
    slip_speed_floor_m_s: float = parameter(1.0, "m/s", "[G]", doc="v_floor in the slip")
    initial_speed_m_s: float = parameter(5.0, "m/s", "[G]", doc="start speed, no slip")
    max_substep_s: float = parameter(2e-3, "s", "accuracy vs solve_ivp", doc="ROS2 step cap")
    engine_speed_noise_rpm: float = parameter(2.0, "rpm", "[G]", doc="sensor noise (1 sigma)")
    wheel_speed_noise_kmh: float = parameter(0.05, "km/h", "[G]", doc="sensor noise (1 sigma)")
    throttle_noise_deg: float = parameter(0.05, "deg", "[G]", doc="sensor noise (1 sigma)")

    def __post_init__(self) -> None:
        for name in ("vehicle_mass_kg", "wheel_radius_m", "wheel_inertia_kg_m2", "normal_load_n",
                     "shaft_stiffness_nm_per_rad", "gear_ratio", "engine_inertia_kg_m2",
                     "engine_torque_scale", "slip_speed_floor_m_s", "max_substep_s"):
            require(getattr(self, name) > 0, f"{name} must be > 0, got {getattr(self, name)}")
        for name in ("drag_coefficient_kg_m", "shaft_damping_nm_s_per_rad",
                     "wheel_viscous_nm_s_per_rad", "engine_viscous_nm_s_per_rad",
                     "initial_speed_m_s", "engine_speed_noise_rpm", "wheel_speed_noise_kmh",
                     "throttle_noise_deg"):
            require(getattr(self, name) >= 0, f"{name} must be >= 0, got {getattr(self, name)}")
        require(0 < self.spark_multiplier_min <= 1,
                f"spark_multiplier_min must be in (0, 1], got {self.spark_multiplier_min}")
        require(self.throttle_closed_deg < self.throttle_open_deg,
                "throttle_closed_deg must be below throttle_open_deg")

    def throttle_from_pedal(self, pedal_pct: float) -> float:
        """Throttle angle (deg) for a pedal position (%): linear, clipped to 0-100 %."""
        pedal = min(max(pedal_pct, 0.0), 100.0)
        return self.throttle_closed_deg + (self.throttle_open_deg - self.throttle_closed_deg) \
            * pedal / 100.0

    @property
    def torque_map(self) -> EngineTorqueMap:
        return engine_map(self.engine_torque_scale, self.rev_limit_rpm)


# -- the vehicle ----------------------------------------------------------------

class TractionVehicle:
    """The traction plant, advanced lazily to the instants the node asks for.

    Parameters
    ----------
    params
        Parameters.
    schedule
        Road surface over time or distance (default: dry everywhere).

    Notes
    -----
    Inputs hold from the current time on: :meth:`set_pedal` (or
    :meth:`set_throttle`), :meth:`set_spark_multiplier` (clipped to
    ``[u_min, 1]``). :meth:`advance_to` integrates up to an absolute time in
    integer nanoseconds.
    """

    def __init__(self, params: TractionParams | None = None,
                 schedule: SurfaceSchedule | None = None) -> None:
        p = self.params = params if params is not None else TractionParams()
        self.schedule = schedule if schedule is not None else SurfaceSchedule()
        self._map = p.torque_map
        self._m = p.vehicle_mass_kg
        self._r = p.wheel_radius_m
        self._Jw = p.wheel_inertia_kg_m2
        self._Je = p.engine_inertia_kg_m2
        self._cd = p.drag_coefficient_kg_m
        self._N = p.normal_load_n
        self._Kg = p.gear_ratio
        self._KT = p.shaft_stiffness_nm_per_rad / p.gear_ratio**2
        self._CT = p.shaft_damping_nm_s_per_rad / p.gear_ratio**2
        self._Bw = p.wheel_viscous_nm_s_per_rad
        self._Be = p.engine_viscous_nm_s_per_rad
        self._vf = p.slip_speed_floor_m_s
        self._hmax = p.max_substep_s
        self._umin = p.spark_multiplier_min
        # constants of the hot path
        self._inv_m = 1.0 / self._m
        self._cd_m = self._cd / self._m
        self._kg_jw = self._Kg / self._Jw
        self._r_jw = self._r / self._Jw
        self._bw_jw = self._Bw / self._Jw
        self._kg2ct_jw = self._Kg * self._Kg * self._CT / self._Jw
        self._inv_je = 1.0 / self._Je
        self._n0 = MAP_SPEEDS_RPM[0] / RPM
        self._inv_dn = RPM / (MAP_SPEEDS_RPM[1] - MAP_SPEEDS_RPM[0])
        self._last = float(len(MAP_SPEEDS_RPM) - 1)
        self.t_ns = 0
        self._time_s = 0.0
        v0 = p.initial_speed_m_s
        w0 = v0 / self._r
        self.state = [v0, w0, 0.0, self._Kg * w0, 0.0]
        """``[V (m/s), w (rad/s), Psi (rad), n (rad/s), distance (m)]``."""
        self.spark_multiplier = 1.0
        self.throttle_deg = math.nan
        self._column: list[float] = []
        self.set_throttle(p.throttle_closed_deg)
        self._surface_index = 0
        self._set_surface(0)
        self.steps = 0

    # -- inputs -------------------------------------------------------------

    def set_throttle(self, throttle_deg: float) -> None:
        """Hold a throttle angle (deg) from the current time on."""
        if throttle_deg != self.throttle_deg:
            self.throttle_deg = float(throttle_deg)
            self._column = self._map.column(self.throttle_deg)

    def set_pedal(self, pedal_pct: float) -> None:
        """Hold a pedal position (%) from the current time on."""
        self.set_throttle(self.params.throttle_from_pedal(pedal_pct))

    def set_spark_multiplier(self, multiplier: float) -> None:
        """Hold the engine-torque multiplier ``u`` (clipped to ``[u_min, 1]``)."""
        self.spark_multiplier = min(1.0, max(self._umin, float(multiplier)))

    # -- surface --------------------------------------------------------------

    def _set_surface(self, index: int) -> None:
        self._surface_index = index
        name = self.schedule.changes[index][1]
        self.surface = name
        """Current surface name."""
        curve = TIRE_CURVES[name]
        self._c1, self._c2, self._c3 = curve.c1, curve.c2, curve.c3
        self.tire_force_max_n = curve.peak_mu * self._N
        """Peak force of the current surface, ``mu_peak N`` (N)."""
        nxt = index + 1
        self._next_change = (self.schedule.changes[nxt][0] if nxt < len(self.schedule.changes)
                             else math.inf)

    # -- model ------------------------------------------------------------------

    def slip_of(self, v: float, w: float) -> float:
        """Traction slip ``(r w - V)/max(|r w|, |V|, v_floor)`` clipped to [-1, 1]."""
        rw = self._r * w
        den = max(abs(rw), abs(v), self._vf)
        lam = (rw - v) / den
        return max(-1.0, min(1.0, lam))

    def tire_force_of(self, v: float, w: float) -> float:
        """Tire force ``N mu(lambda)`` on the current surface (N)."""
        lam = self.slip_of(v, w)
        a = abs(lam)
        mu = self._c1 * (1.0 - math.exp(-self._c2 * a)) - self._c3 * a
        return self._N * (mu if lam >= 0 else -mu)

    def engine_torque_nm(self, n: float | None = None) -> float:
        """Full-spark engine torque ``T_e(n, Theta)`` at the current throttle (N m)."""
        return self._map.at(self._column, self.state[3] if n is None else n)

    def derivatives(self, state: Sequence[float]) -> list[float]:
        """Right-hand side of (48) (with the shaft damping) at ``state`` and the held inputs."""
        v, w, psi, n = state[0], state[1], state[2], state[3]
        force = self.tire_force_of(v, w)
        shaft = self._KT * psi + self._CT * (n - self._Kg * w)
        return [
            (force - self._cd * v * abs(v)) / self._m,
            (self._Kg * shaft - self._r * force - self._Bw * w) / self._Jw,
            n - self._Kg * w,
            (self.spark_multiplier * self._map.at(self._column, n) - shaft - self._Be * n) / self._Je,
            v,
        ]

    def _ros2_step(self, x: list[float], h: float) -> list[float]:
        """One ROS2 step of length ``h`` with the tire Jacobian of the ``(V, w)`` block.

        ``(I - gamma h A) k1 = f(x)``, ``(I - gamma h A) k2 = f(x + h k1) - 2 k1``,
        ``x <- x + h (3 k1 + k2)/2``, with ``A`` the Jacobian of the tire force
        (and drag, wheel damping) in the ``(V, w)`` rows and columns, zero
        elsewhere: second order for any ``A`` (a W-method), L-stable for the
        stiff slip mode. Written out in scalars: this is the hot path.
        """
        v, w, psi, n, dist = x
        r, N, vf = self._r, self._N, self._vf
        c1, c2, c3 = self._c1, self._c2, self._c3
        KT, CT, Kg = self._KT, self._CT, self._Kg
        inv_m, cd_m = self._inv_m, self._cd_m
        kg_jw, r_jw, bw_jw = self._kg_jw, self._r_jw, self._bw_jw
        inv_je, be = self._inv_je, self._Be
        u = self.spark_multiplier
        column = self._column
        n0, inv_dn, last = self._n0, self._inv_dn, self._last
        exp = math.exp
        # stage 1: f(x) and the Jacobian of the tire block
        rw = r * w
        arw = rw if rw >= 0 else -rw
        av = v if v >= 0 else -v
        if arw >= av and arw >= vf:
            lam = (rw - v) / arw
            lam_w, lam_v = r * v / (rw * rw), -1.0 / arw
        elif av >= vf:
            lam = (rw - v) / av
            lam_w, lam_v = r / av, -rw / (v * av)
        else:
            lam = (rw - v) / vf
            lam_w, lam_v = r / vf, -1.0 / vf
        if lam > 1.0:
            lam, lam_w, lam_v = 1.0, 0.0, 0.0
        elif lam < -1.0:
            lam, lam_w, lam_v = -1.0, 0.0, 0.0
        if lam >= 0:
            e = exp(-c2 * lam)
            force = N * (c1 * (1.0 - e) - c3 * lam)
        else:
            e = exp(c2 * lam)
            force = -N * (c1 * (1.0 - e) + c3 * lam)
        slope = N * (c1 * c2 * e - c3)
        shaft = KT * psi + CT * (n - Kg * w)
        pos = (n - n0) * inv_dn
        if pos <= 0.0:
            torque = column[0]
        elif pos >= last:
            torque = column[-1]
        else:
            i = int(pos)
            torque = column[i] + (column[i + 1] - column[i]) * (pos - i)
        f0 = force * inv_m - cd_m * v * av
        f1 = kg_jw * shaft - r_jw * force - bw_jw * w
        f2 = n - Kg * w
        f3 = (u * torque - shaft - be * n) * inv_je
        gh = GAMMA * h
        w11 = 1.0 - gh * (slope * lam_v * inv_m - 2.0 * cd_m * av)
        w12 = -gh * slope * lam_w * inv_m
        w21 = gh * r_jw * slope * lam_v
        w22 = 1.0 + gh * (r_jw * slope * lam_w + self._kg2ct_jw + bw_jw)
        inv_det = 1.0 / (w11 * w22 - w12 * w21)
        k10 = (w22 * f0 - w12 * f1) * inv_det
        k11 = (w11 * f1 - w21 * f0) * inv_det
        # stage 2: f(x + h k1)
        v2, w2, psi2, n2 = v + h * k10, w + h * k11, psi + h * f2, n + h * f3
        rw2 = r * w2
        den = rw2 if rw2 >= 0 else -rw2
        av2 = v2 if v2 >= 0 else -v2
        if av2 > den:
            den = av2
        if vf > den:
            den = vf
        lam = (rw2 - v2) / den
        if lam >= 0:
            if lam > 1.0:
                lam = 1.0
            force = N * (c1 * (1.0 - exp(-c2 * lam)) - c3 * lam)
        else:
            if lam < -1.0:
                lam = -1.0
            force = -N * (c1 * (1.0 - exp(c2 * lam)) + c3 * lam)
        shaft = KT * psi2 + CT * (n2 - Kg * w2)
        pos = (n2 - n0) * inv_dn
        if pos <= 0.0:
            torque = column[0]
        elif pos >= last:
            torque = column[-1]
        else:
            i = int(pos)
            torque = column[i] + (column[i + 1] - column[i]) * (pos - i)
        g0 = force * inv_m - cd_m * v2 * av2 - 2.0 * k10
        g1 = kg_jw * shaft - r_jw * force - bw_jw * w2 - 2.0 * k11
        k20 = (w22 * g0 - w12 * g1) * inv_det
        k21 = (w11 * g1 - w21 * g0) * inv_det
        k22 = n2 - Kg * w2 - 2.0 * f2
        k23 = (u * torque - shaft - be * n2) * inv_je - 2.0 * f3
        dv = h * (1.5 * k10 + 0.5 * k20)
        # the distance: trapezoidal quadrature of V over the step
        return [v + dv, w + h * (1.5 * k11 + 0.5 * k21), psi + h * (1.5 * f2 + 0.5 * k22),
                n + h * (1.5 * f3 + 0.5 * k23), dist + h * v + 0.5 * h * dv]

    def advance_to(self, t_ns: int) -> None:
        """Integrate up to the absolute time ``t_ns`` (no-op for a time not in the future)."""
        if t_ns <= self.t_ns:
            return
        end = t_ns * NS
        by_time = self.schedule.basis == "time"
        hmax = self._hmax
        t = self._time_s
        x = self.state
        while t < end:
            remaining = end - t
            # at least one step: the sum t + (end - t) can round one ulp below end (t < end / 2, early in a
            # real-time run: a model at 0.495 ms asked for 1.885 ms), and that ulp gives a count of 0
            count = max(1, math.ceil(remaining / hmax - 1e-9))
            h = remaining / count
            if by_time and t + h >= self._next_change:
                h = self._next_change - t
                x = self._ros2_step(x, h) if h > 0 else x
                t = self._next_change
                self._set_surface(self._surface_index + 1)
                self.steps += 1
                continue
            nx = self._ros2_step(x, h)
            self.steps += 1
            if not by_time and nx[4] >= self._next_change:
                # re-step to the interpolated crossing of the change point
                frac = (self._next_change - x[4]) / (nx[4] - x[4]) if nx[4] > x[4] else 1.0
                hc = h * min(max(frac, 0.0), 1.0)
                if hc > 0:
                    x = self._ros2_step(x, hc)
                x[4] = max(x[4], self._next_change)
                t += hc
                self._set_surface(self._surface_index + 1)
                continue
            x = nx
            t += h
        self.state = x
        self._time_s = end
        self.t_ns = t_ns

    # -- outputs ------------------------------------------------------------

    @property
    def vehicle_speed_m_s(self) -> float:
        return self.state[0]

    @property
    def wheel_speed_rad_s(self) -> float:
        return self.state[1]

    @property
    def engine_speed_rpm(self) -> float:
        return self.state[3] * RPM

    @property
    def distance_m(self) -> float:
        return self.state[4]

    @property
    def slip(self) -> float:
        """Traction slip now."""
        return self.slip_of(self.state[0], self.state[1])

    @property
    def tire_force_n(self) -> float:
        """Tire force now (N)."""
        return self.tire_force_of(self.state[0], self.state[1])


# -- what a scenario author needs --------------------------------------------

@dataclass(frozen=True)
class PeakHoldAuthority:
    """Whether a constant spark multiplier can hold the tire force at its peak.

    All values at the operating point: the given vehicle speed with the tire
    at its peak slip, a rigid driveline (twist constant) and the whole
    vehicle accelerating under the peak force, i.e. the slow model (49) in
    quasi-steady state.
    """

    surface: str
    throttle_deg: float
    gear_ratio: float
    vehicle_speed_m_s: float
    peak_slip: float
    tire_force_max_n: float
    wheel_speed_rad_s: float
    engine_speed_rpm: float
    engine_torque_nm: float
    """Full-spark ``T_e(n*, Theta)``."""
    required_torque_nm: float
    """Engine torque that holds the peak slip: ``u T_e`` must equal this."""
    multiplier: float
    """Required ``u = required / T_e`` (not clipped; ``inf`` if ``T_e <= 0``)."""
    multiplier_min: float

    @property
    def feasible(self) -> bool:
        """``u_min <= u <= 1``: the spark retard alone can hold the peak."""
        return self.multiplier_min <= self.multiplier <= 1.0


def peak_hold_authority(surface: str, throttle_deg: float, vehicle_speed_m_s: float,
                        params: TractionParams | None = None, *,
                        gear_ratio: float | None = None) -> PeakHoldAuthority:
    """Constant spark multiplier that holds the peak tire force (plant's own equations).

    Parameters
    ----------
    surface
        Surface name (``DRY``, ``WET``, ``SNOW``, ``ICE``, ``CONCRETE``).
    throttle_deg
        Throttle angle ``Theta`` (see :meth:`TractionParams.throttle_from_pedal`).
    vehicle_speed_m_s
        Vehicle speed at which to evaluate.
    params
        Plant parameters (default: the defaults).
    gear_ratio
        Overall gear ratio (default: ``params.gear_ratio``).

    Notes
    -----
    At the peak slip ``lambda*`` the tire gives ``F* = mu_peak N``; the vehicle
    accelerates at ``V' = (F* - c_d V^2)/m`` and keeping ``lambda`` constant
    needs ``w = V/(r (1 - lambda*))``, ``w' = V'/(r (1 - lambda*))`` and
    ``n = K_g w``. Adding the wheel and engine equations of (48) with a
    constant twist gives the engine torque required,

    ``u T_e(n, Theta) = J_e K_g w' + B_e K_g w + (J_w w' + r F* + B_w w)/K_g``.

    The operating point is unstable past the peak (that is why a controller
    is needed); the multiplier only says whether the actuator has the
    authority.
    """
    p = params if params is not None else TractionParams()
    kg = p.gear_ratio if gear_ratio is None else gear_ratio
    name = surface_name(surface)
    curve = TIRE_CURVES[name]
    lam = curve.peak_slip
    force = curve.peak_mu * p.normal_load_n
    v = vehicle_speed_m_s
    r = p.wheel_radius_m
    accel = (force - p.drag_coefficient_kg_m * v * abs(v)) / p.vehicle_mass_kg
    w = v / (r * (1.0 - lam)) if lam < 1.0 else math.inf
    wdot = accel / (r * (1.0 - lam)) if lam < 1.0 else math.inf
    n = kg * w
    te = p.torque_map.torque(n, throttle_deg)
    required = (p.engine_inertia_kg_m2 * kg * wdot + p.engine_viscous_nm_s_per_rad * kg * w
                + (p.wheel_inertia_kg_m2 * wdot + r * force + p.wheel_viscous_nm_s_per_rad * w)
                / kg)
    u = required / te if te > 0 else math.inf
    return PeakHoldAuthority(name, throttle_deg, kg, v, lam, force, w, n * RPM, te, required, u,
                             p.spark_multiplier_min)


def holding_multiplier(surface: str, throttle_deg: float, vehicle_speed_m_s: float,
                       params: TractionParams | None = None, *,
                       gear_ratio: float | None = None) -> float | None:
    """The constant multiplier in ``[u_min, 1]`` that holds the peak force, or ``None``.

    See :func:`peak_hold_authority` for the equations and the details.
    """
    authority = peak_hold_authority(surface, throttle_deg, vehicle_speed_m_s, params,
                                    gear_ratio=gear_ratio)
    return authority.multiplier if authority.feasible else None


def peak_hold_throttle_range(surface: str, vehicle_speed_m_s: float,
                             params: TractionParams | None = None, *,
                             gear_ratio: float | None = None,
                             step_deg: float = 0.1) -> tuple[float, float] | None:
    """Throttle angles for which a constant multiplier in ``[u_min, 1]`` holds the peak.

    Scans ``Theta`` over the map's range (``step_deg``) with
    :func:`peak_hold_authority`; returns ``(lowest, highest)`` feasible angle,
    or ``None`` when no throttle works at this speed. The feasible set is an
    interval because ``T_e`` rises with ``Theta``.
    """
    p = params if params is not None else TractionParams()
    feasible = [
        theta for theta in np.arange(MAP_THROTTLES_DEG[0], MAP_THROTTLES_DEG[-1] + 1e-9, step_deg)
        if peak_hold_authority(surface, float(theta), vehicle_speed_m_s, p,
                               gear_ratio=gear_ratio).feasible
    ]
    if not feasible:
        return None
    return float(feasible[0]), float(feasible[-1])
