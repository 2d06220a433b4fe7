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

import math
from collections.abc import Callable, Sequence
from pathlib import Path

import numpy as np

from canhil.node import Node
from canhil.scenario import RunConfig, RunResult, Scenario, Verdict, register
from hil_tests.common import (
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

CONTROLLERS = ("smc", "pid")
LOOP_MESSAGES = ("ETC_Cmd", "ETC_Sensor", "Driver_Cmd", "Plant_TruthThrottle", "ECU_Status", "ECU_Estimates")
LIMP_HOME_DEG = 11.0
SETTLE_BAND_DEG = 0.5
SETTLE_LIMIT_S = 0.120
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


def etc_nodes(config: RunConfig, setpoint: Profile, *, default_controller: str = "smc",
              plant_defaults: dict[str, float] | None = None) -> list[Node]:
    """Plant, ECU (1 ms) and tester of the electronic throttle loop."""
    from ecu.node import make_ecu_node
    from plant_emulator import EtcParams, EtcPlantNode, with_overrides

    p = route_params("etc", config.params, scenario_names=(FRICTION_SCALE,), plant_defaults=plant_defaults)
    net = config.net()
    params = with_overrides(EtcParams(), p.plant)
    if FRICTION_SCALE in p.scenario:
        k = p.scenario[FRICTION_SCALE]
        params = with_overrides(params, {"coulomb_friction_nm": k * params.coulomb_friction_nm,
                                         "static_friction_nm": k * params.static_friction_nm})
    plant = EtcPlantNode(net, params, seed=config.seed)
    ecu = make_ecu_node("etc", controller_of(config, default_controller), network=net,
                        period_s=p.ecu_period_s, params=p.ecu)
    return [plant, ecu, Tester(net, setpoint=setpoint)]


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


def _fmt(x: float) -> str:
    return f"{x:g}"


# -- etc_step ------------------------------------------------------------------

STEP_TIMES = (0.0, 0.1, 0.4, 0.7)
STEP_ANGLES = (LIMP_HOME_DEG, 80.0, 20.0, 50.0)
STEP_DURATION_S = 1.0


def build_step(config: RunConfig) -> list[Node]:
    return etc_nodes(config, steps(STEP_TIMES, STEP_ANGLES))


def step_verdicts(log: LogData, config: RunConfig, *, band: float = SETTLE_BAND_DEG,
                  settle_limit: float = SETTLE_LIMIT_S, steady_limit: float = STEADY_LIMIT_DEG,
                  ripple_limit: float = RIPPLE_LIMIT_DEG, overshoot_limit: float = OVERSHOOT_LIMIT_DEG,
                  steps_: Sequence[Step] | None = None) -> tuple[list[Verdict], dict[str, float]]:
    """Worst settle time, overshoot, steady error and ripple over the steps (per-step numbers in the metrics)."""
    rt = config.realtime
    table = step_table(log, band, steps_)
    metrics: dict[str, float] = {"steps": float(len(table))}
    for st, m in table:
        key = f"{_fmt(st.start)}->{_fmt(st.target)}"
        for name, value in m.items():
            metrics[f"{name}[{key}]"] = value

    def worst(name: str) -> float:
        return max((m[name] for _, m in table), default=math.nan)

    verdicts = [
        Verdict(f"settle time +-{band:g} deg (worst step)", worst("settle_s"), "<=",
                settle_limit + (REALTIME_SETTLE_EXTRA_S if rt else 0.0), "s"),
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


ETC_STEP = register(Scenario(
    name="etc_step",
    description="throttle steps limp-home -> 80 -> 20 -> 50 deg: each settles to +-0.5 deg within 120 ms, "
                "overshoot <= 2 deg, steady error <= 0.1 deg, no limit cycle; SMC beats the PID baseline",
    duration_s=STEP_DURATION_S,
    build=build_step,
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
_RAMPS = piecewise_linear([0.0, 0.1, 0.4, 0.5, 0.8], [LIMP_HOME_DEG, LIMP_HOME_DEG, 50.0, 50.0, 14.0])
_FINAL = piecewise_linear([1.8, 2.0, 2.2], [14.0, 30.0, 30.0])
SINE_AMPLITUDE_DEG = 5.0
SINE_HZ = 2.0
SINE_S = 1.0


def tracking_setpoint(t: float) -> float:
    """Ramps 11 -> 50 -> 14 deg, a 2 Hz sine 14 +- 5 deg (through limp-home both ways), a ramp to 30."""
    if t < 0.8:
        return _RAMPS(t)
    if t < 0.8 + SINE_S:
        return 14.0 - SINE_AMPLITUDE_DEG * math.sin(2.0 * math.pi * SINE_HZ * (t - 0.8))
    return _FINAL(t)


def build_tracking(config: RunConfig) -> list[Node]:
    return etc_nodes(config, tracking_setpoint)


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
    verdicts = [
        Verdict("tracking error RMS", rms(err), "<=", TRACK_RMS_LIMIT_DEG + extra, "deg"),
        Verdict("tracking error max", float(np.max(np.abs(err))) if err.size else math.nan, "<=",
                TRACK_MAX_LIMIT_DEG + extra, "deg"),
        Verdict("limp-home crossings by the plate", crossings, ">=", 2 * SINE_HZ * SINE_S),
    ]
    est, est_m = speed_estimate_verdict(log, config)
    bus, bus_m = bus_verdicts(log, config, LOOP_MESSAGES)
    hold = (t >= 0.4) & (t < 0.5)
    metrics = {"hold_error_50deg": float(np.mean(np.abs(err[hold]))) if hold.any() else math.nan}
    return [*verdicts, est, *bus], {**metrics, **est_m, **bus_m}


def compare_tracking(main: RunResult, baselines: Sequence[RunResult], config: RunConfig) -> list[Verdict]:
    return [better_than(main, baselines, ("tracking error RMS",), against="pid")]


ETC_TRACKING = register(Scenario(
    name="etc_tracking",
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
    bus, bus_m = bus_verdicts(log, config, LOOP_MESSAGES)
    return [*verdicts, *bus], {**metrics, **bus_m}


def compare_stiction(main: RunResult, baselines: Sequence[RunResult], config: RunConfig) -> list[Verdict]:
    return [better_than(main, baselines, ("steady error (worst step)",), against="pid")]


ETC_STICTION = register(Scenario(
    name="etc_stiction",
    description="0.2 deg steps around 30 deg against Coulomb and static friction: each settles to +-0.1 deg "
                "within 50 ms, steady error <= 0.1 deg, no stick-slip limit cycle; SMC beats the PID",
    duration_s=STICTION_DURATION_S,
    build=build_stiction,
    judge=judge_stiction,
    controllers=CONTROLLERS,
    plot=plot_throttle("etc_stiction"),
    compare=compare_stiction,
))
