"""Process faults in real time: a SIGKILLed ECU or plant process, and its restart.

The real-time run (:func:`canhil.runner.rtrun.run_realtime`, three processes on one
bus) kills one role's process with SIGKILL mid-run and starts a fresh one
(:class:`canhil.runner.rtrun.ProcessFault`); the scenario's injected faults are left
out, the process fault takes their place. Judged from the tester's log:

*ECU killed* (``pta_timeout``, ``etc_cmd_timeout``: their silence windows
become kill and restart times) -- the scenario's own verdicts: the plant's
SafeState within 3 cycles (+ the truth frame's period), the plant's own
response to its safe command (from the plant model), SafeState cleared and the
loop settled after the restart. One verdict changes meaning: a silenced ECU
resumes in the cycle the silence ends, a *restarted* one first needs
``recovery_frames`` good frames of every input it requires (its E2E receive
monitors start empty), so the gap in its command may exceed the kill-restart
window by that start-up (:func:`startup_s`, from the ECU's monitors and the
DBC's cycle times) + 2 cycles instead of 2 cycles.

*Plant killed* (the nodes of ``etc_cmd_timeout`` / ``pta_timeout``): the ECU
reports FALLBACK with ``FaultTimeout`` within its sensor timeout + one loop
cycle + one status period, commands its safe output (ETC 0 V, PTA VENT) within
its timeout + one cycle and holds it while the plant is gone; after the restart
the counters resynchronise (no E2E error in the new plant's frames once the
ECU is back), ``CLOSED_LOOP`` is reported within the start-up + 2 status
periods, and the plate settles at the setpoint within 3 cycles + the loop's
settle-time target (+ 30 ms in real time, as the scenarios allow).
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from canhil.node import NS_PER_S
from canhil.runner.rtrun import Judge, ProcessFault
from canhil.runner.scenario import RunConfig, Scenario, Verdict
from ecu.node import EcuNode
from hil_tests import etc_scenarios as etc
from hil_tests import fault_scenarios as fs
from hil_tests import pta_scenarios as pta
from hil_tests.common import TIMEOUT_CYCLES, first_after, fused_throttle, log_of, settled_from
from hil_tests.logdata import LogData

STATUS_PERIOD_S = 0.010
"""``ECU_Status`` comes every 10 ms: a mode change is seen up to one period late."""
REALTIME_SETTLE_MARGIN_S = 0.03
"""The scenarios' real-time margin on a settle time (a frame delayed by the operating system)."""


@dataclass(frozen=True)
class Loop:
    """What a process-fault judge needs of a loop: its messages, its ECU's safe output, its settle target."""

    name: str
    scenario: str
    command: str
    command_signal: str
    safe_value: float
    sensor: str
    settle_band: float
    settle_limit_s: float
    kill_at_s: float
    restart_at_s: float

    def position(self, log: LogData) -> tuple[np.ndarray, np.ndarray]:
        if self.name == "etc":
            return fused_throttle(log)
        s = log["PTA_Sensor"]
        return s.t, s["ThrottleAngle"]


ETC = Loop("etc", "etc_cmd_timeout", "ETC_Cmd", "MotorVoltage", 0.0, "ETC_Sensor", etc.SETTLE_BAND_DEG,
           etc.SETTLE_LIMIT_S, 0.3, 0.7)
PTA = Loop("pta", "pta_timeout", "PTA_ValveCmd", "Valve", 2.0, "PTA_Sensor", pta.SETTLE_BAND_DEG,
           pta.SETTLE_LIMIT_S, 1.0, 1.6)
LOOPS = {"etc": ETC, "pta": PTA}


def ecu_inputs(scenario: Scenario, config: RunConfig) -> list[tuple[str, int, int | None, int]]:
    """The ECU's required inputs: (message, recovery frames, timeout ns, cycle time ns)."""
    ecu = next(n for n in scenario.build(scenario.config_for(config)) if isinstance(n, EcuNode))
    out = []
    for name in ecu.required:
        monitor = ecu.monitors[name]
        out.append((name, monitor.recovery_frames, monitor.timeout_ns, monitor.codec.cycle_time_ns or 0))
    return out


def startup_s(scenario: Scenario, config: RunConfig) -> float:
    """How long a fresh ECU needs before it acts: ``recovery_frames`` frames of its slowest required input."""
    return max(frames * cycle for _, frames, _, cycle in ecu_inputs(scenario, config)) / NS_PER_S


def sensor_timeout_s(scenario: Scenario, config: RunConfig, sensor: str) -> float:
    for name, _, timeout, cycle in ecu_inputs(scenario, config):
        if name == sensor:
            return (timeout if timeout is not None else TIMEOUT_CYCLES * cycle) / NS_PER_S
    raise KeyError(sensor)


def ecu_cycle_s(loop: Loop, config: RunConfig) -> float:
    return etc.etc_period_s(config) if loop.name == "etc" else float(
        config.params.get("ecu_period_s", fs.PTA_CYCLE_S))


def ecu_kill_judge(scenario: Scenario, loop: Loop) -> Judge:
    """The scenario's own verdicts, with the command gap bounded for a restart (see the module text)."""

    def judge(log_path: Path, config: RunConfig) -> tuple[list[Verdict], dict[str, float]]:
        verdicts, metrics = scenario.judge(log_path, config)
        start = startup_s(scenario, config)
        out = []
        for v in verdicts:
            if v.name == f"{loop.command} gap minus the silence window":
                out.append(Verdict(f"{loop.command} gap minus the kill-restart window, less the restarted "
                                   f"ECU's start-up ({1e3 * start:g} ms)", v.measured - start, "<=", v.limit, "s"))
            else:
                out.append(v)
        metrics["ecu_startup_s"] = start
        return out, metrics

    return judge


def plant_kill_judge(scenario: Scenario, loop: Loop) -> Judge:
    """The ECU's reaction to a killed plant and to its restart (see the module text)."""

    def judge(log_path: Path, config: RunConfig) -> tuple[list[Verdict], dict[str, float]]:
        log = log_of(log_path, config)
        cycle = ecu_cycle_s(loop, config)
        timeout = sensor_timeout_s(scenario, config, loop.sensor)
        start = startup_s(scenario, config)
        sensor = log[loop.sensor]
        window = (loop.kill_at_s, loop.restart_at_s)
        t_last, t_resume = fs.silence_gap(log, loop.sensor, cycle if loop.name == "etc" else fs.PTA_CYCLE_S,
                                          window)
        fault_on = fs.status_after(log, t_last, "FaultTimeout")
        cmd = log[loop.command]
        safe = np.abs(cmd[loop.command_signal] - loop.safe_value) < 1e-3 if cmd.t.size else np.zeros(0, bool)
        t_safe = first_after(cmd.t, t_last, safe)
        held = (cmd.t > t_safe) & (cmd.t < t_resume)
        not_safe = int(np.count_nonzero(held & ~safe))
        st = log["ECU_Status"]
        closed = first_after(st.t, t_resume, st["Mode"] == 1) if st.t.size else math.inf
        errors_after = int(np.count_nonzero(sensor.error_t > closed)) if math.isfinite(closed) else 1 << 30
        t_pos, pos = loop.position(log)
        target = fs.setpoint_at(log, t_resume)
        settled = settled_from(t_pos, pos, target, loop.settle_band, t_resume, log.duration)
        outside = fs.fallback_outside(log, [(t_last, closed if math.isfinite(closed) else log.duration)])
        stray = fs.stray_gaps_allowed(config)
        verdicts = [
            Verdict("ECU FALLBACK + FaultTimeout after the plant's last frame", fault_on - t_last, "<=",
                    timeout + cycle + STATUS_PERIOD_S + 0.001, "s"),
            Verdict(f"ECU safe output ({loop.command_signal} {loop.safe_value:g}) after the plant's last frame",
                    t_safe - t_last, "<=", timeout + cycle + 0.001, "s"),
            Verdict("ECU commands other than the safe output while the plant is gone", not_safe, "<=", 0),
            Verdict("ECU CLOSED_LOOP after the plant's restart", closed - t_resume, "<=",
                    start + cycle + 2 * STATUS_PERIOD_S + 0.001, "s"),
            Verdict(f"{loop.sensor} frames failing E2E once CLOSED_LOOP (counters resynchronised)",
                    errors_after, "<=", 0),
            Verdict("recovery: settled at the setpoint after the plant's restart", settled - t_resume, "<=",
                    TIMEOUT_CYCLES * cycle + loop.settle_limit_s + REALTIME_SETTLE_MARGIN_S, "s"),
            Verdict("ECU_Status FALLBACK frames outside the plant's absence", outside, "<=", stray),
        ]
        metrics = {"plant_last_frame_s": t_last, "plant_resume_s": t_resume, "fault_timeout_s": fault_on,
                   "safe_output_s": t_safe, "closed_loop_s": closed, "settled_s": settled,
                   "ecu_startup_s": start, "ecu_sensor_timeout_s": timeout}
        return verdicts, metrics

    return judge


def process_fault(loop: Loop, role: str) -> ProcessFault:
    return ProcessFault(role, loop.kill_at_s, loop.restart_at_s)


JUDGES: dict[str, Callable[[Scenario, Loop], Judge]] = {"ECU": ecu_kill_judge, "PLANT": plant_kill_judge}
