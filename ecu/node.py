"""The ECU as a bus node: one control loop per node, on its own period.

Each node reads the latest *valid* inputs (the codec's
:class:`~canhil.codec.RxMonitor`: CRC, alive counter, 3-cycle timeout,
recovery after good frames), runs its controller and sends its actuator
command in the same activation. Invalid input stops closed-loop control:
the node sends the safe command (ETC 0 V, valve VENT, spark multiplier 1),
reports ``Mode = FALLBACK`` with the fault flags in ``ECU_Status``, and
recovers (controller state reset) when the inputs are valid again.
``ECU_Status`` and ``ECU_Estimates`` go out every 10 ms; fault flags and the
FALLBACK mode are held until the next status frame has reported them, so a
fault shorter than a status period still appears in the log.

Classes: :class:`EtcEcuNode`, :class:`PtaEcuNode`, :class:`TractionEcuNode`;
:func:`make_ecu_node` builds one from a loop name, a controller name and
``--param`` overrides.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import fields, replace
from typing import Any, Final

from canhil.codec import Network, RxMonitor, default_network
from canhil.errors import UserError
from canhil.node import NS_PER_S, Node
from ecu.debug import SOURCE_NONE, layout, to_raw
from ecu.etc_controller import (
    EtcPidController,
    EtcPidGains,
    EtcSlidingModeController,
    EtcSmcGains,
    EtcTiming,
)
from ecu.nominal import EtcNominal, PtaNominal, TractionNominal, override
from ecu.pta_controller import (
    VENT,
    PtaPidController,
    PtaPidGains,
    PtaSlidingModeController,
    PtaSmcGains,
)
from ecu.traction_controller import (
    DofsacController,
    DofsacGains,
    OptimalDofsacController,
    OptimalDofsacGains,
    TractionSlidingModeController,
    TractionSmcGains,
)

ECU_NAME: Final = "ECU"
MODE_INIT: Final = "INIT"
MODE_CLOSED_LOOP: Final = "CLOSED_LOOP"
MODE_FALLBACK: Final = "FALLBACK"
CONTROLLER_ENUM: Final = {"smc": "SMC", "pid": "PID", "dofsac": "DOFSAC",
                   "optimal-dofsac": "OPTIMAL_DOFSAC", "none": "NONE"}
LOOP_CONTROLLERS: Final = {
    "etc": ("smc", "pid", "none"),
    "pta": ("smc", "pid", "none"),
    "traction": ("smc", "dofsac", "optimal-dofsac", "none"),
}
DEFAULT_PERIOD_S: Final = {"etc": 1e-3, "pta": 0.01, "traction": 0.01}
"""Each loop's control period (s) when :func:`make_ecu_node` is given none."""
RAD_TO_DEG: Final = 180.0 / math.pi
FRAME_BITS: Final = 125
"""Typical stuffed length of an 8-byte classic frame with intermission (111–135 bits)."""


def _apply(obj: Any, params: dict[str, float]) -> tuple[Any, dict[str, float]]:
    """Replace the dataclass fields of ``obj`` named in ``params``; return it and the rest."""
    names = {f.name for f in fields(obj)}
    mine = {k: v for k, v in params.items() if k in names}
    rest = {k: v for k, v in params.items() if k not in names}
    if not mine:
        return obj, rest
    typed: dict[str, Any] = {}
    for key, value in mine.items():
        current = getattr(obj, key)
        if isinstance(current, bool):
            typed[key] = bool(value)
        elif isinstance(current, int):
            # a count (frames, periods): --param gives floats
            if not float(value).is_integer():
                raise UserError(f"parameter {key}={value:g}: {type(obj).__name__}.{key} counts, a whole number")
            typed[key] = int(value)
        else:
            typed[key] = float(value)
    return replace(obj, **typed), rest


class EcuNode(Node):
    """Common part of the ECU nodes: status, estimates, fault bookkeeping.

    Parameters
    ----------
    network
        The DBC network (default: the project DBC).
    controller
        Controller name (see :data:`LOOP_CONTROLLERS`).
    period_s, phase_s
        Period and phase of the control task.
    status_phase_s
        Phase of the 10 ms ``ECU_Status`` / ``ECU_Estimates`` transmissions.
    """

    loop = ""

    def __init__(self, network: Network | None, controller: str, period_s: float,
                 phase_s: float, status_phase_s: float = 0.0003) -> None:
        super().__init__(network or default_network(), ECU_NAME)
        allowed = LOOP_CONTROLLERS[self.loop]
        if controller not in allowed:
            raise UserError(f"ecu {self.loop}: controller {controller!r} is not one of "
                            f"{', '.join(allowed)}")
        if period_s <= 0:
            raise UserError(f"ecu {self.loop}: period {period_s} s must be positive")
        self.controller_name = controller
        self.period_s = period_s
        self.period_ns = round(period_s * NS_PER_S)
        self.frame_s = FRAME_BITS / self.network.bitrate
        self.mode = MODE_INIT
        self.faults = {"FaultTimeout": 0, "FaultCrc": 0, "FaultCounter": 0, "FaultPlausibility": 0}
        self._reported_fallback = False
        self.fallbacks = 0
        self.recoveries = 0
        self.loop_overruns = 0
        self.steps = 0
        self._last_run_ns: int | None = None
        self._error_marks: dict[str, tuple[int, int]] = {}
        self._rejected_marks: dict[str, int] = {}
        self._timeout_marks: dict[str, int] = {}
        self.control_output = 0.0
        self.setpoint_deg = 0.0
        self.estimates = {"PlateSpeedEstimate": 0.0, "TireForceEstimate": 0.0,
                          "ThrottleRateEstimate": 0.0}
        self.monitors: dict[str, RxMonitor] = {}
        self._required_monitors: tuple[RxMonitor, ...] = ()
        self.diagnostics: Any = None
        """The UDS server (:func:`ecu.diagnostics.attach_diagnostics`), if any: it runs in its own
        tasks, so the control task does not look at it."""
        self.every(period_s, self._run, phase_s=phase_s, name=f"{self.loop}_loop")
        self.transmit("ECU_Status", self._status, phase_s=status_phase_s)
        self.transmit("ECU_Estimates", self._estimates, phase_s=status_phase_s)
        self._debug_source, self._debug_scales = layout(self.loop, controller)
        self._debug_frame: dict[str, float] = {"Source": float(SOURCE_NONE)}
        if "ECU_Debug" in self.network.messages:
            self.transmit("ECU_Debug", self._debug, phase_s=status_phase_s)

    # -- inputs and faults ----------------------------------------------------

    def _input(self, message: str) -> RxMonitor:
        monitor = self.on(message)
        self.monitors[message] = monitor
        c = monitor.errors
        self._error_marks[message] = (c["crc"] + c["dlc"],
                                      c["counter_repeated"] + c["counter_skipped"] + c["counter_jump"])
        self._rejected_marks[message] = monitor.rejected
        self._timeout_marks[message] = monitor.timeouts
        return monitor

    def _flag_errors(self, monitor: RxMonitor) -> None:
        """Raise ``FaultCrc`` / ``FaultCounter`` for the errors ``monitor`` counted since the last look."""
        name = monitor.codec.name
        c = monitor.errors
        crc, counter = c["crc"] + c["dlc"], c["counter_repeated"] + c["counter_skipped"] + c["counter_jump"]
        crc0, counter0 = self._error_marks[name]
        if crc > crc0:
            self.faults["FaultCrc"] = 1
        if counter > counter0:
            self.faults["FaultCounter"] = 1
        self._error_marks[name] = (crc, counter)
        self._rejected_marks[name] = monitor.rejected

    def _inputs_valid(self, t_ns: int) -> bool:
        """Check the required inputs; raise the fault flags of those that are not valid, and of those
        that rejected a frame since the last step although good frames made them valid again (a
        sensor faster than the loop, or frames read in a burst)."""
        ok = True
        for monitor in self._required_monitors:
            # fast path: RxMonitor.is_valid without the calls (a fresh good streak)
            last = monitor.last_good_ns
            if not ((last is not None and monitor.good_streak >= monitor.recovery_frames
                     and (monitor.timeout_ns is None or t_ns - last <= monitor.timeout_ns))
                    or monitor.is_valid(t_ns)):
                ok = False
                # timed out now, or since the last status frame: a late frame that arrives while the
                # ECU's own process was late notes the timeout on receive, and the input is still
                # recovering (a good streak too short) when the next step runs
                if monitor.is_timed_out(t_ns) or monitor.timeouts != self._timeout_marks[monitor.codec.name]:
                    self.faults["FaultTimeout"] = 1
                self._flag_errors(monitor)
            elif monitor.rejected != self._rejected_marks[monitor.codec.name]:
                self._flag_errors(monitor)
        return ok

    def _run(self, t_ns: int) -> None:
        last = self._last_run_ns
        if last is not None and t_ns - last > self.period_ns + self.period_ns // 2:
            self.loop_overruns = min(255, self.loop_overruns + (t_ns - last) // self.period_ns - 1)
        self._last_run_ns = t_ns
        self.steps += 1
        if self._inputs_valid(t_ns) and self._plausible():
            if self.mode != MODE_CLOSED_LOOP:
                if self.mode == MODE_FALLBACK:
                    self.recoveries += 1
                self.reset_controller()
                self.mode = MODE_CLOSED_LOOP
            self.control(t_ns)
        else:
            if self.mode == MODE_CLOSED_LOOP:
                self.fallbacks += 1
                self.mode = MODE_FALLBACK
            if self.mode == MODE_FALLBACK:
                self._reported_fallback = True
            self.safe(t_ns)

    def _plausible(self) -> bool:
        return True

    @property
    def required(self) -> tuple[str, ...]:
        """Names of the inputs without which the loop falls back."""
        return tuple(m.codec.name for m in self._required_monitors)

    @required.setter
    def required(self, names: tuple[str, ...]) -> None:
        self._required_monitors = tuple(self.monitors[n] for n in names)

    @staticmethod
    def fresh(monitor: RxMonitor, t_ns: int) -> bool:
        """``monitor.is_valid(t_ns)``, with a call-free fast path."""
        last = monitor.last_good_ns
        if (last is not None and monitor.good_streak >= monitor.recovery_frames
                and (monitor.timeout_ns is None or t_ns - last <= monitor.timeout_ns)):
            return True
        return monitor.is_valid(t_ns)

    # -- what the loops implement ---------------------------------------------

    def control(self, t_ns: int) -> None:
        raise NotImplementedError

    def safe(self, t_ns: int) -> None:
        raise NotImplementedError

    def reset_controller(self) -> None:
        raise NotImplementedError

    # -- status frames ----------------------------------------------------------

    def _status(self, t_ns: int) -> dict[str, float | str]:
        mode = MODE_FALLBACK if (self.mode == MODE_FALLBACK or self._reported_fallback) else self.mode
        values: dict[str, float | str] = {
            "Mode": mode,
            "Controller": CONTROLLER_ENUM[self.controller_name],
            "LoopOverruns": float(self.loop_overruns),
            "ControlOutput": self.control_output,
            "Setpoint": min(max(self.setpoint_deg, 0.0), 100.0),
        }
        values.update({k: float(v) for k, v in self.faults.items()})
        if self.mode != MODE_FALLBACK:
            for key in self.faults:
                self.faults[key] = 0
            for name, monitor in self.monitors.items():
                self._timeout_marks[name] = monitor.timeouts
        self._reported_fallback = False
        return values

    def _estimates(self, t_ns: int) -> dict[str, float]:
        return {k: (v if math.isfinite(v) else 0.0) for k, v in self.estimates.items()}

    def _debug(self, t_ns: int) -> dict[str, float]:
        """``ECU_Debug``: the controller's ``debug_values()`` (s and two estimator states, SI),
        in its layout's counts (:mod:`ecu.debug`); not available (NaN, ``Source`` NONE) for a
        controller without it."""
        frame = self._debug_frame
        controller: Any = getattr(self, "controller", None)
        source = getattr(controller, "debug_values", None)
        if source is None or self._debug_source == SOURCE_NONE:
            frame["Source"] = float(SOURCE_NONE)
            values: tuple[float, float, float] = (math.nan, math.nan, math.nan)
        else:
            frame["Source"] = float(self._debug_source)
            values = source()
        scales = self._debug_scales
        frame["DebugSurface"] = to_raw(values[0], scales[0])
        frame["DebugState1"] = to_raw(values[1], scales[1])
        frame["DebugState2"] = to_raw(values[2], scales[2])
        return frame


def samples_since(slot: int | None, counter: int) -> tuple[int, int]:
    """Sensor samples a control period brings, from the E2E counter of the newest good frame.

    ``slot`` is the counter of the sample the controller used last (``None``: none yet). Returns
    ``(samples, new slot)``: ``counter - slot`` (mod 16) new samples, as a rule 1; 0 when the newest
    frame is still the slot's own (the next one came late, behind other frames); 2 or more after
    that or when frames were lost.
    """
    if slot is None:
        return 1, counter
    return (counter - slot) & 15, counter


class EtcEcuNode(EcuNode):
    """Electronic throttle loop: ``ETC_Sensor`` + ``Driver_Cmd`` → ``ETC_Cmd`` every period.

    Parameters
    ----------
    network
        The DBC network (default: the project DBC).
    controller
        ``"smc"`` (:class:`~ecu.etc_controller.EtcSlidingModeController`), ``"pid"``
        (:class:`~ecu.etc_controller.EtcPidController`) or ``"none"`` (0 V, open loop).
    period_s, phase_s
        Control period (1 ms; sweeps use 0.5–5 ms) and phase (after the sensor frame).
    nominal, smc_gains, pid_gains
        Overrides of the nominal model and of the gains
        (default gains: ``for_period(period_s)``).
    default_setpoint_deg
        Setpoint used while no valid ``Driver_Cmd`` is seen (``None``: that is a fault).
    fuse_sensors
        Average the two throttle position sensors (when plausible) to halve the
        noise variance of the angle the controller sees.
    """

    loop = "etc"

    def __init__(self, network: Network | None = None, controller: str = "smc", *,
                 period_s: float = 1e-3, phase_s: float = 0.5e-3,
                 nominal: EtcNominal | None = None, smc_gains: EtcSmcGains | None = None,
                 pid_gains: EtcPidGains | None = None,
                 default_setpoint_deg: float | None = None, fuse_sensors: bool = True) -> None:
        super().__init__(network, controller, period_s, phase_s)
        self.nominal = nominal or EtcNominal()
        self.default_setpoint_deg = default_setpoint_deg
        self.fuse_sensors = fuse_sensors
        self.sensor = self._input("ETC_Sensor")
        self.driver = self._input("Driver_Cmd")
        self.required = ("ETC_Sensor",) if default_setpoint_deg is not None else (
            "ETC_Sensor", "Driver_Cmd")
        timing = EtcTiming(period_s, min(0.5e-3, 0.4 * period_s), min(self.frame_s, 0.4 * period_s))
        self.controller: EtcSlidingModeController | EtcPidController | None
        if controller == "smc":
            self.controller = EtcSlidingModeController(self.nominal, timing, smc_gains)
        elif controller == "pid":
            self.controller = EtcPidController(self.nominal, timing, pid_gains)
        else:
            self.controller = None
        n = self.nominal
        self._tps2_offset = n.tps2_offset_v
        self._tps2_gain = n.tps2_gain_v_per_deg
        self._plausibility = n.plausibility_deg
        self._command = {"MotorVoltage": 0.0}
        self.position_deg = math.nan
        self._two_frames = 2.0 * self.frame_s
        self._late_ns = self.period_ns + self.period_ns // 2
        # the controller is told how many sensor samples each period brings (the frame counter's
        # step) where the sensor frame's cycle is the control period: its observer advances one
        # sample per call. Another period (a sweep's 0.5 or 2 ms ECU) keeps one call per period, on
        # the newest sample
        cycle = self.sensor.codec.cycle_time_ns
        self._count_samples = cycle is not None and cycle == self.period_ns
        self._sample_counter: int | None = None

    def _run(self, t_ns: int) -> None:
        """The 1 ms hot path, inlined: closed loop, fresh and plausible inputs; else the
        general :meth:`EcuNode._run` (fallback, recovery, fault flags)."""
        ctl = self.controller
        sensor = self.sensor
        last = sensor.last_good_ns
        timeout = sensor.timeout_ns
        if (self.mode == MODE_CLOSED_LOOP and ctl is not None and last is not None
                and timeout is not None and sensor.good_streak >= sensor.recovery_frames
                and t_ns - last <= timeout):
            driver = self.driver
            d_last = driver.last_good_ns
            d_timeout = driver.timeout_ns
            driver_ok = (d_last is not None and d_timeout is not None
                         and driver.good_streak >= driver.recovery_frames
                         and t_ns - d_last <= d_timeout)
            default = self.default_setpoint_deg
            if driver_ok or default is not None:
                values = sensor.values
                pos = values["ThrottlePosition"]
                pos2 = (values["ThrottleSensor2"] - self._tps2_offset) / self._tps2_gain
                limit = self._plausibility
                if -limit < pos - pos2 < limit:
                    previous = self._last_run_ns
                    if previous is not None and t_ns - previous > self._late_ns:
                        self.loop_overruns = min(
                            255, self.loop_overruns + (t_ns - previous) // self.period_ns - 1)
                    self._last_run_ns = t_ns
                    self.steps += 1
                    position = 0.5 * (pos + pos2) if self.fuse_sensors else pos
                    self.position_deg = position
                    setpoint = driver.values["ThrottleSetpoint"] if driver_ok else default
                    self.setpoint_deg = setpoint  # type: ignore[assignment]
                    delay = (t_ns - last) * 1e-9 + self._two_frames
                    samples = 1
                    counter = sensor.last_counter
                    if self._count_samples and counter is not None:
                        samples, self._sample_counter = samples_since(self._sample_counter, counter)
                    u = ctl.step(position, values["MotorCurrent"], setpoint, delay,  # type: ignore[arg-type]
                                 samples)
                    self.control_output = u
                    command = self._command
                    command["MotorVoltage"] = u
                    self.send("ETC_Cmd", command)
                    return
        super()._run(t_ns)

    def _estimates(self, t_ns: int) -> dict[str, float]:
        if self.controller is not None:
            self.estimates["PlateSpeedEstimate"] = self.controller.speed_estimate * RAD_TO_DEG
        return super()._estimates(t_ns)

    def _plausible(self) -> bool:
        values = self.sensor.values
        pos = values["ThrottlePosition"]
        pos2 = (values["ThrottleSensor2"] - self._tps2_offset) / self._tps2_gain
        if -self._plausibility < pos - pos2 < self._plausibility:
            self.position_deg = 0.5 * (pos + pos2) if self.fuse_sensors else pos
            return True
        self.faults["FaultPlausibility"] = 1
        return False

    def reset_controller(self) -> None:
        self._sample_counter = None
        if self.controller is not None:
            self.controller.reset()

    def control(self, t_ns: int) -> None:
        sensor = self.sensor
        values = sensor.values
        if self.fresh(self.driver, t_ns):
            setpoint = self.driver.values["ThrottleSetpoint"]
        else:
            setpoint = self.default_setpoint_deg if self.default_setpoint_deg is not None else 0.0
        self.setpoint_deg = setpoint
        ctl = self.controller
        if ctl is None:
            u = 0.0
        else:
            age = (t_ns - (sensor.last_good_ns or t_ns)) * 1e-9 + self.frame_s
            samples = 1
            counter = sensor.last_counter
            if self._count_samples and counter is not None:
                samples, self._sample_counter = samples_since(self._sample_counter, counter)
            u = ctl.step(self.position_deg, values["MotorCurrent"], setpoint, age + self.frame_s, samples)
        self.control_output = u
        command = self._command
        command["MotorVoltage"] = u
        self.send("ETC_Cmd", command)

    def safe(self, t_ns: int) -> None:
        self.control_output = 0.0
        command = self._command
        command["MotorVoltage"] = 0.0
        self.send("ETC_Cmd", command)


class PtaEcuNode(EcuNode):
    """Pneumatic throttle loop: ``PTA_Sensor`` + ``Driver_Cmd`` → ``PTA_ValveCmd`` (10 ms).

    ``controller``: ``"smc"`` (:class:`~ecu.pta_controller.PtaSlidingModeController`),
    ``"pid"`` (:class:`~ecu.pta_controller.PtaPidController`) or ``"none"`` (VENT).
    ``ControlOutput`` in ``ECU_Status`` is the valve state (0 HOLD, 1 VACUUM, 2 VENT).
    """

    loop = "pta"
    VALVE_CODE = {"HOLD": 0.0, "VACUUM": 1.0, "VENT": 2.0}

    def __init__(self, network: Network | None = None, controller: str = "smc", *,
                 period_s: float = 0.01, phase_s: float = 0.002,
                 nominal: PtaNominal | None = None, smc_gains: PtaSmcGains | None = None,
                 pid_gains: PtaPidGains | None = None,
                 default_setpoint_deg: float | None = None) -> None:
        super().__init__(network, controller, period_s, phase_s)
        self.nominal = nominal or PtaNominal()
        self.default_setpoint_deg = default_setpoint_deg
        self.sensor = self._input("PTA_Sensor")
        self.driver = self._input("Driver_Cmd")
        self.required = ("PTA_Sensor",) if default_setpoint_deg is not None else (
            "PTA_Sensor", "Driver_Cmd")
        self.controller: PtaSlidingModeController | PtaPidController | None
        if controller == "smc":
            self.controller = PtaSlidingModeController(self.nominal, period_s, smc_gains)
        elif controller == "pid":
            self.controller = PtaPidController(self.nominal, period_s, pid_gains)
        else:
            self.controller = None
        self._command: dict[str, float | str] = {"Valve": VENT}

    def reset_controller(self) -> None:
        if self.controller is not None:
            self.controller.reset()

    def control(self, t_ns: int) -> None:
        if self.fresh(self.driver, t_ns):
            setpoint = self.driver.values["ThrottleSetpoint"]
        else:
            setpoint = self.default_setpoint_deg if self.default_setpoint_deg is not None else 7.0
        self.setpoint_deg = setpoint
        ctl = self.controller
        if ctl is None:
            valve = VENT
        else:
            valve = ctl.step(self.sensor.values["ThrottleAngle"], setpoint)
            self.estimates["ThrottleRateEstimate"] = ctl.rate_estimate
        self.control_output = self.VALVE_CODE[valve]
        self._command["Valve"] = valve
        self.send("PTA_ValveCmd", self._command)

    def safe(self, t_ns: int) -> None:
        self.control_output = self.VALVE_CODE[VENT]
        self._command["Valve"] = VENT
        self.send("PTA_ValveCmd", self._command)


class TractionEcuNode(EcuNode):
    """Traction loop: ``Engine_Status`` (+ ``Wheel_Speeds``) → ``Spark_Cmd`` (10 ms).

    ``controller``: ``"smc"`` (§3.2, needs the wheel speeds), ``"dofsac"``
    (engine speed only), ``"optimal-dofsac"`` (§3.3, wheel speeds for the
    force estimate) or ``"none"`` (multiplier 1). ``ControlOutput`` is the
    multiplier; ``ECU_Estimates.TireForceEstimate`` the estimated tire force.
    """

    loop = "traction"

    def __init__(self, network: Network | None = None, controller: str = "smc", *,
                 period_s: float = 0.01, phase_s: float = 0.002,
                 nominal: TractionNominal | None = None,
                 smc_gains: TractionSmcGains | None = None,
                 dofsac_gains: DofsacGains | None = None,
                 optimizer_gains: OptimalDofsacGains | None = None,
                 torque_map: Any = None, status_phase_s: float | None = None) -> None:
        # the estimates go out just after the step that computed them (not a period late)
        super().__init__(network, controller, period_s, phase_s,
                         phase_s + 0.0003 if status_phase_s is None else status_phase_s)
        self.nominal = nominal or TractionNominal()
        self.engine = self._input("Engine_Status")
        self.wheels = self._input("Wheel_Speeds")
        needs_wheels = controller in ("smc", "optimal-dofsac")
        self.required = ("Engine_Status", "Wheel_Speeds") if needs_wheels else ("Engine_Status",)
        self.controller: (TractionSlidingModeController | DofsacController
                          | OptimalDofsacController | None)
        if controller == "smc":
            self.controller = TractionSlidingModeController(self.nominal, period_s, smc_gains,
                                                            torque_map)
        elif controller == "dofsac":
            self.controller = DofsacController(self.nominal, period_s, dofsac_gains)
        elif controller == "optimal-dofsac":
            self.controller = OptimalDofsacController(self.nominal, period_s, dofsac_gains,
                                                      optimizer_gains, torque_map)
        else:
            self.controller = None
        self._command = {"SparkTorqueMultiplier": 1.0}
        self.control_output = 1.0

    def reset_controller(self) -> None:
        if self.controller is not None:
            self.controller.reset()

    def control(self, t_ns: int) -> None:
        ctl = self.controller
        if ctl is None:
            u = 1.0
        else:
            engine = self.engine.values
            wheels = self.wheels.values if self.fresh(self.wheels, t_ns) else None
            driven = wheels["DrivenWheelSpeed"] if wheels else 0.0
            undriven = wheels["UndrivenWheelSpeed"] if wheels else 0.0
            # sample age (the frame's flight before its arrival) plus the command's flight
            sampled = self.engine.last_rx_ns
            delay = ((t_ns - sampled) * 1e-9 if sampled is not None else 0.0) + 2.0 * self.frame_s
            u = ctl.step(engine["EngineSpeed"], engine["ThrottleAngle"], driven, undriven, delay)
            self.estimates["TireForceEstimate"] = ctl.force_estimate
        self.control_output = u
        self._command["SparkTorqueMultiplier"] = u
        self.send("Spark_Cmd", self._command)

    def safe(self, t_ns: int) -> None:
        self.control_output = 1.0
        self._command["SparkTorqueMultiplier"] = 1.0
        self.send("Spark_Cmd", self._command)


def make_ecu_node(loop: str, controller: str = "smc", *, network: Network | None = None,
                  period_s: float | None = None, params: Mapping[str, float] | None = None,
                  **kwargs: Any) -> EcuNode:
    """Build the ECU node of ``loop`` (``etc``, ``pta``, ``traction``).

    ``params`` override fields of the loop's nominal model and of its
    controller's gains by name (e.g. ``{"c1": 120, "coulomb": 3000}`` … see
    :mod:`ecu.nominal` and the ``*Gains`` classes); an unknown name is a
    :class:`~canhil.errors.UserError` listing the valid ones.
    """
    rest = dict(params or {})
    if loop not in LOOP_CONTROLLERS:
        raise UserError(f"ecu: unknown loop {loop!r} (one of {', '.join(LOOP_CONTROLLERS)})")
    if loop == "etc":
        period = period_s or DEFAULT_PERIOD_S["etc"]
        nominal_e, rest = override(EtcNominal(), rest)
        smc_e, rest = _apply(EtcSmcGains.for_period(period), rest)
        pid_e, rest = _apply(EtcPidGains.for_period(period), rest)
        _check_rest(loop, rest, [EtcNominal(), EtcSmcGains(), EtcPidGains()])
        return EtcEcuNode(network, controller, period_s=period, nominal=nominal_e,
                          smc_gains=smc_e, pid_gains=pid_e, **kwargs)
    if loop == "pta":
        period = period_s or DEFAULT_PERIOD_S["pta"]
        nominal_p, rest = override(PtaNominal(), rest)
        smc_p, rest = _apply(PtaSmcGains(), rest)
        pid_p, rest = _apply(PtaPidGains(), rest)
        _check_rest(loop, rest, [PtaNominal(), PtaSmcGains(), PtaPidGains()])
        return PtaEcuNode(network, controller, period_s=period, nominal=nominal_p,
                          smc_gains=smc_p, pid_gains=pid_p, **kwargs)
    period = period_s or DEFAULT_PERIOD_S["traction"]
    nominal_t, rest = override(TractionNominal(), rest)
    smc_t, rest = _apply(TractionSmcGains(), rest)
    dofsac_t, rest = _apply(DofsacGains(), rest)
    opt_t, rest = _apply(OptimalDofsacGains(), rest)
    _check_rest(loop, rest, [TractionNominal(), TractionSmcGains(), DofsacGains(),
                             OptimalDofsacGains()])
    return TractionEcuNode(network, controller, period_s=period, nominal=nominal_t,
                           smc_gains=smc_t, dofsac_gains=dofsac_t, optimizer_gains=opt_t,
                           **kwargs)


def _check_rest(loop: str, rest: dict[str, float], objects: list[Any]) -> None:
    if rest:
        valid = sorted({f.name for obj in objects for f in fields(obj)})
        raise UserError(f"ecu {loop}: unknown --param {', '.join(sorted(rest))}; "
                        f"valid: {', '.join(valid)}")
