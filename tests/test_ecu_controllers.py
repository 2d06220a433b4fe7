"""Each controller against an in-test model of its plant (tests/ecu_sim_plants.py, written
from the paper's equations; not :mod:`plant_emulator`)."""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable
from dataclasses import replace
from typing import Any

import numpy as np
import pytest
from ecu_sim_plants import (
    EtcPhysics,
    EtcSensors,
    PtaPhysics,
    TractionPhysics,
    calibrated_map,
    engine_torque,
    peak_coefficient,
    run_etc,
    run_pta,
    run_traction,
    staircase,
    step_metrics,
)

import canhil
from ecu.etc_controller import (
    EtcPidController,
    EtcSlidingModeController,
    EtcSmcGains,
    EtcTiming,
)
from ecu.nominal import TractionNominal
from ecu.pta_controller import VALVE_STATES, PtaPidController, PtaSlidingModeController, PtaSmcGains
from ecu.traction_controller import (
    DofsacController,
    DofsacGains,
    OptimalDofsacController,
    TractionSlidingModeController,
    TractionSmcGains,
)

# -- electronic throttle -----------------------------------------------------------

STEP_TIMES = [0.0, 0.05, 0.35, 0.65]
STEP_VALUES = [11.0, 80.0, 20.0, 50.0]
PLANT_NOISE = EtcSensors(0.035, 0.01)
"""σ of the fused TPS pair (0.05° each) and of the current sense."""


def etc_steps(controller: EtcSlidingModeController | EtcPidController,
              physics: EtcPhysics | None = None, sensors: EtcSensors | None = None,
              period_s: float = 1e-3, compute_delay_s: float = 0.5e-3,
              actuation_delay_s: float = 0.25e-3) -> tuple[list, Any]:
    run = run_etc(controller.step, staircase(STEP_TIMES, STEP_VALUES), 0.95, physics=physics,
                  sensors=sensors or replace(PLANT_NOISE), period_s=period_s,
                  compute_delay_s=compute_delay_s, actuation_delay_s=actuation_delay_s)
    bounds = list(zip(STEP_TIMES[1:], [*STEP_TIMES[2:], 0.95], strict=True))
    return [step_metrics(run, a, b) for a, b in bounds], run


def test_etc_smc_meets_the_step_targets_with_stiction() -> None:
    """limp-home → 80° → 20° → 50° with Coulomb friction (Karnopp stick-slip) and the preload:
    settle ±0.5° ≤ 120 ms, overshoot ≤ 2°, steady error ≤ 0.1°, no limit cycle."""
    metrics, run = etc_steps(EtcSlidingModeController())
    for m in metrics:
        assert m.settle_s <= 0.120
        assert m.overshoot_deg <= 2.0
        assert m.steady_error_deg <= 0.1
        assert m.limit_cycle_deg <= 0.1
    assert np.abs(run.voltage).max() <= 12.0


def test_etc_smc_beats_pid_baseline_when_the_friction_is_not_the_nominal_one() -> None:
    """The tuned PID with friction feed-forward is as good as the SMC on the nominal model (its
    feed-forward is then exact); with twice the nominal Coulomb friction it no longer settles."""
    physics = replace(EtcPhysics(), coulomb=2.0 * 0.284)
    smc, _ = etc_steps(EtcSlidingModeController(), physics=physics)
    pid, _ = etc_steps(EtcPidController(), physics=physics)
    assert max(m.settle_s for m in smc) < max(m.settle_s for m in pid)
    assert max(m.settle_s for m in smc) <= 0.120


def test_etc_current_does_not_chatter_at_the_held_angle() -> None:
    """The discrete second layer (equivalent control, not ±M switching): at the held angle the
    current ripple is a fraction of an ampere, where ±12 V switching would give several."""
    _, run = etc_steps(EtcSlidingModeController())
    hold = (run.t > 0.25) & (run.t < 0.35)
    assert run.current[hold].std() < 0.35
    assert np.abs(np.diff(run.voltage[hold])).max() < 12.0


@pytest.mark.parametrize("friction", [0.5, 1.5])
def test_etc_smc_robust_to_friction(friction: float) -> None:
    physics = replace(EtcPhysics(), coulomb=0.284 * friction)
    metrics, _ = etc_steps(EtcSlidingModeController(), physics=physics)
    assert max(m.settle_s for m in metrics) <= 0.120
    assert max(m.steady_error_deg for m in metrics) <= 0.1


WEAK_BRAKING = EtcPhysics(inertia=1.2 * 0.0021, viscous=0.5 * 0.0088, torque_constant=0.9 * 0.383,
                          resistance=1.3 * 1.5, spring=1.15 * 0.087, preload=1.2 * 0.396, coulomb=0.5 * 0.284)
"""The box's corner with the least braking against the spring: J +20 %, K_t −10 %, R +30 %, spring
+15 %, preload +20 %, little friction (``etc_step`` instance 9 of the seed-0 campaign)."""


def test_etc_smc_braking_curve_takes_the_spring_load_off_where_it_pulls_along_the_approach() -> None:
    """80° → 20°: spring and preload pull the plate down with the motion, so the motor brakes against
    them too. On the weakest plate of the box one a_b both ways (``braking_load_share = 0``) overshoots
    by nearly the 2° limit (1.9° here; 2.1° with the campaign's noise seed, a failure); the curve that
    asks a_b less that load stops it without overshoot, settling within 120 ms. Up, the load helps
    braking: a_b stays."""
    ctl = EtcSlidingModeController()
    ctl._set_braking(20.0 * math.pi / 180.0)
    assert ctl._curve_down[3] < 0.85 * ctl.braking and ctl._curve_up[3] == ctl.braking
    ctl._set_braking(8.0 * math.pi / 180.0)  # below limp-home the spring pushes up
    assert ctl._curve_up[3] < ctl.braking and ctl._curve_down[3] == ctl.braking
    overshoot, settle = {}, {}
    for share in (1.0, 0.0):
        gains = EtcSmcGains.for_period(1e-3, braking_load_share=share)
        metrics, _ = etc_steps(EtcSlidingModeController(gains=gains), physics=WEAK_BRAKING)
        overshoot[share] = metrics[1].overshoot_deg  # the 80 -> 20 deg step
        settle[share] = metrics[1].settle_s
    assert overshoot[0.0] > 1.5 and overshoot[1.0] < 0.5, overshoot
    assert settle[1.0] <= 0.120, settle


def _late_frames(controller: EtcSlidingModeController | EtcPidController, mode: str,
                 every: int = 5) -> float:
    """Plate-speed estimate error (RMS over RMS speed, at the periods with a new sample) of the
    etc_steps staircase when every
    ``every``-th sensor frame comes too late for its period: the period sees the last sample again
    (1.5 ms old), the next one the new sample. ``mode``: ``"none"`` (no late frames), ``"counted"``
    (the node's count: ``samples=0`` for the repeated sample, 2 for the next), ``"naive"`` (each
    passed as one new sample)."""
    state: dict[str, Any] = {"k": 0, "last": None}

    def step(pos: float, cur: float, ref: float) -> float:
        k = state["k"]
        state["k"] = k + 1
        last, state["last"] = state["last"], (pos, cur)
        if mode != "none" and last is not None and k % every == 0:
            state["last"] = last
            state["late"] = True
            return controller.step(last[0], last[1], ref, 1.5e-3, 0 if mode == "counted" else 1)
        if state.pop("late", False):
            return controller.step(pos, cur, ref, 0.5e-3, 2 if mode == "counted" else 1)
        return controller.step(pos, cur, ref, 0.5e-3)

    run = run_etc(step, staircase(STEP_TIMES, STEP_VALUES), 0.95, sensors=replace(PLANT_NOISE),
                  speed_estimate=lambda: controller.speed_estimate)
    fresh = np.arange(run.t.size) % every != 0  # the periods with a new sample, in every mode
    error = run.speed_est[fresh] - run.speed_true[fresh]
    return float(np.sqrt(np.mean(error ** 2) / np.mean(run.speed_true[fresh] ** 2)))


@pytest.mark.parametrize("controller", [EtcSlidingModeController, EtcPidController])
def test_etc_a_late_sensor_frame_is_not_a_plate_standing_still(controller: type) -> None:
    """A frame delayed behind others leaves the ECU's period with the last sample again. Taken as
    new, it tells the speed observer (28)-(34) that the plate stood still for a period (and the next
    sample that it moved twice as far): with one frame in five late, the SMC's speed-estimate error
    rises from 0.051 to 0.074 of the RMS speed (the PID's, a slower observer, 0.059 to 0.070).
    Counted (``samples=0``: the observer stays at the sample it has, the law predicts across its
    age; ``samples=2`` next) it stays within 10 % of no late frames (0.0515 and 0.063)."""
    clean = _late_frames(controller(), "none")
    counted = _late_frames(controller(), "counted")
    naive = _late_frames(controller(), "naive")
    assert counted < 1.1 * clean, (clean, counted, naive)
    assert counted < naive, (clean, counted, naive)
    if controller is EtcSlidingModeController:
        assert naive > 1.25 * clean, (clean, counted, naive)


def _current_prediction_error(delay_s: float, period_s: float = 1e-3, n: int = 300) -> float:
    """Largest error of the SMC's predicted current for the next sample (A), against the exact
    current of the nominal armature (plate held still at 30 deg, 0.2 deg setpoint steps), when
    each voltage acts ``delay_s`` after the sample it was computed from."""
    ctl = EtcSlidingModeController()
    r, a33 = ctl.model.resistance, ctl.model.a33
    schedule = [(-1.0, 0.0)]  # (from, volts)
    current, worst = 0.0, 0.0
    for k in range(n):
        t = k * period_s
        u = ctl.step(30.0, current, 30.0 + 0.2 * ((k // 40) % 2), delay_s)
        schedule.append((t + delay_s, u))
        predicted = ctl.predicted_current
        edges = sorted({t, t + period_s, *(s for s, _ in schedule if t < s < t + period_s)})
        for a, b in itertools.pairwise(edges):
            volts = [v for s, v in schedule if s <= a][-1]
            current = volts / r + (current - volts / r) * math.exp(a33 * (b - a))
        if k > 10:
            worst = max(worst, abs(predicted - current))
    return worst


@pytest.mark.parametrize("delay_s", [1.3e-3, 1.6e-3])
def test_etc_current_prediction_beyond_one_period(delay_s: float) -> None:
    """An ECU that runs before its period's sensor frame has come uses the last one: the delay from
    the sample to the new voltage acting is then more than a period, and two voltages act across
    it (the one before last, then the last). The second layer (67) predicts the current over that
    delay as well as over one within the period (before: one voltage over the whole delay, clamped
    at 0.95 T: 0.67 A and 1.5 A of error at 1.3 and 1.6 ms against 0.2 A at 0.5 ms)."""
    within = _current_prediction_error(0.5e-3)
    assert _current_prediction_error(delay_s) <= 1.25 * within, within


def test_etc_small_steps_break_stiction() -> None:
    """0.2° steps from rest: each needs a breakaway through the Coulomb band."""
    values = [30.0, 30.0, 30.2, 30.4, 30.2, 11.2, 11.0, 10.8]
    times = [0.25 * i for i in range(len(values))]
    ctl = EtcSlidingModeController()
    run = run_etc(ctl.step, staircase(times, values), 0.25 * len(values), start_deg=30.0,
                  sensors=replace(PLANT_NOISE))
    for start, target in zip(times[2:], values[2:], strict=True):
        m = step_metrics(run, start, start + 0.25, band_deg=0.1)
        assert m.steady_error_deg <= 0.1, (target, m)
        assert m.settle_s <= 0.15, (target, m)


def test_etc_tracks_a_sine_across_limp_home() -> None:
    ctl = EtcSlidingModeController()

    def ref(t: float) -> float:  # Driver_Cmd updates every 10 ms
        return 15.0 + 6.0 * math.sin(2 * math.pi * math.floor(t / 0.01) * 0.01)

    run = run_etc(ctl.step, ref, 2.0, start_deg=15.0, sensors=replace(PLANT_NOISE))
    true_ref = 15.0 + 6.0 * np.sin(2 * np.pi * run.t)
    tail = run.t > 0.5
    rms = float(np.sqrt(np.mean((run.angle_true_deg[tail] - true_ref[tail]) ** 2)))
    assert rms < 0.15


def test_etc_ramp_end_overshoot_is_one_frame() -> None:
    """A 130°/s ramp in 10 ms setpoint frames: the reference keeps the ramp's rate for one
    frame after the last change, so the plate passes the target by about one frame's move
    (1.3°), not by the 30 ms a fixed hold would add (3.9°)."""
    ctl = EtcSlidingModeController()
    rate, start, ramp_s = 130.0, 20.0, 0.23  # the ramp ends on a frame: its last step is whole
    end = start + rate * ramp_s

    def ref(t: float) -> float:
        frame = math.floor(t / 0.01) * 0.01
        return start + rate * min(max(frame - 0.1, 0.0), ramp_s)

    run = run_etc(ctl.step, ref, 0.6, start_deg=start, sensors=replace(PLANT_NOISE))
    after = run.t > 0.1 + ramp_s
    overshoot = float(np.max(run.angle_true_deg[after])) - end
    assert overshoot < 2.2  # the old 30 ms hold: 4.2
    hold = run.t > 0.1 + ramp_s + 0.1
    assert float(np.max(np.abs(run.angle_true_deg[hold] - end))) < 0.15


@pytest.mark.parametrize("period", [0.5e-3, 2e-3])
def test_etc_other_periods(period: float) -> None:
    timing = EtcTiming(period, min(0.5e-3, period / 3), min(0.25e-3, period / 3))
    ctl = EtcSlidingModeController(timing=timing)
    metrics, _ = etc_steps(ctl, period_s=period, compute_delay_s=timing.sample_age_s,
                           actuation_delay_s=timing.actuation_delay_s)
    assert max(m.settle_s for m in metrics) <= 0.12
    assert max(m.steady_error_deg for m in metrics) <= 0.1


def test_etc_gains_for_period_keep_pole_time_constants() -> None:
    g1 = EtcSmcGains.for_period(1e-3)
    g5 = EtcSmcGains.for_period(5e-3)
    assert g5.observer_pole == pytest.approx(g1.observer_pole**5)
    assert g5.c1 < g1.c1 and g5.k_surface < g1.k_surface


def test_etc_reset_reinitializes() -> None:
    ctl = EtcSlidingModeController()
    for _ in range(50):
        ctl.step(40.0, 2.0, 40.0)
    ctl.reset()
    assert ctl.speed_estimate == 0.0
    u = ctl.step(40.0, 0.0, 40.0)
    assert abs(u) <= 12.0


# -- traction ------------------------------------------------------------------------

TRACTION = TractionPhysics(torque_scale=1.75)
ECU_MAP = calibrated_map(TRACTION)
NOMINAL = TractionNominal()


def throttle_for(torque_over_need: float, surface: str, rpm: float = 2500.0) -> float:
    """The throttle whose torque at u = 1 is ``torque_over_need`` × what the peak force needs."""
    need = (torque_over_need * TRACTION.normal_load * peak_coefficient(surface)
            * TRACTION.radius / TRACTION.gear)
    for th in np.arange(0.5, 90.0, 0.25):
        if engine_torque(TRACTION, rpm * 2 * math.pi / 60, th) >= need:
            return float(th)
    return 90.0


SCENARIOS = {
    "wet": (lambda t: "wet", throttle_for(1.35, "wet"), 3.0),
    "snow": (lambda t: "snow", throttle_for(1.35, "snow"), 3.0),
    "wet_ice_dry": (lambda t: "wet" if t < 1.5 else ("ice" if t < 2.5 else "dry"),
                    throttle_for(1 / 0.65, "wet"), 4.0),
}


DRY_TUNED = DofsacGains(threshold_rpm_s=2600.0)
"""The DOFSAC threshold tuned for a dry launch (the engine acceleration at the dry peak). In this
in-test vehicle the scenario-tuned default (``DofsacGains()``, tuned on the HIL scenarios by
``tools.dofsac_threshold``) is a stronger baseline: on wet → ice → dry it reaches 0.979 against the
SMC's 0.982, and on wet 0.987 against the SMC's 0.992 and the optimal DOFSAC's 0.962 (the optimal
DOFSAC loses to it there; reported, not hidden)."""


class NoControl:
    force_estimate = math.nan

    def step(self, *args: float) -> float:
        return 1.0


def mean_force_ratio(controller: Any, scenario: str, seed: int = 5) -> tuple[float, dict]:
    surface, throttle, duration = SCENARIOS[scenario]
    run = run_traction(controller.step, surface, lambda t: throttle, duration,
                       physics=TRACTION, seed=seed,
                       force_estimate=lambda: controller.force_estimate)
    after = run["t"] >= 1.0
    return float(np.mean(run["force"][after] / run["peak"][after])), run


@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_scenarios_have_authority(scenario: str) -> None:
    """A constant multiplier in [u_min, 1] holds the peak force at mid rpm (issue 5's rule)."""
    surface, throttle, _ = SCENARIOS[scenario]
    for surf in {surface(t) for t in (0.0, 2.0, 3.0)} - {"ice"}:
        need = TRACTION.normal_load * peak_coefficient(surf) * TRACTION.radius / TRACTION.gear
        torque = engine_torque(TRACTION, 2500 * 2 * math.pi / 60, throttle)
        assert TRACTION.multiplier_min * torque < need < torque


@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_traction_smc_holds_force_near_peak(scenario: str) -> None:
    """§3.2: mean force ≥ 90 % of the surface's peak after the first second, better than no
    control and than fixed-threshold DOFSAC."""
    smc, run = mean_force_ratio(TractionSlidingModeController(NOMINAL, torque_map=ECU_MAP), scenario)
    none, _ = mean_force_ratio(NoControl(), scenario)
    dofsac, _ = mean_force_ratio(DofsacController(NOMINAL, gains=DRY_TUNED), scenario)
    assert smc >= 0.9
    assert smc > none
    assert smc > dofsac
    assert np.all((run["u"] >= TRACTION.multiplier_min) & (run["u"] <= 1.0))


@pytest.mark.parametrize("seed", [6, 7])
@pytest.mark.parametrize("map_gain", [0.9, 1.1])
def test_traction_smc_robust_to_torque_map_error(seed: int, map_gain: float) -> None:
    """The engine-torque spread of the tolerance box (±10 %, ``TRACTION_BOX``): the map error
    scales F̂ and B̂ alike and cancels in u_eq."""
    ctl = TractionSlidingModeController(NOMINAL, torque_map=calibrated_map(TRACTION, map_gain))
    ratio, _ = mean_force_ratio(ctl, "wet", seed)
    assert ratio >= 0.9


def test_traction_force_estimate_tracks_truth() -> None:
    ctl = TractionSlidingModeController(NOMINAL, torque_map=ECU_MAP)
    _, run = mean_force_ratio(ctl, "wet")
    after = run["t"] >= 0.5
    err = run["force_est"][after] - run["force"][after]
    assert float(np.sqrt(np.mean(err**2))) < 0.06 * float(np.mean(run["peak"]))


def test_traction_smc_does_not_cut_a_torque_limited_launch() -> None:
    """Dry, an engine that cannot reach the peak: the tire stays on the stable side of its
    curve, so the SMC leaves u = 1 (no needless cut) and the force equals no control's."""
    throttle = throttle_for(0.7, "dry")
    ctl = TractionSlidingModeController(NOMINAL, torque_map=ECU_MAP)
    run = run_traction(ctl.step, lambda t: "dry", lambda t: throttle, 2.0, physics=TRACTION)
    none = run_traction(NoControl().step, lambda t: "dry", lambda t: throttle, 2.0,
                        physics=TRACTION)
    after = run["t"] >= 1.0
    assert float(np.mean(run["u"][after])) >= 0.98
    assert float(np.mean(run["force"][after])) >= 0.99 * float(np.mean(none["force"][after]))


def test_traction_force_estimate_follows_a_surface_jump() -> None:
    """wet → ice → dry with the mass known exactly (the in-test plant's): with the whole
    vehicle-equation correction (``vehicle_weight=1``) the estimate is within a small share of
    the new surface's peak 0.1 s after each change, despite the map's calibration error. This
    in-test engine has no fuel cut, so the blend is not held (``hold_untrusted=False``) and the
    offset is first order (no radius error to follow). (The defaults, chosen for the HIL box's
    mass spread and fuel cut, leave 0.34 of the ice peak here: the map's calibration error.)"""
    gains = replace(TractionSmcGains(), vehicle_weight=1.0, drift_tau_s=0.0, hold_untrusted=False)
    ctl = TractionSlidingModeController(NOMINAL, gains=gains, torque_map=ECU_MAP)
    _, run = mean_force_ratio(ctl, "wet_ice_dry")
    for start, end in ((1.6, 2.5), (2.6, 4.0)):
        sel = (run["t"] >= start) & (run["t"] < end)
        err = (run["force_est"][sel] - run["force"][sel]) / run["peak"][sel]
        assert float(np.sqrt(np.mean(err**2))) < 0.15, (start, end)


class _ScriptedEstimator:
    """A stand-in for :class:`~ecu.traction_controller.WheelForceEstimator` that reports a scripted
    force (the controller's supervision alone under test)."""

    def __init__(self, inner: Any) -> None:
        self.inner = inner
        self.value = 0.0
        self.spinning = False

    def update(self, *args: Any) -> float:
        return self.value

    force = property(lambda self: self.value)
    unfiltered = property(lambda self: self.value)
    torque = property(lambda self: 200.0)

    def applied(self, *args: Any) -> None:
        pass

    def restart_fit(self) -> None:
        pass


@pytest.mark.skipif(canhil.NATIVE == "compiled", reason="a scripted estimator cannot stand in for the compiled "
                    "WheelForceEstimator attribute; runs in CI's pure-Python stage (.ci/run)")
@pytest.mark.parametrize("from_low", [True, False])
def test_traction_smc_releases_when_the_tire_grips_after_ice(from_low: bool) -> None:
    """wet → ice → dry with a spin u_min cannot stop: the intervention that began on wet (knee 0.1)
    ends when the force rises 3× above its ice level (``grip_release_from_low``), not only 3× above
    the wet force it began at; the knee detector is re-armed and re-cuts above ``spin_slip``."""
    gains = replace(TractionSmcGains(), grip_release_from_low=from_low)
    ctl = TractionSlidingModeController(NOMINAL, gains=gains, torque_map=ECU_MAP)
    est = ctl.estimator = _ScriptedEstimator(ctl.estimator)  # type: ignore[assignment]
    est.value = 6000.0
    ctl.step(3000.0, 35.0, 40.0, 36.0)
    ctl.intervening = ctl.reaching = True
    ctl.knee_slip, ctl.reach_start, ctl.reach_peak, ctl.reach_peak_slip = 0.1, 6000.0, 6000.0, 0.4
    for force in [440.0] * 20 + [9000.0] * 3:
        est.value = force
        ctl.step(6500.0, 35.0, 100.0, 55.0)  # slip 0.45 at the rev limit
    if from_low:
        assert ctl.knee_slip == gains.spin_slip  # released and re-cut with the knee re-armed
    else:
        assert ctl.knee_slip == 0.1 and ctl.reaching  # still the wet phase


@pytest.mark.skipif(canhil.NATIVE == "compiled", reason="a scripted estimator cannot stand in for the compiled "
                    "WheelForceEstimator attribute; runs in CI's pure-Python stage (.ci/run)")
@pytest.mark.parametrize("creep", [True, False])
def test_traction_smc_slides_without_reaching_where_the_slip_creeps_over_the_knee(creep: bool) -> None:
    """A slip that creeps over the flat top of the curve (0.03 → 0.06 in 1.5 s, the force no longer
    rising: a knee) starts the law at once (``knee_slide_rate``), not the reaching phase at u_min that
    would pull it back below the peak; a spin-up (1 /s since the start, the line fit's 0.1 s memory
    full of it) still reaches."""
    ctl = TractionSlidingModeController(NOMINAL, torque_map=ECU_MAP)
    est = ctl.estimator = _ScriptedEstimator(ctl.estimator)  # type: ignore[assignment]
    est.value = 2000.0
    vehicle = 20.0
    for k in range(200):
        slip = 0.03 + 0.0002 * max(0, k - 30) if creep else min(0.01 * k, 0.2)
        ctl.step(2500.0, 12.0, vehicle / (1.0 - slip), vehicle)
        if ctl.intervening:
            break
    assert ctl.intervening
    assert ctl.reaching is not creep


def test_optimal_dofsac_moves_its_threshold_on_snow() -> None:
    """§3.3 (56): on snow the force-maximizing threshold is far below the dry-tuned one."""
    ctl = OptimalDofsacController(NOMINAL, torque_map=ECU_MAP)
    thresholds = []

    class Recorder:  # the controller may be compiled (mypyc): its methods cannot be replaced
        force_estimate = property(lambda self: ctl.force_estimate)

        def step(self, *args: float) -> float:
            u = ctl.step(*args)
            thresholds.append(ctl.threshold)
            return u

    optimal, _ = mean_force_ratio(Recorder(), "snow")
    fixed, _ = mean_force_ratio(DofsacController(NOMINAL), "snow")
    assert min(thresholds[100:]) < DofsacController(NOMINAL).gains.threshold_rpm_s - 1000.0
    assert optimal > fixed + 0.02


@pytest.mark.parametrize("scenario", list(SCENARIOS))
def test_optimal_dofsac_no_worse_than_fixed(scenario: str) -> None:
    """§3.3: moving the threshold by the optimizer does at least as well as the fixed one."""
    optimal, _ = mean_force_ratio(OptimalDofsacController(NOMINAL, torque_map=ECU_MAP), scenario)
    fixed, _ = mean_force_ratio(DofsacController(NOMINAL, gains=DRY_TUNED), scenario)
    assert optimal >= fixed - 0.005
    if scenario == "wet":
        assert optimal > fixed + 0.02


# -- pneumatic throttle actuator ---------------------------------------------------------

PTA_TIMES = [0.0, 0.2, 2.2, 4.2, 6.2]
PTA_VALUES = [7.0, 40.0, 70.0, 20.0, 50.0]


def pta_run(controller: PtaSlidingModeController | PtaPidController,
            physics: PtaPhysics | None = None) -> dict:
    return run_pta(controller.step, staircase(PTA_TIMES, PTA_VALUES), 8.2, physics=physics,
                   rate_estimate=lambda: controller.rate_estimate)


@pytest.mark.parametrize("physics", [PtaPhysics(), replace(PtaPhysics(), vacuum_wn=11.0,
                                                           vent_wn=15.0, leak_rate=1.0)])
def test_pta_settles_in_its_band(physics: PtaPhysics) -> None:
    """§5: s = ė + k·e with VACUUM/VENT and HOLD: every step enters its ±2° band within 0.4 s
    and stays in it (half the move of one 10 ms valve pulse, the finest the valves make)."""
    ctl = PtaSlidingModeController()
    run = pta_run(ctl, physics)
    for start, end in zip(PTA_TIMES[1:], [*PTA_TIMES[2:], 8.2], strict=True):
        sel = (run["t"] >= start) & (run["t"] < end)
        t = run["t"][sel] - start
        err = np.abs(run["angle"][sel] - run["setpoint"][sel][-1])
        outside = np.nonzero(err > 2.0)[0]
        settle = t[outside[-1] + 1] if len(outside) else 0.0
        assert settle <= 0.4  # the last excursion beyond ±2° ends by then
        assert float(np.mean(err[t > 1.0])) <= 1.5
    assert set(run["valve"]) <= set(VALVE_STATES)


def test_pta_switches_less_than_pid_and_estimates_rate() -> None:
    smc = pta_run(PtaSlidingModeController())
    pid = pta_run(PtaPidController())
    switches = {name: int(np.sum(r["valve"][1:] != r["valve"][:-1]))
                for name, r in (("smc", smc), ("pid", pid))}
    assert switches["smc"] < switches["pid"]
    rate_rms = float(np.sqrt(np.mean((smc["rate"] - smc["rate_est"]) ** 2)))
    assert rate_rms < 10.0


def _rest_then(samples: list[float], gains: PtaSmcGains) -> list[str]:
    """The valves a SMC at rest on 60 deg (setpoint 60, 40 quiet periods) chooses for ``samples``."""
    ctl = PtaSlidingModeController(gains=gains)
    for _ in range(40):
        ctl.step(60.0, 60.0)
    return [ctl.step(angle, 60.0) for angle in samples]


def test_pta_rest_law_ignores_a_noise_sample() -> None:
    """At rest the SMC decides on the mean of the measured angles: one sample 0.9 deg low (three
    σ of the default vehicle's sensor, 1.5 × nominal) opens no valve, while the filter-based law
    without the rest law answers it with a VACUUM pulse (``pta_step`` at 60 deg did, before)."""
    samples = [60.0, 59.1, 60.0, 60.0, 60.0]
    assert _rest_then(samples, PtaSmcGains()) == ["HOLD"] * len(samples)
    assert "VACUUM" in _rest_then(samples, PtaSmcGains(rest_law=False))


def test_pta_rest_law_corrects_a_real_offset() -> None:
    """A rest 1.5 deg low is real (every sample says so): the rest law corrects it."""
    ctl = PtaSlidingModeController()
    for _ in range(40):
        ctl.step(38.5, 40.0)
    valves = [ctl.step(38.5, 40.0) for _ in range(3)]
    assert "VACUUM" in valves or "VENT" in valves


def test_pta_leak_estimate_from_the_rests() -> None:
    """A hold that drifts at k·(7 − θ) deg/s with k three times the nominal leak: the estimate from
    one rest of 0.8 s moves from the nominal 0.01/s most of the way to 0.03/s."""
    ctl = PtaSlidingModeController()
    k = 0.03
    rng = np.random.default_rng(1)
    angle = 50.0
    for _ in range(80):
        ctl.step(angle + 0.2 * float(rng.standard_normal()), 50.0)
        angle += k * (7.0 - angle) * 0.01
    assert ctl.leak_estimate == ctl.nominal.hold_leak_per_s  # not before the rest ends
    ctl._learn_leak()
    assert 0.022 < ctl.leak_estimate < 0.034


@pytest.mark.parametrize("make", [
    lambda: TractionSlidingModeController(NOMINAL, torque_map=ECU_MAP),
    lambda: OptimalDofsacController(NOMINAL, torque_map=ECU_MAP),
    lambda: DofsacController(NOMINAL),
])
def test_traction_debug_values_explain_the_decision(make: Any) -> None:
    """``debug_values()`` gives three finite floats each step; on snow the §3.2 and §3.3 laws
    intervene, so their sliding variable moves off 0 and the second value is the published
    force estimate; the DOFSAC's s is its filtered rate minus its threshold (rad/s²)."""
    ctl = make()
    seen: list[tuple[float, float, float]] = []

    class Recorder:
        force_estimate = property(lambda self: ctl.force_estimate)

        def step(self, *args: float) -> float:
            u = ctl.step(*args)
            values = ctl.debug_values()
            assert len(values) == 3 and all(math.isfinite(v) for v in values)
            if not isinstance(ctl, DofsacController) or isinstance(ctl, OptimalDofsacController):
                assert values[1] == ctl.force_estimate
            else:
                assert values[0] == pytest.approx(values[1] - values[2])
                assert values[2] == pytest.approx(ctl.threshold * 2 * math.pi / 60)
            seen.append(values)
            return u

    mean_force_ratio(Recorder(), "snow")
    s = np.array([v[0] for v in seen])
    if isinstance(ctl, (TractionSlidingModeController, OptimalDofsacController)):
        assert np.count_nonzero(s) > len(s) // 4
    else:
        assert np.ptp(s) > 0.0


def test_pta_rest_law_measures_the_pulse_gain() -> None:
    """On an actuator whose VENT side is 15 % faster (ω_vent 16.1 rad/s, same 2ζω) than the nominal
    model, the single correcting VENT pulse the rest law makes at rest (35 -> 31 deg) gives a VENT
    pulse gain within 10 % of the true ratio of the 10 ms pulse's rest-angle jumps; VACUUM stays 1."""
    from plant_emulator.pneumatic import VALVE_CODES, VENT, AffineFlow2, PneumaticActuator, PtaParams

    params = PtaParams(vent_natural_freq_rad_s=16.1, vent_damping_ratio=1.0 / 1.15,
                       hold_leak_rate_per_s=0.0, position_noise_deg=0.0)
    plant = PneumaticActuator(params)
    ctl = PtaSlidingModeController()
    t_ns = 0
    for k in range(400):
        setpoint = 7.0 if k < 10 else (35.0 if k < 200 else 31.0)
        plant.set_valve(VALVE_CODES[ctl.step(plant.angle_deg, setpoint)])
        t_ns += 10_000_000
        plant.advance_to(t_ns)

    def jump(p: PtaParams, angle: float) -> float:
        x, v, _, _ = AffineFlow2(*p.model(VENT)).flow(angle, 0.0, 0.01)
        return x + v / (2.0 * p.vacuum_damping_ratio * p.vacuum_natural_freq_rad_s) - angle

    true_ratio = jump(params, 32.0) / jump(PtaParams(), 32.0)
    assert true_ratio > 1.2
    assert ctl._gain_counts == [0, 1]
    assert abs(ctl.pulse_gain[1] / true_ratio - 1.0) < 0.1
    assert ctl.pulse_gain[0] == 1.0
    assert ctl._rest_plans is not ctl._plans


def test_pta_filter_uses_the_measured_pulse_gain() -> None:
    """``filter_pulse_gain`` w: once a pulse gain is measured, the filter's VENT model (and the split
    periods) take ω²·gain^w, its HOLD and VACUUM models and the stroke plans stay nominal; w = 0
    leaves the filter's models exactly the nominal ones."""
    from ecu.pta_controller import VACUUM, VENT, affine_zoh

    for w in (0.0, 0.5, 1.0):
        ctl = PtaSlidingModeController(gains=replace(PtaSmcGains(), filter_pulse_gain=w))
        nominal = dict(ctl.filter.discrete)
        plans = ctl._plans
        ctl._probe = (1, 32.0, -3.0, 0.0)
        ctl._probe_periods = 8
        ctl._measure_pulse(28.0, 0.0)
        gain = ctl.pulse_gain[1]
        assert gain == pytest.approx(4.0 / 3.0)
        assert ctl.filter.discrete[VACUUM] == nominal[VACUUM]
        assert ctl._plans is plans
        if w == 0.0:
            assert ctl.filter.discrete == nominal
            continue
        n = ctl.nominal
        expected = affine_zoh(n.vent_wn**2 * gain**w, 2.0 * n.vent_zeta * n.vent_wn, n.vent_target_deg, 0.01)
        assert ctl.filter.discrete[VENT][:6] == pytest.approx(expected)
        assert ctl.filter.discrete[VENT][6:] == nominal[VENT][6:]


def test_pta_rest_law_retries_no_pair_within_the_limit() -> None:
    """``pair_retry``: once a pulse pair was tried at the setpoint, the rest law corrects a rest within
    the 1 deg requirement with a single pulse or not at all, never with another pair. At 30 deg, 0.9 deg
    low, the free choice is a VENT/VACUUM pair (no single 10 ms pulse lands within 1 deg there)."""
    from ecu.pta_controller import HOLD, VENT

    ctl = PtaSlidingModeController()
    w = ctl.gains.tolerance_weight
    assert ctl._plan(29.1, 0.0, 30.0, w) == VENT
    assert ctl._rest_plans[ctl._best_plan][5] != 0
    assert ctl._plan(29.1, 0.0, 30.0, w, pairs=False) == HOLD

    def rest_law(paired: bool, angle: float) -> str:
        ctl = PtaSlidingModeController()
        ctl._paired = paired
        ctl._hold_periods = ctl.gains.rest_wait
        for _ in range(ctl.gains.rest_min):
            valve = ctl._rest_valve(angle, 0.0, 30.0, angle - 30.0)
        return valve

    assert rest_law(False, 29.1) == VENT
    assert rest_law(True, 29.1) == HOLD
    assert rest_law(True, 28.8) == VENT  # beyond the requirement: a pair again


def test_pta_plan_sequences_match_the_plan_table() -> None:
    """The valve sequence of each plan (``_plan_sequences``) is the one the table was built from: same
    first valve, a parent (a counter-pulse) exactly when both valves open, and the number of
    periods the rest-angle jump of one pulse predicts."""
    from ecu.pta_controller import HOLD, VACUUM, VENT

    ctl = PtaSlidingModeController()
    seqs = ctl._plan_sequences()
    assert len(seqs) == len(ctl._plans) == 201
    for seq, (first, *_, parent) in zip(seqs, ctl._plans, strict=True):
        assert first == (seq[0] if seq else HOLD)
        assert (parent != 0) == (VACUUM in seq and VENT in seq)
    # one 10 ms pulse from rest: the plan's rest angle is the jump table's
    i = seqs.index((VENT,))
    _, p, q, c, _, _ = ctl._plans[i]
    slope, offset = ctl._jumps[1]
    assert p * 40.0 + c - 40.0 == pytest.approx(slope * 40.0 + offset)


def test_pta_commit_wait_carries_out_the_wait() -> None:
    """``commit_wait``: a plan that waits w periods before its pulse is chosen anew each period; the
    pulse still comes w periods after the first such choice (not put off period after period)."""
    from ecu.pta_controller import HOLD, VACUUM

    ctl = PtaSlidingModeController()
    i = ctl._plan_sequences().index((HOLD, HOLD, VACUUM))
    ctl._best_plan = i
    assert ctl._plan_waits[i] == 2 and ctl._plan_pulse[i] == VACUUM
    pending = (HOLD, 0)
    out = []
    for _ in range(3):
        ctl._due = (HOLD, 0)
        out.append(ctl._commit(HOLD, pending))
        pending = ctl._due
    assert out == [HOLD, HOLD, VACUUM]
    # a plan without a wait stands as chosen
    ctl._best_plan = 0
    assert ctl._commit(HOLD, (VACUUM, 1)) == HOLD


def _ramps(rate_deg_s: float) -> Callable[[float], float]:
    """etc_tracking-like setpoint: 10 ms frames of ramps 20 -> 50 -> 20 -> 50 deg, each followed by a hold."""
    legs = [(0.05, 20.0, 50.0), (0.45, 50.0, 20.0), (0.85, 20.0, 50.0)]

    def setpoint(t: float) -> float:
        t = math.floor(t / 0.01) * 0.01
        value = legs[0][1]
        for start, a, b in legs:
            if t >= start:
                value = a + math.copysign(min(rate_deg_s * (t - start), abs(b - a)), b - a)
        return value

    return setpoint


@pytest.mark.parametrize("friction", [1.0, 2.0])
def test_etc_smc_estimates_the_coulomb_level(friction: float) -> None:
    """The on-line Coulomb level μ̂ of the plate model (per-direction means of the observer's lumped
    disturbance, sliding at a steady speed) finds the plate's friction on the first ramp and keeps it
    after motions both ways; with it the observer's speed estimate at the returns after each ramp is
    better than with the nominal level alone (``coulomb_rate`` = 0), and no worse on a nominal plate."""
    physics = replace(EtcPhysics(), coulomb=0.284 * friction)
    errors = {}
    for rate in (10.0, 0.0):
        smc = EtcSlidingModeController(gains=EtcSmcGains.for_period(1e-3, coulomb_rate=rate))
        levels: list[float] = []

        def step(pos: float, cur: float, ref: float, smc: EtcSlidingModeController = smc,
                 levels: list[float] = levels) -> float:
            u = smc.step(pos, cur, ref)
            levels.append(smc.model.coulomb / smc.model.coulomb_nominal)
            return u

        def speed(smc: EtcSlidingModeController = smc) -> float:
            return smc.speed_estimate

        run = run_etc(step, _ramps(130.0), 1.2, physics=physics, start_deg=20.0, speed_estimate=speed)
        errors[rate] = float(np.sqrt(np.mean((run.speed_est - run.speed_true) ** 2) / np.mean(run.speed_true ** 2)))
        if rate:
            assert levels[400] == pytest.approx(friction, rel=0.15)  # the first ramp (one way) only
            assert levels[-1] == pytest.approx(friction, rel=0.15)  # both ways
    if friction > 1.0:
        assert errors[10.0] < 0.8 * errors[0.0]  # 0.106 against 0.152 of the RMS speed
    else:
        assert errors[10.0] < 1.02 * errors[0.0]
