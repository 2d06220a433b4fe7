"""Electronic throttle scenarios: steps, tracking, stiction (§4's multi-layer SMC vs a PID).

The loop: ``EtcPlantNode`` (the Karnopp stick-slip throttle body with the
limp-home preload) and the ECU's ETC loop at 1 ms, the tester sending the
setpoint in ``Driver_Cmd`` every 10 ms. The SMC is under test, the PID is its
baseline. Numbers from the log:

* settle time and overshoot from ``ETC_Sensor`` (1 ms), the mean of the two
  position sensors (noise 0.035 deg 1 sigma); the time is counted from the
  ``Driver_Cmd`` frame that carries the new setpoint;
* steady error and ripple (a limit cycle at the held angle shows as ripple)
  from the truth ``Plant_TruthThrottle.PlateAngle`` (10 ms, no noise), over the
  last 30 % of each hold;
* the plate-speed estimate ``ECU_Estimates.PlateSpeedEstimate`` against the
  truth ``PlateSpeed``.

Real time (``config.realtime``): the ECU sees its sensor frame later and
with jitter (Python processes on a multicast socket), so the time limits
widen by :data:`REALTIME_SETTLE_EXTRA_S` and the angle limits by
:data:`REALTIME_ANGLE_EXTRA_DEG`.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path

import numpy as np

from canhil.errors import UserError
from canhil.node import Node
from canhil.runner.scenario import RunConfig, RunResult, Scenario, Verdict, register
from canhil.testing import Bench, Loop
from canhil.testing.scenarios import spec_nodes, spec_scenario
from hil_tests.common import (
    LoopParams,
    Step,
    better_than,
    bus_verdicts,
    controller_of,
    estimator_error,
    fused_throttle,
    log_of,
    route_params,
    setpoint_steps,
)
from hil_tests.logdata import LogData
from hil_tests.metrics import rms, step_metrics
from hil_tests.plots import throttle_plot
from hil_tests.tester import Profile, Tester, piecewise_linear, steps
from plant_emulator import EtcParams
from plant_emulator.tolerances import BOXES, DEFAULT_VEHICLES

CONTROLLERS = ("smc", "pid")
LOOP_MESSAGES = ("ETC_Cmd", "ETC_Sensor", "Driver_Cmd", "Plant_TruthThrottle", "ECU_Status", "ECU_Estimates")
DEG_RAD = math.pi / 180.0
LIMP_HOME_DEG = 11.0
SETTLE_BAND_DEG = 0.5
SETTLE_LIMIT_S = 0.120
SETTLE_MARGIN_S = 0.030
"""What a step may take beyond the instance's own physical bound (:func:`full_voltage_time`): the
setpoint frame's latency (<= 1 ms), the current reversal (L/R ~ 1 ms) and the braking from top speed
into the band. The limit of a step is max(120 ms, bound + 30 ms); 30 ms keeps the 120 ms limit itself
on the default vehicle (its slowest bound, 11 -> 80 deg, is 89 ms) and on the nominal plant (74 ms)."""
OVERSHOOT_LIMIT_DEG = 2.0
STEADY_LIMIT_DEG = 0.1
RIPPLE_LIMIT_DEG = 0.1
"""Peak-to-peak of the true angle over the last 30 % of a hold: a limit cycle shows here."""
SPEED_ESTIMATE_LIMIT = 0.25
"""RMS error of the plate-speed estimate over the RMS plate speed."""
REALTIME_SETTLE_EXTRA_S = 0.030
"""Real time: settle-time limits widen by this (sensor-to-command latency and jitter)."""
REALTIME_ANGLE_EXTRA_DEG = 0.1
"""Real time: steady-error, ripple and tracking limits widen by this."""


FRICTION_SCALE = "friction_scale"
"""Scenario parameter: scales the plant's Coulomb and static friction together (a robustness sweep,
``--sweep friction_scale=0.5,1,1.5``; the ECU keeps its nominal friction)."""


def etc_nodes(config: RunConfig, setpoint: Profile | None, *, default_controller: str = "smc",
              plant_defaults: dict[str, float] | None = None, scenario_names: Sequence[str] = (),
              setpoint_for: Callable[[Mapping[str, float]], Profile] | None = None) -> list[Node]:
    """Plant, ECU (1 ms) and tester of the electronic throttle loop.

    ``setpoint_for`` (instead of ``setpoint``) builds the profile from the scenario's own
    parameters (``scenario_names``, e.g. the ramp rate a vehicle instance sets).
    """
    from ecu.node import make_ecu_node
    from plant_emulator import EtcPlantNode

    p, params = instance_params(config, scenario_names, plant_defaults)
    net = config.net()
    plant = EtcPlantNode(net, params, seed=config.seed)
    ecu = make_ecu_node("etc", controller_of(config, default_controller), network=net,
                        params=p.ecu, **p.ecu_kwargs())
    profile = setpoint_for(p.scenario) if setpoint_for is not None else setpoint
    return [plant, ecu, Tester(net, setpoint=profile)]


def loop_nodes(config: RunConfig) -> list[Node]:
    """Plant and ECU of the loop without a tester (the test vocabulary's ``etc`` loop adds its own)."""
    return [n for n in etc_nodes(config, None) if n.name != "TESTER"]


ETC_LOOP = Loop(
    name="etc",
    description="electronic throttle body (Karnopp friction, limp-home spring) and the ECU's 1 ms loop",
    build=loop_nodes,
    stimulus={"Driver_Cmd": {"ThrottleSetpoint": LIMP_HOME_DEG, "PedalPosition": 0.0}},
    messages=LOOP_MESSAGES,
    controllers=CONTROLLERS,
    vehicle=DEFAULT_VEHICLES["etc"],
    box=BOXES["etc"],
)
"""The loop for :mod:`canhil.testing` (registered by :mod:`hil_tests.loops`)."""

SETPOINT = "Driver_Cmd.ThrottleSetpoint"


def instance_params(config: RunConfig, scenario_names: Sequence[str] = (),
                    plant_defaults: dict[str, float] | None = None) -> tuple[LoopParams, EtcParams]:
    """The run's parameters split by owner, and the plant's parameters of this vehicle instance.

    The rig knows the vehicle it simulates (the ECU never does): the judges use this to compute an
    instance's own physical bounds.
    """
    from plant_emulator import EtcParams, with_overrides

    p = route_params("etc", config.params, scenario_names=(FRICTION_SCALE, *scenario_names),
                     plant_defaults=plant_defaults, vehicle=config.vehicle)
    params = with_overrides(EtcParams(), p.plant)
    if FRICTION_SCALE in p.scenario:
        k = p.scenario[FRICTION_SCALE]
        params = with_overrides(params, {"coulomb_friction_nm": k * params.coulomb_friction_nm,
                                         "static_friction_nm": k * params.static_friction_nm})
    return p, params


def full_voltage_path(params: EtcParams, start_deg: float, direction: float, duration_s: float,
                      dt_s: float = 1e-4) -> tuple[np.ndarray, np.ndarray]:
    """Times and plate angles (deg) of the instance's plant under full supply voltage towards ``direction``.

    The plate starts at rest at ``start_deg`` holding the current that balances the spring and the
    preload there (what a controller holding that angle has applied); at t = 0 the voltage jumps to
    ``direction`` x supply. No controller can move this plate faster from that start: this is the
    instance's physical bound (plant model of :mod:`plant_emulator.etc`, exact integration).
    """
    from plant_emulator import ElectronicThrottle, with_overrides

    start = with_overrides(params, {"initial_angle_deg": start_deg})
    plant = ElectronicThrottle(start)
    x = start_deg * DEG_RAD - params.limp_home_rad
    held = params.spring_stiffness_nm_per_rad * x + params.spring_preload_nm * (
        1.0 if x > 0 else -1.0 if x < 0 else 0.0)
    plant.set_voltage(held / params.torque_constant_nm_per_a * params.armature_resistance_ohm)
    ns = round(dt_s * 1e9)
    t_ns = 0
    for _ in range(200):  # the holding current settles (the plate stays within its friction band)
        t_ns += ns
        plant.advance_to(t_ns)
    plant.set_voltage(direction * params.supply_voltage_v)
    n = int(duration_s / dt_s) + 1
    times = np.arange(n) * dt_s
    angles = np.empty(n)
    angles[0] = plant.angle_deg
    for k in range(1, n):
        t_ns += ns
        plant.advance_to(t_ns)
        angles[k] = plant.angle_deg
    return times, angles


@functools.lru_cache(maxsize=256)
def full_voltage_time(params: EtcParams, start_deg: float, target_deg: float, band_deg: float) -> float:
    """Time (s) the instance's plate needs at full voltage to pass ``target -+ band`` from ``start``
    (:func:`full_voltage_path`); inf if it never gets there within 0.5 s."""
    direction = 1.0 if target_deg > start_deg else -1.0
    edge = target_deg - direction * band_deg
    times, angles = full_voltage_path(params, start_deg, direction, 0.5)
    hit = np.nonzero(direction * (angles - edge) >= 0.0)[0]
    return float(times[hit[0]]) if hit.size else math.inf


def config_scenario_names(config: RunConfig) -> tuple[str, ...]:
    """The stimulus parameters a run's config may carry (a vehicle's ramp rate)."""
    from plant_emulator.tolerances import ETC_BOX

    vehicle = config.vehicle or {}
    return tuple(d.fields[0] for d in ETC_BOX.dimensions if d.target == "scenario" and d.name in vehicle) + tuple(
        n for n in config.params if n == RAMP_RATE)


def etc_period_s(config: RunConfig) -> float:
    """The ECU's control period in this run (the cycle the fault verdicts count in)."""
    return float(config.params.get("ecu_period_s", 1e-3))


def step_table(log: LogData, band: float = SETTLE_BAND_DEG,
               steps_: Sequence[Step] | None = None) -> list[tuple[Step, dict[str, float]]]:
    """Settle time and overshoot (sensors, 1 ms) and steady error and ripple (truth) of every step."""
    t_s, fused = fused_throttle(log)
    truth = log["Plant_TruthThrottle"]
    out = []
    for st in steps_ if steps_ is not None else setpoint_steps(log):
        m = step_metrics(t_s, fused, st.t, st.t_end, st.target, st.start, band=band)
        mt = step_metrics(truth.t, truth["PlateAngle"], st.t, st.t_end, st.target, st.start, band=band)
        out.append((st, {"settle_s": m.settle_time, "overshoot_deg": m.overshoot,
                         "steady_deg": mt.steady_error, "ripple_deg": mt.ripple,
                         "settle_truth_s": mt.settle_time}))
    return out


def speed_estimate_verdict(log: LogData, config: RunConfig) -> tuple[Verdict, dict[str, float]]:
    err, rel = estimator_error(log, ("ECU_Estimates", "PlateSpeedEstimate"), ("Plant_TruthThrottle", "PlateSpeed"))
    return (Verdict("plate-speed estimate error (RMS / RMS speed)", rel, "<=", SPEED_ESTIMATE_LIMIT),
            {"speed_estimate_rms_deg_s": err})


CURRENT_RIPPLE_LIMIT_A = 0.3
"""Motor-current ripple at a held angle (RMS about its mean, ``ETC_Sensor.MotorCurrent``, last 30 % of
each hold). Hardware: the torque ripple K_t x 2 sigma must stay inside the plate's static-friction band
at the box's low end (0.5 x 0.284 N m over K_t <= 0.42 N m/A: 2 sigma <= 0.34 A), else the held plate is
shaken loose; 0.3 A rms is about that with the sensor's own 0.01 A noise far below it."""
VOLTAGE_TV_LIMIT_V_S = 2000.0
"""Total variation of ``ETC_Cmd.MotorVoltage`` per second at a held angle (sum |du| / hold time).
Hardware: a command that swings the bridge by more than ~2 V per 1 ms period (2000 V/s) drives current
steps of >1 A through L/R = 1 ms: audible motor noise, bridge switching losses, EMC; the bang-bang law
u = -M sgn(s_z) at 1 ms would give ~24000 V/s."""


def activity_table(log: LogData, steps_: Sequence[Step], steady_fraction: float = 0.3) -> list[tuple[float, float]]:
    """Current ripple (A rms about its mean) and voltage total variation (V/s) over the last 30 % of each hold."""
    sensor, cmd = log["ETC_Sensor"], log["ETC_Cmd"]
    out = []
    for st in steps_:
        t0 = st.t_end - steady_fraction * (st.t_end - st.t)
        sel = (sensor.t >= t0) & (sensor.t < st.t_end)
        z = sensor["MotorCurrent"][sel] if sensor.t.size else np.zeros(0)
        ripple = float(np.sqrt(np.mean((z - np.mean(z)) ** 2))) if z.size > 1 else math.nan
        selc = (cmd.t >= t0) & (cmd.t < st.t_end)
        u = cmd["MotorVoltage"][selc] if cmd.t.size else np.zeros(0)
        span = float(cmd.t[selc][-1] - cmd.t[selc][0]) if u.size > 1 else 0.0
        tv = float(np.sum(np.abs(np.diff(u)))) / span if span > 0 else math.nan
        out.append((ripple, tv))
    return out


def activity_verdicts(log: LogData, steps_: Sequence[Step]) -> tuple[list[Verdict], dict[str, float]]:
    """Actuator activity at the held angles: current ripple and voltage total variation (worst hold)."""
    table = activity_table(log, steps_)
    metrics: dict[str, float] = {}
    for st, (ripple, tv) in zip(steps_, table, strict=True):
        key = f"{_fmt(st.start)}->{_fmt(st.target)}"
        metrics[f"current_ripple_a[{key}]"] = ripple
        metrics[f"voltage_tv_v_s[{key}]"] = tv
    worst_ripple = max((r for r, _ in table), default=math.nan)
    worst_tv = max((t for _, t in table), default=math.nan)
    return [Verdict("motor-current ripple at the held angle (worst hold, rms)", worst_ripple, "<=",
                    CURRENT_RIPPLE_LIMIT_A, "A"),
            Verdict("voltage total variation at the held angle (worst hold)", worst_tv, "<=",
                    VOLTAGE_TV_LIMIT_V_S, "V/s")], metrics


def _fmt(x: float) -> str:
    return f"{x:g}"


# -- etc_step ------------------------------------------------------------------

STEP_TIMES = (0.0, 0.1, 0.4, 0.7)
STEP_ANGLES = (LIMP_HOME_DEG, 80.0, 20.0, 50.0)
STEP_DURATION_S = 1.0


def step_spec(bench: Bench) -> None:
    """etc_step's stimulus: the setpoint steps ``STEP_ANGLES`` at ``STEP_TIMES``, for ``STEP_DURATION_S``."""
    bench.steps(SETPOINT, STEP_TIMES, STEP_ANGLES)
    bench.run(STEP_DURATION_S)


def build_step(config: RunConfig) -> list[Node]:
    return spec_nodes(ETC_LOOP, step_spec, config)


def step_verdicts(log: LogData, config: RunConfig, *, band: float = SETTLE_BAND_DEG,
                  settle_limit: float = SETTLE_LIMIT_S, steady_limit: float = STEADY_LIMIT_DEG,
                  ripple_limit: float = RIPPLE_LIMIT_DEG, overshoot_limit: float = OVERSHOOT_LIMIT_DEG,
                  steps_: Sequence[Step] | None = None) -> tuple[list[Verdict], dict[str, float]]:
    """Worst settle time, overshoot, steady error and ripple over the steps (per-step numbers in the metrics)."""
    rt = config.realtime
    table = step_table(log, band, steps_)
    _, params = instance_params(config, config_scenario_names(config))
    metrics: dict[str, float] = {"steps": float(len(table))}
    bound = 0.0
    for st, m in table:
        key = f"{_fmt(st.start)}->{_fmt(st.target)}"
        for name, value in m.items():
            metrics[f"{name}[{key}]"] = value
        step_bound = full_voltage_time(params, st.start, st.target, band)
        metrics[f"settle_bound_s[{key}]"] = step_bound
        bound = max(bound, step_bound)
    limit = max(settle_limit, bound + SETTLE_MARGIN_S)
    metrics["settle_bound_s"] = bound
    metrics["settle_limit_s"] = limit

    def worst(name: str) -> float:
        return max((m[name] for _, m in table), default=math.nan)

    verdicts = [
        Verdict(f"settle time +-{band:g} deg (worst step)", worst("settle_s"), "<=",
                limit + (REALTIME_SETTLE_EXTRA_S if rt else 0.0), "s"),
        Verdict("steady error (worst step)", worst("steady_deg"), "<=",
                steady_limit + (REALTIME_ANGLE_EXTRA_DEG if rt else 0.0), "deg"),
        Verdict("overshoot (worst step)", worst("overshoot_deg"), "<=", overshoot_limit, "deg"),
        Verdict("ripple at the held angle (worst step)", worst("ripple_deg"), "<=",
                ripple_limit + (REALTIME_ANGLE_EXTRA_DEG if rt else 0.0), "deg"),
    ]
    return verdicts, metrics


def judge_step(log_path: Path, config: RunConfig) -> tuple[list[Verdict], dict[str, float]]:
    log = log_of(log_path, config)
    verdicts, metrics = step_verdicts(log, config)
    verdicts.append(Verdict("steps seen in Driver_Cmd", metrics["steps"], ">=", len(STEP_ANGLES) - 1))
    act, act_m = activity_verdicts(log, setpoint_steps(log))
    verdicts += act
    metrics.update(act_m)
    est, est_m = speed_estimate_verdict(log, config)
    bus, bus_m = bus_verdicts(log, config, LOOP_MESSAGES)
    return [*verdicts, est, *bus], {**metrics, **est_m, **bus_m}


def compare_step(main: RunResult, baselines: Sequence[RunResult], config: RunConfig) -> list[Verdict]:
    return [better_than(main, baselines, ("settle time +-0.5 deg (worst step)", "steady error (worst step)"),
                        against="pid")]


def plot_throttle(name: str) -> Callable[[Path, RunConfig, Path], list[Path]]:
    def plot(log_path: Path, config: RunConfig, out_dir: Path) -> list[Path]:
        return throttle_plot(log_path, config, out_dir, name)

    return plot


ETC_STEP = register(spec_scenario(
    name="etc_step",
    loop=ETC_LOOP,
    spec=step_spec,
    box=BOXES["etc"].without(["setpoint_ramp"]),
    vehicle=DEFAULT_VEHICLES["etc"],
    description="throttle steps limp-home -> 80 -> 20 -> 50 deg: each settles to +-0.5 deg within 120 ms, "
                "overshoot <= 2 deg, steady error <= 0.1 deg, no limit cycle; SMC beats the PID baseline",
    judge=judge_step,
    controllers=CONTROLLERS,
    plot=plot_throttle("etc_step"),
    compare=compare_step,
))


# -- etc_tracking ----------------------------------------------------------------

TRACK_DURATION_S = 2.2
TRACK_RMS_LIMIT_DEG = 1.0
TRACK_MAX_LIMIT_DEG = 2.5
"""Largest |error|: a 10 ms setpoint staircase on a 130 deg/s ramp moves 1.3 deg per frame."""
RAMP_RATE = "ramp_rate_deg_s"
"""Scenario parameter of etc_tracking: the rate of its ramps (the box's ``setpoint_ramp``)."""
NOMINAL_RAMP_DEG_S = 130.0
MIN_RAMP_DEG_S = 120.0
"""Slower ramps do not fit their slots of the profile (36 deg in 0.3 s)."""
RAMPS = ((0.1, LIMP_HOME_DEG, 50.0), (0.5, 50.0, 14.0), (1.85, 14.0, 30.0))
"""(start s, from deg, to deg) of the ramps of etc_tracking; each runs at the ramp rate, then holds.
Each starts from a hold (the last 50 ms after the sine), as the bounds of :func:`ramp_start_bounds`
assumes: a plate at rest."""
SINE_START_S = 0.8
SINE_AMPLITUDE_DEG = 5.0
SINE_HZ = 2.0
SINE_S = 1.0


def tracking_profile(rate_deg_s: float = NOMINAL_RAMP_DEG_S) -> Profile:
    """Ramps 11 -> 50 -> 14 deg, a 2 Hz sine 14 +- 5 deg (through limp-home both ways), a ramp to 30.

    Each ramp starts at its time of :data:`RAMPS` and runs at ``rate_deg_s``, then the
    setpoint holds until the next segment.
    """
    if not MIN_RAMP_DEG_S <= rate_deg_s <= 2000.0:
        raise UserError(f"etc_tracking: {RAMP_RATE}={rate_deg_s:g} outside [{MIN_RAMP_DEG_S:g}, 2000] deg/s")
    times: list[float] = [0.0]
    values: list[float] = [RAMPS[0][1]]
    for start, a, b in RAMPS:
        times += [start, start + abs(b - a) / rate_deg_s]
        values += [a, b]
    ramps = piecewise_linear(times, values)

    def profile(t: float) -> float:
        if SINE_START_S <= t < SINE_START_S + SINE_S:
            return 14.0 - SINE_AMPLITUDE_DEG * math.sin(2.0 * math.pi * SINE_HZ * (t - SINE_START_S))
        return ramps(t)

    return profile


tracking_setpoint = tracking_profile()
"""The profile at the nominal ramp rate."""


FRAME_S = 0.010
"""The tester's ``Driver_Cmd`` cycle: the ECU learns of a ramp one frame after it starts."""
TRACK_MAX_MARGIN_DEG = 0.8
"""What the largest tracking error may exceed the instance's bound (:func:`ramp_start_bounds`) by:
the ECU period and sensor latency (~1.5 ms at up to 300 deg/s: 0.45 deg) and the ramp-rate estimate
settling over the second frame. The limit is max(2.5 deg, bound + 0.8 deg)."""


TRACK_RMS_MARGIN_DEG = 0.5
"""What the tracking RMS may exceed the instance's RMS bound by (:func:`ramp_start_bounds`): the ramp
ends (the ECU learns a ramp has stopped one frame late), the sine and the sensor noise. The limit is
max(1 deg, bound + 0.5 deg)."""


@functools.lru_cache(maxsize=256)
def ramp_start_bounds(params: EtcParams, rate_deg_s: float) -> tuple[float, float]:
    """Smallest possible largest and RMS tracking error (deg) from the starts of :func:`tracking_profile`'s ramps.

    The ECU learns of a ramp from the first ``Driver_Cmd`` frame after it starts (one frame, 10 ms,
    already ``rate x 10 ms`` behind); from then on no controller moves the instance's plate faster than
    the full-voltage response from rest (:func:`full_voltage_path`). Over the three ramps: the largest
    ``|r(t) - x_fv(t)|`` until the full-voltage path catches the ramp, and the RMS over the judged
    window (``TRACK_DURATION_S`` less the first 50 ms) of that error and of the unseen first frame.
    Both are lower bounds: the ramps' ends, the sine and the noise only add to them.
    """
    worst = 0.0
    energy = 0.0
    for _, a, b in RAMPS:
        direction = 1.0 if b > a else -1.0
        dt = 1e-4
        times, angles = full_voltage_path(params, a, direction, 0.2, dt)
        ref = a + direction * np.minimum(rate_deg_s * (times + FRAME_S), abs(b - a))
        err = direction * (ref - angles)
        caught = np.nonzero(err <= 0.0)[0]
        upto = max(int(caught[0]) if caught.size else err.size, 1)
        worst = max(worst, float(np.max(err[:upto])))
        first = min(rate_deg_s * FRAME_S, abs(b - a))
        energy += float(np.sum(err[:upto] ** 2)) * dt + first * first * FRAME_S / 3.0
    return worst, math.sqrt(energy / (TRACK_DURATION_S - 0.05))


def tracking_rate(scenario: Mapping[str, float]) -> float:
    return float(scenario.get(RAMP_RATE, NOMINAL_RAMP_DEG_S))


def build_tracking(config: RunConfig) -> list[Node]:
    return etc_nodes(config, None, scenario_names=(RAMP_RATE,),
                     setpoint_for=lambda sc: tracking_profile(tracking_rate(sc)))


def tracking_error(log: LogData, after: float = 0.05) -> tuple[np.ndarray, np.ndarray]:
    """Times and true angle minus the setpoint (the ``Driver_Cmd`` samples, linearly interpolated).

    The tester samples a continuous profile every 10 ms; the interpolation is
    that profile as the ECU can know it (a staircase would charge the
    controller with the frame rate).
    """
    truth, drv = log["Plant_TruthThrottle"], log["Driver_Cmd"]
    if truth.t.size == 0 or drv.t.size == 0:
        return np.zeros(0), np.zeros(0)
    sel = (truth.t >= max(after, drv.t[0])) & (truth.t <= drv.t[-1])
    t = truth.t[sel]
    ref = np.interp(t, drv.t, drv["ThrottleSetpoint"])
    return t, truth["PlateAngle"][sel] - ref


def judge_tracking(log_path: Path, config: RunConfig) -> tuple[list[Verdict], dict[str, float]]:
    log = log_of(log_path, config)
    t, err = tracking_error(log)
    extra = REALTIME_ANGLE_EXTRA_DEG if config.realtime else 0.0
    crossings = 0
    truth = log["Plant_TruthThrottle"]
    if truth.t.size:
        side = np.sign(truth["PlateAngle"] - LIMP_HOME_DEG)
        side = side[side != 0]  # a sample exactly at limp-home is on neither side
        crossings = int(np.sum(side[1:] * side[:-1] < 0))
    p, params = instance_params(config, config_scenario_names(config))
    bound, rms_bound = ramp_start_bounds(params, tracking_rate(p.scenario))
    max_limit = max(TRACK_MAX_LIMIT_DEG, bound + TRACK_MAX_MARGIN_DEG)
    rms_limit = max(TRACK_RMS_LIMIT_DEG, rms_bound + TRACK_RMS_MARGIN_DEG)
    verdicts = [
        Verdict("tracking error RMS", rms(err), "<=", rms_limit + extra, "deg"),
        Verdict("tracking error max", float(np.max(np.abs(err))) if err.size else math.nan, "<=",
                max_limit + extra, "deg"),
        Verdict("limp-home crossings by the plate", crossings, ">=", 2 * SINE_HZ * SINE_S),
    ]
    est, est_m = speed_estimate_verdict(log, config)
    bus, bus_m = bus_verdicts(log, config, LOOP_MESSAGES)
    hold = (t >= 0.4) & (t < 0.5)
    metrics = {"hold_error_50deg": float(np.mean(np.abs(err[hold]))) if hold.any() else math.nan,
               "ramp_rate_deg_s": tracking_rate(p.scenario), "track_max_bound_deg": bound,
               "track_max_limit_deg": max_limit, "track_rms_bound_deg": rms_bound, "track_rms_limit_deg": rms_limit}
    return [*verdicts, est, *bus], {**metrics, **est_m, **bus_m}


def compare_tracking(main: RunResult, baselines: Sequence[RunResult], config: RunConfig) -> list[Verdict]:
    return [better_than(main, baselines, ("tracking error RMS",), against="pid")]


ETC_TRACKING = register(Scenario(
    name="etc_tracking",
    box=BOXES["etc"],
    vehicle=DEFAULT_VEHICLES["etc"],
    description="ramps 11 -> 50 -> 14 deg at 130 deg/s and a 2 Hz sine 14 +- 5 deg through limp-home both ways: "
                "tracking RMS <= 1 deg, max <= 2.5 deg; SMC beats the PID on RMS",
    duration_s=TRACK_DURATION_S,
    build=build_tracking,
    judge=judge_tracking,
    controllers=CONTROLLERS,
    plot=plot_throttle("etc_tracking"),
    compare=compare_tracking,
))


# -- etc_stiction -------------------------------------------------------------------

STICTION_TIMES = (0.0, 0.15, 0.25, 0.35, 0.45, 0.55, 0.65, 0.75, 0.85)
STICTION_ANGLES = (30.0, 30.2, 30.4, 30.6, 30.4, 30.2, 30.0, 29.8, 30.0)
STICTION_DURATION_S = 0.95
STICTION_BAND_DEG = 0.1
STICTION_SETTLE_LIMIT_S = 0.05
STICTION_STEADY_LIMIT_DEG = STEADY_LIMIT_DEG
"""The etc_step target (0.1 deg) here too: the SMC holds within its 0.04 deg band, the truth is
quantized to 0.01 deg, so 0.05 would sit on the edge of what is measured."""


def build_stiction(config: RunConfig) -> list[Node]:
    return etc_nodes(config, steps(STICTION_TIMES, STICTION_ANGLES))


def judge_stiction(log_path: Path, config: RunConfig) -> tuple[list[Verdict], dict[str, float]]:
    """0.2 deg steps: settle to +-0.1 deg judged on the truth (the sensor noise is a third of the band)."""
    log = log_of(log_path, config)
    rt = config.realtime
    steps_ = [s for s in setpoint_steps(log) if abs(s.target - s.start) < 1.0]
    table = step_table(log, STICTION_BAND_DEG, steps_)
    metrics: dict[str, float] = {"steps": float(len(table))}
    for st, m in table:
        key = f"{_fmt(st.start)}->{_fmt(st.target)}"
        metrics[f"settle_truth_s[{key}]"] = m["settle_truth_s"]
        metrics[f"steady_deg[{key}]"] = m["steady_deg"]

    def worst(name: str) -> float:
        return max((m[name] for _, m in table), default=math.nan)

    stuck = sum(1 for _, m in table if math.isinf(m["settle_truth_s"]))
    verdicts = [
        Verdict("settle time +-0.1 deg (worst step, truth)", worst("settle_truth_s"), "<=",
                STICTION_SETTLE_LIMIT_S + (REALTIME_SETTLE_EXTRA_S if rt else 0.0), "s"),
        Verdict("steady error (worst step)", worst("steady_deg"), "<=",
                STICTION_STEADY_LIMIT_DEG + (REALTIME_ANGLE_EXTRA_DEG if rt else 0.0), "deg"),
        Verdict("steps the plate did not follow", stuck, "<=", 0),
        Verdict("ripple at the held angle (worst step)", worst("ripple_deg"), "<=",
                RIPPLE_LIMIT_DEG + (REALTIME_ANGLE_EXTRA_DEG if rt else 0.0), "deg"),
        Verdict("0.2 deg steps seen in Driver_Cmd", len(table), ">=", len(STICTION_ANGLES) - 1),
    ]
    act, act_m = activity_verdicts(log, steps_)
    bus, bus_m = bus_verdicts(log, config, LOOP_MESSAGES)
    return [*verdicts, *act, *bus], {**metrics, **act_m, **bus_m}


def compare_stiction(main: RunResult, baselines: Sequence[RunResult], config: RunConfig) -> list[Verdict]:
    return [better_than(main, baselines, ("steady error (worst step)",), against="pid")]


ETC_STICTION = register(Scenario(
    name="etc_stiction",
    box=BOXES["etc"].without(["setpoint_ramp"]),
    vehicle=DEFAULT_VEHICLES["etc"],
    description="0.2 deg steps around 30 deg against Coulomb and static friction: each settles to +-0.1 deg "
                "within 50 ms, steady error <= 0.1 deg, no stick-slip limit cycle; SMC beats the PID",
    duration_s=STICTION_DURATION_S,
    build=build_stiction,
    judge=judge_stiction,
    controllers=CONTROLLERS,
    plot=plot_throttle("etc_stiction"),
    compare=compare_stiction,
))
