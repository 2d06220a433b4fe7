"""The plant nodes: each plant model on the bus as DBC node ``PLANT``.

A plant node

* holds each actuator command (zero-order hold) from the instant its frame
  arrives; only a *valid* input is applied (``Node.valid``: good CRC and
  counter, recovered after errors, not timed out), otherwise the safe state:
  ETC 0 V (the spring returns the plate to limp-home), pneumatic VENT, spark
  multiplier 1 (no intervention), pedal 0 %;
* applies a timeout at its exact instant, 3 cycle times after the last good
  frame (the plant is advanced to that instant and the safe command held from
  there), so the safe state does not wait for the next event;
* advances its model lazily, to the time of every event (frame arrival,
  transmit instant), and samples its sensors at each transmit instant;
* sends sensor frames at their DBC cycle and a truth frame for the tester
  (``Plant_TruthThrottle`` or ``Plant_Truth``).

A command frame that leaves the held value unchanged does not advance the
model (the dynamics do not change), which keeps the 10 ms plants cheap.
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any, Final

from canhil.codec import Network, Reception, RxMonitor
from canhil.node import Node
from plant_emulator.etc import ElectronicThrottle, EtcParams
from plant_emulator.pneumatic import VACUUM, VALVE_NAMES, VENT, PneumaticActuator, PtaParams
from plant_emulator.sensors import NoiseSource, ThrottlePositionPair
from plant_emulator.traction import (
    RPM,
    SURFACE_CODES,
    SurfaceSchedule,
    TractionParams,
    TractionVehicle,
)

NODE_NAME: Final = "PLANT"
NO_DEADLINE: Final = 1 << 62
"""Sentinel: no timeout pending."""
KMH: Final = 3.6
"""km/h per m/s."""


class HeldCommand:
    """One actuator command held from its frame's arrival, with its safe value.

    Parameters
    ----------
    node
        The plant node (its :meth:`PlantNode.advance` runs before a change).
    message, signal
        Where the command comes from.
    safe_value
        Value held while the message is not valid.
    apply
        ``apply(value)`` sets the plant input.
    convert
        Maps the received value to the applied one (``None`` for a value that
        cannot be applied: the safe value is held and the command counts as
        not valid).
    """

    def __init__(self, node: PlantNode, message: str, signal: str, safe_value: Any,
                 apply: Callable[[Any], None],
                 convert: Callable[[Any], Any] | None = None) -> None:
        self.node = node
        self.message = message
        self.signal = signal
        self.safe_value = safe_value
        self._apply = apply
        self._convert = convert
        self.value: Any = safe_value
        self.valid = False
        self.deadline_ns: int | None = None
        """Instant at which the held value times out (``None`` while safe)."""
        self.monitor: RxMonitor = node.on(message, self._on_frame)
        self.changes = 0
        apply(safe_value)

    def _on_frame(self, t_ns: int, reception: Reception) -> None:
        node = self.node
        if node._earliest_deadline <= t_ns:
            node.advance(t_ns)  # the held value timed out before this frame
        monitor = self.monitor
        deadline: int | None = None
        if monitor.is_valid(t_ns):
            valid = True
            value = monitor.values[self.signal]
            if self._convert is not None:
                value = self._convert(value)
                if value is None:
                    valid, value = False, self.safe_value
            if valid and monitor.timeout_ns is not None and monitor.last_good_ns is not None:
                deadline = monitor.last_good_ns + monitor.timeout_ns + 1
        else:
            valid, value = False, self.safe_value
        if value != self.value or valid != self.valid:
            node.advance(t_ns)
            self.value = value
            self.valid = valid
            self.changes += 1
            self._apply(value)
        if deadline != self.deadline_ns:
            self.deadline_ns = deadline
            node.deadlines_changed()

    def time_out(self) -> None:
        """The held command expired (the model is at the deadline): hold the safe value."""
        self.deadline_ns = None
        self.node.deadlines_changed()
        self.valid = False
        if self.value != self.safe_value:
            self.value = self.safe_value
            self.changes += 1
            self._apply(self.safe_value)


class PlantNode(Node):
    """Base of the plant nodes: held commands, exact timeouts, lazy advance.

    Parameters
    ----------
    network
        The DBC network.
    seed
        Seed of the sensor noise.
    """

    def __init__(self, network: Network, seed: int | None = 0) -> None:
        super().__init__(network, NODE_NAME)
        self.noise = NoiseSource(seed)
        self.commands: list[HeldCommand] = []
        self._earliest_deadline = NO_DEADLINE
        self._advance_model: Callable[[int], None] = _no_model
        """Advance the plant model to ``t_ns`` (subclasses bind the model's ``advance_to``)."""

    @property
    def safe_state(self) -> bool:
        """True while any command is not valid (its safe value is held)."""
        return not all(c.valid for c in self.commands)

    def deadlines_changed(self) -> None:
        """Recompute the earliest pending timeout (called by the commands)."""
        earliest = NO_DEADLINE
        for command in self.commands:
            d = command.deadline_ns
            if d is not None and d < earliest:
                earliest = d
        self._earliest_deadline = earliest

    def advance(self, t_ns: int) -> None:
        """Advance the model to ``t_ns``, applying any timeout at its own instant on the way."""
        while self._earliest_deadline <= t_ns:
            first = min((c for c in self.commands if c.deadline_ns is not None),
                        key=lambda c: c.deadline_ns)  # type: ignore[arg-type,return-value]
            assert first.deadline_ns is not None
            self._advance_model(first.deadline_ns)
            first.time_out()
        self._advance_model(t_ns)


class EtcPlantNode(PlantNode):
    """Electronic throttle body on the bus.

    Receives ``ETC_Cmd.MotorVoltage``; sends ``ETC_Sensor`` (1 ms: the TPS pair
    and the motor current, with noise) and ``Plant_TruthThrottle`` (10 ms:
    true plate angle, plate speed and current, and ``SafeState``).

    Parameters
    ----------
    network
        The DBC network.
    params
        Throttle parameters.
    seed
        Seed of the sensor noise.
    phase_s
        Phase of the transmit tasks.
    """

    def __init__(self, network: Network, params: EtcParams | None = None, seed: int | None = 0,
                 *, phase_s: float = 0.0) -> None:
        super().__init__(network, seed)
        self.params = params if params is not None else EtcParams()
        self.plant = ElectronicThrottle(self.params)
        self._advance_model = self.plant.advance_to
        p = self.params
        self.tps = ThrottlePositionPair(self.noise.channel(p.tps_noise_deg),
                                        self.noise.channel(p.tps2_noise_v))
        self._current_noise = self.noise.channel(p.current_noise_a)
        self.voltage = HeldCommand(self, "ETC_Cmd", "MotorVoltage", 0.0, self.plant.set_voltage)
        self.commands.append(self.voltage)
        self.transmit("ETC_Sensor", self._sensor, phase_s=phase_s)
        self.transmit("Plant_TruthThrottle", self._truth, phase_s=phase_s)

    def _sensor(self, t_ns: int) -> dict[str, float]:
        self.advance(t_ns)
        angle, _, current = self.plant.sample()
        tps1, tps2 = self.tps.sample(angle)
        return {"ThrottlePosition": tps1, "ThrottleSensor2": tps2,
                "MotorCurrent": current + self._current_noise()}

    def _truth(self, t_ns: int) -> dict[str, float]:
        self.advance(t_ns)
        angle, speed, current = self.plant.sample()
        return {"SafeState": float(self.safe_state), "PlateAngle": angle, "PlateSpeed": speed,
                "MotorCurrentTrue": current}


def _no_model(t_ns: int) -> None:
    raise NotImplementedError("a plant node binds _advance_model to its model's advance_to")


def _valve_state(raw: Any) -> int | None:
    code = int(raw)
    return code if code in VALVE_NAMES else None


class PtaPlantNode(PlantNode):
    """Pneumatic throttle actuator on the bus.

    Receives ``PTA_ValveCmd.Valve`` (HOLD / VACUUM / VENT; RESERVED is not a
    usable command and holds VENT); sends ``PTA_Sensor`` (10 ms, the angle
    with noise) and ``Plant_TruthThrottle`` (10 ms: true angle and rate,
    ``MotorCurrentTrue`` 0, ``SafeState``).
    """

    def __init__(self, network: Network, params: PtaParams | None = None, seed: int | None = 0,
                 *, phase_s: float = 0.0) -> None:
        super().__init__(network, seed)
        self.params = params if params is not None else PtaParams()
        self.plant = PneumaticActuator(self.params)
        self._advance_model = self.plant.advance_to
        self._noise = self.noise.channel(self.params.position_noise_deg)
        self.valve = HeldCommand(self, "PTA_ValveCmd", "Valve", VENT, self.plant.set_valve,
                                 convert=_valve_state)
        self.commands.append(self.valve)
        self.transmit("PTA_Sensor", self._sensor, phase_s=phase_s)
        self.transmit("Plant_TruthThrottle", self._truth, phase_s=phase_s)

    def _sensor(self, t_ns: int) -> dict[str, float]:
        self.advance(t_ns)
        return {"ThrottleAngle": self.plant.angle_deg + self._noise()}

    def _truth(self, t_ns: int) -> dict[str, float]:
        self.advance(t_ns)
        return {"SafeState": float(self.safe_state), "PlateAngle": self.plant.angle_deg,
                "PlateSpeed": self.plant.rate_deg_s, "MotorCurrentTrue": 0.0}


class TractionPlantNode(PlantNode):
    """Traction vehicle on the bus.

    Receives ``Spark_Cmd.SparkTorqueMultiplier`` (safe: 1) and
    ``Driver_Cmd.PedalPosition`` (safe: 0 %, closed throttle); sends
    ``Engine_Status`` (engine speed, throttle angle), ``Wheel_Speeds``
    (driven and undriven wheel, km/h) with noise, and ``Plant_Truth``
    (surface, tire force, the surface's peak force ``TireForceMax``, slip).

    Parameters
    ----------
    network
        The DBC network.
    params
        Vehicle parameters.
    seed
        Seed of the sensor noise.
    schedule
        Road surface over time or distance (default: dry).
    phase_s
        Phase of the transmit tasks.
    """

    def __init__(self, network: Network, params: TractionParams | None = None,
                 seed: int | None = 0, *, schedule: SurfaceSchedule | None = None,
                 phase_s: float = 0.0) -> None:
        super().__init__(network, seed)
        self.params = params if params is not None else TractionParams()
        self.plant = TractionVehicle(self.params, schedule)
        self._advance_model = self.plant.advance_to
        p = self.params
        self._rpm_noise = self.noise.channel(p.engine_speed_noise_rpm)
        self._throttle_noise = self.noise.channel(p.throttle_noise_deg)
        self._driven_noise = self.noise.channel(p.wheel_speed_noise_kmh)
        self._undriven_noise = self.noise.channel(p.wheel_speed_noise_kmh)
        self.spark = HeldCommand(self, "Spark_Cmd", "SparkTorqueMultiplier", 1.0,
                                 self.plant.set_spark_multiplier)
        self.pedal = HeldCommand(self, "Driver_Cmd", "PedalPosition", 0.0, self.plant.set_pedal)
        self.commands += [self.spark, self.pedal]
        self.transmit("Engine_Status", self._engine, phase_s=phase_s)
        self.transmit("Wheel_Speeds", self._wheels, phase_s=phase_s)
        self.transmit("Plant_Truth", self._truth, phase_s=phase_s)

    @property
    def safe_state(self) -> bool:
        """True while the spark command is not valid (multiplier 1 held)."""
        return not self.spark.valid

    def _engine(self, t_ns: int) -> dict[str, float]:
        self.advance(t_ns)
        plant = self.plant
        return {"EngineSpeed": plant.state[3] * RPM + self._rpm_noise(),
                "ThrottleAngle": plant.throttle_deg + self._throttle_noise()}

    def _wheels(self, t_ns: int) -> dict[str, float]:
        self.advance(t_ns)
        v, w = self.plant.state[0], self.plant.state[1]
        return {"DrivenWheelSpeed": self.params.wheel_radius_m * w * KMH + self._driven_noise(),
                "UndrivenWheelSpeed": v * KMH + self._undriven_noise()}

    def _truth(self, t_ns: int) -> dict[str, float | str]:
        self.advance(t_ns)
        plant = self.plant
        return {"Surface": plant.surface, "TireForce": plant.tire_force_n,
                "TireForceMax": plant.tire_force_max_n, "Slip": plant.slip}


PLANTS: dict[str, tuple[type[PlantNode], type]] = {
    "etc": (EtcPlantNode, EtcParams),
    "pta": (PtaPlantNode, PtaParams),
    "traction": (TractionPlantNode, TractionParams),
}
"""Plant nodes by their command-line name, with their parameter classes."""

__all__ = [
    "KMH", "NODE_NAME", "PLANTS", "SURFACE_CODES", "VACUUM", "EtcPlantNode", "HeldCommand",
    "PlantNode", "PtaPlantNode", "TractionPlantNode",
]
