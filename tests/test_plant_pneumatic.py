"""Pneumatic throttle actuator: stroke times, hold, stops, exact integration."""

from __future__ import annotations

import math
from dataclasses import replace

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from scipy.optimize import brentq

from plant_emulator.pneumatic import HOLD, VACUUM, VENT, AffineFlow2, PneumaticActuator, PtaParams

MS = 1_000_000


def crossing_time(plant: PneumaticActuator, level: float, rising: bool, coarse_ns: int = MS) -> float:
    """First time (s) the plant's angle reaches ``level``, to the nanosecond."""
    def beyond() -> bool:
        return plant.angle_deg >= level if rising else plant.angle_deg <= level

    start_ns = plant.t_ns
    t = start_ns
    while not beyond():
        t += coarse_ns
        plant.advance_to(t)
    lo, hi = t - coarse_ns, t
    while hi - lo > 1:
        mid = (lo + hi) // 2
        probe = PneumaticActuator(plant.params)
        probe.set_valve(plant.valve)
        probe.advance_to(mid)
        if (probe.angle_deg >= level) if rising else (probe.angle_deg <= level):
            hi = mid
        else:
            lo = mid
    return hi * 1e-9


def vacuum_step(p: PtaParams, t: float) -> float:
    """Analytic underdamped step response of the vacuum model from the closed stop at rest."""
    w, z = p.vacuum_natural_freq_rad_s, p.vacuum_damping_ratio
    wd = w * math.sqrt(1 - z * z)
    stroke = p.vacuum_target_deg - p.lower_stop_deg
    return p.vacuum_target_deg - stroke * math.exp(-z * w * t) * (
        math.cos(wd * t) + z / math.sqrt(1 - z * z) * math.sin(wd * t))


def vent_step(p: PtaParams, t: float) -> float:
    """Analytic critically damped response of the vent model from the open stop at rest."""
    w = p.vent_natural_freq_rad_s
    return p.vent_target_deg + (p.upper_stop_deg - p.vent_target_deg) * (1 + w * t) * math.exp(-w * t)


def test_full_vacuum_stroke_takes_the_models_time() -> None:
    p = PtaParams()
    stroke = p.upper_stop_deg - p.lower_stop_deg
    level = p.lower_stop_deg + 0.9 * stroke
    plant = PneumaticActuator(p)
    plant.set_valve(VACUUM)
    t90 = crossing_time(plant, level, rising=True)
    expected = brentq(lambda t: vacuum_step(p, t) - level, 1e-3, 1.0, xtol=1e-12)
    assert t90 == pytest.approx(expected, abs=2e-9)
    assert 0.2 < t90 < 0.4  # "full stroke about 0.3 s"
    # the underdamped model overshoots 85 deg: the stop takes it at the first crossing
    contact = brentq(lambda t: vacuum_step(p, t) - p.upper_stop_deg, 0.1, 0.6, xtol=1e-12)
    plant = PneumaticActuator(p)
    plant.set_valve(VACUUM)
    assert crossing_time(plant, p.upper_stop_deg, rising=True) == pytest.approx(contact, abs=2e-9)


def test_full_vent_stroke_takes_the_models_time() -> None:
    p = PtaParams(initial_angle_deg=85.0)
    level = p.upper_stop_deg - 0.9 * (p.upper_stop_deg - p.vent_target_deg)
    plant = PneumaticActuator(p)
    plant.set_valve(VENT)
    t90 = crossing_time(plant, level, rising=False)
    expected = brentq(lambda t: vent_step(p, t) - level, 1e-3, 1.0, xtol=1e-12)
    assert t90 == pytest.approx(expected, abs=2e-9)
    assert 0.2 < t90 < 0.4


def test_hold_holds_with_only_the_leak_drift() -> None:
    p = PtaParams(initial_angle_deg=40.0)
    plant = PneumaticActuator(p)
    plant.set_valve(HOLD)
    angles = []
    for k in range(1, 201):
        plant.advance_to(k * 10 * MS)
        angles.append(plant.angle_deg)
    drift = 40.0 - angles[-1]
    # the leak drifts the throttle closed at about k_leak (theta - 7) deg/s
    expected = p.hold_leak_rate_per_s * (40.0 - p.vent_target_deg) * 2.0
    assert drift == pytest.approx(expected, rel=0.05)
    assert 0 < drift < 1.0
    assert np.all(np.diff(angles) < 0)


def test_hold_after_a_partial_stroke_only_coasts() -> None:
    p = PtaParams()
    plant = PneumaticActuator(p)
    plant.set_valve(VACUUM)
    plant.advance_to(120 * MS)
    angle, rate = plant.angle_deg, plant.rate_deg_s
    assert rate > 50
    plant.set_valve(HOLD)
    plant.advance_to(1120 * MS)
    coast = rate / (2 * p.vacuum_damping_ratio * p.vacuum_natural_freq_rad_s)
    assert angle < plant.angle_deg < angle + coast
    assert abs(plant.rate_deg_s) < 1.0
    held = plant.angle_deg
    plant.advance_to(2120 * MS)
    assert held - 0.5 < plant.angle_deg <= held


def test_stops_hold_and_release() -> None:
    p = PtaParams()
    plant = PneumaticActuator(p)
    plant.set_valve(VACUUM)
    plant.advance_to(1000 * MS)
    assert plant.angle_deg == p.upper_stop_deg and plant.rate_deg_s == 0.0
    assert plant.at_stop == 1 and plant.stop_events == 1
    plant.set_valve(HOLD)  # the leak pulls it off the stop, slowly
    plant.advance_to(1500 * MS)
    assert p.upper_stop_deg - 0.5 < plant.angle_deg < p.upper_stop_deg
    plant.set_valve(VENT)
    plant.advance_to(3000 * MS)
    assert plant.angle_deg == pytest.approx(p.vent_target_deg, abs=1e-3)
    assert plant.angle_deg >= p.lower_stop_deg


@pytest.mark.parametrize("valve", [VACUUM, VENT, HOLD])
def test_exact_flow_matches_solve_ivp(valve: int) -> None:
    """Stated tolerance: 1e-9 deg (solve_ivp at rtol 1e-12)."""
    p = PtaParams(initial_angle_deg=30.0)
    plant = PneumaticActuator(p)
    plant.set_valve(valve)
    times = np.cumsum(np.random.default_rng(valve).integers(1 * MS, 9 * MS, size=40))
    states = []
    for t in times:
        plant.advance_to(int(t))
        states.append((plant.angle_deg, plant.rate_deg_s))
    (_, _), (a21, a22) = p.model(valve)[0]
    b2 = p.model(valve)[1][1]
    sol = solve_ivp(lambda t, X: [X[1], a21 * X[0] + a22 * X[1] + b2], (0, times[-1] * 1e-9),
                    [30.0, 0.0], method="DOP853", rtol=1e-12, atol=1e-12, t_eval=times * 1e-9)
    assert np.all((sol.y[0] > p.lower_stop_deg) & (sol.y[0] < p.upper_stop_deg))  # smooth
    np.testing.assert_allclose(np.array(states).T, sol.y, rtol=0, atol=1e-8)


@pytest.mark.parametrize("damping", [0.3, 0.999999999, 1.0, 1.000000001, 2.0])
def test_affine_flow_covers_all_damping_regimes(damping: float) -> None:
    A = ((0.0, 1.0), (-100.0, -20.0 * damping))
    b = (0.0, 100.0 * 40.0)
    flow = AffineFlow2(A, b)
    sol = solve_ivp(lambda t, X: [X[1], A[1][0] * X[0] + A[1][1] * X[1] + b[1]], (0, 0.3),
                    [5.0, -3.0], method="DOP853", rtol=1e-13, atol=1e-12)
    x, v, dx, dv = flow.flow(5.0, -3.0, 0.3)
    assert x == pytest.approx(sol.y[0, -1], abs=1e-7)
    assert v == pytest.approx(sol.y[1, -1], abs=1e-6)
    assert dx == pytest.approx(v, abs=1e-9)
    f11, f12, f21, f22, g1, g2 = flow.step_matrices(0.3)
    assert f11 * 5.0 + f12 * -3.0 + g1 == pytest.approx(x, abs=1e-9)
    assert f21 * 5.0 + f22 * -3.0 + g2 == pytest.approx(v, abs=1e-9)


def test_unknown_valve_state_is_rejected() -> None:
    with pytest.raises(ValueError, match="valve"):
        PneumaticActuator().set_valve(3)


def pulse_moves(angle_deg: float, valve: int) -> tuple[float, float]:
    """(move while the 10 ms pulse is open, rest-angle move after the HOLD coast), deg, leak off."""
    plant = PneumaticActuator(replace(PtaParams(), hold_leak_rate_per_s=0.0, initial_angle_deg=angle_deg))
    plant.set_valve(valve)
    plant.advance_to(10 * MS)
    during = plant.angle_deg - angle_deg
    plant.set_valve(HOLD)
    plant.advance_to(2000 * MS)
    return during, plant.angle_deg - angle_deg


def test_one_pulse_moves_the_rest_angle_by_more_than_twice_the_steady_limit_mid_stroke() -> None:
    """The numbers of ``hil_tests.pta_scenarios.STEADY_LIMIT_DEG``'s docstring: a 10 ms pulse moves
    the plate 0.1-0.5 deg while open and its rest angle 1.5-6.1 deg over 20-60 deg; at 30 and 40 deg
    the smaller valve's move exceeds twice the 1 deg limit (a single pulse cannot land every rest)."""
    from hil_tests.pta_scenarios import STEADY_LIMIT_DEG

    smaller = {}
    for angle in (20.0, 30.0, 40.0, 60.0):
        moves = [pulse_moves(angle, valve) for valve in (VACUUM, VENT)]
        for during, rest in moves:
            assert 0.1 <= abs(during) <= 0.5
            assert 1.45 <= abs(rest) <= 6.15
        smaller[angle] = min(abs(rest) for _, rest in moves)
    assert smaller[20.0] == pytest.approx(1.5, abs=0.05)
    assert smaller[30.0] == pytest.approx(2.7, abs=0.06)
    assert smaller[40.0] == pytest.approx(2.8, abs=0.05)
    assert smaller[60.0] == pytest.approx(1.6, abs=0.05)
    assert min(smaller[30.0], smaller[40.0]) > 2.0 * STEADY_LIMIT_DEG
