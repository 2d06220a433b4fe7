"""The fault monitors behind the DTCs: what the ECU node already checks, as test results.

Every monitor reads the ECU's own input monitors (:class:`~canhil.codec.RxMonitor`:
DLC/CRC, alive counter, arrival times) and values, with the ECU's thresholds,
and returns ``FAILED``, ``PASSED`` or ``NOT_TESTED`` for the last evaluation
period (:data:`~ecu.diagnostics.dtc.DTC_PERIOD_S`). DTC numbers follow SAE J2012's
structure (letter, 4 digits, failure type byte); the U1xxx numbers are
manufacturer-specific (canhil's: ``U1`` + the message's identifier), the failure
type bytes J2012's (``0x82`` alive/sequence counter incorrect, ``0x83`` signal
protection calculation incorrect, ``0x87`` missing message, ``0x19`` circuit current
above threshold). ``docs/diagnostics.md`` lists them.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

from canhil.codec import RxMonitor
from canhil.node import NS_PER_S
from ecu.diagnostics.dtc import FAILED, NOT_TESTED, PASSED, DtcSpec, dtc_code

ENABLE_DELAY_S = 0.1
"""A missing-message monitor reports nothing for this long after an operation cycle starts."""
OVERCURRENT_LIMIT_A = 10.0
"""Motor over-current: ``|MotorCurrent|`` above this (the controllers ask for at most 8 A)."""
MODES = {"INIT": 0, "CLOSED_LOOP": 1, "FALLBACK": 2}

Test = Callable[[int], int]


def _e2e_marks(monitor: RxMonitor) -> tuple[int, int, int]:
    c = monitor.errors
    return monitor.frames, c["crc"] + c["dlc"], c["counter_repeated"] + c["counter_skipped"] + c["counter_jump"]


class InputChecks:
    """CRC, counter and missing-message tests of one input message."""

    def __init__(self, monitor: RxMonitor, cycle_start: Callable[[], int]) -> None:
        self.monitor = monitor
        self._cycle_start = cycle_start
        self._marks = _e2e_marks(monitor)
        self._marks_counter = self._marks
        timeout = monitor.timeout_ns
        self.timeout_ns = timeout if timeout is not None else 3 * (monitor.codec.cycle_time_ns or NS_PER_S)

    def crc(self, t_ns: int) -> int:
        frames, crc, _ = _e2e_marks(self.monitor)
        f0, crc0, _ = self._marks
        self._marks = (frames, crc, self._marks[2])
        if crc > crc0:
            return FAILED
        return PASSED if frames > f0 else NOT_TESTED

    def counter(self, t_ns: int) -> int:
        frames, _, counter = _e2e_marks(self.monitor)
        f0, _, counter0 = self._marks_counter
        self._marks_counter = (frames, 0, counter)
        if counter > counter0:
            return FAILED
        return PASSED if frames > f0 else NOT_TESTED

    def missing(self, t_ns: int) -> int:
        """No frame at all (good or bad) for the message's timeout: 3 cycle times."""
        start = self._cycle_start()
        if t_ns - start < ENABLE_DELAY_S * NS_PER_S:
            return NOT_TESTED
        last = self.monitor.last_rx_ns
        if last is None or t_ns - max(last, start) > self.timeout_ns:
            return FAILED
        return PASSED


@dataclass
class Monitor:
    spec: DtcSpec
    test: Test


def _spec(text: str, name: str, description: str, **kw: int) -> DtcSpec:
    return DtcSpec(dtc_code(text), name, description, **kw)


DTC_SPECS = {
    "etc_crc": _spec("U1100-83", "ETC_Sensor CRC", "ETC_Sensor frames with a wrong CRC or DLC"),
    "etc_counter": _spec("U1100-82", "ETC_Sensor counter", "ETC_Sensor alive counter repeated or skipped"),
    "etc_missing": _spec("U1100-87", "ETC_Sensor missing", "no ETC_Sensor frame for 3 cycle times (3 ms)"),
    "etc_plausibility": _spec("P2135-00", "TPS1/TPS2 correlation",
                              "the two throttle position sensors disagree by the plausibility limit or more"),
    "etc_overcurrent": _spec("P2100-19", "throttle motor over-current",
                             "MotorCurrent beyond +-10 A (0xF1A1 calibrates the limit)", fail_threshold=5),
    "pta_missing": _spec("U1110-87", "PTA_Sensor missing", "no PTA_Sensor frame for 3 cycle times (30 ms)"),
    "engine_missing": _spec("U1120-87", "Engine_Status missing",
                            "no Engine_Status frame for 3 cycle times (30 ms)"),
    "wheels_missing": _spec("U1130-87", "Wheel_Speeds missing",
                            "no Wheel_Speeds frame for 3 cycle times (30 ms)"),
    "driver_missing": _spec("U1200-87", "Driver_Cmd missing", "no Driver_Cmd frame for 3 cycle times (30 ms)"),
}


class LoopView:
    """The live loop values of an ECU node, as the DIDs and snapshots report them.

    ``angle`` is the angle the loop controls (the ETC's fused throttle position, the
    pneumatic throttle's sensor angle, the engine's throttle angle for traction);
    ``speed`` the ECU's speed estimate (plate speed deg/s, throttle rate deg/s, or the
    undriven wheel speed km/h for traction).
    """

    def __init__(self, node: Any) -> None:
        self.node = node
        self.loop: str = node.loop

    @property
    def setpoint(self) -> float:
        return float(self.node.setpoint_deg)

    @property
    def angle(self) -> float:
        node = self.node
        if self.loop == "etc":
            pos = float(node.position_deg)
            return pos if math.isfinite(pos) else 0.0
        if self.loop == "pta":
            return float(node.sensor.values.get("ThrottleAngle", 0.0))
        return float(node.engine.values.get("ThrottleAngle", 0.0))

    @property
    def speed(self) -> float:
        node = self.node
        if self.loop == "etc":
            ctl = node.controller
            return float(ctl.speed_estimate) * 180.0 / math.pi if ctl is not None else 0.0
        if self.loop == "pta":
            return float(node.estimates.get("ThrottleRateEstimate", 0.0))
        return float(node.wheels.values.get("UndrivenWheelSpeed", 0.0))

    @property
    def mode(self) -> int:
        return MODES.get(self.node.mode, 0)

    @property
    def control_output(self) -> float:
        return float(self.node.control_output)

    def estimate(self, name: str) -> float:
        value = float(self.node.estimates.get(name, 0.0))
        return value if math.isfinite(value) else 0.0


class Calibration:
    """The calibration values 0x2E may write: the ECU's plausibility limit and the over-current limit."""

    def __init__(self, node: Any) -> None:
        self.node = node
        self.overcurrent_a = OVERCURRENT_LIMIT_A

    @property
    def plausibility_deg(self) -> float:
        return float(self.node._plausibility) if hasattr(self.node, "_plausibility") else math.nan

    @plausibility_deg.setter
    def plausibility_deg(self, value: float) -> None:
        self.node._plausibility = float(value)


def build_monitors(node: Any, cycle_start: Callable[[], int], calibration: Calibration) -> list[Monitor]:
    """The monitors of an ECU node (:class:`~ecu.node.EcuNode`), by its loop and required inputs."""
    required = set(node.required)
    checks = {name: InputChecks(m, cycle_start) for name, m in node.monitors.items()}
    out: list[Monitor] = []
    if node.loop == "etc":
        sensor = checks["ETC_Sensor"]
        out += [Monitor(DTC_SPECS["etc_crc"], sensor.crc), Monitor(DTC_SPECS["etc_counter"], sensor.counter),
                Monitor(DTC_SPECS["etc_missing"], sensor.missing)]
        frames = [sensor.monitor.frames]
        frames_i = [sensor.monitor.frames]

        def plausibility(t_ns: int) -> int:
            m = sensor.monitor
            if m.frames == frames[0] or not m.values or m.last_good_ns is None or m.last_good_ns < (
                    m.last_rx_ns or 0):
                frames[0] = m.frames
                return NOT_TESTED
            frames[0] = m.frames
            n = node.nominal
            pos2 = (m.values["ThrottleSensor2"] - n.tps2_offset_v) / n.tps2_gain_v_per_deg
            return FAILED if abs(m.values["ThrottlePosition"] - pos2) >= calibration.plausibility_deg else PASSED

        def overcurrent(t_ns: int) -> int:
            m = sensor.monitor
            if m.frames == frames_i[0] or not m.values:
                frames_i[0] = m.frames
                return NOT_TESTED
            frames_i[0] = m.frames
            return FAILED if abs(m.values["MotorCurrent"]) > calibration.overcurrent_a else PASSED

        out += [Monitor(DTC_SPECS["etc_plausibility"], plausibility),
                Monitor(DTC_SPECS["etc_overcurrent"], overcurrent)]
    elif node.loop == "pta":
        out.append(Monitor(DTC_SPECS["pta_missing"], checks["PTA_Sensor"].missing))
    else:
        out.append(Monitor(DTC_SPECS["engine_missing"], checks["Engine_Status"].missing))
        if "Wheel_Speeds" in required:
            out.append(Monitor(DTC_SPECS["wheels_missing"], checks["Wheel_Speeds"].missing))
    if "Driver_Cmd" in required:
        out.append(Monitor(DTC_SPECS["driver_missing"], checks["Driver_Cmd"].missing))
    return out
