"""The ECU's own nominal plant models: every number the ECU believes, in one place.

The ECU knows the plants only through the bus and these nominal values (as a
calibrated production ECU would); it never imports :mod:`plant_emulator`.
Sources are ``../shared/docs/plant-parameters.md``: **[G]** marks a guess,
**[sim]** a value from a quick simulation there, **[ecu]** a choice of the
ECU's calibration made here. Every field can be overridden by name
(:func:`override`, the CLI's ``--param name=value``).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, fields, replace
from typing import Any, TypeVar

from canhil.errors import UserError

DEG = math.pi / 180.0
"""Radians per degree."""

T = TypeVar("T")


@dataclass(frozen=True)
class EtcNominal:
    """Approximate electronic-throttle model (63) with the plate angle ``x`` in rad.

    ``x' = a12·ω``; ``ω' = a21(x − x0) + a22·ω − κ·sgn(x − x0) − μ·sgn(ω) + a23·z``;
    ``z' = a32·ω + a33·z + b·u`` (ω motor speed rad/s, z current A, u voltage V).
    Coefficients **[sim]** from the Bosch DV-E5 numbers (J = 0.0021 kg·m², B = 0.0088,
    K_t = 0.383 N·m/A, R = 1.5 Ω, L = 1.5 mH, K_s = 0.087 N·m/rad, preload 0.396 N·m,
    Coulomb 0.284 N·m, K_g = 20 **[G]**).
    """

    a12: float = 0.05
    """1/K_g: plate speed per motor speed."""
    a21: float = -829.0
    """−K/(K_g·J), 1/s² (return spring)."""
    a22: float = -4.2
    """−C/(K_g·J), 1/s (viscous friction)."""
    kappa: float = 3771.0
    """Limp-home spring preload γ/(K_g·J), rad/s² (motor side)."""
    mu: float = 2705.0
    """Coulomb friction β/(K_g·J), rad/s² (motor side)."""
    a23: float = 3648.0
    """K_t/J, rad/s² per A (motor side)."""
    a32: float = -12.8
    """−K_t/L, A/s per rad/s (back EMF)."""
    a33: float = -1000.0
    """−R/L, 1/s."""
    b: float = 667.0
    """1/L, A/s per V."""
    limp_home_deg: float = 11.0
    """θ0, the limp-home (spring rest) angle **[G]**."""
    stop_low_deg: float = 7.0
    stop_high_deg: float = 85.0
    supply_v: float = 12.0
    """Bridge supply: the voltage command saturates at ±supply_v."""
    current_limit_a: float = 8.0
    """The ECU never asks for more current than this **[G]** (7–8 A)."""
    tps2_offset_v: float = 4.5
    tps2_gain_v_per_deg: float = -0.04
    """Second throttle position sensor: V = 4.5 − 0.04·deg (the bus contract)."""
    plausibility_deg: float = 3.0
    """Largest |TPS1 − TPS2| accepted before ``FaultPlausibility`` **[ecu]**."""

    @property
    def x0(self) -> float:
        """Limp-home angle in rad."""
        return self.limp_home_deg * DEG

    @property
    def plate_gain(self) -> float:
        """a12·a23: plate acceleration per ampere, rad/s² per A."""
        return self.a12 * self.a23

    @property
    def spring(self) -> float:
        """a12·a21: plate acceleration per rad of spring deflection, 1/s²."""
        return self.a12 * self.a21

    @property
    def preload(self) -> float:
        """a12·κ: plate acceleration of the limp-home preload, rad/s²."""
        return self.a12 * self.kappa

    @property
    def coulomb(self) -> float:
        """a12·μ: plate acceleration of Coulomb friction, rad/s²."""
        return self.a12 * self.mu

    @property
    def resistance(self) -> float:
        """R = −a33/b, Ω."""
        return -self.a33 / self.b

    @property
    def back_emf(self) -> float:
        """Back-EMF voltage per plate speed, V per rad/s (−a32/(b·a12))."""
        return -self.a32 / (self.b * self.a12)


@dataclass(frozen=True)
class TractionNominal:
    """Vehicle, driveline and engine as the traction ECU believes them (48, 49).

    Speeds: ``w`` driven-wheel speed (rad/s), ``V`` the vehicle speed as an
    equivalent wheel speed (rad/s, ``V = v/r_e``), engine speed ``n = K_g·w`` in
    the slow model (49).
    """

    mass_kg: float = 1450.0
    """Vehicle mass **[G]**."""
    wheel_radius_m: float = 0.30
    wheel_inertia: float = 2.0
    """Driven-axle wheel inertia J_w, kg·m²."""
    drag: float = 0.40
    """½·ρ·C_d·A, kg/m **[G]**."""
    normal_load_n: float = 8500.0
    """Driven-axle normal load **[G]**."""
    gear_ratio: float = 12.0
    """Overall ratio K_g, first gear **[G]**."""
    engine_inertia: float = 0.14
    """J_e, kg·m²."""
    shaft_stiffness: float = 4600.0
    """k_s of both half-shafts together, N·m/rad at the wheel (plant-parameters.md)."""
    shaft_damping: float = 46.0
    """c_s of both half-shafts together, N·m·s/rad at the wheel (plant-parameters.md)."""
    wheel_damping: float = 0.0
    """B_w, N·m·s/rad at the wheel **[ecu]** (unknown, neglected)."""
    engine_damping: float = 0.01
    """B_e, N·m·s/rad at the crank **[ecu]** (small engine friction)."""
    torque_scale: float = 2.0
    """The Crossley–Cook map's peak (≈ 90 N·m) scaled for a 2.2 L sedan **[G]**."""
    spark_advance_deg: float = 15.0
    """Best-spark advance of the nominal torque map **[ecu]**."""
    air_fuel_ratio: float = 14.6
    multiplier_min: float = 0.6
    """Below ≈ 0.6 the torque reduction needs ignition cut **[G]**."""
    rev_limit_rpm: float = 6500.0
    """The ECU's own fuel cut: above it the map gives the closed-throttle torque **[G]**."""

    @property
    def lumped_inertia(self) -> float:
        """J_w + J_e·K_g², kg·m² at the wheel (49)."""
        return self.wheel_inertia + self.engine_inertia * self.gear_ratio**2

    @property
    def a1(self) -> float:
        """A_ρ/J_v with J_v = m·r_e²: drag on the equivalent wheel speed, 1/rad."""
        return self.drag * self.wheel_radius_m / self.mass_kg

    @property
    def b1(self) -> float:
        """r_e/J_v = 1/(m·r_e): rad/s² of equivalent wheel speed per newton."""
        return 1.0 / (self.mass_kg * self.wheel_radius_m)

    @property
    def a2_bar(self) -> float:
        """(B_w + B_e·K_g²)/(J_w + J_e·K_g²), 1/s (49)."""
        return (self.wheel_damping + self.engine_damping * self.gear_ratio**2) / self.lumped_inertia

    @property
    def b2_bar(self) -> float:
        """−r_e/(J_w + J_e·K_g²), rad/s² per newton (49)."""
        return -self.wheel_radius_m / self.lumped_inertia

    @property
    def a3_bar(self) -> float:
        """K_g/(J_w + J_e·K_g²), rad/s² per N·m of engine torque (49)."""
        return self.gear_ratio / self.lumped_inertia


@dataclass(frozen=True)
class PtaNominal:
    """The two identified second-order models of the pneumatic actuator (§5), all **[G]**.

    VACUUM: ``θ'' = −2ζ_v·ω_v·θ' + ω_v²·(θ_vac − θ)``; VENT: the same with
    (ω_e, ζ_e, θ_vent); HOLD: both valves closed, the unforced vacuum model
    (the chamber pressure is held: ``θ'' = −2ζ_v·ω_v·θ'``).
    """

    vacuum_wn: float = 10.0
    vacuum_zeta: float = 0.8
    vacuum_target_deg: float = 85.0
    vent_wn: float = 14.0
    vent_zeta: float = 1.0
    vent_target_deg: float = 7.0
    angle_noise_deg: float = 0.2
    """Position sensor noise σ."""
    hold_leak_per_s: float = 0.01
    """HOLD drift towards the vent angle, θ̇ = k·(θ_vent − θ) at rest: the chamber's leak, 1/s."""
    process_noise: float = 5000.0
    """Kalman filter white-acceleration spectral density, (deg/s²)²·s **[ecu]**."""
    min_angle_deg: float = 7.0
    max_angle_deg: float = 85.0


def override(nominal: T, params: dict[str, float]) -> tuple[T, dict[str, float]]:
    """Apply the ``params`` that name fields of ``nominal``; return it and the rest.

    Raises :class:`UserError` for a value that is not finite.
    """
    names = {f.name for f in fields(nominal)}  # type: ignore[arg-type]
    mine = {k: v for k, v in params.items() if k in names}
    rest = {k: v for k, v in params.items() if k not in names}
    for key, value in mine.items():
        if not math.isfinite(value):
            raise UserError(f"--param {key}={value}: not a finite number")
    updated: Any = replace(nominal, **mine) if mine else nominal  # type: ignore[type-var]
    return updated, rest


# -- the nominal engine torque map ----------------------------------------------

AMBIENT_BAR = 1.0


def _throttle_flow(throttle_deg: Any) -> Any:
    """Crossley–Cook throttle flow f(θ), g/s (θ in degrees)."""
    th = throttle_deg
    return 2.821 - 0.05231 * th + 0.10299 * th**2 - 0.00063 * th**3


def _pressure_factor(p_bar: Any) -> Any:
    import numpy as np

    p = np.clip(p_bar, 0.0, AMBIENT_BAR)
    choked = p <= AMBIENT_BAR / 2
    sub = (2.0 / AMBIENT_BAR) * np.sqrt(np.maximum(p * AMBIENT_BAR - p * p, 0.0))
    return np.where(choked, 1.0, sub)


def _pumping(n_rad_s: Any, p_bar: Any) -> Any:
    """Crossley–Cook cylinder pumping flow, g/s (N in rad/s, P_m in bar)."""
    n = n_rad_s
    p = p_bar
    return -0.366 + 0.08979 * n * p - 0.0337 * n * p * p + 0.0001 * n * n * p


@dataclass(frozen=True)
class TorqueMap:
    """Static engine torque map T_e(n, Θ) at best spark, bilinear on a regular grid.

    Built by :func:`engine_torque_map`; ``torque(n_rpm, throttle_deg)`` costs a
    few float operations (no numpy) so it can run in a control loop.
    """

    rpm_step: float
    deg_step: float
    rpm_points: int
    deg_points: int
    table: tuple[tuple[float, ...], ...]
    """``table[i][j]``: torque at ``i·rpm_step`` rpm and ``j·deg_step`` degrees, N·m."""

    @classmethod
    def from_function(cls, torque: Any, *, max_rpm: float = 7000.0, rpm_step: float = 100.0,
                      deg_step: float = 1.0) -> TorqueMap:
        """Tabulate ``torque(rpm, deg)`` (a calibration measured on an engine)."""
        rpm_points = round(max_rpm / rpm_step) + 1
        deg_points = round(90.0 / deg_step) + 1
        table = tuple(tuple(float(torque(i * rpm_step, j * deg_step)) for j in range(deg_points))
                      for i in range(rpm_points))
        return cls(rpm_step, deg_step, rpm_points, deg_points, table)

    def torque(self, n_rpm: float, throttle_deg: float) -> float:
        fi = n_rpm / self.rpm_step
        fj = throttle_deg / self.deg_step
        if fi < 0.0:
            fi = 0.0
        elif fi > self.rpm_points - 1.000001:
            fi = self.rpm_points - 1.000001
        if fj < 0.0:
            fj = 0.0
        elif fj > self.deg_points - 1.000001:
            fj = self.deg_points - 1.000001
        i = int(fi)
        j = int(fj)
        di = fi - i
        dj = fj - j
        row0 = self.table[i]
        row1 = self.table[i + 1]
        lo = row0[j] + (row0[j + 1] - row0[j]) * dj
        hi = row1[j] + (row1[j + 1] - row1[j]) * dj
        return lo + (hi - lo) * di


_TORQUE_MAPS: dict[tuple[TractionNominal, float, float, float], TorqueMap] = {}
"""Torque maps already built (a map is immutable and depends on its arguments only)."""


def engine_torque_map(nominal: TractionNominal, *, max_rpm: float = 7000.0,
                      rpm_step: float = 100.0, deg_step: float = 1.0) -> TorqueMap:
    """The ECU's calibrated torque map from the public Crossley–Cook model.

    Built once per set of arguments and process (:func:`_build_torque_map`);
    every ECU of a sweep or a scenario group shares it.
    """
    key = (nominal, max_rpm, rpm_step, deg_step)
    found = _TORQUE_MAPS.get(key)
    if found is None:
        if len(_TORQUE_MAPS) >= 64:
            _TORQUE_MAPS.clear()
        found = _TORQUE_MAPS[key] = _build_torque_map(nominal, max_rpm=max_rpm, rpm_step=rpm_step,
                                                      deg_step=deg_step)
    return found


def _build_torque_map(nominal: TractionNominal, *, max_rpm: float, rpm_step: float,
                      deg_step: float) -> TorqueMap:
    """The torque map of :func:`engine_torque_map`, computed.

    For every grid point the steady manifold pressure solves f(Θ)·g(P_m) =
    ṁ_out(N, P_m) (bisection), the air charge per intake event is
    m_a = ṁ_out·π/N, and the torque formula is evaluated at the spark advance
    that maximizes it (best spark, clipped to 0–45°), scaled by
    ``nominal.torque_scale``. Negative torques (engine braking) are kept.
    """
    import numpy as np

    rpm = np.arange(0.0, max_rpm + rpm_step / 2, rpm_step)
    deg = np.arange(0.0, 90.0 + deg_step / 2, deg_step)
    n_grid, th_grid = np.meshgrid(np.maximum(rpm, 300.0) * (2 * math.pi / 60), deg, indexing="ij")
    inflow = _throttle_flow(th_grid)
    lo = np.zeros_like(n_grid)
    hi = np.full_like(n_grid, AMBIENT_BAR)
    for _ in range(60):
        mid = 0.5 * (lo + hi)
        surplus = inflow * _pressure_factor(mid) - _pumping(n_grid, mid)
        lo = np.where(surplus > 0, mid, lo)
        hi = np.where(surplus > 0, hi, mid)
    p_m = 0.5 * (lo + hi)
    m_a = np.maximum(_pumping(n_grid, p_m), 0.0) * math.pi / n_grid
    n = n_grid
    afr = nominal.air_fuel_ratio
    spark = (0.26 + 0.00048 * n + 2.55 * m_a) / (2 * (0.0028 + 0.05 * m_a))
    spark = np.clip(spark, 0.0, 45.0)
    torque = (-181.3 + 379.36 * m_a + 21.91 * afr - 0.85 * afr**2 + 0.26 * spark
              - 0.0028 * spark**2 + 0.027 * n - 0.000107 * n**2 + 0.00048 * n * spark
              + 2.55 * spark * m_a - 0.05 * spark**2 * m_a)
    torque = torque * nominal.torque_scale
    cut = rpm > nominal.rev_limit_rpm
    torque[cut, :] = torque[cut, :1]
    table = tuple(tuple(float(v) for v in row) for row in torque)
    return TorqueMap(rpm_step, deg_step, len(rpm), len(deg), table)
