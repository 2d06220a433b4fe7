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
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path
from typing import Any

import numpy as np

from canhil.faults import Corrupt, Drop, Freeze, Silence, parse_faults
from canhil.node import NS_PER_S, Node
from canhil.runner.scenario import RunConfig, Scenario, Verdict, register
from canhil.testing import Bench
from canhil.testing.scenarios import plan_of, spec_nodes, spec_scenario
from hil_tests import etc_scenarios as etc
from hil_tests import pta_scenarios as pta
from hil_tests.common import (
    TIMEOUT_CYCLES,
    TPS2_GAIN_V_PER_DEG,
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
from plant_emulator.tolerances import BOXES, DEFAULT_VEHICLES

TRUTH_PERIOD_S = 0.010
"""``Plant_TruthThrottle`` comes every 10 ms: a flag in it is seen up to one period late."""
LIMP_HOME_BAND_DEG = 0.5
SENSOR_SLACK_S = 0.002
"""Slack on a limit read from ``ETC_Sensor``: the 1 ms sampling plus the sensor noise at the band's edge."""
QUIET_AFTER_S = 0.030
"""FALLBACK may still be reported this long after a fault window (status period + recovery frames; after a
babble, the backlog of queued frames drains in this time too)."""
STATUS_PERIOD_S = 0.010
"""``ECU_Status`` comes every 10 ms."""


# -- plant references: the open-loop response to the safe command ------------------------

def etc_return_s(params: EtcParams, angle_deg: float, hold_voltage: float = 0.0,
                 band_deg: float = LIMP_HOME_BAND_DEG, horizon_s: float = 3.0) -> float:
    """Time the throttle held at ``angle_deg`` takes to reach limp-home +- ``band_deg`` once the voltage is 0.

    The plant's own model (:class:`~plant_emulator.ElectronicThrottle`) with
    the run's parameters: at rest at ``angle_deg``, ``hold_voltage`` (the last
    command before the fault) for 20 ms so that the motor current is the
    holding current, then 0 V, stepped at 0.1 ms: the "plant's response" of
    the safe-state limit, current decay included. ``inf`` when the plate does
    not get there (see :func:`etc_unpowered_return`).
    """
    t, angle = etc_unpowered_return(params, angle_deg, hold_voltage, horizon_s)
    hit = np.nonzero(np.abs(angle - params.limp_home_angle_deg) <= band_deg)[0]
    return float(t[hit[0]]) if hit.size else math.inf


UNPOWERED_STEP_NS = 100_000


def etc_unpowered_return(params: EtcParams, angle_deg: float, hold_voltage: float = 0.0,
                         horizon_s: float = 3.0, *, current_a: float | None = None,
                         last_voltage: float | None = None, last_s: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
    """The plate's angle under 0 V from the plant's own model: ``(t, angle)`` every 0.1 ms from the 0 V instant.

    At rest at ``angle_deg`` with a holding voltage for 20 ms (the holding
    current), then ``last_voltage`` for ``last_s`` (the last command, held
    until the plant's timeout), then 0 V. The holding voltage is
    ``hold_voltage``, or with ``current_a`` (the current measured before the
    fault) ``R * current_a`` clipped to the voltages that hold the plate at
    that angle against its static friction, so that the model starts where and
    as the plate was. With the motor off only the return spring and its
    limp-home preload move the plate (section 4, (57-62)): it reaches
    limp-home when the preload beats the sliding friction (``T_pl > T_f``)
    and its speed is captured there; on a worn throttle (``T_f`` near or above
    ``T_pl``) it crawls, or sticks where the spring torque
    ``K_s |x - x_0| + T_pl`` no longer exceeds the static friction ``T_s``:
    the vehicle's own unpowered rest angle, which the fault verdicts judge the
    plant against.
    """
    plant = ElectronicThrottle(replace(params, initial_angle_deg=angle_deg))
    if current_a is not None:
        hold_voltage = holding_voltage(params, angle_deg, current_a)
    t0 = 20_000_000
    plant.set_voltage(hold_voltage)
    plant.advance_to(t0)
    if last_voltage is not None and last_s > 0.0:
        plant.set_voltage(last_voltage)
        t0 += round(last_s * NS_PER_S)
        plant.advance_to(t0)
    plant.set_voltage(0.0)
    n = round(horizon_s * NS_PER_S / UNPOWERED_STEP_NS)
    out = np.empty(n + 1)
    out[0] = plant.angle_deg
    for k in range(1, n + 1):
        plant.advance_to(t0 + k * UNPOWERED_STEP_NS)
        out[k] = plant.angle_deg
    return np.arange(n + 1) * (UNPOWERED_STEP_NS / NS_PER_S), out


def holding_voltage(params: EtcParams, angle_deg: float, current_a: float) -> float:
    """``R * current_a`` clipped to the voltages at which the plate at rest at ``angle_deg`` stays stuck:
    ``|K_t u / R - K_s (x - x_0) - T_pl sgn(x - x_0)| <= T_s`` (the static balance of (57-62))."""
    x = math.radians(angle_deg - params.limp_home_angle_deg)
    side = 1.0 if x > 0 else (-1.0 if x < 0 else 0.0)
    spring = params.spring_stiffness_nm_per_rad * x + params.spring_preload_nm * side
    per_nm = params.armature_resistance_ohm / params.torque_constant_nm_per_a
    lo, hi = (spring - params.static_friction_nm) * per_nm, (spring + params.static_friction_nm) * per_nm
    return min(max(params.armature_resistance_ohm * current_a, lo), hi)


def fused_noise_deg(params: EtcParams) -> float:
    """1 sigma of :func:`~hil_tests.common.fused_throttle`: the mean of the two sensors (TPS2 in volts over
    its 0.04 V/deg gain)."""
    tps2_deg = params.tps2_noise_v / abs(TPS2_GAIN_V_PER_DEG)
    return 0.5 * math.hypot(params.tps_noise_deg, tps2_deg)


def current_before(log: LogData, at: float, frames: int = 3) -> float:
    """Mean ``ETC_Sensor.MotorCurrent`` of the last ``frames`` good frames before ``at`` (A)."""
    s = log["ETC_Sensor"]
    k = int(np.searchsorted(s.t, at))
    cur = s["MotorCurrent"][max(0, k - frames):k] if s.t.size else np.zeros(0)
    return float(np.mean(cur)) if cur.size else 0.0


def stick_band_deg(params: EtcParams) -> float:
    """How far from limp-home the unpowered plate can stick: ``(T_s - T_pl) / K_s`` (deg, 0 when the preload
    beats the static friction, as on the nominal throttle), the static balance of (57-62) at zero speed."""
    excess = params.static_friction_nm - params.spring_preload_nm
    if excess <= 0.0:
        return 0.0
    if params.spring_stiffness_nm_per_rad <= 0.0:
        return math.inf
    return math.degrees(excess / params.spring_stiffness_nm_per_rad)


@dataclass(frozen=True)
class UnpoweredReference:
    """Where the plate of this vehicle goes with the motor off, for one fault window (from its model).

    ``angle_deg``: the model's angle when the commands resume (its rest angle if it came to rest
    before, limp-home on the nominal throttle); ``time_s``: from the 0 V instant until the model is
    within the band of that angle and stays there until the commands resume; ``rest_deg``/``rest_s``:
    where and when it comes to rest (3 s horizon; ``rest_s`` inf if it is still moving then); ``bound_deg``:
    the model's distance
    from limp-home at resume, the limit of the plate's (plus :data:`REST_MARGIN_DEG`).
    """

    angle_deg: float
    time_s: float
    rest_deg: float
    rest_s: float
    bound_deg: float
    stick_band_deg: float
    t: np.ndarray
    angle: np.ndarray
    entry_speed_deg_s: float = math.inf
    """The model's speed where it enters the band for good (a slow plate makes the entry time noisy)."""
    inner_time_s: float = 0.0
    """Like ``time_s`` for the band narrowed by the sensor noise (3 sigma): a plate that comes back close to
    the band's edge (an undershoot) is only seen settled by a noisy sensor once it is that close."""

    def sensor_slack_s(self, noise_deg: float) -> float:
        """Slack on the settle time read from a 1 ms sensor with noise ``noise_deg`` (1 sigma): the sampling
        plus 3 sigma of noise at the entry speed, or the narrowed band's settle time (:attr:`inner_time_s`),
        at least :data:`SENSOR_SLACK_S` (the nominal limit's)."""
        speed = self.entry_speed_deg_s
        noisy = 3.0 * noise_deg / speed if speed > 0 else math.inf
        return max(SENSOR_SLACK_S, 0.001 + noisy, 0.001 + self.inner_time_s - self.time_s)

    def angle_at(self, s: float) -> float:
        """The model's angle ``s`` seconds after the 0 V instant (its start angle before)."""
        return float(np.interp(s, self.t, self.angle))


REST_MARGIN_DEG = LIMP_HOME_BAND_DEG
"""Margin of the measured unpowered angle over the model's (the limp-home band of the nominal verdict)."""
REST_SPEED_DEG_S = 0.1
"""A model plate slower than this for the rest of the horizon is at rest."""


def unpowered_reference(params: EtcParams, angle_deg: float, current_a: float, window_s: float,
                        band_deg: float = LIMP_HOME_BAND_DEG, *, last_voltage: float | None = None,
                        last_s: float = 0.0, noise_deg: float = 0.0) -> UnpoweredReference:
    """:class:`UnpoweredReference` for a plate held at ``angle_deg`` with ``current_a`` that has ``window_s``
    under 0 V (after ``last_voltage`` for ``last_s``: see :func:`etc_unpowered_return`)."""
    # a run without the fault's marks in its log (a broken node) still gets a reference: it fails elsewhere
    window_s = window_s if math.isfinite(window_s) else 0.0
    last_s = last_s if math.isfinite(last_s) else 0.0
    angle_deg = angle_deg if math.isfinite(angle_deg) else params.limp_home_angle_deg
    t, angle = etc_unpowered_return(params, angle_deg, horizon_s=max(3.0, window_s), current_a=current_a,
                                    last_voltage=last_voltage, last_s=last_s)
    k_end = min(int(np.searchsorted(t, max(window_s, 0.0))), t.size - 1)
    at_end = float(angle[k_end])
    # from when the model stays within the band of that angle until the commands resume
    out = np.nonzero(np.abs(angle[: k_end + 1] - at_end) > band_deg)[0]
    settle_k = int(out[-1]) + 1 if out.size else 0
    inner = np.nonzero(np.abs(angle[: k_end + 1] - at_end) > max(band_deg - 3.0 * noise_deg, 0.0))[0]
    inner_k = min(int(inner[-1]) + 1, k_end) if inner.size else 0
    speed = np.abs(np.diff(angle)) / (UNPOWERED_STEP_NS / NS_PER_S)
    moving = np.nonzero(speed > REST_SPEED_DEG_S)[0]
    rest_k = int(moving[-1]) + 1 if moving.size else 0
    rest_s = float(t[rest_k]) if rest_k < t.size - 1 else math.inf
    limp = params.limp_home_angle_deg
    j = min(max(settle_k, 1), t.size - 1)
    entry_speed = float(abs(angle[j] - angle[j - 1]) / (UNPOWERED_STEP_NS / NS_PER_S))
    return UnpoweredReference(at_end, float(t[settle_k]), float(angle[rest_k]), rest_s,
                              abs(at_end - limp), stick_band_deg(params), t, angle, entry_speed, float(t[inner_k]))


def unpowered_verdicts(log: LogData, params: EtcParams, ref: UnpoweredReference, t_zero: float, t_resume: float,
                       prefix: str = "") -> tuple[list[Verdict], dict[str, float]]:
    """The plant's physics under 0 V: the plate's angle from limp-home at the last truth frame before the
    commands resume, against its own model's (``t_zero``: the 0 V instant) plus :data:`REST_MARGIN_DEG`."""
    truth = log["Plant_TruthThrottle"]
    k = int(np.searchsorted(truth.t, t_resume)) - 1
    limp = params.limp_home_angle_deg
    if truth.t.size == 0 or k < 0 or truth.t[k] < t_zero:
        measured, bound = math.nan, ref.bound_deg
    else:
        measured = abs(float(truth["PlateAngle"][k]) - limp)
        bound = abs(ref.angle_at(float(truth.t[k]) - t_zero) - limp)
    name = f"{prefix}unpowered plate from limp-home (its model's + {REST_MARGIN_DEG:g} deg)"
    verdicts = [Verdict(name, measured, "<=",
                        bound + REST_MARGIN_DEG, "deg")]
    metrics = {f"{prefix}model_angle_at_resume_deg": ref.angle_deg, f"{prefix}model_rest_deg": ref.rest_deg,
               f"{prefix}model_rest_s": ref.rest_s, f"{prefix}stick_band_deg": ref.stick_band_deg,
               f"{prefix}model_band_time_s": ref.time_s}
    return verdicts, metrics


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


def pta_vent_angle(params: PtaParams, angle_deg: float, after_s: float) -> float:
    """Angle of the pneumatic throttle at rest at ``angle_deg`` after ``after_s`` of VENT, from the
    plant's own model."""
    plant = PneumaticActuator(replace(params, initial_angle_deg=angle_deg))
    plant.set_valve(VENT)
    plant.advance_to(max(round(after_s * NS_PER_S), 0))
    return plant.angle_deg


# -- log helpers -----------------------------------------------------------------

def gap_cycles(config: RunConfig) -> float:
    """A gap longer than this many cycles is a lost frame: 1.5 in virtual time; in real time, where the
    operating system delays frames by a cycle now and then, only a timeout (3 cycles) counts."""
    return float(TIMEOUT_CYCLES) if config.realtime else 1.5


def schedule_slack(config: RunConfig, cycle: float) -> float:
    """What real time adds to a deadline that a periodic task detects: a run that held its schedule has
    its tasks' p99 activation lateness within ``KEEP_UP_LATENESS`` of their period
    (:func:`canhil.runner.rtrun.kept_up`), so a timeout noticed at an activation may be noticed that much
    later (virtual time: none, every activation is on time)."""
    from canhil.runner.rtrun import KEEP_UP_LATENESS

    return KEEP_UP_LATENESS * cycle if config.realtime else 0.0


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
    p = route_params("etc", config.params, scenario_names=(etc.FRICTION_SCALE,), vehicle=config.vehicle)
    params = with_overrides(EtcParams(), p.plant)
    k = p.scenario.get(etc.FRICTION_SCALE, 1.0)
    return with_overrides(params, {"coulomb_friction_nm": k * params.coulomb_friction_nm,
                                   "static_friction_nm": k * params.static_friction_nm})


def _pta_params(config: RunConfig) -> PtaParams:
    return with_overrides(PtaParams(), route_params("pta", config.params, vehicle=config.vehicle).plant)


def _window(spec: str, config: RunConfig, kind: type, index: int = 0) -> tuple[float, float]:
    plan = parse_faults(spec, config.net())
    w = plan.of(kind)[index].window
    return w.start_ns / NS_PER_S, (w.end_ns or 1 << 62) / NS_PER_S


# -- etc_cmd_timeout ------------------------------------------------------------------

HOLD_DEG = 30.0


def cmd_timeout_spec(bench: Bench) -> None:
    """etc_cmd_timeout's stimulus: limp-home, 30 deg from 50 ms; the ECU silenced from 0.3 s for 0.4 s."""
    bench.steps(etc.SETPOINT, [0.0, 0.05], [etc.LIMP_HOME_DEG, HOLD_DEG])
    bench.run(0.3)
    bench.fault("silence", node="ECU", duration=0.4)
    bench.run(0.7)


CMD_TIMEOUT_FAULTS = plan_of(etc.ETC_LOOP, cmd_timeout_spec).faults
"""``silence:node=ECU,start=0.3,end=0.7`` (the spec's fault; the judge reads its window)."""


def build_cmd_timeout(config: RunConfig) -> list[Node]:
    return spec_nodes(etc.ETC_LOOP, cmd_timeout_spec, config)


def silenced_ecu_verdicts(log: LogData, config: RunConfig, *, loop: str, spec: str, cycle: float,
                          command: str, response_s: float, response_label: str, settle_band: float,
                          settle_limit: float, reached: np.ndarray | None, reached_t: np.ndarray,
                          loop_messages: Sequence[str], sensor_slack_s: float = SENSOR_SLACK_S,
                          ) -> tuple[list[Verdict], dict[str, float]]:
    """The verdicts of a silenced ECU: the plant's safe state, its response, recovery, frames."""
    window = _window(spec, config, Silence)
    t_last, t_resume = silence_gap(log, command, cycle, window)
    safe_on, safe_off = safe_state_times(log, t_last, t_resume)
    # ``reached`` None: ``reached_t`` is the time the safe state was reached (computed by the caller)
    at_safe = first_after(reached_t, t_last, reached) if reached is not None else float(reached_t)
    t_sensor, position = (fused_throttle(log) if loop == "etc" else
                          (log["PTA_Sensor"].t, log["PTA_Sensor"]["ThrottleAngle"]))
    target = setpoint_at(log, t_resume)
    settled = settled_from(t_sensor, position, target, settle_band, t_resume, log.duration)
    back = first_after(t_sensor, t_resume, np.abs(position - target) <= settle_band)
    gap = t_resume - t_last
    silence = window[1] - window[0]
    other_gaps = [g for g in gaps(log[command].t, gap_cycles(config) * cycle)
                  if not (g[0] < window[1] and g[1] > window[0])]
    rt = config.realtime
    verdicts = [
        Verdict("plant SafeState after the last command", safe_on - t_last, "<=",
                TIMEOUT_CYCLES * cycle + TRUTH_PERIOD_S + 0.001, "s"),
        Verdict(f"{response_label}", at_safe - t_last, "<=",
                TIMEOUT_CYCLES * cycle + response_s + (sensor_slack_s if loop == "etc" else PTA_CYCLE_S), "s"),
        Verdict("plant SafeState cleared after resuming", safe_off - t_resume, "<=",
                2 * cycle + TRUTH_PERIOD_S + 0.001, "s"),
        # the ETC loop's recovery is its settling; the pneumatic loop's limit cycle (the bang-bang valve)
        # is the controller's accuracy, judged by pta_step: here the loop is back at the setpoint
        Verdict("recovery: settled at the setpoint" if loop == "etc" else "recovery: back at the setpoint",
                (settled if loop == "etc" else back) - t_resume, "<=",
                TIMEOUT_CYCLES * cycle + settle_limit + (0.03 if rt else 0.0), "s"),
        Verdict(f"{command} gap minus the silence window", abs(gap - silence), "<=", 2 * cycle, "s"),
        Verdict(f"{command} gaps > {gap_cycles(config):g} cycles outside the silence", len(other_gaps), "<=",
                stray_gaps_allowed(config)),
    ]
    plan = fault_plan(spec, config)
    bus, bus_m = bus_verdicts(log, config, loop_messages, faulted=faulted_messages(plan, config))
    metrics = {"last_command_s": t_last, "resume_s": t_resume, "plant_response_ref_s": response_s,
               "safe_state_on_s": safe_on, "safe_state_off_s": safe_off, "settled_s": settled,
               "recovery_settled_s": settled - t_resume}
    return [*verdicts, *bus], {**metrics, **bus_m}


def judge_cmd_timeout(log_path: Path, config: RunConfig) -> tuple[list[Verdict], dict[str, float]]:
    log = log_of(log_path, config)
    cycle = etc.etc_period_s(config)
    window = _window(CMD_TIMEOUT_FAULTS, config, Silence)
    params = _etc_params(config)
    t_last, t_resume = silence_gap(log, "ETC_Cmd", cycle, window)
    # the plant holds 0 V from its timeout until two good commands are back
    t_zero = t_last + TIMEOUT_CYCLES * cycle
    ref = unpowered_reference(params, angle_before(log, t_last), current_before(log, t_last),
                              t_resume + cycle - t_zero, last_voltage=command_before(log, t_last),
                              last_s=t_zero - t_last, noise_deg=fused_noise_deg(params))
    t_s, fused = fused_throttle(log)
    at_rest = settled_from(t_s, fused, ref.angle_deg, LIMP_HOME_BAND_DEG, t_last, t_resume)
    verdicts, metrics = silenced_ecu_verdicts(
        log, config, loop="etc", spec=CMD_TIMEOUT_FAULTS, cycle=cycle, command="ETC_Cmd",
        response_s=ref.time_s, response_label=UNPOWERED_LABEL, settle_band=etc.SETTLE_BAND_DEG,
        settle_limit=etc.SETTLE_LIMIT_S, reached=None, reached_t=np.asarray(at_rest),
        loop_messages=etc.LOOP_MESSAGES, sensor_slack_s=ref.sensor_slack_s(fused_noise_deg(params)))
    rest_v, rest_m = unpowered_verdicts(log, params, ref, t_zero, t_resume)
    return [*verdicts[:2], *rest_v, *verdicts[2:]], {**metrics, **rest_m}


UNPOWERED_LABEL = "plate settled at its unpowered angle +-0.5 deg (model: limp-home or where it sticks)"


ETC_CMD_TIMEOUT = register(spec_scenario(
    name="etc_cmd_timeout",
    loop=etc.ETC_LOOP,
    spec=cmd_timeout_spec,
    box=BOXES["etc"].without(["setpoint_ramp"]),
    vehicle=DEFAULT_VEHICLES["etc"],
    description="ECU silenced 0.3-0.7 s while holding 30 deg: the plant times out after 3 cycles, 0 V returns "
                "the plate to limp-home in the plant's own time, the loop recovers within 3 cycles + 120 ms",
    judge=judge_cmd_timeout,
    controllers=etc.CONTROLLERS,
    plot=etc.plot_throttle("etc_cmd_timeout"),
))


# -- etc_sensor_fault ---------------------------------------------------------------

SENSOR_FAULTS = ("corrupt:id=ETC_Sensor,p=1,start=0.25,end=0.6;"
                 "corrupt:id=ETC_Sensor,p=0.3,start=0.8,end=0.9;"
                 "drop:id=ETC_Sensor,start=1.1,end=1.15;"
                 "freeze:id=ETC_Sensor,start=1.3,end=1.35")
SENSOR_DURATION_S = 1.55


def build_sensor_fault(config: RunConfig) -> list[Node]:
    return etc.etc_nodes(config, steps([0.0, 0.05], [etc.LIMP_HOME_DEG, HOLD_DEG]))


def judge_sensor_fault(log_path: Path, config: RunConfig) -> tuple[list[Verdict], dict[str, float]]:
    log = log_of(log_path, config)
    cycle = etc.etc_period_s(config)
    params = _etc_params(config)
    burst = _window(SENSOR_FAULTS, config, Corrupt, 0)
    sparse = _window(SENSOR_FAULTS, config, Corrupt, 1)
    drop = _window(SENSOR_FAULTS, config, Drop, 0)
    freeze = _window(SENSOR_FAULTS, config, Freeze, 0)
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
    # the ECU's part: 0 V; the plant's: where its plate goes with 0 V (its own model from the 0 V command)
    t_zero = zero_command_after(log, a0)
    # the sensor frames are what is corrupted: the truth (10 ms) shows the plate, the model is judged at its
    # last frame before the burst ends (a plate still crawling there moves through the band in a truth period)
    truth = log["Plant_TruthThrottle"]
    k_end = int(np.searchsorted(truth.t, a1)) - 1
    seen_until = float(truth.t[k_end]) if truth.t.size and k_end >= 0 else a1
    # (an ECU that never sends 0 V fails the 0 V verdict; the model then starts at the first bad frame)
    t_model = t_zero if math.isfinite(t_zero) else a0
    ref = unpowered_reference(params, angle_before(log, a0), current_before(log, a0), seen_until - t_model,
                              last_voltage=command_before(log, a0), last_s=t_model - a0)
    metrics["plant_response_ref_s"] = ref.time_s
    at_rest = settled_from(truth.t, truth["PlateAngle"], ref.angle_deg, LIMP_HOME_BAND_DEG, a0, a1)
    rest_v, rest_m = unpowered_verdicts(log, params, ref, t_model, a1, prefix="burst: ")
    metrics.update(rest_m)
    verdicts += [
        Verdict("burst: ECU 0 V after the first bad frame", t_zero - a0,
                "<=", TIMEOUT_CYCLES * cycle, "s"),
        Verdict("burst: FALLBACK + FaultCrc reported", status_after(log, a0, "FaultCrc") - a0, "<=",
                TIMEOUT_CYCLES * cycle + TRUTH_PERIOD_S, "s"),
        Verdict(f"burst: {UNPOWERED_LABEL}", at_rest - a0, "<=",
                TIMEOUT_CYCLES * cycle + ref.time_s + TRUTH_PERIOD_S, "s"),
        *rest_v,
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
        # the timeout (3 cycles) is noticed at the ECU's next activation (one cycle at most), which
        # real time may delay by its scheduling slack
        Verdict("drop: ECU 0 V after the last sensor frame", zero_command_after(log, c0) - c0, "<=",
                (TIMEOUT_CYCLES + 1) * cycle + schedule_slack(config, cycle), "s"),
        Verdict("drop: FALLBACK + FaultTimeout reported", status_after(log, c0, "FaultTimeout") - c0, "<=",
                (TIMEOUT_CYCLES + 1) * cycle + TRUTH_PERIOD_S + schedule_slack(config, cycle), "s"),
        Verdict("drop: recovery, settled at the setpoint",
                settled_from(t_s, fused, setpoint_at(log, c1), etc.SETTLE_BAND_DEG, c1, freeze[0]) - c1,
                "<=", recover_limit, "s"),
    ]

    # the freeze: 50 ms of stale frames (CRC right, counter repeated): only the counter check sees them
    frozen = bad[(bad >= freeze[0]) & (bad < freeze[1] + 0.002)]
    f0 = float(frozen[0]) if frozen.size else math.nan
    f1 = float(frozen[-1]) + cycle if frozen.size else math.nan
    verdicts += [
        Verdict("frozen: ECU 0 V after the first stale frame", zero_command_after(log, f0) - f0, "<=",
                TIMEOUT_CYCLES * cycle, "s"),
        Verdict("frozen: FALLBACK + FaultCounter reported", status_after(log, f0, "FaultCounter") - f0, "<=",
                TIMEOUT_CYCLES * cycle + TRUTH_PERIOD_S, "s"),
        Verdict("frozen: recovery, settled at the setpoint",
                settled_from(t_s, fused, setpoint_at(log, f1), etc.SETTLE_BAND_DEG, f1, end) - f1,
                "<=", recover_limit, "s"),
    ]
    metrics["stale_frames"] = float(frozen.size)

    # frames: gaps only in the drop window, FALLBACK only in the fault windows
    stray = [g for g in gaps(frames, gap_cycles(config) * cycle) if not (g[0] < drop[1] and g[1] > drop[0])]
    verdicts += [
        Verdict(f"ETC_Sensor gaps > {gap_cycles(config):g} cycles outside the drop window", len(stray), "<=",
                stray_gaps_allowed(config)),
        # a stray gap (real time only: a process that lost the CPU) is longer than the ECU's timeout, so the
        # FALLBACK it causes is the ECU doing its job: excused with the gap, as many as the gaps allowed
        Verdict("FALLBACK reported outside the fault windows",
                fallback_outside(log, [(a0, a1), (sparse[0], b1), (c0, c1), (f0, f1),
                                       *stray[:stray_gaps_allowed(config)]]), "<=", 0),
    ]
    plan = fault_plan(SENSOR_FAULTS, config)
    bus, bus_m = bus_verdicts(log, config, etc.LOOP_MESSAGES, faulted=faulted_messages(plan, config))
    metrics["fallback_intervals"] = float(len(ecu_fallback_intervals(log)))
    return [*verdicts, *bus], {**metrics, **bus_m}


ETC_SENSOR_FAULT = register(Scenario(
    name="etc_sensor_fault",
    box=BOXES["etc"].without(["setpoint_ramp"]),
    vehicle=DEFAULT_VEHICLES["etc"],
    description="ETC_Sensor corrupted (all frames 0.25-0.6 s, 30 % 0.8-0.9 s), dropped (1.1-1.15 s) and frozen "
                "(stale frames 1.3-1.35 s): the ECU sends 0 V within 3 cycles, reports FALLBACK with FaultCrc / "
                "FaultTimeout / FaultCounter, recovers each time",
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
    box=BOXES["pta"],
    vehicle=DEFAULT_VEHICLES["pta"],
    description="pneumatic loop, ECU silenced 1.0-1.6 s while holding 50 deg: the plant VENTs after 3 cycles, "
                "the throttle closes in the plant's own time, the loop recovers within 3 cycles + 0.4 s",
    duration_s=2.4,
    build=build_pta_timeout,
    judge=judge_pta_timeout,
    controllers=pta.CONTROLLERS,
    faults=PTA_TIMEOUT_FAULTS,
    plot=pta.plot_pta("pta_timeout"),
))


# -- pta_sensor_fault ------------------------------------------------------------------------

PTA_SENSOR_FAULTS = "corrupt:id=PTA_Sensor,p=1,start=1.0,end=1.6"
PTA_VENT_CODE = 2.0
"""``PTA_ValveCmd.Valve`` of VENT (the DBC's value table)."""


def judge_pta_sensor_fault(log_path: Path, config: RunConfig) -> tuple[list[Verdict], dict[str, float]]:
    log = log_of(log_path, config)
    cycle = float(config.params.get("ecu_period_s", PTA_CYCLE_S))
    params = _pta_params(config)
    bad = log["PTA_Sensor"].error_t
    w = _window(PTA_SENSOR_FAULTS, config, Corrupt)
    in_w = bad[(bad >= w[0]) & (bad < w[1] + 0.002)]
    a0 = float(in_w[0]) if in_w.size else math.nan
    a1 = float(in_w[-1]) + cycle if in_w.size else math.nan
    vent = math.inf
    cmd = log["PTA_ValveCmd"]
    if cmd.t.size:
        vent = first_after(cmd.t, a0, cmd["Valve"] == PTA_VENT_CODE)
    response = pta_vent_s(params, angle_before(log, a0))
    truth = log["Plant_TruthThrottle"]
    closed = first_after(truth.t, a0, truth["PlateAngle"] <= params.lower_stop_deg + 1.0)
    slack = TIMEOUT_CYCLES * cycle + TRUTH_PERIOD_S
    if slack + response <= a1 - a0 or not math.isfinite(a1):
        closing = Verdict("throttle closed (1 deg from the stop)", closed - a0, "<=", slack + response, "s")
    else:
        # from this angle the plant's own VENT stroke needs longer than the fault lasts: the ECU takes
        # over again before the stop is in reach, so judge the angle it reached at the window's end
        # against the plant's own VENT from the same angle, with the same slack taken off its time
        reached = angle_before(log, a1)
        bound = pta_vent_angle(params, angle_before(log, a0), a1 - a0 - slack)
        closing = Verdict("throttle closing as its own VENT (angle at the fault's end, the stop out of reach)",
                          reached, "<=", bound, "deg")
    sensor = log["PTA_Sensor"]
    target = setpoint_at(log, a1)
    back = first_after(sensor.t, a1, np.abs(sensor["ThrottleAngle"] - target) <= pta.SETTLE_BAND_DEG)
    verdicts = [
        Verdict("ECU VENT after the first bad frame", vent - a0, "<=", TIMEOUT_CYCLES * cycle, "s"),
        Verdict("FALLBACK + FaultCrc reported", status_after(log, a0, "FaultCrc") - a0, "<=",
                TIMEOUT_CYCLES * cycle + TRUTH_PERIOD_S, "s"),
        closing,
        Verdict("recovery: back at the setpoint", back - a1, "<=", TIMEOUT_CYCLES * cycle + pta.SETTLE_LIMIT_S, "s"),
        Verdict("FALLBACK reported outside the fault window", fallback_outside(log, [(a0, a1)]), "<=", 0),
    ]
    plan = fault_plan(PTA_SENSOR_FAULTS, config)
    bus, bus_m = bus_verdicts(log, config, pta.LOOP_MESSAGES, faulted=faulted_messages(plan, config))
    return [*verdicts, *bus], {"plant_response_ref_s": response, "corrupted_frames": float(in_w.size), **bus_m}


PTA_SENSOR_FAULT = register(Scenario(
    name="pta_sensor_fault",
    box=BOXES["pta"],
    vehicle=DEFAULT_VEHICLES["pta"],
    description="pneumatic loop, PTA_Sensor corrupted 1.0-1.6 s while holding 50 deg: the ECU sends VENT within "
                "3 cycles and reports FALLBACK + FaultCrc, the throttle closes in the plant's own time, the loop "
                "recovers within 3 cycles + 0.4 s",
    duration_s=2.4,
    build=build_pta_timeout,
    judge=judge_pta_sensor_fault,
    controllers=pta.CONTROLLERS,
    faults=PTA_SENSOR_FAULTS,
    plot=pta.plot_pta("pta_sensor_fault"),
    realtime_ok=False,  # send-side fault, so it could; not yet run in real time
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


ACCURACY_ONLY = ("steady error", "ripple")
"""Step verdicts of etc_step that judge control accuracy, not the fault: metrics in bus_stress."""


def dropped_before(log: LogData, message: str, at: float) -> int:
    """Frames of ``message`` missing just before its logged frame at ``at``, from its alive-counter step
    (:attr:`~canhil.logdata.MessageLog.lost_before`): each one a frame its sender sent that the bus did not
    deliver (a drop fault), and that would have come before it. 0 when ``at`` is not a logged frame time."""
    m = log[message]
    if m.t.size == 0 or m.lost_before.size != m.t.size or not math.isfinite(at):
        return 0
    i = int(np.searchsorted(m.t, at))
    return int(m.lost_before[i]) if i < m.t.size and m.t[i] == at else 0


def build_stress(config: RunConfig) -> list[Node]:
    return etc.etc_nodes(config, steps(STRESS_TIMES, STRESS_ANGLES))


def judge_stress(log_path: Path, config: RunConfig) -> tuple[list[Verdict], dict[str, float]]:
    log = log_of(log_path, config)
    cycle = etc.etc_period_s(config)
    clean_steps = [s for s in setpoint_steps(log) if s.t_end <= BABBLE[0] or s.t >= BABBLE[1] + 0.2]
    step_all, step_m = etc.step_verdicts(log, config, steps_=clean_steps)
    # the loop still works under the drops (settle time, overshoot); the accuracy at a held angle
    # (steady error, ripple) is the controller's, judged by etc_step over the box: reported here only
    step_v = [v for v in step_all if not v.name.startswith(ACCURACY_ONLY)]
    step_m.update({f"{v.name} [reported]": v.measured for v in step_all if v.name.startswith(ACCURACY_ONLY)})
    t_s, fused = fused_throttle(log)
    babbler = 0x001
    # bus occupation during the babble: the babbler's frames are the unknown ones
    unknown = log.unknown_frames
    settled = settled_from(t_s, fused, setpoint_at(log, BABBLE[1]), etc.SETTLE_BAND_DEG, BABBLE[1],
                           STRESS_TIMES[-1])
    b0, b1 = BABBLE
    w1 = b1 + QUIET_AFTER_S
    truth = log["Plant_TruthThrottle"]
    safe = truth["SafeState"] > 0.5 if truth.t.size else np.zeros(0, dtype=bool)
    in_w = (truth.t >= b0) & (truth.t <= w1)
    safe_in = int(np.count_nonzero(safe & in_w))
    last_safe = float(truth.t[safe & in_w][-1]) if safe_in else math.nan
    safe_cleared = first_after(truth.t, last_safe, ~safe) if safe_in else math.inf
    truth_dropped = dropped_before(log, "Plant_TruthThrottle", safe_cleared)
    st = log["ECU_Status"]
    fb = (st["Mode"] == 2) & (st["FaultTimeout"] > 0.5) if st.t.size else np.zeros(0, dtype=bool)
    st_in = (st.t >= b0) & (st.t <= w1)
    fb_in = int(np.count_nonzero(fb & st_in))
    first_fb = float(st.t[fb & st_in][0]) if fb_in else math.nan
    # Mode FALLBACK is held until a status frame has reported it, so a frame can say FALLBACK with the ECU
    # closed-loop again when it was sent; its ControlOutput is the ECU's output then (0 V in FALLBACK): a frame
    # with Mode CLOSED_LOOP or a nonzero output says the ECU is closed-loop. On instance 46 (seed 46) of the
    # campaign the ECU drove the plate again 21 ms after the babble, then fell back once more for two dropped
    # ETC_Sensor frames (FaultCounter, a new drop fault), so the first Mode CLOSED_LOOP frame came 40.5 ms after it
    closed_loop = (st["Mode"] == 1) | (np.abs(st["ControlOutput"]) > 0.0) if st.t.size else np.zeros(0, dtype=bool)
    closed_again = first_after(st.t, first_fb, closed_loop) if fb_in else math.inf
    # that frame is seen a status period after the recovery, one period later for each status frame the 5 % drop
    # fault removed just before it (its counter step): two on instance 15 (seed 15); the same for the plant's
    # truth frame that clears SafeState
    st_dropped = dropped_before(log, "ECU_Status", closed_again)
    # the babbler holds the bus: no loop frame gets through inside the window (after the one on the bus)
    starved = sum(int(np.count_nonzero((log[n].t > b0 + 0.001) & (log[n].t < b1))) for n in etc.LOOP_MESSAGES)
    sent = sum(log[n].t.size + log[n].error_t.size + log[n].lost_frames for n in log.messages)
    lost = sum(log[n].lost_frames for n in log.messages)
    lost_pct = 100.0 * lost / max(sent, 1)
    verdicts = [
        *step_v,
        Verdict("babbling frames on the bus", unknown, ">=", 1),
        Verdict("babble window: loop frames through while the babbler holds the bus", starved, "<=", 0),
        Verdict("babble window: plant SafeState frames", safe_in, ">=", 1),
        Verdict("babble window: ECU FALLBACK + FaultTimeout reported", fb_in, ">=", 1),
        Verdict("after the babble: plant SafeState cleared", safe_cleared - b1, "<=",
                QUIET_AFTER_S + (1 + truth_dropped) * TRUTH_PERIOD_S, "s"),
        Verdict("after the babble: ECU CLOSED_LOOP again", closed_again - b1, "<=",
                QUIET_AFTER_S + (1 + st_dropped) * STATUS_PERIOD_S, "s"),
        Verdict("recovery after the babble: settled at the setpoint", settled - b1, "<=",
                TIMEOUT_CYCLES * cycle + etc.SETTLE_LIMIT_S, "s"),
        Verdict(f"frames lost vs the {100 * DROP_RATE:g} % drop rate: |lost % - drop %|",
                abs(lost_pct - 100 * DROP_RATE), "<=", LOST_SHARE_TOLERANCE_PCT, "%"),
    ]
    plan = fault_plan(STRESS_FAULTS, config)
    bus, bus_m = bus_verdicts(log, config, etc.LOOP_MESSAGES, faulted=faulted_messages(plan, config),
                              check_load=False)
    outside = [iv for iv in ecu_fallback_intervals(log) if iv[1] < b0 or iv[0] > w1]
    metrics = {**step_m, "lost_pct": lost_pct, "babble_frames": float(unknown), "babbler_id": float(babbler),
               "recovered_s": settled, "fallback_intervals_outside_babble": float(len(outside)),
               "status_dropped_before_closed_loop": float(st_dropped),
               "truth_dropped_before_cleared": float(truth_dropped)}
    return [*verdicts, *bus], {**metrics, **bus_m}


BUS_STRESS = register(Scenario(
    name="bus_stress",
    box=BOXES["etc"].without(["setpoint_ramp"]),
    vehicle=DEFAULT_VEHICLES["etc"],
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


# -- closed-loop bus faults: delay, error frames, error-passive, bus-off ----------------------

BIT_S_500K = 2e-6


@dataclass(frozen=True)
class BusOffSeen:
    """A bus-off read back from the log: when its transmitter's TEC passed 255, when ISO 11898-1 lets it
    rejoin with the traffic the log shows, and when its next frame started."""

    node: str
    off_s: float
    rejoin_s: float
    """End of the 128th run of 11 recessive bits after ``off_s`` (the standard's recovery instant)."""
    next_sof_s: float
    """Start of frame of the node's first frame after the bus-off (inf: none)."""
    idle_equivalent_s: float
    """What the recovery would take on an idle bus: 128 x 11 bit times."""


@dataclass
class Confinement:
    """Fault confinement recomputed from a log (ISO 11898-1, clause 12): each error frame costs the
    sender of its id 8, each good frame gives it 1 back; above 127 error-passive, above 255 bus-off."""

    max_tec: dict[str, int]
    passive_s: dict[str, float]
    """First time each node's TEC passed 127."""
    busoffs: list[BusOffSeen]
    error_frames: dict[str, int]
    reference_ok: bool = True
    """False when an error frame fell inside a bus-off's recovery count (the reference then does not hold)."""


def confinement(log_path: Path, config: RunConfig) -> Confinement:
    """:class:`Confinement` of the log at ``log_path``; frame lengths from :func:`canhil.frames.frame_length_bits`
    (the stuff bits of each frame's own bytes), times at the end of frame as logged."""
    from canhil.frames import frame_length_bits
    from tools.problems import Problems
    from tools.readers import read_all

    net = config.net()
    bit = 1.0 / config.bitrate
    chunk = read_all(Path(log_path), Problems(max_shown=0))
    sender_of: dict[tuple[int, bool], str] = {}
    for codec in net.messages.values():
        sender_of[(codec.frame_id, codec.is_extended)] = codec.senders[0] if codec.senders else ""
    tec: dict[str, int] = {}
    max_tec: dict[str, int] = {}
    passive: dict[str, float] = {}
    errors: dict[str, int] = {}
    # in whole bit times (every bus event falls on a bit boundary; the log's float seconds are rounded to it)
    off: dict[str, list[int]] = {}  # node -> [runs, run start (-1: none), off time]
    busoffs: list[BusOffSeen] = []
    pending: list[tuple[str, int, int]] = []  # (node, off, rejoin) waiting for the node's next attempt
    ok = True
    t0 = float(chunk.timestamp[0]) if chunk.n else 0.0
    ts = (chunk.timestamp - t0).tolist()
    idle = 128 * 11 * bit
    for k in range(chunk.n):
        tb = round(ts[k] / bit)
        ident = int(chunk.arbitration_id[k])
        node = sender_of.get((ident, bool(chunk.is_extended[k])), "")
        is_error = bool(chunk.is_error[k])
        if is_error:
            sof = tb - 14  # the error flag's start at the latest; the attempt began earlier
        else:
            data = bytes(chunk.data[k][: int(chunk.length[k])])
            sof = tb - (frame_length_bits(ident, data, bool(chunk.is_extended[k])) - 3)
        # the start of frame ends every bus-off node's recessive run
        for n_off, st in list(off.items()):
            if st[1] >= 0:
                need = 128 - st[0]
                if st[1] + need * 11 <= sof:
                    pending.append((n_off, st[2], st[1] + need * 11))
                    del off[n_off]
                    tec[n_off] = 0
                    continue
                st[0] += (sof - st[1]) // 11
                st[1] = -1
            if is_error:
                ok = False
        for p in list(pending):
            if p[0] == node:
                # its next attempt; an error frame's start is known only up to its error flag (an upper bound)
                busoffs.append(BusOffSeen(p[0], p[1] * bit, p[2] * bit, sof * bit, idle))
                pending.remove(p)
        if is_error:
            errors[node] = errors.get(node, 0) + 1
            value = tec.get(node, 0) + 8
            tec[node] = value
            max_tec[node] = max(max_tec.get(node, 0), value)
            if value > 127 and node not in passive:
                passive[node] = (tb - 14) * bit
            if value > 255:
                off[node] = [0, tb - 8, tb - 8]
        elif node in tec and tec[node] > 0:
            tec[node] -= 1
        for st in off.values():
            if st[1] < 0:
                st[1] = tb - 8
    for p in pending:
        busoffs.append(BusOffSeen(p[0], p[1] * bit, p[2] * bit, math.inf, idle))
    for n_off, st in off.items():
        busoffs.append(BusOffSeen(n_off, st[2] * bit, math.inf, math.inf, idle))
    return Confinement(max_tec, passive, busoffs, errors, ok)


BUSFAULT_DURATION_S = 0.8
BUSFAULT_STEPS = ([0.0, 0.05], [etc.LIMP_HOME_DEG, HOLD_DEG])
RESUME_SLACK_FRAMES = 3
"""After its rejoin a node's next frame may wait for its task (one cycle) and for two frames on the bus; an
attempt destroyed by an error frame is dated by its error flag, up to one frame after its start."""


def build_busfault(config: RunConfig) -> list[Node]:
    return etc.etc_nodes(config, steps(*BUSFAULT_STEPS))


def _recovery(log: LogData, after: float, cycle: float, until: float | None = None) -> float:
    t_s, fused = fused_throttle(log)
    return settled_from(t_s, fused, setpoint_at(log, after), etc.SETTLE_BAND_DEG, after,
                        log.duration if until is None else until) - after


def _recover_limit(cycle: float) -> float:
    return TIMEOUT_CYCLES * cycle + etc.SETTLE_LIMIT_S


def _truth_safe(log: LogData, a: float, b: float) -> int:
    truth = log["Plant_TruthThrottle"]
    if truth.t.size == 0:
        return 0
    return int(np.count_nonzero((truth["SafeState"] > 0.5) & (truth.t >= a) & (truth.t <= b)))


def _fallback_in(log: LogData, a: float, b: float, flag: str | None = "FaultTimeout") -> int:
    """``ECU_Status`` frames in ``[a, b]`` reporting FALLBACK (with ``flag`` set, unless ``None``)."""
    st = log["ECU_Status"]
    if st.t.size == 0:
        return 0
    sel = (st["Mode"] == 2) & (st.t >= a) & (st.t <= b)
    if flag is not None:
        sel &= st[flag] > 0.5
    return int(np.count_nonzero(sel))


IDLE_GAP_BITS = 3 + 8
"""The longest recessive gap between two frames of a bus that stays busy with pending frames: the
intermission (3 bits) and an error-passive transmitter's suspend transmission (8 bits, ISO 11898-1)."""


def busy_periods(log_path: Path, config: RunConfig) -> list[tuple[float, float]]:
    """The stretches the bus was busy without a gap longer than :data:`IDLE_GAP_BITS`: ``(start, end)`` in s
    from the log's first frame (as :func:`~hil_tests.common.log_of`), each frame from its start of frame
    (end minus its stuffed length, :func:`canhil.frames.frame_length_bits`) to its logged end. An error
    frame (error flag and delimiter, 14 bits) ends an attempt whose error position the log does not tell:
    the attempt began at most one whole frame of its id (its DBC length, all-zero data: the most stuff bits)
    before the flag."""
    from canhil.frames import frame_length_bits
    from tools.problems import Problems
    from tools.readers import read_all

    bit = 1.0 / config.bitrate
    longest = {(c.frame_id, c.is_extended): frame_length_bits(c.frame_id, bytes(c.length), c.is_extended) - 3
               for c in config.net().messages.values()}
    chunk = read_all(Path(log_path), Problems(max_shown=0))
    if not chunk.n:
        return []
    t0 = float(chunk.timestamp[0])
    out: list[tuple[float, float]] = []
    for k in range(chunk.n):
        end = float(chunk.timestamp[k]) - t0
        if bool(chunk.is_error[k]):
            length = 14 + longest.get((int(chunk.arbitration_id[k]), bool(chunk.is_extended[k])), 0)
        else:
            data = bytes(chunk.data[k][: int(chunk.length[k])])
            length = frame_length_bits(int(chunk.arbitration_id[k]), data, bool(chunk.is_extended[k])) - 3
        start = end - length * bit
        if out and start - out[-1][1] <= (IDLE_GAP_BITS + 0.5) * bit:
            out[-1] = (out[-1][0], max(out[-1][1], end))
        else:
            out.append((start, end))
    return out


def arbitration_explained(periods: Sequence[tuple[float, float]], windows: Sequence[tuple[float, float]],
                          ) -> Callable[[float, float], bool]:
    """``late(release, t)``: a frame due at ``release`` and logged at ``t`` only waited for the bus, which a
    fault window kept busy: one busy stretch covers its whole wait and began in, or ran through, a window
    (error frames, the retransmissions and the backlog of higher-priority frames they leave). A frame late
    on an idle bus stays a violation."""
    def late(release: float, t: float) -> bool:
        return any(a <= release + 1e-9 and b >= t - 1e-9 and any(a <= w1 and b >= w0 for w0, w1 in windows)
                   for a, b in periods)
    return late


def _busfault_tail(log: LogData, config: RunConfig, spec: str, nodes: Sequence[str] = (),
                   late_explained: Callable[[float, float], bool] | None = None,
                   ) -> tuple[list[Verdict], dict[str, float]]:
    """The bus verdicts, leaving out the messages the faults touch and every message of ``nodes`` (a node
    retransmitting or bus-off delays or loses all of its frames), and the violations ``late_explained``
    explains."""
    plan = fault_plan(spec, config)
    faulted = faulted_messages(plan, config) | {m.name for n in nodes for m in config.net().sent_by(n)}
    return bus_verdicts(log, config, etc.LOOP_MESSAGES, faulted=faulted, check_load=False,
                        late_explained=late_explained)


# etc_frame_delay: commands delayed beyond the plant's deadline

DELAY_S = 0.020
DELAY_WINDOW = (0.3, 0.32)
DELAY_FAULTS = f"delay:id=ETC_Cmd,by={DELAY_S},start={DELAY_WINDOW[0]},end={DELAY_WINDOW[1]}"


def judge_frame_delay(log_path: Path, config: RunConfig) -> tuple[list[Verdict], dict[str, float]]:
    log = log_of(log_path, config)
    cycle = etc.etc_period_s(config)
    cmd = log["ETC_Cmd"]
    gap = [g for g in gaps(cmd.t, TIMEOUT_CYCLES * cycle) if g[0] < DELAY_WINDOW[1] and g[1] > DELAY_WINDOW[0]]
    t_last, t_late = max(gap, key=lambda g: g[1] - g[0]) if gap else (math.nan, math.nan)
    mixed_until = DELAY_WINDOW[1] + DELAY_S  # late and in-time commands interleave until then
    safe_on, safe_off = safe_state_times(log, t_last, mixed_until)
    # While the late commands arrive between the in-time ones, their counters step back and forth by
    # more than MaxDeltaCounter (a wrong sequence): the plant's receiver rejects them all and stays in
    # its safe state; a receiver that took them as "some lost" would act on 20 ms old commands.
    truth = log["Plant_TruthThrottle"]
    # from the time a receiver that took them would be valid again (2 frames) to the end of the interleave
    mixed = (truth.t > t_late + 2 * cycle + 0.001) & (truth.t < mixed_until)
    acted = float(np.sum(truth["SafeState"][mixed] < 0.5)) if truth.t.size else math.nan
    verdicts = [
        Verdict("ETC_Cmd gap: the delay beyond the deadline", t_late - t_last, ">=", TIMEOUT_CYCLES * cycle, "s"),
        Verdict("plant SafeState after the last command in time", safe_on - t_last, "<=",
                TIMEOUT_CYCLES * cycle + TRUTH_PERIOD_S + 0.001, "s"),
        Verdict("plant out of SafeState while late and in-time commands interleave (frames)", acted, "<=", 0),
        Verdict("plant SafeState cleared after the interleaving ends", safe_off - mixed_until, "<=",
                2 * cycle + TRUTH_PERIOD_S + 0.001, "s"),
        Verdict("ECU FALLBACK reported (its inputs are fine)", _fallback_in(log, 0.06, log.duration, None), "<=", 0),
        Verdict("recovery: settled at the setpoint", _recovery(log, mixed_until, cycle), "<=",
                _recover_limit(cycle), "s"),
    ]
    bus, bus_m = _busfault_tail(log, config, DELAY_FAULTS)
    metrics = {"last_in_time_s": t_last, "first_late_s": t_late,
               "counter_errors[ETC_Cmd]": float(log["ETC_Cmd"].counter_errors)}
    return [*verdicts, *bus], {**metrics, **bus_m}


# etc_error_frames: sporadic error frames, retransmitted: nothing lost, no safe state

ERROR_RATE = 0.05
ERROR_WINDOW = (0.2, 0.7)
ERROR_FAULTS = f"error:id=ETC_Cmd|ETC_Sensor,p={ERROR_RATE},start={ERROR_WINDOW[0]},end={ERROR_WINDOW[1]}"


def judge_error_frames(log_path: Path, config: RunConfig) -> tuple[list[Verdict], dict[str, float]]:
    log = log_of(log_path, config)
    cycle = etc.etc_period_s(config)
    conf = confinement(log_path, config)
    # a retransmission delays its frame (and those queued behind it) but never to a receiver's timeout
    late = sum(len(gaps(log[n].t, TIMEOUT_CYCLES * cycle)) for n in ("ETC_Cmd", "ETC_Sensor"))
    worst_gap = max((float(np.max(np.diff(log[n].t))) for n in ("ETC_Cmd", "ETC_Sensor") if log[n].t.size > 1),
                    default=math.nan)
    lost = log["ETC_Cmd"].lost_frames + log["ETC_Sensor"].lost_frames
    verdicts = [
        Verdict("error frames on the bus", log.error_frames, ">=", 1),
        Verdict("highest TEC (ECU, plant): error-active throughout", max(conf.max_tec.values(), default=0), "<=", 127),
        Verdict("ETC_Cmd/ETC_Sensor frames lost (every one retransmitted)", lost, "<=", 0),
        Verdict(f"ETC_Cmd/ETC_Sensor gaps > {TIMEOUT_CYCLES} cycles (a receiver timeout)", late, "<=", 0),
        Verdict("plant SafeState frames during the errors", _truth_safe(log, 0.06, log.duration), "<=", 0),
        Verdict("ECU FALLBACK reported during the errors", _fallback_in(log, 0.06, log.duration, None), "<=", 0),
    ]
    bus, bus_m = _busfault_tail(log, config, ERROR_FAULTS)
    metrics = {f"error_frames[{n}]": float(c) for n, c in conf.error_frames.items()}
    metrics["worst_gap_s"] = worst_gap
    metrics.update({f"max_tec[{n}]": float(c) for n, c in conf.max_tec.items()})
    return [*verdicts, *bus], {**metrics, **bus_m}


# etc_error_passive: every frame of one node destroyed for 3.5 ms: error-passive, no bus-off

PASSIVE_S = 0.0035
PASSIVE_ECU = 0.3
PASSIVE_PLANT = 0.5
PASSIVE_ERRORS = 17
"""At least this many transmissions destroyed in a row (``count=``), the window's 3.5 ms notwithstanding: 16 take
a TEC to 128 (error-passive); one more, so that a good frame of the node between two attempts (TEC - 1) does
not undo it. Each attempt ends where the seeded error position puts its error flag (1 to ~120 bits in), so the
3.5 ms alone held 15 to ~22 attempts: 15 (TEC 120, error-active) on instance 20 (seed 20) of the campaign."""
PASSIVE_FAULTS = (f"error:id=ETC_Cmd,start={PASSIVE_ECU},end={PASSIVE_ECU + PASSIVE_S},count={PASSIVE_ERRORS};"
                  f"error:id=ETC_Sensor,start={PASSIVE_PLANT},end={PASSIVE_PLANT + PASSIVE_S},"
                  f"count={PASSIVE_ERRORS}")


def judge_error_passive(log_path: Path, config: RunConfig) -> tuple[list[Verdict], dict[str, float]]:
    log = log_of(log_path, config)
    cycle = etc.etc_period_s(config)
    conf = confinement(log_path, config)
    sensor = all_frame_times(log, "ETC_Sensor")
    s_gap = [g for g in gaps(sensor, 1.5 * cycle) if g[0] < PASSIVE_PLANT + PASSIVE_S and g[1] > PASSIVE_PLANT]
    c0, c1 = max(s_gap, key=lambda g: g[1] - g[0]) if s_gap else (math.nan, math.nan)
    verdicts: list[Verdict] = []
    for node, label in (("ECU", "ECU"), ("PLANT", "plant")):
        verdicts += [
            Verdict(f"{label} controller error-passive: highest TEC", conf.max_tec.get(node, 0), ">", 127),
            Verdict(f"{label} controller not bus-off: highest TEC", conf.max_tec.get(node, 0), "<=", 255),
        ]
    verdicts += [
        Verdict("ETC_Cmd/ETC_Sensor frames lost (retransmitted after the window)",
                log["ETC_Cmd"].lost_frames + log["ETC_Sensor"].lost_frames, "<=", 0),
        Verdict("plant errors: ECU 0 V after the last sensor frame", zero_command_after(log, c0) - c0, "<=",
                (TIMEOUT_CYCLES + 1) * cycle, "s"),
        Verdict("plant errors: FALLBACK + FaultTimeout reported", status_after(log, c0, "FaultTimeout") - c0, "<=",
                (TIMEOUT_CYCLES + 1) * cycle + TRUTH_PERIOD_S, "s"),
        Verdict("ECU errors: recovery, settled at the setpoint",
                _recovery(log, PASSIVE_ECU + PASSIVE_S, cycle, PASSIVE_PLANT), "<=", _recover_limit(cycle), "s"),
        Verdict("plant errors: recovery, settled at the setpoint", _recovery(log, c1, cycle), "<=",
                _recover_limit(cycle), "s"),
    ]
    # the plant's 17+ error frames and the backlog of ETC_Cmd/ETC_Sensor frames behind them (ids below
    # Driver_Cmd's) hold the bus: Driver_Cmd was 5.2 ms late on instance 17 (seed 17) of the campaign, a busy bus
    # throughout; a tester frame late on an idle bus still fails the cycle-time verdict
    windows = [(PASSIVE_ECU, PASSIVE_ECU + PASSIVE_S), (PASSIVE_PLANT, PASSIVE_PLANT + PASSIVE_S)]
    bus, bus_m = _busfault_tail(log, config, PASSIVE_FAULTS, ("ECU", "PLANT"),
                                arbitration_explained(busy_periods(log_path, config), windows))
    metrics = {f"max_tec[{n}]": float(c) for n, c in conf.max_tec.items()}
    metrics.update({f"passive_at_s[{n}]": t for n, t in conf.passive_s.items()})
    return [*verdicts, *bus], {**metrics, **bus_m}


# etc_busoff_ecu / etc_busoff_plant: every frame of one node destroyed for 30 ms: bus-off, recovery, again

BUSOFF_WINDOW = (0.3, 0.33)


def _busoff_faults(message: str) -> str:
    return f"error:id={message},start={BUSOFF_WINDOW[0]},end={BUSOFF_WINDOW[1]}"


def busoff_verdicts(conf: Confinement, node: str, label: str, cycle: float,
                    ) -> tuple[list[Verdict], dict[str, float], float]:
    """Bus-off of ``node``: it happened; every recovery waited the standard's 128 x 11 recessive bits (with the
    traffic seen) and no longer than its next task and two frames; the frames resumed."""
    mine = [b for b in conf.busoffs if b.node == node]
    frame_s = 135 * BIT_S_500K
    early = min((b.next_sof_s - b.rejoin_s for b in mine), default=math.nan)
    late = max((b.next_sof_s - b.rejoin_s for b in mine), default=math.nan)
    last_resume = mine[-1].next_sof_s if mine else math.nan
    verdicts = [
        Verdict(f"{label} controller bus-off (TEC > 255)", len(mine), ">=", 1),
        Verdict(f"{label} frames before its ISO 11898-1 recovery (128 x 11 recessive bits): earliest margin",
                early, ">=", 0.0, "s"),
        Verdict(f"{label} frames resume after recovery: latest delay", late, "<=",
                cycle + RESUME_SLACK_FRAMES * frame_s, "s"),
        Verdict("bus-off reference valid (no other error during a recovery count)", float(conf.reference_ok), ">=", 1),
    ]
    metrics: dict[str, float] = {"busoffs": float(len(mine)), "busoff_resume_s": last_resume}
    for k, b in enumerate(mine):
        metrics[f"busoff[{k}]_off_s"] = b.off_s
        metrics[f"busoff[{k}]_recovery_s"] = b.rejoin_s - b.off_s
        metrics[f"busoff[{k}]_recovery_idle_bus_s"] = b.idle_equivalent_s
    return verdicts, metrics, last_resume


def resume_verdict(conf: Confinement, node: str, message: str, first_good: float, cycle: float) -> Verdict:
    """The node's first good ``message`` after the errors end: no later than its rejoin (the end of the errors
    or of its last bus-off) plus a cycle and the frames ahead of it."""
    rejoins = [b.rejoin_s for b in conf.busoffs if b.node == node]
    ready = max([BUSOFF_WINDOW[1], *rejoins])
    return Verdict(f"{message} frames resume after the errors and the last recovery", first_good - ready, "<=",
                   cycle + RESUME_SLACK_FRAMES * 135 * BIT_S_500K, "s")


def truth_bus_wait(log: LogData, at: float, before: float) -> float:
    """How long the ``Plant_TruthThrottle`` frame logged at ``at`` waited on the bus after its release.

    The plant releases it every :data:`TRUTH_PERIOD_S` on a fixed schedule (virtual time); the schedule's phase
    is read from its last frame at or before ``before`` (ahead of the fault: no wait but arbitration, which
    makes the wait found here a lower bound). While a node retransmits after error frames its id wins
    arbitration again and again (ISO 11898-1: an error-active transmitter retransmits at once), so a truth
    frame released during the burst is logged up to the burst's length late, with the flag it was released
    with. 0 when there is no such frame; taken modulo the period (a wait above one period is not told apart)."""
    truth = log["Plant_TruthThrottle"]
    if not math.isfinite(at) or truth.t.size == 0:
        return 0.0
    ahead = truth.t[truth.t <= before]
    if ahead.size == 0 or at < ahead[-1]:
        return 0.0
    return float((at - ahead[-1]) % TRUTH_PERIOD_S)


BUSOFF_ECU_FAULTS = _busoff_faults("ETC_Cmd")
BUSOFF_PLANT_FAULTS = _busoff_faults("ETC_Sensor")


def judge_busoff_ecu(log_path: Path, config: RunConfig) -> tuple[list[Verdict], dict[str, float]]:
    log = log_of(log_path, config)
    cycle = etc.etc_period_s(config)
    conf = confinement(log_path, config)
    bo_v, bo_m, resume = busoff_verdicts(conf, "ECU", "ECU", cycle)
    cmd = log["ETC_Cmd"]
    gap = [g for g in gaps(cmd.t, TIMEOUT_CYCLES * cycle) if g[0] < BUSOFF_WINDOW[1] and g[1] > BUSOFF_WINDOW[0]]
    t_last, t_back = max(gap, key=lambda g: g[1] - g[0]) if gap else (math.nan, math.nan)
    bo_v.append(resume_verdict(conf, "ECU", "ETC_Cmd", t_back, cycle))
    safe_on, safe_off = safe_state_times(log, t_last, t_back)
    # the truth frame that first carries the flag is released at most a period after the plant's timeout, and
    # it waits on the bus behind the ECU's retransmissions (ETC_Cmd wins arbitration): 3.0 ms on instance 31
    # (seed 31) of the campaign, which logged it 14.95 ms after the last command; that wait is added, read from
    # the frame's own schedule
    truth_wait = truth_bus_wait(log, safe_on, t_last)
    verdicts = [
        *bo_v,
        Verdict("plant SafeState after the last command", safe_on - t_last, "<=",
                TIMEOUT_CYCLES * cycle + TRUTH_PERIOD_S + 0.001 + truth_wait, "s"),
        Verdict("plant SafeState cleared after the ECU rejoins", safe_off - t_back, "<=",
                2 * cycle + TRUTH_PERIOD_S + 0.001, "s"),
        # a bus-off ECU receives nothing either: it sees its sensor time out
        Verdict("ECU FALLBACK + FaultTimeout reported (no reception while bus-off)",
                _fallback_in(log, BUSOFF_WINDOW[0], BUSOFF_WINDOW[1] + QUIET_AFTER_S), ">=", 1),
        Verdict("recovery: settled at the setpoint", _recovery(log, t_back, cycle), "<=", _recover_limit(cycle), "s"),
    ]
    # the retransmissions hold the bus (ETC_Cmd wins arbitration): the plant's frames are late, never lost
    plant_lost = sum(log[m.name].lost_frames for m in config.net().sent_by("PLANT"))
    verdicts.append(Verdict("plant frames lost (counter gaps) while the ECU retransmits", plant_lost, "<=", 0))
    bus, bus_m = _busfault_tail(log, config, BUSOFF_ECU_FAULTS, ("ECU", "PLANT"))
    return [*verdicts, *bus], {**bo_m, "last_command_s": t_last, "commands_back_s": t_back,
                               "safe_state_frame_bus_wait_s": truth_wait, **bus_m}


def judge_busoff_plant(log_path: Path, config: RunConfig) -> tuple[list[Verdict], dict[str, float]]:
    log = log_of(log_path, config)
    cycle = etc.etc_period_s(config)
    conf = confinement(log_path, config)
    bo_v, bo_m, resume = busoff_verdicts(conf, "PLANT", "plant", cycle)
    sensor = all_frame_times(log, "ETC_Sensor")
    s_gap = [g for g in gaps(sensor, TIMEOUT_CYCLES * cycle) if g[0] < BUSOFF_WINDOW[1] and g[1] > BUSOFF_WINDOW[0]]
    c0, c1 = max(s_gap, key=lambda g: g[1] - g[0]) if s_gap else (math.nan, math.nan)
    bo_v.append(resume_verdict(conf, "PLANT", "ETC_Sensor", c1, cycle))
    verdicts = [
        *bo_v,
        Verdict("ECU 0 V after the last sensor frame", zero_command_after(log, c0) - c0, "<=",
                (TIMEOUT_CYCLES + 1) * cycle, "s"),
        Verdict("FALLBACK + FaultTimeout reported", status_after(log, c0, "FaultTimeout") - c0, "<=",
                (TIMEOUT_CYCLES + 1) * cycle + TRUTH_PERIOD_S, "s"),
        Verdict("recovery: settled at the setpoint", _recovery(log, c1, cycle), "<=", _recover_limit(cycle), "s"),
        Verdict("FALLBACK reported outside the bus-off window", fallback_outside(log, [(c0, c1)]), "<=", 0),
    ]
    bus, bus_m = _busfault_tail(log, config, BUSOFF_PLANT_FAULTS, ("PLANT",))
    return [*verdicts, *bus], {**bo_m, "last_sensor_s": c0, "sensor_back_s": c1, **bus_m}


def _busfault(name: str, description: str, judge: Any, faults: str) -> Scenario:
    return register(Scenario(
        name=name, box=BOXES["etc"].without(["setpoint_ramp"]), vehicle=DEFAULT_VEHICLES["etc"],
        description=description, duration_s=BUSFAULT_DURATION_S, build=build_busfault, judge=judge,
        controllers=etc.CONTROLLERS, faults=faults, plot=etc.plot_throttle(name), realtime_ok=False))


ETC_FRAME_DELAY = _busfault(
    "etc_frame_delay", f"ETC_Cmd delayed by {DELAY_S * 1000:g} ms (beyond the plant's 3-cycle deadline) for "
    f"{(DELAY_WINDOW[1] - DELAY_WINDOW[0]) * 1000:g} ms at 30 deg: the plant holds its safe state until commands "
    "come again in sequence (the late ones, interleaved with the in-time ones, are a wrong sequence: rejected), the "
    "loop recovers (bus-level fault: virtual time only)", judge_frame_delay, DELAY_FAULTS)
ETC_ERROR_FRAMES = _busfault(
    "etc_error_frames", f"{100 * ERROR_RATE:g} % of ETC_Cmd and ETC_Sensor transmissions destroyed by error frames "
    "for 0.5 s: each one retransmitted, both controllers stay error-active, no frame lost, no safe state, no "
    "FALLBACK", judge_error_frames, ERROR_FAULTS)
ETC_ERROR_PASSIVE = _busfault(
    "etc_error_passive", f"every ECU, then every plant transmission destroyed for {PASSIVE_S * 1000:g} ms and at "
    f"least {PASSIVE_ERRORS} in a row: each controller goes error-passive (TEC > 127) and not bus-off, nothing is "
    "lost, the ECU falls back on the late sensor frames, both recover", judge_error_passive, PASSIVE_FAULTS)
ETC_BUSOFF_ECU = _busfault(
    "etc_busoff_ecu", "every ETC_Cmd transmission destroyed for 30 ms: the ECU's controller goes bus-off "
    "(TEC > 255) and rejoins after 128 x 11 recessive bits, again while the errors last; the plant holds its safe "
    "state meanwhile, frames resume, the loop recovers", judge_busoff_ecu, BUSOFF_ECU_FAULTS)
ETC_BUSOFF_PLANT = _busfault(
    "etc_busoff_plant", "every ETC_Sensor transmission destroyed for 30 ms: the plant's controller goes bus-off "
    "and rejoins by the standard's rule; the ECU sends 0 V and reports FALLBACK + FaultTimeout, both recover",
    judge_busoff_plant, BUSOFF_PLANT_FAULTS)
