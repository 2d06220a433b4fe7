"""Fault scenarios: a silenced ECU, corrupted and lost sensor frames, a babbling node.

What a fault must lead to (architecture.md, "Safe states"): a plant with no
valid command for 3 cycle times holds its safe command (ETC 0 V: the spring
returns the plate to limp-home; pneumatic VENT: the throttle closes); an ECU
with invalid sensor input sends its safe command and reports FALLBACK with
the fault flag in ``ECU_Status``; both recover when the frames are good again.

Limits: *time to safe state* <= 3 cycle times + the plant's own response,
which is computed from the plant model (:func:`etc_return_s`,
:func:`pta_vent_s`: the open-loop response to the safe command from the angle
held before the fault) plus the sampling of the signal that shows it;
*recovery* <= 3 cycle times + the loop's settle-time target after the fault
ends; *no frame lost*: every gap in a message's counter or timing lies inside
its fault window, and messages no fault touches have none.

Fault windows are found in the log (the gap in ``ETC_Cmd``, the frames
failing their CRC), the scenario's fault specification only says where to
look.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import replace
from pathlib import Path

import numpy as np

from canhil.faults import Corrupt, Drop, Silence, parse_faults
from canhil.node import NS_PER_S, Node
from canhil.scenario import RunConfig, Scenario, Verdict, register
from hil_tests import etc_scenarios as etc
from hil_tests import pta_scenarios as pta
from hil_tests.common import (
    TIMEOUT_CYCLES,
    bus_verdicts,
    ecu_fallback_intervals,
    fault_plan,
    faulted_messages,
    first_after,
    fused_throttle,
    log_of,
    route_params,
    setpoint_steps,
    settled_from,
)
from hil_tests.logdata import LogData
from hil_tests.tester import steps
from plant_emulator import VENT, ElectronicThrottle, EtcParams, PneumaticActuator, PtaParams, with_overrides

TRUTH_PERIOD_S = 0.010
"""``Plant_TruthThrottle`` comes every 10 ms: a flag in it is seen up to one period late."""
LIMP_HOME_BAND_DEG = 0.5
SENSOR_SLACK_S = 0.002
"""Slack on a limit read from ``ETC_Sensor``: the 1 ms sampling plus the sensor noise at the band's edge."""
QUIET_AFTER_S = 0.030
"""FALLBACK may still be reported this long after a fault window (status period + recovery frames)."""


# -- plant references: the open-loop response to the safe command ------------------------

def etc_return_s(params: EtcParams, angle_deg: float, hold_voltage: float = 0.0,
                 band_deg: float = LIMP_HOME_BAND_DEG, horizon_s: float = 3.0) -> float:
    """Time the throttle held at ``angle_deg`` takes to reach limp-home +- ``band_deg`` once the voltage is 0.

    The plant's own model (:class:`~plant_emulator.ElectronicThrottle`) with
    the run's parameters: at rest at ``angle_deg``, ``hold_voltage`` (the last
    command before the fault) for 20 ms so that the motor current is the
    holding current, then 0 V, stepped at 0.1 ms: the "plant's response" of
    the safe-state limit, current decay included.
    """
    plant = ElectronicThrottle(replace(params, initial_angle_deg=angle_deg))
    limp = params.limp_home_angle_deg
    step_ns = 100_000
    t0 = 20_000_000
    plant.set_voltage(hold_voltage)
    plant.advance_to(t0)
    plant.set_voltage(0.0)
    for k in range(1, round(horizon_s * NS_PER_S / step_ns) + 1):
        plant.advance_to(t0 + k * step_ns)
        if abs(plant.angle_deg - limp) <= band_deg:
            return k * step_ns / NS_PER_S
    return math.inf


def pta_vent_s(params: PtaParams, angle_deg: float, closed_within_deg: float = 1.0,
               horizon_s: float = 3.0) -> float:
    """Time the pneumatic throttle at rest at ``angle_deg`` takes to close (within ``closed_within_deg``
    of the lower stop) under VENT, from the plant's own model."""
    plant = PneumaticActuator(replace(params, initial_angle_deg=angle_deg))
    stop = params.lower_stop_deg
    plant.set_valve(VENT)
    step_ns = 1_000_000
    for k in range(1, round(horizon_s * NS_PER_S / step_ns) + 1):
        plant.advance_to(k * step_ns)
        if plant.angle_deg <= stop + closed_within_deg:
            return k * step_ns / NS_PER_S
    return math.inf


# -- log helpers -----------------------------------------------------------------

def gap_cycles(config: RunConfig) -> float:
    """A gap longer than this many cycles is a lost frame: 1.5 in virtual time; in real time, where the
    operating system delays frames by a cycle now and then, only a timeout (3 cycles) counts."""
    return float(TIMEOUT_CYCLES) if config.realtime else 1.5


REALTIME_STRAY_GAPS = 2
"""Gaps outside the fault windows tolerated in real time, where a process now and then loses the CPU
for a few milliseconds (virtual time: none)."""


def stray_gaps_allowed(config: RunConfig) -> int:
    return REALTIME_STRAY_GAPS if config.realtime else 0


def gaps(t: np.ndarray, longer_than: float) -> list[tuple[float, float]]:
    """``(last frame before, first frame after)`` of every gap longer than ``longer_than``."""
    if t.size < 2:
        return []
    d = np.diff(t)
    idx = np.nonzero(d > longer_than)[0]
    return [(float(t[i]), float(t[i + 1])) for i in idx]


def all_frame_times(log: LogData, message: str) -> np.ndarray:
    """Times of every frame of ``message`` in the log, good or failing its E2E check."""
    m = log[message]
    return np.sort(np.concatenate([m.t, m.error_t]))


def silence_gap(log: LogData, message: str, cycle: float, window: tuple[float, float]) -> tuple[float, float]:
    """The gap a silence window leaves in ``message``: (last frame before, first frame after)."""
    candidates = [g for g in gaps(log[message].t, TIMEOUT_CYCLES * cycle)
                  if g[0] < window[1] and g[1] > window[0]]
    if not candidates:
        return math.nan, math.nan
    return max(candidates, key=lambda g: g[1] - g[0])


def safe_state_times(log: LogData, t_last: float, t_resume: float) -> tuple[float, float]:
    """First ``SafeState = 1`` frame after ``t_last`` and first ``SafeState = 0`` after ``t_resume``."""
    truth = log["Plant_TruthThrottle"]
    if truth.t.size == 0:
        return math.inf, math.inf
    flag = truth["SafeState"]
    return (first_after(truth.t, t_last, flag > 0.5), first_after(truth.t, t_resume, flag < 0.5))


def command_before(log: LogData, at: float, message: str = "ETC_Cmd", signal: str = "MotorVoltage") -> float:
    cmd = log[message]
    i = int(np.searchsorted(cmd.t, at, side="right")) - 1
    return float(cmd[signal][max(i, 0)]) if cmd.t.size else 0.0


def angle_before(log: LogData, at: float) -> float:
    truth = log["Plant_TruthThrottle"]
    i = int(np.searchsorted(truth.t, at)) - 1
    return float(truth["PlateAngle"][max(i, 0)]) if truth.t.size else math.nan


def setpoint_at(log: LogData, at: float) -> float:
    return float(log.sample("Driver_Cmd", "ThrottleSetpoint", np.array([at]))[0])


def zero_command_after(log: LogData, at: float, message: str = "ETC_Cmd", signal: str = "MotorVoltage") -> float:
    cmd = log[message]
    if cmd.t.size == 0:
        return math.inf
    return first_after(cmd.t, at, np.abs(cmd[signal]) < 1e-3)


def status_after(log: LogData, at: float, flag: str) -> float:
    """First ``ECU_Status`` after ``at`` reporting FALLBACK with ``flag`` set."""
    st = log["ECU_Status"]
    if st.t.size == 0:
        return math.inf
    return first_after(st.t, at, (st["Mode"] == 2) & (st[flag] > 0.5))


def fallback_outside(log: LogData, windows: Sequence[tuple[float, float]]) -> int:
    """``ECU_Status`` frames reporting FALLBACK outside the fault windows (plus :data:`QUIET_AFTER_S`)."""
    st = log["ECU_Status"]
    if st.t.size == 0:
        return 0
    fb = st["Mode"] == 2
    inside = np.zeros(st.t.size, dtype=bool)
    for a, b in windows:
        inside |= (st.t >= a) & (st.t <= b + QUIET_AFTER_S)
    return int(np.count_nonzero(fb & ~inside))


def _etc_params(config: RunConfig) -> EtcParams:
    p = route_params("etc", config.params, scenario_names=(etc.FRICTION_SCALE,))
    params = with_overrides(EtcParams(), p.plant)
    k = p.scenario.get(etc.FRICTION_SCALE, 1.0)
    return with_overrides(params, {"coulomb_friction_nm": k * params.coulomb_friction_nm,
                                   "static_friction_nm": k * params.static_friction_nm})


def _pta_params(config: RunConfig) -> PtaParams:
    return with_overrides(PtaParams(), route_params("pta", config.params).plant)


def _window(spec: str, config: RunConfig, kind: type, index: int = 0) -> tuple[float, float]:
    plan = parse_faults(spec, config.net())
    w = plan.of(kind)[index].window
    return w.start_ns / NS_PER_S, (w.end_ns or 1 << 62) / NS_PER_S


# -- etc_cmd_timeout ------------------------------------------------------------------

CMD_TIMEOUT_FAULTS = "silence:node=ECU,start=0.3,end=0.7"
HOLD_DEG = 30.0


def build_cmd_timeout(config: RunConfig) -> list[Node]:
    return etc.etc_nodes(config, steps([0.0, 0.05], [etc.LIMP_HOME_DEG, HOLD_DEG]))


def silenced_ecu_verdicts(log: LogData, config: RunConfig, *, loop: str, spec: str, cycle: float,
                          command: str, response_s: float, response_label: str, settle_band: float,
                          settle_limit: float, reached: np.ndarray, reached_t: np.ndarray,
                          loop_messages: Sequence[str]) -> tuple[list[Verdict], dict[str, float]]:
    """The verdicts of a silenced ECU: the plant's safe state, its response, recovery, frames."""
    window = _window(spec, config, Silence)
    t_last, t_resume = silence_gap(log, command, cycle, window)
    safe_on, safe_off = safe_state_times(log, t_last, t_resume)
    at_safe = first_after(reached_t, t_last, reached)
    t_sensor, position = (fused_throttle(log) if loop == "etc" else
                          (log["PTA_Sensor"].t, log["PTA_Sensor"]["ThrottleAngle"]))
    target = setpoint_at(log, t_resume)
    settled = settled_from(t_sensor, position, target, settle_band, t_resume, log.duration)
    gap = t_resume - t_last
    silence = window[1] - window[0]
    other_gaps = [g for g in gaps(log[command].t, gap_cycles(config) * cycle)
                  if not (g[0] < window[1] and g[1] > window[0])]
    rt = config.realtime
    verdicts = [
        Verdict("plant SafeState after the last command", safe_on - t_last, "<=",
                TIMEOUT_CYCLES * cycle + TRUTH_PERIOD_S + 0.001, "s"),
        Verdict(f"{response_label}", at_safe - t_last, "<=",
                TIMEOUT_CYCLES * cycle + response_s + (SENSOR_SLACK_S if loop == "etc" else PTA_CYCLE_S), "s"),
        Verdict("plant SafeState cleared after resuming", safe_off - t_resume, "<=",
                2 * cycle + TRUTH_PERIOD_S + 0.001, "s"),
        Verdict("recovery: settled at the setpoint", settled - t_resume, "<=",
                TIMEOUT_CYCLES * cycle + settle_limit + (0.03 if rt else 0.0), "s"),
        Verdict(f"{command} gap minus the silence window", abs(gap - silence), "<=", 2 * cycle, "s"),
        Verdict(f"{command} gaps > {gap_cycles(config):g} cycles outside the silence", len(other_gaps), "<=",
                stray_gaps_allowed(config)),
    ]
    plan = fault_plan(spec, config)
    bus, bus_m = bus_verdicts(log, config, loop_messages, faulted=faulted_messages(plan, config))
    metrics = {"last_command_s": t_last, "resume_s": t_resume, "plant_response_ref_s": response_s,
               "safe_state_on_s": safe_on, "safe_state_off_s": safe_off, "settled_s": settled}
    return [*verdicts, *bus], {**metrics, **bus_m}


def judge_cmd_timeout(log_path: Path, config: RunConfig) -> tuple[list[Verdict], dict[str, float]]:
    log = log_of(log_path, config)
    cycle = etc.etc_period_s(config)
    window = _window(CMD_TIMEOUT_FAULTS, config, Silence)
    params = _etc_params(config)
    t_last = silence_gap(log, "ETC_Cmd", cycle, window)[0]
    response = etc_return_s(params, angle_before(log, t_last), command_before(log, t_last))
    t_s, fused = fused_throttle(log)
    limp = params.limp_home_angle_deg
    return silenced_ecu_verdicts(
        log, config, loop="etc", spec=CMD_TIMEOUT_FAULTS, cycle=cycle, command="ETC_Cmd",
        response_s=response, response_label="plate at limp-home +-0.5 deg", settle_band=etc.SETTLE_BAND_DEG,
        settle_limit=etc.SETTLE_LIMIT_S, reached=np.abs(fused - limp) <= LIMP_HOME_BAND_DEG, reached_t=t_s,
        loop_messages=etc.LOOP_MESSAGES)


ETC_CMD_TIMEOUT = register(Scenario(
    name="etc_cmd_timeout",
    description="ECU silenced 0.3-0.7 s while holding 30 deg: the plant times out after 3 cycles, 0 V returns "
                "the plate to limp-home in the plant's own time, the loop recovers within 3 cycles + 120 ms",
    duration_s=1.0,
    build=build_cmd_timeout,
    judge=judge_cmd_timeout,
    controllers=etc.CONTROLLERS,
    faults=CMD_TIMEOUT_FAULTS,
    plot=etc.plot_throttle("etc_cmd_timeout"),
))


# -- etc_sensor_fault ---------------------------------------------------------------

SENSOR_FAULTS = ("corrupt:id=ETC_Sensor,p=1,start=0.25,end=0.6;"
                 "corrupt:id=ETC_Sensor,p=0.3,start=0.8,end=0.9;"
                 "drop:id=ETC_Sensor,start=1.1,end=1.15")
SENSOR_DURATION_S = 1.4


def build_sensor_fault(config: RunConfig) -> list[Node]:
    return etc.etc_nodes(config, steps([0.0, 0.05], [etc.LIMP_HOME_DEG, HOLD_DEG]))


def judge_sensor_fault(log_path: Path, config: RunConfig) -> tuple[list[Verdict], dict[str, float]]:
    log = log_of(log_path, config)
    cycle = etc.etc_period_s(config)
    params = _etc_params(config)
    limp = params.limp_home_angle_deg
    burst = _window(SENSOR_FAULTS, config, Corrupt, 0)
    sparse = _window(SENSOR_FAULTS, config, Corrupt, 1)
    drop = _window(SENSOR_FAULTS, config, Drop, 0)
    bad = log["ETC_Sensor"].error_t
    t_s, fused = fused_throttle(log)
    end = log.duration
    rt = config.realtime
    recover_limit = TIMEOUT_CYCLES * cycle + etc.SETTLE_LIMIT_S + (0.03 if rt else 0.0)
    metrics: dict[str, float] = {"corrupted_frames": float(bad.size)}
    verdicts: list[Verdict] = []

    # the burst: every sensor frame corrupted for 350 ms
    in_burst = bad[(bad >= burst[0] - 0.002) & (bad < burst[1] + 0.002)]
    a0 = float(in_burst[0]) if in_burst.size else math.nan
    a1 = float(in_burst[-1]) + cycle if in_burst.size else math.nan
    response = etc_return_s(params, angle_before(log, a0), command_before(log, a0))
    metrics["plant_response_ref_s"] = response
    # the sensor frames are what is corrupted: the truth (10 ms) shows the plate
    truth = log["Plant_TruthThrottle"]
    at_limp = first_after(truth.t, a0, np.abs(truth["PlateAngle"] - limp) <= LIMP_HOME_BAND_DEG)
    verdicts += [
        Verdict("burst: ECU 0 V after the first bad frame", zero_command_after(log, a0) - a0,
                "<=", TIMEOUT_CYCLES * cycle, "s"),
        Verdict("burst: FALLBACK + FaultCrc reported", status_after(log, a0, "FaultCrc") - a0, "<=",
                TIMEOUT_CYCLES * cycle + TRUTH_PERIOD_S, "s"),
        Verdict("burst: plate at limp-home +-0.5 deg", at_limp - a0, "<=",
                TIMEOUT_CYCLES * cycle + response + TRUTH_PERIOD_S, "s"),
        Verdict("burst: recovery, settled at the setpoint",
                settled_from(t_s, fused, setpoint_at(log, a1), etc.SETTLE_BAND_DEG, a1, sparse[0]) - a1,
                "<=", recover_limit, "s"),
    ]

    # intermittent: 30 % of the frames corrupted for 100 ms
    in_sparse = bad[(bad >= sparse[0] - 0.002) & (bad < sparse[1] + 0.002)]
    worst = max((zero_command_after(log, float(b)) - float(b) for b in in_sparse), default=math.nan)
    b1 = float(in_sparse[-1]) + cycle if in_sparse.size else math.nan
    verdicts += [
        Verdict("intermittent: ECU 0 V after a bad frame (worst)", worst, "<=",
                TIMEOUT_CYCLES * cycle, "s"),
        Verdict("intermittent: recovery, settled at the setpoint",
                settled_from(t_s, fused, setpoint_at(log, b1), etc.SETTLE_BAND_DEG, b1, drop[0]) - b1,
                "<=", recover_limit, "s"),
    ]
    metrics["intermittent_corrupted_frames"] = float(in_sparse.size)

    # the drop: no sensor frame for 50 ms
    frames = all_frame_times(log, "ETC_Sensor")
    drop_gaps = [g for g in gaps(frames, 1.5 * cycle) if g[0] < drop[1] and g[1] > drop[0]]
    c0, c1 = max(drop_gaps, key=lambda g: g[1] - g[0]) if drop_gaps else (math.nan, math.nan)
    verdicts += [
        Verdict("drop: ECU 0 V after the last sensor frame", zero_command_after(log, c0) - c0, "<=",
                (TIMEOUT_CYCLES + 1) * cycle, "s"),
        Verdict("drop: FALLBACK + FaultTimeout reported", status_after(log, c0, "FaultTimeout") - c0, "<=",
                (TIMEOUT_CYCLES + 1) * cycle + TRUTH_PERIOD_S, "s"),
        Verdict("drop: recovery, settled at the setpoint",
                settled_from(t_s, fused, setpoint_at(log, c1), etc.SETTLE_BAND_DEG, c1, end) - c1,
                "<=", recover_limit, "s"),
    ]

    # frames: gaps only in the drop window, FALLBACK only in the fault windows
    stray = [g for g in gaps(frames, gap_cycles(config) * cycle) if not (g[0] < drop[1] and g[1] > drop[0])]
    verdicts += [
        Verdict(f"ETC_Sensor gaps > {gap_cycles(config):g} cycles outside the drop window", len(stray), "<=",
                stray_gaps_allowed(config)),
        Verdict("FALLBACK reported outside the fault windows",
                fallback_outside(log, [(a0, a1), (sparse[0], b1), (c0, c1)]), "<=", 0),
    ]
    plan = fault_plan(SENSOR_FAULTS, config)
    bus, bus_m = bus_verdicts(log, config, etc.LOOP_MESSAGES, faulted=faulted_messages(plan, config))
    metrics["fallback_intervals"] = float(len(ecu_fallback_intervals(log)))
    return [*verdicts, *bus], {**metrics, **bus_m}


ETC_SENSOR_FAULT = register(Scenario(
    name="etc_sensor_fault",
    description="ETC_Sensor corrupted (all frames 0.25-0.6 s, 30 % 0.8-0.9 s) and dropped (1.1-1.15 s): the ECU "
                "sends 0 V within 3 cycles, reports FALLBACK with FaultCrc / FaultTimeout, recovers each time",
    duration_s=SENSOR_DURATION_S,
    build=build_sensor_fault,
    judge=judge_sensor_fault,
    controllers=etc.CONTROLLERS,
    faults=SENSOR_FAULTS,
    plot=etc.plot_throttle("etc_sensor_fault"),
))


# -- pta_timeout ---------------------------------------------------------------------

PTA_TIMEOUT_FAULTS = "silence:node=ECU,start=1.0,end=1.6"
PTA_HOLD_DEG = 50.0
PTA_CYCLE_S = 0.010


def build_pta_timeout(config: RunConfig) -> list[Node]:
    return pta.pta_nodes(config, steps([0.0, 0.05], [pta.CLOSED_DEG, PTA_HOLD_DEG]))


def judge_pta_timeout(log_path: Path, config: RunConfig) -> tuple[list[Verdict], dict[str, float]]:
    log = log_of(log_path, config)
    cycle = float(config.params.get("ecu_period_s", PTA_CYCLE_S))
    window = _window(PTA_TIMEOUT_FAULTS, config, Silence)
    params = _pta_params(config)
    t_last = silence_gap(log, "PTA_ValveCmd", cycle, window)[0]
    response = pta_vent_s(params, angle_before(log, t_last))
    sensor = log["PTA_Sensor"]
    stop = params.lower_stop_deg
    closed = sensor["ThrottleAngle"] <= stop + 1.0 + 0.6 if sensor.t.size else np.zeros(0, dtype=bool)
    return silenced_ecu_verdicts(
        log, config, loop="pta", spec=PTA_TIMEOUT_FAULTS, cycle=cycle, command="PTA_ValveCmd",
        response_s=response, response_label="throttle closed (1 deg from the stop)",
        settle_band=pta.SETTLE_BAND_DEG, settle_limit=pta.SETTLE_LIMIT_S, reached=closed, reached_t=sensor.t,
        loop_messages=pta.LOOP_MESSAGES)


PTA_TIMEOUT = register(Scenario(
    name="pta_timeout",
    description="pneumatic loop, ECU silenced 1.0-1.6 s while holding 50 deg: the plant VENTs after 3 cycles, "
                "the throttle closes in the plant's own time, the loop recovers within 3 cycles + 0.4 s",
    duration_s=2.4,
    build=build_pta_timeout,
    judge=judge_pta_timeout,
    controllers=pta.CONTROLLERS,
    faults=PTA_TIMEOUT_FAULTS,
    plot=pta.plot_pta("pta_timeout"),
))


# -- bus_stress ---------------------------------------------------------------------------

DROP_RATE = 0.05
BABBLE = (0.80, 0.82)
STRESS_FAULTS = f"drop:p={DROP_RATE};babble:id=0x001,start={BABBLE[0]},end={BABBLE[1]}"
STRESS_TIMES = (0.0, 0.05, 0.35, 0.6, 1.0)
STRESS_ANGLES = (etc.LIMP_HOME_DEG, 40.0, 60.0, 30.0, 45.0)
STRESS_DURATION_S = 1.3
LOST_SHARE_TOLERANCE_PCT = 1.5
"""|lost share - drop rate|: about 4 binomial standard deviations for the ~3000 frames of a run."""


def build_stress(config: RunConfig) -> list[Node]:
    return etc.etc_nodes(config, steps(STRESS_TIMES, STRESS_ANGLES))


def judge_stress(log_path: Path, config: RunConfig) -> tuple[list[Verdict], dict[str, float]]:
    log = log_of(log_path, config)
    cycle = etc.etc_period_s(config)
    clean_steps = [s for s in setpoint_steps(log) if s.t_end <= BABBLE[0] or s.t >= BABBLE[1] + 0.2]
    step_v, step_m = etc.step_verdicts(log, config, steps_=clean_steps)
    t_s, fused = fused_throttle(log)
    babbler = 0x001
    # bus occupation during the babble: the babbler's frames are the unknown ones
    unknown = log.unknown_frames
    settled = settled_from(t_s, fused, setpoint_at(log, BABBLE[1]), etc.SETTLE_BAND_DEG, BABBLE[1],
                           STRESS_TIMES[-1])
    truth = log["Plant_TruthThrottle"]
    safe_seen = int(np.count_nonzero(truth["SafeState"] > 0.5)) if truth.t.size else 0
    sent = sum(log[n].t.size + log[n].error_t.size + log[n].lost_frames for n in log.messages)
    lost = sum(log[n].lost_frames for n in log.messages)
    lost_pct = 100.0 * lost / max(sent, 1)
    verdicts = [
        *step_v,
        Verdict("babbling frames on the bus", unknown, ">=", 1),
        Verdict("plant safe state flagged during the babble", safe_seen, ">=", 1),
        Verdict("ECU FALLBACK reported during the babble", len(ecu_fallback_intervals(log)), ">=", 1),
        Verdict("recovery after the babble: settled at the setpoint", settled - BABBLE[1], "<=",
                TIMEOUT_CYCLES * cycle + etc.SETTLE_LIMIT_S, "s"),
        Verdict(f"frames lost vs the {100 * DROP_RATE:g} % drop rate: |lost % - drop %|",
                abs(lost_pct - 100 * DROP_RATE), "<=", LOST_SHARE_TOLERANCE_PCT, "%"),
    ]
    plan = fault_plan(STRESS_FAULTS, config)
    bus, bus_m = bus_verdicts(log, config, etc.LOOP_MESSAGES, faulted=faulted_messages(plan, config),
                              check_load=False)
    metrics = {**step_m, "lost_pct": lost_pct, "babble_frames": float(unknown), "babbler_id": float(babbler),
               "recovered_s": settled}
    return [*verdicts, *bus], {**metrics, **bus_m}


BUS_STRESS = register(Scenario(
    name="bus_stress",
    description="ETC loop with 5 % of all frames dropped and a babbling node holding the bus 0.80-0.82 s: "
                "steps still meet the etc_step limits, safe state and FALLBACK during the babble, recovery "
                "within 3 cycles + 120 ms (bus-level fault: virtual time only)",
    duration_s=STRESS_DURATION_S,
    build=build_stress,
    judge=judge_stress,
    controllers=etc.CONTROLLERS,
    faults=STRESS_FAULTS,
    plot=etc.plot_throttle("bus_stress"),
    realtime_ok=False,
))
