"""Traction plant: grip and spin-up, the tire curves, integration, schedules, authority."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from plant_emulator.traction import (
    SURFACES,
    SurfaceSchedule,
    TractionParams,
    TractionVehicle,
    crossley_cook_torque,
    holding_multiplier,
    peak_hold_authority,
    peak_hold_throttle_range,
    tire_force_max,
)

MS = 1_000_000
# Burckhardt coefficients, copied from plant-parameters.md (independent of the plant's table)
BURCKHARDT = {
    "DRY": (1.2801, 23.99, 0.52), "WET": (0.857, 33.822, 0.347),
    "CONCRETE": (1.1973, 25.168, 0.5373), "SNOW": (0.1946, 94.129, 0.0646),
    "ICE": (0.05, 306.39, 0.0),
}


def burckhardt(surface: str, slip: np.ndarray) -> np.ndarray:
    c1, c2, c3 = BURCKHARDT[surface]
    a = np.abs(slip)
    return np.sign(slip) * (c1 * (1 - np.exp(-c2 * a)) - c3 * a)


def drive(plant: TractionVehicle, seconds: float, step_ns: int = 10 * MS) -> np.ndarray:
    """Record ``(t, V, r w, slip, force, engine rpm)`` every ``step_ns``."""
    rows = []
    end = plant.t_ns + round(seconds * 1e9)
    r = plant.params.wheel_radius_m
    while plant.t_ns < end:
        plant.advance_to(plant.t_ns + step_ns)
        rows.append((plant.t_ns * 1e-9, plant.vehicle_speed_m_s, r * plant.wheel_speed_rad_s,
                     plant.slip, plant.tire_force_n, plant.engine_speed_rpm))
    return np.array(rows)


def test_crossley_cook_map_is_the_published_engine() -> None:
    # peak about 90-100 N m (plant-parameters: ~90) and best-spark retard multipliers
    speeds = np.linspace(1000, 6000, 11) / (30 / math.pi)
    wot = crossley_cook_torque(speeds, np.full_like(speeds, 60.0))
    assert 85 < wot.max() < 105
    n = np.array([3000 / (30 / math.pi)])
    best = crossley_cook_torque(n, np.array([60.0]))
    for retard, expected in ((20, 0.91), (30, 0.83), (40, 0.69)):  # plant-parameters [sim]
        ratio = crossley_cook_torque(n, np.array([60.0]), spark_retard_deg=retard) / best
        assert ratio[0] == pytest.approx(expected, abs=0.035)
    # the plant's map is twice that (2.2 L) where no fuel cut applies
    p = TractionParams()
    assert p.torque_map.torque(float(n[0]), 60.0) == pytest.approx(2 * best[0], rel=2e-3)


def test_dry_low_torque_wheel_and_vehicle_speeds_agree() -> None:
    plant = TractionVehicle(TractionParams(), SurfaceSchedule.constant("DRY"))
    plant.set_pedal(8.0)
    trace = drive(plant, 3.0)
    assert trace[-1, 1] > trace[0, 1] + 0.5  # it accelerates
    after = trace[trace[:, 0] > 0.2]
    assert np.abs(after[:, 3]).max() < 0.01
    np.testing.assert_allclose(after[:, 2], after[:, 1], rtol=0.01)


def test_full_throttle_on_ice_spins_the_wheel_up() -> None:
    p = TractionParams()
    plant = TractionVehicle(p, SurfaceSchedule.constant("ICE"))
    plant.set_pedal(100.0)
    trace = drive(plant, 1.0)
    slip = trace[:, 3]
    assert slip[20] > 0.3 and slip.max() > 0.6  # spun up within 0.2 s
    assert trace[:, 2].max() > 2.5 * trace[:, 1].max()  # wheel far faster than the car
    # the force saturates at the surface's maximum and never exceeds it
    assert trace[:, 4].max() <= tire_force_max("ICE", p) + 1e-9
    assert trace[-1, 4] == pytest.approx(tire_force_max("ICE", p), rel=1e-3)
    assert trace[:, 5].max() == pytest.approx(p.rev_limit_rpm, abs=120)  # held at the fuel cut


def test_full_throttle_on_snow_goes_past_the_peak_and_the_force_falls() -> None:
    p = TractionParams()
    plant = TractionVehicle(p, SurfaceSchedule.constant("SNOW"))
    plant.set_pedal(100.0)
    trace = drive(plant, 1.0, step_ns=2 * MS)
    peak = tire_force_max("SNOW", p)
    slip, force = trace[:, 3], trace[:, 4]
    top = int(np.argmax(force))
    assert force[top] == pytest.approx(peak, rel=2e-3)  # it passed over the peak...
    assert slip[-1] > 0.5 and np.all(np.diff(slip[top:top + 50]) > 0)  # ...spinning up...
    assert force[-1] < 0.85 * peak  # ...down the falling side of the curve
    assert force.max() <= peak + 1e-9


@pytest.mark.parametrize("surface", ["WET", "SNOW", "ICE"])
def test_force_slip_pairs_lie_on_the_surface_curve(surface: str) -> None:
    p = TractionParams()
    plant = TractionVehicle(p, SurfaceSchedule.constant(surface))
    plant.set_pedal(100.0)
    trace = drive(plant, 1.5, step_ns=3 * MS)
    np.testing.assert_allclose(trace[:, 4], p.normal_load_n * burckhardt(surface, trace[:, 3]),
                               rtol=1e-12, atol=1e-9)
    # and the slip is the DBC's (r w - V)/(r w) while the wheel drives
    drives = trace[trace[:, 2] > trace[:, 1]]
    np.testing.assert_allclose(drives[:, 3], (drives[:, 2] - drives[:, 1]) / drives[:, 2],
                               rtol=1e-12)


def reference_rhs(p: TractionParams, surface: str, throttle: float, multiplier: float):
    """(48) with the shaft damping and Burckhardt tires, written out here."""
    m, r, Jw, Je, Kg = (p.vehicle_mass_kg, p.wheel_radius_m, p.wheel_inertia_kg_m2,
                        p.engine_inertia_kg_m2, p.gear_ratio)
    ks, cs = p.shaft_stiffness_nm_per_rad, p.shaft_damping_nm_s_per_rad
    engine = p.torque_map

    def rhs(t: float, X: np.ndarray) -> list[float]:
        v, w, psi, n = X[:4]
        slip = (r * w - v) / max(abs(r * w), abs(v), p.slip_speed_floor_m_s)
        force = p.normal_load_n * float(burckhardt(surface, np.array(slip)))
        twist_rate = n / Kg - w  # wheel side
        shaft = ks * psi / Kg + cs * twist_rate  # wheel-side shaft torque (psi engine side)
        return [
            (force - p.drag_coefficient_kg_m * v * abs(v)) / m,
            (shaft - r * force - p.wheel_viscous_nm_s_per_rad * w) / Jw,
            n - Kg * w,
            (multiplier * engine.torque(n, throttle) - shaft / Kg
             - p.engine_viscous_nm_s_per_rad * n) / Je,
        ]

    return rhs


@pytest.mark.parametrize(("surface", "pedal"), [("DRY", 15.0), ("WET", 100.0), ("SNOW", 100.0)])
def test_ros2_matches_solve_ivp(surface: str, pedal: float) -> None:
    """Stated tolerance at the default 2 ms step: 1e-3 of each state's range (Psi: 5e-3)."""
    p = TractionParams()
    plant = TractionVehicle(p, SurfaceSchedule.constant(surface))
    plant.set_pedal(pedal)
    plant.set_spark_multiplier(0.9)
    start = list(plant.state[:4])
    rng = np.random.default_rng(3)
    times = np.cumsum(rng.integers(1 * MS, 9 * MS, size=400))
    times = times[times < 2000 * MS]
    got = []
    for t in times:
        plant.advance_to(int(t))
        got.append(plant.state[:4])
    sol = solve_ivp(reference_rhs(p, surface, plant.throttle_deg, 0.9), (0, times[-1] * 1e-9),
                    start, method="Radau", rtol=1e-10, atol=1e-10, t_eval=times * 1e-9)
    assert sol.success
    error = np.abs(np.array(got).T - sol.y).max(axis=1) / np.abs(sol.y).max(axis=1)
    assert np.all(error[[0, 1, 3]] < 1e-3), error
    assert error[2] < 5e-3, error


def test_ros2_error_falls_with_the_step() -> None:
    p = TractionParams()
    sol = None
    errors = []
    for step in (2e-3, 0.5e-3):
        plant = TractionVehicle(TractionParams(max_substep_s=step), SurfaceSchedule.constant("WET"))
        plant.set_pedal(100.0)
        if sol is None:
            sol = solve_ivp(reference_rhs(p, "WET", plant.throttle_deg, 1.0), (0, 1.0),
                            plant.state[:4], method="Radau", rtol=1e-11, atol=1e-11)
        plant.advance_to(1000 * MS)
        errors.append(np.abs(np.array(plant.state[:4]) - sol.y[:, -1]))
    # second order asymptotically; at these steps the stiff slip mode costs some order
    assert np.all(errors[1] < errors[0] / 3), errors


def test_advance_to_lands_on_a_time_a_rounded_sum_falls_short_of() -> None:
    """From 495186 ns to 1885304 ns the one sub-step's t + (end - t) rounds one ulp below end (t < end/2):
    the ulp left over is integrated, not a division by a step count of 0 (a real-time run's plant process
    died of it at its start: frames and late tasks put the model at such instants, virtual time never does)."""
    car = TractionVehicle()
    car.advance_to(495_186)
    car.advance_to(1_885_304)
    assert car.t_ns == 1_885_304
    assert all(math.isfinite(x) for x in car.state)
    for start in range(10_000, 650_000, 997):  # one sub-step from below end/2: 39 of these 642 fell short
        car = TractionVehicle()
        car.advance_to(start)
        car.advance_to(3 * start)
        assert car.t_ns == 3 * start


def test_time_schedule_switches_surface_at_its_instant() -> None:
    plant = TractionVehicle(TractionParams(), SurfaceSchedule.parse("WET,ICE@0.5,DRY@1.25"))
    plant.set_pedal(30.0)
    plant.advance_to(499_999_999)
    assert plant.surface == "WET"
    plant.advance_to(500_000_000)
    assert plant.surface == "ICE"
    assert plant.tire_force_max_n == pytest.approx(tire_force_max("ICE"))
    plant.advance_to(1_249_999_000)
    assert plant.surface == "ICE"
    plant.advance_to(1_250_000_000)
    assert plant.surface == "DRY"


def test_distance_schedule_switches_surface_where_the_car_is() -> None:
    schedule = SurfaceSchedule(((0.0, "DRY"), (3.0, "SNOW")), basis="distance")
    plant = TractionVehicle(TractionParams(initial_speed_m_s=6.0), schedule)
    while plant.surface == "DRY":
        before = plant.distance_m
        plant.advance_to(plant.t_ns + MS)
    assert before < 3.0 <= plant.distance_m < 3.0 + 6.5e-3
    assert schedule.surface_at(2.9) == "DRY" and schedule.surface_at(3.0) == "SNOW"


def test_tire_force_max_is_the_curve_peak_times_the_load() -> None:
    p = TractionParams()
    slip = np.linspace(0, 1, 200_001)
    for surface in SURFACES:
        peak = p.normal_load_n * burckhardt(surface, slip).max()
        assert tire_force_max(surface, p) == pytest.approx(peak, rel=1e-6)
    assert tire_force_max("ice", p) == pytest.approx(0.05 * p.normal_load_n, rel=1e-6)


def test_holding_multiplier_balances_the_plant_at_the_peak() -> None:
    p = TractionParams()
    speed = 8.0
    window = peak_hold_throttle_range("SNOW", speed, p)
    assert window is not None
    throttle = 0.5 * (window[0] + window[1])
    authority = peak_hold_authority("SNOW", throttle, speed, p)
    u = holding_multiplier("SNOW", throttle, speed, p)
    assert u is not None and p.spark_multiplier_min <= u <= 1.0 and u == authority.multiplier
    # put the plant at that operating point with that multiplier: the slip stays put
    plant = TractionVehicle(p, SurfaceSchedule.constant("SNOW"))
    plant.set_throttle(throttle)
    plant.set_spark_multiplier(u)
    w = authority.wheel_speed_rad_s
    shaft_wheel_side = (p.wheel_inertia_kg_m2 * 0 + p.wheel_radius_m * authority.tire_force_max_n
                        + p.wheel_viscous_nm_s_per_rad * w)
    accel = (authority.tire_force_max_n - p.drag_coefficient_kg_m * speed**2) / p.vehicle_mass_kg
    wdot = accel / (p.wheel_radius_m * (1 - authority.peak_slip))
    shaft_wheel_side += p.wheel_inertia_kg_m2 * wdot
    psi = shaft_wheel_side / p.shaft_stiffness_nm_per_rad * p.gear_ratio
    state = [speed, w, psi, p.gear_ratio * w, 0.0]
    dv, dw, dpsi, dn, _ = plant.derivatives(state)
    assert plant.slip_of(speed, w) == pytest.approx(authority.peak_slip, rel=1e-9)
    slip_rate = (dw * speed - w * dv) / (w * w) / p.wheel_radius_m
    assert abs(slip_rate) < 1e-9
    assert dpsi == pytest.approx(0.0, abs=1e-9)
    assert dn == pytest.approx(p.gear_ratio * dw, rel=1e-9)  # the twist does not change either


def test_no_multiplier_holds_the_peak_where_the_engine_cannot_reach_it() -> None:
    p = TractionParams()
    # dry in first gear: even full spark cannot reach the peak force
    assert holding_multiplier("DRY", 85.0, 8.0, p) is None
    assert peak_hold_authority("DRY", 85.0, 8.0, p).multiplier > 1.0
    # ice at full throttle: far too much torque for spark retard alone
    authority = peak_hold_authority("ICE", 85.0, 8.0, p)
    assert authority.multiplier < p.spark_multiplier_min and not authority.feasible
    assert peak_hold_throttle_range("DRY", 8.0, p) is None


def test_spark_multiplier_is_clipped_to_its_authority() -> None:
    p = TractionParams()
    plant = TractionVehicle(p)
    plant.set_spark_multiplier(0.1)
    assert plant.spark_multiplier == p.spark_multiplier_min
    plant.set_spark_multiplier(1.7)
    assert plant.spark_multiplier == 1.0


@pytest.mark.parametrize("text", ["MUD", "DRY,ICE", "DRY,ICE@x", "DRY,ICE@2,WET@1"])
def test_bad_schedules_are_rejected(text: str) -> None:
    with pytest.raises(ValueError):
        SurfaceSchedule.parse(text)
