"""Pneumatic throttle actuator scenarios (§5): the three-state valve under SMC vs a PID.

The loop: ``PtaPlantNode`` (two identified second-order models switched by
the valve, a leak in HOLD) and the ECU's PTA loop at 10 ms, the tester
sending the setpoint in ``Driver_Cmd``. The valve only has three states and
the sensor 0.2 deg of noise, so the bands are wider than the electronic
throttle's: settle to +-2 deg, steady error <= 1 deg. Settling, overshoot
and steady error come from the truth ``Plant_TruthThrottle.PlateAngle``
(10 ms, the sensor's own rate); valve activity from ``PTA_ValveCmd``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from canhil.node import Node
from canhil.runner.scenario import RunConfig, RunResult, Verdict, register
from canhil.testing import Bench, Loop
from canhil.testing.scenarios import spec_nodes, spec_scenario
from hil_tests.common import (
    Step,
    better_than,
    bus_verdicts,
    controller_of,
    estimator_error,
    log_of,
    route_params,
    setpoint_steps,
)
from hil_tests.logdata import LogData
from hil_tests.metrics import step_metrics
from hil_tests.plots import pta_plot
from hil_tests.tester import Profile, Tester
from plant_emulator.tolerances import BOXES, DEFAULT_VEHICLES

CONTROLLERS = ("smc", "pid")
LOOP_MESSAGES = ("PTA_ValveCmd", "PTA_Sensor", "Driver_Cmd", "Plant_TruthThrottle", "ECU_Status", "ECU_Estimates")
CLOSED_DEG = 7.0
SETTLE_BAND_DEG = 2.0
SETTLE_LIMIT_S = 0.4
"""The vacuum stroke covers 90 % in 0.30 s (open loop): 0.4 s leaves a period or two to stop on target."""
OVERSHOOT_LIMIT_DEG = 2.0
STEADY_LIMIT_DEG = 1.0
"""The steady error asked of a cruise actuator, not a pulse quantum. One 10 ms valve pulse from
rest moves the plate only 0.1-0.5 deg while it is open, but its rest angle, after the HOLD coast,
by 1.5-6.1 deg (nominal actuator, leak off; the smaller of the two valves' moves is 1.5 deg at
20 deg, 2.7 at 30, 2.8 at 40, 1.6 at 60). So a single pulse cannot put every rest within 1 deg in
the middle of the stroke: there the ECU must stop the stroke within 1 deg or correct with a pulse
pair, whose net move is the difference of two jumps (``PtaSmcGains``, the rest law)."""
SWITCH_RATE_LIMIT_HZ = 10.0
"""Valve state changes per second over the whole test, from the hardware. The cruise-control
actuator's solenoid valves pull in and drop out in about 5-10 ms [G], so a state that lasts
one 10 ms period is already the shortest pulse that moves the chamber pressure; a change
every period (100/s) is chatter that positions nothing. Valve life: on/off automotive
solenoid valves are rated for about 1e8 operations [G]; over a vehicle's 5000 h of cruise
control (1.8e7 s) that is 5.5 changes/s on average. This test is four 20-50 deg strokes in
4.1 s (each needs at least two changes, start and stop, four with a braking pulse, plus a
correction or two), so 10/s here: fewer than one change per ten periods."""
HOLD_SWITCH_RATE_LIMIT_HZ = 5.0
"""Valve state changes per second at a held setpoint (the final 30 % of each hold, where
the steady error is judged): about the life budget of 5.5/s. Holding needs corrections only
against the leak (x3 nominal: k_leak*(theta - 7 deg) <= 1.6 deg/s at 60 deg, one pulse, two
changes, per second or so); a controller that limit-cycles at the setpoint (a PID's
integrator against a 3-level valve) shows here even when its average over the strokes does
not."""
RATE_ESTIMATE_LIMIT = 0.5
"""RMS error of the throttle-rate estimate over the RMS rate (the 0.2 deg noise, differentiated, dominates)."""
REALTIME_SETTLE_EXTRA_S = 0.03
REALTIME_ANGLE_EXTRA_DEG = 0.3


def pta_nodes(config: RunConfig, setpoint: Profile, *, default_controller: str = "smc") -> list[Node]:
    """Plant, ECU (10 ms) and tester of the pneumatic throttle loop."""
    from ecu.node import make_ecu_node
    from plant_emulator import PtaParams, PtaPlantNode, with_overrides

    p = route_params("pta", config.params, vehicle=config.vehicle)
    net = config.net()
    plant = PtaPlantNode(net, with_overrides(PtaParams(), p.plant), seed=config.seed)
    ecu = make_ecu_node("pta", controller_of(config, default_controller), network=net,
                        params=p.ecu, **p.ecu_kwargs())
    return [plant, ecu, Tester(net, setpoint=setpoint)]


def loop_nodes(config: RunConfig) -> list[Node]:
    """Plant and ECU of the loop without a tester (the test vocabulary's ``pta`` loop adds its own)."""
    return [n for n in pta_nodes(config, lambda t: CLOSED_DEG) if n.name != "TESTER"]


PTA_LOOP = Loop(
    name="pta",
    description="pneumatic throttle actuator (three-state valve) and the ECU's 10 ms loop",
    build=loop_nodes,
    stimulus={"Driver_Cmd": {"ThrottleSetpoint": CLOSED_DEG, "PedalPosition": 0.0}},
    messages=LOOP_MESSAGES,
    controllers=CONTROLLERS,
    vehicle=DEFAULT_VEHICLES["pta"],
    box=BOXES["pta"],
)
"""The loop for :mod:`canhil.testing` (registered by :mod:`hil_tests.loops`)."""


def valve_switches(log: LogData, after: float = 0.0, until: float = math.inf) -> int:
    cmd = log["PTA_ValveCmd"]
    sel = (cmd.t >= after) & (cmd.t < until)
    v = cmd["Valve"][sel] if cmd.t.size else np.zeros(0)
    return int(np.count_nonzero(np.diff(v))) if v.size > 1 else 0


def hold_switch_rate(log: LogData, found: Sequence[Step], steady_fraction: float = 0.3) -> float:
    """Valve state changes per second within the final ``steady_fraction`` of each hold."""
    switches = 0
    total = 0.0
    for st in found:
        start = st.t_end - steady_fraction * (st.t_end - st.t)
        switches += valve_switches(log, start, st.t_end)
        total += st.t_end - start
    return switches / total if total > 0 else 0.0


def rate_estimate_verdict(log: LogData) -> tuple[Verdict, dict[str, float]]:
    err, rel = estimator_error(log, ("ECU_Estimates", "ThrottleRateEstimate"), ("Plant_TruthThrottle", "PlateSpeed"))
    return (Verdict("throttle-rate estimate error (RMS / RMS rate)", rel, "<=", RATE_ESTIMATE_LIMIT),
            {"rate_estimate_rms_deg_s": err})


# -- pta_step ---------------------------------------------------------------------

STEP_TIMES = (0.0, 0.1, 1.1, 2.1, 3.1)
STEP_ANGLES = (CLOSED_DEG, 40.0, 20.0, 60.0, 30.0)
STEP_DURATION_S = 4.1


def step_spec(bench: Bench) -> None:
    """pta_step's stimulus: the setpoint steps ``STEP_ANGLES`` at ``STEP_TIMES``, for ``STEP_DURATION_S``."""
    bench.steps("Driver_Cmd.ThrottleSetpoint", STEP_TIMES, STEP_ANGLES)
    bench.run(STEP_DURATION_S)


def build_step(config: RunConfig) -> list[Node]:
    return spec_nodes(PTA_LOOP, step_spec, config)


def judge_step(log_path: Path, config: RunConfig) -> tuple[list[Verdict], dict[str, float]]:
    log = log_of(log_path, config)
    truth = log["Plant_TruthThrottle"]
    rt = config.realtime
    metrics: dict[str, float] = {}
    worst = {"settle": -math.inf, "overshoot": -math.inf, "steady": -math.inf}
    found = setpoint_steps(log)
    for st in found:
        m = step_metrics(truth.t, truth["PlateAngle"], st.t, st.t_end, st.target, st.start, band=SETTLE_BAND_DEG)
        key = f"{st.start:g}->{st.target:g}"
        metrics[f"settle_s[{key}]"] = m.settle_time
        metrics[f"overshoot_deg[{key}]"] = m.overshoot
        metrics[f"steady_deg[{key}]"] = m.steady_error
        worst["settle"] = max(worst["settle"], m.settle_time)
        worst["overshoot"] = max(worst["overshoot"], m.overshoot)
        worst["steady"] = max(worst["steady"], m.steady_error)
    switches = valve_switches(log)
    rate = switches / max(log.duration, 1e-9)
    verdicts = [
        Verdict(f"settle time +-{SETTLE_BAND_DEG:g} deg (worst step)", worst["settle"], "<=",
                SETTLE_LIMIT_S + (REALTIME_SETTLE_EXTRA_S if rt else 0.0), "s"),
        Verdict("steady error (worst step)", worst["steady"], "<=",
                STEADY_LIMIT_DEG + (REALTIME_ANGLE_EXTRA_DEG if rt else 0.0), "deg"),
        Verdict("overshoot (worst step)", worst["overshoot"], "<=", OVERSHOOT_LIMIT_DEG, "deg"),
        Verdict("valve switching rate", rate, "<=", SWITCH_RATE_LIMIT_HZ, "1/s"),
        Verdict("valve switching rate at the held setpoint (final 30 % of each hold)",
                hold_switch_rate(log, found), "<=", HOLD_SWITCH_RATE_LIMIT_HZ, "1/s"),
        Verdict("steps seen in Driver_Cmd", len(found), ">=", len(STEP_ANGLES) - 1),
    ]
    est, est_m = rate_estimate_verdict(log)
    bus, bus_m = bus_verdicts(log, config, LOOP_MESSAGES)
    metrics["valve_switches"] = float(switches)
    return [*verdicts, est, *bus], {**metrics, **est_m, **bus_m}


def compare_step(main: RunResult, baselines: Sequence[RunResult], config: RunConfig) -> list[Verdict]:
    return [better_than(main, baselines, ("settle time +-2 deg (worst step)", "steady error (worst step)",
                                          "valve switching rate"), against="pid")]


def plot_pta(name: str) -> Callable[[Path, RunConfig, Path], list[Path]]:
    def plot(log_path: Path, config: RunConfig, out_dir: Path) -> list[Path]:
        return pta_plot(log_path, config, out_dir, name)

    return plot


PTA_STEP = register(spec_scenario(
    name="pta_step",
    loop=PTA_LOOP,
    spec=step_spec,
    box=BOXES["pta"],
    vehicle=DEFAULT_VEHICLES["pta"],
    description="pneumatic throttle steps 7 -> 40 -> 20 -> 60 -> 30 deg with a 3-state valve: settle to +-2 deg "
                "within 0.4 s, overshoot <= 2 deg, steady error <= 1 deg, <= 10 valve switches/s; "
                "SMC beats the PID baseline",
    judge=judge_step,
    controllers=CONTROLLERS,
    plot=plot_pta("pta_step"),
    compare=compare_step,
))


# -- docs -------------------------------------------------------------------------

PTA_TABLE_ROWS = (
    ("settle time +-2 deg (worst step)", "settle (worst step)", "s"),
    ("steady error (worst step)", "steady error (worst step)", "deg"),
    ("overshoot (worst step)", "overshoot (worst step)", "deg"),
    ("valve switching rate", "valve switches", "1/s"),
    ("valve switching rate at the held setpoint (final 30 % of each hold)", "valve switches at the held setpoint",
     "1/s"),
)


def render_pta_table() -> str:
    """``docs/ecu.md`` section ``ecu-pta-step``: ``pta_step`` on its default vehicle (seed 0), the SMC
    under test beside the tuned PID baseline, with each verdict's limit."""
    import tempfile

    rows = ["| number | limit | SMC | PID (tuned) |", "|---|---|---|---|"]
    with tempfile.TemporaryDirectory() as tmp:
        results = replace(PTA_STEP, plot=None).run_group(RunConfig(), Path(tmp))
    by = {r.controller: {v.name: v for v in r.verdicts} for r in results}
    for name, label, unit in PTA_TABLE_ROWS:
        v = by["smc"][name]
        rows.append(f"| {label} ({unit}) | {v.comparison} {v.limit:g} | {v.measured:.3g} | "
                    f"{by['pid'][name].measured:.3g} |")
    def failed(result: RunResult) -> str:
        names = [v.name for v in result.verdicts if not v.passed]
        return "passes every verdict" if not names else "fails " + "; ".join(f"*{n}*" for n in names)

    return "\n".join(rows) + (f"\n\nOn this vehicle the SMC {failed(results[0])}; the PID "
                               f"{failed(results[1])}.\n")
