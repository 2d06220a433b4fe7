"""ETC loop against vehicles it does not know exactly (issue #13): ramp handling, physical bounds,
the PID baseline's feed-forward, actuator activity and the debug interface."""

from __future__ import annotations

import math
from pathlib import Path

import pytest

from canhil.errors import UserError
from canhil.runner.scenario import RunConfig
from ecu.etc_controller import (
    EtcPidController,
    EtcPidGains,
    EtcSlidingModeController,
    _Reference,
)
from ecu.nominal import DEG, EtcNominal
from hil_tests import etc_scenarios as etc
from plant_emulator.tolerances import DEFAULT_VEHICLES

SLOW_CORNER = {"torque_constant": 0.9, "armature_resistance": 1.3, "coulomb_friction": 2.0, "plate_inertia": 1.2,
               "static_to_coulomb": 1.3, "viscous_friction": 1.5, "spring_stiffness": 1.15, "spring_preload": 1.2}
"""The slow mixed corner: weak hot motor, sticky, heavy (the issue's 119 ms)."""


def staircase_rates(rate_deg_s: float, n_frames: int = 12, frame_steps: int = 10) -> list[float]:
    """The rate estimates of the setpoint handling fed a 10 ms staircase ramp after a hold."""
    ref = EtcSlidingModeController().reference  # as the controllers build it
    rates = []
    for _ in range(50):  # a hold at 11 deg
        ref.update(11.0 * DEG)
    for k in range(1, n_frames + 1):
        value = (11.0 + rate_deg_s * k * frame_steps * 1e-3) * DEG
        for _ in range(frame_steps):
            _, rate = ref.update(value)
            rates.append(rate / DEG)
    return rates


@pytest.mark.parametrize("rate", [60.0, 130.0, 300.0, 600.0])
def test_ramp_rate_is_estimated_whatever_the_scenarios_rate(rate: float) -> None:
    rates = staircase_rates(rate)
    # from the second frame of the ramp on, the estimate is the ramp's rate
    assert rates[-1] == pytest.approx(rate, rel=1e-6)
    # the first change after a hold may be a step: hedged at half the rate it implies over a frame
    assert all(r == pytest.approx(0.5 * rate) for r in rates[:10])


def test_a_large_change_is_a_step() -> None:
    n = EtcNominal()
    ref = _Reference(1e-3, 0.5 * n.supply_v / n.back_emf, 1e-3, start_share=0.5)
    x, rate = ref.update(20.0 * DEG)
    assert rate == 0.0
    for _ in range(50):
        ref.update(20.0 * DEG)
    for _ in range(10):
        ref.update(21.0 * DEG)  # the first change after a hold ...
    for _ in range(10):
        ref.update(22.0 * DEG)  # ... and a ramp sample at 100 deg/s ...
    assert ref.rate == pytest.approx(100.0 * DEG)
    x, rate = ref.update(50.0 * DEG)  # ... then 29 deg in one frame: 2900 deg/s, a step
    assert rate == 0.0 and x == pytest.approx(50.0 * DEG)


def test_tracking_profile_ramps_at_the_rate() -> None:
    for rate in (130.0, 300.0):
        prof = etc.tracking_profile(rate)
        t0 = etc.RAMPS[0][0]
        assert (prof(t0 + 0.05) - prof(t0)) / 0.05 == pytest.approx(rate)
        assert prof(t0 + 39.0 / rate + 0.01) == pytest.approx(50.0)
    with pytest.raises(UserError, match="ramp_rate_deg_s"):
        etc.tracking_profile(50.0)


def params_of(vehicle: dict[str, float]) -> etc.EtcParams:
    return etc.instance_params(RunConfig(vehicle=vehicle))[1]


def test_full_voltage_bound_nominal_and_slow_corner() -> None:
    nominal = etc.full_voltage_time(params_of({}), 11.0, 80.0, 0.5)
    slow = etc.full_voltage_time(params_of(SLOW_CORNER), 11.0, 80.0, 0.5)
    assert 0.070 < nominal < 0.078  # issue #13: 74 ms
    assert 0.112 < slow < 0.126  # issue #13: 119 ms at the worst mixed corner
    # a flat 120 ms limit cannot hold there; the default vehicle keeps it
    assert slow + etc.SETTLE_MARGIN_S > etc.SETTLE_LIMIT_S
    default = params_of(dict(DEFAULT_VEHICLES["etc"]))
    worst_default = max(etc.full_voltage_time(default, a, b, 0.5) for a, b in ((11, 80), (80, 20), (20, 50)))
    assert worst_default + etc.SETTLE_MARGIN_S <= etc.SETTLE_LIMIT_S


def test_ramp_start_bound_keeps_the_nominal_limit_at_the_nominal_rate() -> None:
    default = params_of(dict(DEFAULT_VEHICLES["etc"]))
    worst, rms = etc.ramp_start_bounds(default, 130.0)
    assert worst + etc.TRACK_MAX_MARGIN_DEG <= etc.TRACK_MAX_LIMIT_DEG
    assert rms + etc.TRACK_RMS_MARGIN_DEG <= etc.TRACK_RMS_LIMIT_DEG
    # at 300 deg/s the ECU is 3 deg behind when it first hears of the ramp: physically above 2.5 deg
    nominal_300 = etc.ramp_start_bounds(params_of({}), 300.0)
    slow_300 = etc.ramp_start_bounds(params_of(SLOW_CORNER), 300.0)
    assert nominal_300[0] > 3.0
    assert slow_300[0] > nominal_300[0] and slow_300[1] > nominal_300[1]
    # the slow corner's start lags alone use up most of the nominal 1 deg RMS at 300 deg/s
    assert slow_300[1] > 0.8


def test_pid_feeds_the_setpoint_rate_and_friction_forward() -> None:
    def run(gains: EtcPidGains) -> tuple[EtcPidController, float]:
        pid = EtcPidController(gains=gains)
        u = 0.0
        for k in range(60):
            sp = 30.0 + (1.3 * (k // 10) if k >= 20 else 0.0)  # a 130 deg/s staircase from 20 ms
            u = pid.step(30.0, 1.0, sp)
        return pid, u

    soft = {"kp": 5.0, "ki": 0.0, "kd": 0.0}  # no saturation: the feed-forward shows alone
    pid, with_ff = run(EtcPidGains(**soft))
    _, without = run(EtcPidGains(**soft, rate_share=0.0, friction_share=0.0))
    rate = pid.reference.rate
    assert rate == pytest.approx(130.0 * DEG)
    n = EtcNominal()
    back_emf_and_viscous = n.back_emf - n.a22 / n.plate_gain * n.resistance  # V per rad/s
    g = pid.gains
    coulomb_v = g.friction_share * n.coulomb / n.plate_gain * n.resistance  # V at that share of nominal Coulomb
    expected = back_emf_and_viscous * rate + coulomb_v * 2 / math.pi * math.atan(
        g.k_friction * (rate + g.c_friction * pid.error))
    assert with_ff - without == pytest.approx(expected, rel=1e-9)
    assert expected > 1.0


@pytest.mark.parametrize("cls", [EtcSlidingModeController, EtcPidController])
def test_debug_values(cls: type[EtcSlidingModeController] | type[EtcPidController]) -> None:
    ctl = cls()
    for k in range(30):
        ctl.step(20.0 + 0.01 * k, 1.0, 25.0)
    values = ctl.debug_values()
    assert len(values) == 3 and all(isinstance(v, float) and math.isfinite(v) for v in values)
    assert values[1] == ctl.speed_estimate
    if cls is EtcSlidingModeController:
        # s_w = ė + φ(e) with the plate below its target: negative
        assert values[0] < 0.0


def test_step_judge_reports_bound_limit_and_activity(tmp_path: Path) -> None:
    from canhil.runner.scenario import load_scenarios

    sc = load_scenarios()["etc_step"]
    result = sc.run(RunConfig(vehicle=dict(SLOW_CORNER)), tmp_path)
    m = result.metrics
    assert m["settle_bound_s"] == pytest.approx(etc.full_voltage_time(params_of(SLOW_CORNER), 11.0, 80.0, 0.5))
    settle = next(v for v in result.verdicts if v.name.startswith("settle time"))
    assert settle.limit == pytest.approx(m["settle_bound_s"] + etc.SETTLE_MARGIN_S)
    names = {v.name for v in result.verdicts}
    assert "motor-current ripple at the held angle (worst hold, rms)" in names
    assert "voltage total variation at the held angle (worst hold)" in names
    assert all(math.isfinite(m[k]) for k in m if k.startswith(("current_ripple_a", "voltage_tv_v_s")))


def test_a_ramps_last_partial_frame_ends_the_rate_smoothing() -> None:
    ref = EtcSlidingModeController().reference
    for _ in range(50):
        ref.update(11.0 * DEG)
    value = 11.0
    for _ in range(6):  # a 300 deg/s staircase
        value += 3.0
        for _ in range(10):
            ref.update(value * DEG)
    value += 0.1  # the ramp ended 0.3 ms into this frame: the last sample moved 0.1 deg
    x, rate = ref.update(value * DEG)
    # taken as it comes (10 deg/s), not smoothed to half the ramp's 300 deg/s
    assert rate / DEG == pytest.approx(10.0, rel=1e-6)


def test_an_open_bridge_does_not_wind_the_voltage_up() -> None:
    """While the plant's safe state opens the bridge (a command timeout) the measured current is 0 A:
    the current layer's estimate (17) must not take that for a model error and drive the supply voltage."""
    ctl = EtcSlidingModeController()
    n = EtcNominal()
    hold = 30.0
    dev = (hold - n.limp_home_deg) * DEG
    z_hold = (-n.spring * dev + n.preload) / n.plate_gain  # the current that holds the plate there
    for _ in range(200):  # held at the setpoint with its holding current
        ctl.step(hold, z_hold, hold)
    volts = [ctl.step(hold, 0.0, hold) for _ in range(300)]  # the bridge opens, the plate stays
    assert max(abs(v) for v in volts) < 0.5 * n.supply_v


def test_a_long_hold_is_released_when_the_plate_is_moved() -> None:
    """A plate held for a long time, then moved 0.4 deg by something else: the hold's running mean
    (50 ms) releases it; a mean over the whole hold would keep it for about as long as the hold lasted."""
    ctl = EtcSlidingModeController()
    n = EtcNominal()
    hold = 30.0
    z_hold = (-n.spring * (hold - n.limp_home_deg) * DEG + n.preload) / n.plate_gain
    for _ in range(400):
        ctl.step(hold, z_hold, hold)
    assert ctl.holding
    released = None
    for k in range(200):
        ctl.step(hold + 0.4, z_hold, hold)
        if not ctl.holding:
            released = k
            break
    assert released is not None and released < 20


@pytest.mark.parametrize("vehicle", [
    # the campaign's etc_cmd_timeout instance 33 (seed 0): a sticky plate the silence left 0.4 deg off
    {"plate_inertia": 0.9493, "viscous_friction": 0.5125, "torque_constant": 0.9713, "armature_resistance": 1.298,
     "spring_stiffness": 1.027, "spring_preload": 0.9994, "coulomb_friction": 1.973, "static_to_coulomb": 1.142,
     "position_noise": 1.29},
])
def test_cmd_timeout_recovers_on_a_sticky_plate(tmp_path: Path, vehicle: dict[str, float]) -> None:
    from hil_tests.fault_scenarios import ETC_CMD_TIMEOUT

    result = ETC_CMD_TIMEOUT.run(RunConfig(vehicle=vehicle, controller="smc"), tmp_path)
    recovery = next(v for v in result.verdicts if v.name == "recovery: settled at the setpoint")
    assert recovery.passed, recovery


def test_ramp_rate_ignores_the_arrival_jitter_of_the_setpoint_frames() -> None:
    """A 130 deg/s ramp sent every 10 ms and received with +-4 ms jitter (a loaded real bus): the
    reference's rate stays the ramp's, instead of reading a late frame as a slower ramp and the early
    one after it as a faster one (or a ramp's end)."""
    import random

    from ecu.etc_controller import _Reference

    period, rate_deg = 1e-3, 130.0
    ref = _Reference(period, rate_max=math.radians(2000.0), extra_s=0.002, start_share=0.0, frame_s=0.01)
    rng = random.Random(1)
    arrivals = sorted(10 * k + rng.randint(-4, 4) for k in range(1, 30))  # ms, in order
    values = {a: math.radians(11.0 + rate_deg * 0.01 * k) for k, a in enumerate(arrivals, start=1)}
    rates = []
    value = math.radians(11.0)
    for t_ms in range(0, 300):
        value = values.get(t_ms, value)
        _, rate = ref.update(value)
        if 60 <= t_ms <= 280 and rate != 0.0:
            rates.append(math.degrees(rate))
    assert rates and max(abs(r - rate_deg) for r in rates) <= 0.05 * rate_deg, (min(rates), max(rates))


@pytest.mark.parametrize("seed", [1, 2, 8])
def test_stiction_holds_without_hunting_for_any_noise_seed(tmp_path: Path, seed: int) -> None:
    """``etc_stiction`` on its default (worn, x1.5 noisy sensor) vehicle for the noise seeds that failed when
    the hold was decided on single samples: seed 1 released a plate at rest 0.09 deg off (inside the
    verdict band) and hunted (current ripple 0.42 A), seed 2 began a hold on a plate still moving at
    25-45 deg/s that coasted out of the band, seed 8 settled in 51 ms."""
    from canhil.runner.scenario import load_scenarios

    result = load_scenarios()["etc_stiction"].run(RunConfig(seed=seed, controller="smc"), tmp_path)
    failed = [v for v in result.verdicts if not v.passed]
    assert not failed, failed


def test_a_plate_at_rest_inside_the_verdict_band_is_held_on_noisy_samples() -> None:
    """A plate at rest 0.08 deg off its setpoint (inside the 0.1 deg verdict band), seen through the
    fused noise of a x2 sensor (0.07 deg 1 sigma): held on the sample means and never released on noise
    (a single-sample rule released it on noise and hunted); the same plate 0.4 deg off is not held."""
    import random

    n = EtcNominal()
    rng = random.Random(5)
    for offset, expect_held in ((0.08, True), (-0.08, True), (0.4, False)):
        ctl = EtcSlidingModeController()
        hold = 30.0
        z_hold = (-n.spring * (hold + offset - n.limp_home_deg) * DEG + n.preload) / n.plate_gain
        held_at = None
        released = False
        for k in range(500):
            ctl.step(hold + offset + rng.gauss(0.0, 0.07), z_hold + rng.gauss(0.0, 0.01), hold)
            if ctl.holding and held_at is None:
                held_at = k
            elif held_at is not None and not ctl.holding:
                released = True
        if expect_held:
            assert held_at is not None and held_at < 250, (offset, held_at)
            assert not released, offset
        else:
            assert held_at is None, (offset, held_at)
