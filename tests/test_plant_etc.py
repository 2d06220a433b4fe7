"""Electronic throttle plant: statics, stick-slip, limp-home, stops, exact integration."""

from __future__ import annotations

import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp

from plant_emulator.etc import ElectronicThrottle, EtcParams

MS = 1_000_000
DEG = math.pi / 180


def run(plant: ElectronicThrottle, volts: float, seconds: float, step_ns: int = MS) -> np.ndarray:
    """Hold ``volts`` and record ``(t, angle, plate speed, current)`` every ``step_ns``."""
    plant.set_voltage(volts)
    rows = []
    end = plant.t_ns + round(seconds * 1e9)
    while plant.t_ns < end:
        plant.advance_to(min(plant.t_ns + step_ns, end))
        rows.append((plant.t_ns * 1e-9, *plant.sample()))
    return np.array(rows)


@pytest.mark.parametrize("volts", [2.8, 2.9, 3.0])
def test_steady_angle_opening_equals_static_balance(volts: float) -> None:
    p = EtcParams()
    plant = ElectronicThrottle(p)
    run(plant, volts, 15.0, step_ns=10 * MS)
    # K_t u/R = K_s (x - x0) + T_pl + T_f, computed here from the parameters
    torque = p.torque_constant_nm_per_a * volts / p.armature_resistance_ohm
    expected = p.limp_home_angle_deg + (torque - p.spring_preload_nm - p.coulomb_friction_nm) \
        / p.spring_stiffness_nm_per_rad / DEG
    assert p.lower_stop_deg < expected < p.upper_stop_deg
    # the slow pole is K_s/(B + K_t^2/R) ~ 0.8 1/s: 15 s leaves e^-12 of the step
    assert plant.angle_deg == pytest.approx(expected, abs=1e-3)
    assert abs(plant.plate_speed_deg_s) < 1e-3
    assert plant.current_a == pytest.approx(volts / p.armature_resistance_ohm, rel=1e-6)


def test_steady_angle_closing_equals_static_balance() -> None:
    p = EtcParams(initial_angle_deg=60.0)
    plant = ElectronicThrottle(p)
    volts = 0.5  # low enough to break away downwards from 60 deg
    run(plant, volts, 15.0, step_ns=10 * MS)
    torque = p.torque_constant_nm_per_a * volts / p.armature_resistance_ohm
    expected = p.limp_home_angle_deg + (torque - p.spring_preload_nm + p.coulomb_friction_nm) \
        / p.spring_stiffness_nm_per_rad / DEG
    assert p.limp_home_angle_deg < expected < 60.0
    assert plant.angle_deg == pytest.approx(expected, abs=1e-3)
    assert plant.angle_deg == pytest.approx(p.static_angle_deg(volts, opening=False), abs=1e-3)


def test_voltage_below_breakaway_leaves_plate_at_limp_home() -> None:
    p = EtcParams()
    breakaway = (p.spring_preload_nm + p.static_friction_nm) * p.armature_resistance_ohm \
        / p.torque_constant_nm_per_a
    plant = ElectronicThrottle(p)
    trace = run(plant, 0.98 * breakaway, 2.0)
    assert np.all(trace[:, 1] == p.limp_home_angle_deg)
    assert plant.mode == "limp_home"
    # just above breakaway it moves
    run(plant, 1.02 * breakaway, 0.5)
    assert plant.angle_deg > p.limp_home_angle_deg + 1.0


@pytest.mark.parametrize("approach_volts", [2.8, 3.0])
def test_voltage_inside_holding_band_leaves_plate_where_it_is(approach_volts: float) -> None:
    p = EtcParams()
    ratio = p.armature_resistance_ohm / p.torque_constant_nm_per_a

    def settled() -> ElectronicThrottle:
        plant = ElectronicThrottle(p)
        run(plant, approach_volts, 10.0, step_ns=10 * MS)
        return plant

    angle = settled().angle_deg
    held = p.spring_stiffness_nm_per_rad * (angle - p.limp_home_angle_deg) * DEG \
        + p.spring_preload_nm
    low, high = (held - p.static_friction_nm) * ratio, (held + p.static_friction_nm) * ratio
    for volts in np.linspace(low, high, 7)[1:-1]:
        plant = settled()
        trace = run(plant, float(volts), 1.0)
        # the residual creep (speed ~1e-4 deg/s) stops within the current's settling
        assert np.abs(trace[:, 1] - angle).max() < 1e-3, volts
        assert plant.mode == "stuck"
        assert np.all(trace[50:, 1] == trace[-1, 1]) and np.all(trace[50:, 2] == 0.0)
    for volts, direction in ((1.05 * high, 1.0), (0.95 * low, -1.0)):
        plant = settled()
        run(plant, volts, 0.5)
        assert direction * (plant.angle_deg - angle) > 0.5


def test_zero_volts_from_60_returns_to_limp_home_and_stays() -> None:
    p = EtcParams(initial_angle_deg=60.0)
    plant = ElectronicThrottle(p)
    trace = run(plant, 0.0, 3.0, step_ns=MS // 4)
    angles = trace[:, 1]
    arrived = int(np.argmax(np.abs(angles - p.limp_home_angle_deg) < 0.2))
    assert np.all(np.diff(angles[:arrived]) <= 0)  # a monotonic return
    # the preload step makes it bounce on limp-home (a little past it, then back) until
    # a crossing is slower than the Karnopp band: then it is stuck there for good
    assert angles.min() > p.limp_home_angle_deg - 0.2
    settled = int(np.argmax(angles == p.limp_home_angle_deg))
    assert angles[settled] == p.limp_home_angle_deg
    assert trace[settled, 0] - trace[arrived, 0] < 0.05
    assert np.all(angles[settled:] == p.limp_home_angle_deg)  # no creeping through
    assert plant.mode == "limp_home"
    assert plant.events["limp_home"] == 1
    # a closing torque smaller than the preload does not pull it through either
    small = -0.9 * p.spring_preload_nm * p.armature_resistance_ohm / p.torque_constant_nm_per_a
    trace = run(plant, small, 1.0)
    assert np.all(trace[:, 1] == p.limp_home_angle_deg)
    # but one above preload + static friction does
    large = -1.05 * p.breakaway_voltage_from_limp_home()
    run(plant, large, 0.3)
    assert plant.angle_deg < p.limp_home_angle_deg - 1.0


def test_12v_step_from_limp_home_reaches_upper_stop_in_60_to_120_ms() -> None:
    p = EtcParams()
    plant = ElectronicThrottle(p)
    trace = run(plant, 12.0, 0.3, step_ns=MS // 10)
    reached = trace[trace[:, 1] >= p.upper_stop_deg, 0]
    assert reached.size
    assert 0.060 <= reached[0] <= 0.120
    assert trace[:, 3].max() <= 12.0 / p.armature_resistance_ohm + 1e-9
    assert trace[:, 3].max() > 0.95 * 12.0 / p.armature_resistance_ohm


def test_stops_hold_and_supply_saturates() -> None:
    p = EtcParams()
    plant = ElectronicThrottle(p)
    trace = run(plant, 20.0, 1.0)  # saturated to 12 V
    assert plant.voltage == p.supply_voltage_v
    assert trace[-500:, 1] == pytest.approx(p.upper_stop_deg, abs=0)
    assert plant.mode == "upper_stop"
    trace = run(plant, -12.0, 1.0)
    assert trace[:, 1].min() == p.lower_stop_deg
    assert np.all(trace[-500:, 1] == p.lower_stop_deg)
    assert plant.mode == "lower_stop"
    assert plant.events["pass_limp_home"] >= 1  # -12 V pushes through the preload
    # from the lower stop, 0 V: the limp-home spring lifts the plate back to limp-home
    run(plant, 0.0, 2.0)
    assert plant.angle_deg == p.limp_home_angle_deg


def reference_rhs(p: EtcParams, volts: float, friction_sign: float, preload_sign: float):
    """The paper's (57-62) in sliding, written out independently of the plant's matrices."""
    J, B, Kt = p.plate_inertia_kg_m2, p.viscous_friction_nm_s_per_rad, p.torque_constant_nm_per_a
    R, L, Ks, Kg = p.armature_resistance_ohm, p.armature_inductance_h, \
        p.spring_stiffness_nm_per_rad, p.gear_ratio
    x0 = p.limp_home_angle_deg * DEG

    def rhs(t: float, X: np.ndarray) -> list[float]:
        x, omega, z = X
        plate_speed = omega / Kg
        h = Kt * z - Ks * (x - x0) - p.spring_preload_nm * preload_sign
        plate_accel = (h - B * plate_speed - p.coulomb_friction_nm * friction_sign) / J
        return [plate_speed, Kg * plate_accel, (volts - R * z - Kt * plate_speed) / L]

    return rhs


@pytest.mark.parametrize("inductance", [1.5e-3, 20e-3])  # real poles; a complex pair
def test_exact_flow_matches_solve_ivp_on_a_smooth_segment(inductance: float) -> None:
    """Stated tolerance: 1e-8 relative to each state's range (solve_ivp at rtol 1e-12)."""
    p = EtcParams(armature_inductance_h=inductance)
    plant = ElectronicThrottle(p)
    plant.set_voltage(3.5)
    start_ns = 20 * MS  # the breakaway from limp-home is at ~1.4 ms
    plant.advance_to(start_ns)
    assert plant.mode == "slip_open"
    start = plant.state
    rng = np.random.default_rng(7)
    times = start_ns + np.cumsum(rng.integers(50_000, 900_000, size=200))
    times = times[times < 100 * MS]
    states = []
    for t in times:
        plant.advance_to(int(t))
        states.append(plant.state)
    assert plant.mode == "slip_open"  # one smooth segment: opening, above x0, no event
    sol = solve_ivp(reference_rhs(p, 3.5, 1.0, 1.0), (start_ns * 1e-9, times[-1] * 1e-9),
                    list(start), method="DOP853", rtol=1e-12, atol=1e-14, t_eval=times * 1e-9)
    got = np.array(states).T
    scale = np.abs(sol.y).max(axis=1)
    np.testing.assert_allclose(got / scale[:, None], sol.y / scale[:, None], rtol=0, atol=1e-8)


def test_stop_contact_time_matches_solve_ivp_event() -> None:
    p = EtcParams()
    plant = ElectronicThrottle(p)
    plant.set_voltage(12.0)
    plant.advance_to(5 * MS)
    start = plant.state
    t = plant.t_ns
    while plant.mode != "upper_stop":  # find the step with the contact, then the nanosecond
        t += 10_000
        plant.advance_to(t)
    probe = ElectronicThrottle(p)
    probe.set_voltage(12.0)
    probe.advance_to(t - 10_000)
    while probe.mode != "upper_stop":
        probe.advance_to(probe.t_ns + 1)
    hit_plant = probe.t_ns * 1e-9

    def stop(t: float, X: np.ndarray) -> float:
        return X[0] - p.upper_stop_deg * DEG

    stop.terminal = True  # type: ignore[attr-defined]
    sol = solve_ivp(reference_rhs(p, 12.0, 1.0, 1.0), (5e-3, 0.3), list(start), method="DOP853",
                    rtol=1e-12, atol=1e-14, events=stop)
    assert hit_plant == pytest.approx(sol.t_events[0][0], abs=2e-9)


def test_speed_reversal_sticks_or_reverses_per_karnopp() -> None:
    p = EtcParams(initial_angle_deg=40.0)
    plant = ElectronicThrottle(p)
    run(plant, 12.0, 0.02)  # opening fast
    assert plant.mode == "slip_open"
    # a voltage in the holding band at the angle where it will stop: it must stick, no chatter
    trace = run(plant, 2.9, 1.0, step_ns=MS // 4)
    assert plant.mode in ("stuck", "slip_close", "slip_open")
    stuck_at = plant.angle_deg
    events_before = sum(plant.events.values())
    run(plant, plant.voltage, 2.0)
    assert sum(plant.events.values()) - events_before <= 1
    assert plant.angle_deg == pytest.approx(stuck_at, abs=0.5)
    assert np.all(np.isfinite(trace))


def test_square_wave_has_no_chatter() -> None:
    p = EtcParams()
    plant = ElectronicThrottle(p)
    t = 0
    for k in range(4000):  # 2 s of a 100 Hz +-4 V square wave around 3 V
        t += 500_000
        plant.set_voltage(3.0 + (4.0 if (k // 10) % 2 else -4.0))
        plant.advance_to(t)
        assert p.lower_stop_deg <= plant.angle_deg <= p.upper_stop_deg
    # each half period can give at most a few events (reversal, stick, breakaway)
    assert sum(plant.events.values()) < 4 * 200


@pytest.mark.parametrize("bad", [
    {"lower_stop_deg": 12.0}, {"static_friction_nm": 0.1}, {"gear_ratio": 0.0},
    {"initial_angle_deg": 90.0},
])
def test_invalid_parameters_are_rejected(bad: dict[str, float]) -> None:
    with pytest.raises(ValueError):
        EtcParams(**bad)
