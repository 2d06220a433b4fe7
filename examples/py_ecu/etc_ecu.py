"""A foreign electronic-throttle ECU: python-can and cantools only, no canhil code.

It is what a supplier's prototype looks like to the bench: it reads ``ETC_Sensor`` and
``Driver_Cmd`` from the bus, checks them itself (its own CRC-8 SAE J1850 over the E2E data id and
the payload, its own alive-counter and timeout checks), runs a throttle position controller (an
observer with the measured current as its input, a speed-profile cascade with spring and friction
feed-forward, an integrator, a hold decided on sample means) every 1 ms and sends
``ETC_Cmd`` with its own counter and CRC. When an input is invalid it sends the safe command 0 V
until it has seen 2 good frames again. Only the DBC file is shared with the bench.

    python examples/py_ecu/etc_ecu.py --interface udp_multicast --bus-option port=45000
    canhil run etc_step --realtime --dut ecu --interface udp_multicast --bus-option port=45000

``--defect`` breaks the contract on purpose (``no-safe-state``: keep the last command when the inputs
are lost; ``bad-crc``: a wrong CRC in every frame; ``no-recovery``: stay at 0 V after the first
timeout; ``repeat-counter``: the alive counter never moves; ``slow``: ``ETC_Cmd`` every 2 ms).
``--time-scale K`` runs every period and timeout K times slower (the bench's slow motion).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
from pathlib import Path
from typing import Any

import can
import cantools

DBC = Path(__file__).resolve().parents[2] / "dbc" / "canhil.dbc"
DEFECTS = ("none", "no-safe-state", "bad-crc", "no-recovery", "repeat-counter", "slow")
PERIOD_S = 0.001


def _crc_table() -> list[int]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return table


CRC_TABLE = _crc_table()


def crc8(data_id: int, payload: bytes) -> int:
    """CRC-8 SAE J1850 (0x1D, init 0xFF, xor 0xFF) over the data id (low, high) and bytes 1..7."""
    crc = 0xFF
    for byte in (data_id & 0xFF, data_id >> 8, *payload[1:]):
        crc = CRC_TABLE[crc ^ byte]
    return crc ^ 0xFF


def data_id_of(message: cantools.database.can.Message) -> int:
    """The message's ``E2E_DataID`` attribute (DBC)."""
    assert message.dbc is not None
    return int(message.dbc.attributes["E2E_DataID"].value)


class Input:
    """Receiver checks of one message: CRC, DLC, repeated counter, timeout (3 cycles), 2 good frames to recover."""

    def __init__(self, message: cantools.database.can.Message) -> None:
        self.message = message
        self.data_id = data_id_of(message)
        self.timeout_s = 3 * (message.cycle_time or 0) / 1000.0
        self.last_good: float | None = None
        self.counter: int | None = None
        self.streak = 0
        self.values: dict[str, float] = {}

    def receive(self, t: float, data: bytes) -> None:
        if self.last_good is not None and t - self.last_good > self.timeout_s:
            self.streak = 0
        if len(data) != 8 or data[0] != crc8(self.data_id, data):
            self.streak = 0
            return
        counter = data[1] & 0x0F
        if counter == self.counter:
            self.streak = 0
            return
        self.counter = counter
        self.streak += 1
        self.last_good = t
        decoded = self.message.decode(data, decode_choices=False)
        assert isinstance(decoded, dict)
        self.values = {k: float(v) for k, v in decoded.items() if isinstance(v, int | float)}

    def valid(self, t: float) -> bool:
        return self.last_good is not None and t - self.last_good <= self.timeout_s and self.streak >= 2


class Controller:
    """Throttle position control at 1 ms: the fused sensor angle (deg), the motor current (A) -> motor voltage (V).

    The same law and numbers as the C ECU (``examples/c_ecu/etc_ecu.c``, ``control_step``; docs/dut.md says
    how they were chosen):

    * an observer of the angle, the speed and an unknown constant acceleration on the nominal plate, with the
      measured current as its input (a steady-state Kalman filter for 0.053 deg of sensor noise); it advances
      one period per new sample (the sensor frame's alive counter tells how many), on its own prediction over
      a sample it did not see;
    * the approach: a speed profile towards the setpoint (braking distance at ``brake_deg_s2``, linear near
      it), a speed loop on the observer's speed, the return spring's, the preload's and the Coulomb friction's
      voltage fed forward from the nominal model, an integrator for what the model misses;
    * the hold, decided on sample means: once the plate has been at rest (the mean of the last 8 samples moved
      less than ``rest_band_deg`` from the mean of the 8 before) for 8 samples in a row within
      ``hold_band_deg`` of the setpoint, the command is the nominal spring and preload voltage (the middle of
      the static band: no sensor noise reaches the motor); the hold's own mean error releases it (0.2 deg after
      8 samples, ``release_deg`` after 24).
    """

    SPRING_V_PER_DEG = 0.0060
    """Nominal spring torque per degree from limp-home, as holding voltage."""
    PRELOAD_V = 1.55
    """Nominal preload at limp-home, as holding voltage."""
    FRICTION_V = 1.1
    LIMP_HOME_DEG = 11.0
    ACCEL_PER_A = 10450.0
    """Nominal plate acceleration (deg/s²) per ampere; spring, preload, Coulomb and viscous terms below."""
    SPRING_PER_S2 = 41.4
    PRELOAD_DEG_S2 = 10800.0
    COULOMB_DEG_S2 = 7750.0
    VISCOUS_PER_S = 4.19
    WINDOW = 8

    def __init__(self, kv: float = 0.0357, brake_deg_s2: float = 27733.0, k_lin: float = 129.19,
                 ki: float = 315.1, deadband_deg: float = 0.0653, max_speed: float = 1500.0,
                 hold_band_deg: float = 0.0595, hold_speed: float = 32.5, friction: float = 1.820,
                 release_deg: float = 0.1252, rest_band_deg: float = 0.0698,
                 observer: tuple[float, float, float] = (0.4922, 149.43, 27457.0)) -> None:
        self.kv, self.brake, self.k_lin, self.ki = kv, brake_deg_s2, k_lin, ki
        self.deadband, self.max_speed = deadband_deg, max_speed
        self.hold_band, self.hold_speed, self.friction = hold_band_deg, hold_speed, friction
        self.release, self.rest_band = release_deg, rest_band_deg
        self.ko_x, self.ko_v, self.ko_d = observer
        self.reset()

    def reset(self) -> None:
        self.x: float | None = None
        self.v = 0.0
        self.d = 0.0
        self.current = 0.0
        self.integral = 0.0
        self.u = 0.0
        self.holding = False
        self.setpoint = 0.0
        self.samples: list[float] = []
        self.rest_count = 0
        self.hold_sum = 0.0
        self.hold_n = 0

    def hold_voltage(self, setpoint_deg: float) -> float:
        off = setpoint_deg - self.LIMP_HOME_DEG
        return self.SPRING_V_PER_DEG * off + (math.copysign(self.PRELOAD_V, off) if abs(off) > 0.2 else 0.0)

    def accel(self, x: float, v: float, current: float) -> float:
        """The plate acceleration (deg/s²) the nominal model expects, with the estimated unknown part."""
        dev = x - self.LIMP_HOME_DEG
        preload = math.copysign(self.PRELOAD_DEG_S2, dev) if abs(dev) > 0.05 else self.PRELOAD_DEG_S2 * dev / 0.05
        drive = self.ACCEL_PER_A * current - self.SPRING_PER_S2 * dev - preload - self.VISCOUS_PER_S * v + self.d
        if abs(v) < 3.0:
            if abs(drive) < self.COULOMB_DEG_S2:
                return -v / PERIOD_S  # stuck
            return drive - math.copysign(self.COULOMB_DEG_S2, drive)
        return drive - math.copysign(self.COULOMB_DEG_S2, v)

    def _mean(self, back: int) -> float:
        w = self.WINDOW
        return sum(self.samples[len(self.samples) - back - w:len(self.samples) - back]) / w

    def step(self, angle_deg: float, current_a: float, setpoint_deg: float, samples: int = 1) -> float:
        """One period; ``samples``: the sensor samples new since the last period (0, 1 or 2)."""
        if self.x is None:
            self.x, self.v, self.d, self.current, self.setpoint = angle_deg, 0.0, 0.0, current_a, setpoint_deg
            self.samples = [angle_deg] * (2 * self.WINDOW)
            samples = 0
        t = PERIOD_S
        for k in range(samples):
            a = self.accel(self.x, self.v, 0.5 * (self.current + current_a))
            xp = self.x + self.v * t + 0.5 * a * t * t
            vp = self.v + a * t
            if k < samples - 1:  # a sample it did not see
                self.x, self.v = xp, vp
                continue
            r = angle_deg - xp
            self.x = xp + self.ko_x * r
            self.v = vp + self.ko_v * r
            self.d = max(-30000.0, min(30000.0, self.d + self.ko_d * r))
        if samples > 0:
            self.current = current_a
            self.samples = (self.samples + [angle_deg] * samples)[-2 * self.WINDOW:]
            rest = abs(self._mean(0) - self._mean(self.WINDOW)) < self.rest_band
            self.rest_count = self.rest_count + 1 if rest else 0
            if self.holding:
                self.hold_sum += angle_deg
                self.hold_n += 1
        if setpoint_deg != self.setpoint:
            self.setpoint, self.holding, self.rest_count = setpoint_deg, False, 0
        e = setpoint_deg - self.x
        if self.holding:
            n = self.hold_n
            eh = setpoint_deg - self.hold_sum / max(n, 1)
            if not ((n >= self.WINDOW and abs(eh) > 0.2) or (n >= 3 * self.WINDOW and abs(eh) > self.release)
                    or abs(e) > 1.0):
                return self.u
            self.holding, self.rest_count = False, 0
        elif (self.rest_count >= self.WINDOW and abs(setpoint_deg - self._mean(0)) < self.hold_band
              and abs(self.v) < self.hold_speed):
            self.holding, self.hold_sum, self.hold_n, self.integral = True, 0.0, 0, 0.0
            self.u = self.hold_voltage(setpoint_deg)
            return self.u
        prof = math.sqrt(2.0 * self.brake * abs(e))
        if abs(e) * self.k_lin < prof:
            vd = self.k_lin * e
        else:
            vd = math.copysign(min(self.max_speed, prof), e)
        if abs(e) > self.deadband:
            self.integral = max(-4.0, min(4.0, self.integral + self.ki * e * t))
        friction = math.copysign(self.friction * self.FRICTION_V, vd) if abs(vd) > 20.0 else 0.0
        u = self.hold_voltage(setpoint_deg) + self.kv * (vd - self.v) + friction + self.integral
        self.u = max(-12.0, min(12.0, u))
        return self.u


class EtcEcu:
    """The ECU's logic: inputs, controller, the command frame. Time ``t`` in the ECU's own seconds."""

    def __init__(self, db: cantools.database.can.Database, defect: str = "none",
                 controller: Controller | None = None) -> None:
        self.db = db
        self.defect = defect
        self.sensor = Input(db.get_message_by_name("ETC_Sensor"))
        self.driver = Input(db.get_message_by_name("Driver_Cmd"))
        self.by_id = {self.sensor.message.frame_id: self.sensor, self.driver.message.frame_id: self.driver}
        self.cmd = db.get_message_by_name("ETC_Cmd")
        self.cmd_id = data_id_of(self.cmd)
        self.controller = controller or Controller()
        self.counter = 0
        self.closed_loop = False
        self.timed_out_once = False
        self.u = 0.0
        self.last_counter: int | None = None

    def receive(self, t: float, frame_id: int, data: bytes) -> None:
        inp = self.by_id.get(frame_id)
        if inp is not None:
            inp.receive(t, data)

    def command(self, t: float) -> float:
        ok = self.sensor.valid(t) and self.driver.valid(t)
        if ok and self.defect == "no-recovery" and self.timed_out_once:
            ok = False
        if ok:
            if not self.closed_loop:
                self.controller.reset()
                self.last_counter = None
                self.closed_loop = True
            s = self.sensor.values
            angle = 0.5 * (s["ThrottlePosition"] + (4.5 - s["ThrottleSensor2"]) / 0.04)
            counter = self.sensor.counter
            samples = 1 if self.last_counter is None or counter is None else (counter - self.last_counter) & 0x0F
            self.last_counter = counter
            self.u = self.controller.step(angle, s["MotorCurrent"], self.driver.values["ThrottleSetpoint"], samples)
        else:
            if self.closed_loop:
                self.timed_out_once = True
            self.closed_loop = False
            if self.defect != "no-safe-state":
                self.u = 0.0
        return self.u

    def frame(self, t: float) -> bytes:
        u = self.command(t)
        data = bytearray(self.cmd.encode({"CRC": 0, "Counter": self.counter, "MotorVoltage": round(u, 3)}))
        data[0] = crc8(self.cmd_id, bytes(data)) ^ (0x5A if self.defect == "bad-crc" else 0)
        if self.defect != "repeat-counter":
            self.counter = (self.counter + 1) & 0x0F
        return bytes(data)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--interface", default="udp_multicast")
    p.add_argument("--channel", default=None)
    p.add_argument("--bus-option", action="append", default=[], metavar="KEY=VALUE")
    p.add_argument("--dbc", type=Path, default=DBC)
    p.add_argument("--time-scale", type=float, default=1.0, help="wall seconds per ECU second (slow motion)")
    p.add_argument("--duration", type=float, default=None, help="ECU seconds to run (default: until Ctrl-C)")
    p.add_argument("--defect", choices=DEFECTS, default="none")
    args = p.parse_args(argv)
    kwargs: dict[str, Any] = {}
    for item in args.bus_option:
        key, _, value = item.partition("=")
        kwargs[key] = int(value) if value.isdigit() else value
    if args.channel is not None:
        kwargs["channel"] = args.channel
    elif args.interface == "udp_multicast":
        kwargs["channel"] = "239.74.163.2"
    bus = can.Bus(interface=args.interface, **kwargs)
    db = cantools.database.load_file(str(args.dbc))
    assert isinstance(db, cantools.database.can.Database)
    ecu = EtcEcu(db, args.defect)
    scale = args.time_scale
    period = PERIOD_S * (2 if args.defect == "slow" else 1)
    t0 = time.monotonic()
    due = 0.0
    print(f"etc_ecu: on {args.interface} {kwargs}, defect {args.defect}, time scale {scale:g}", file=sys.stderr,
          flush=True)
    try:
        while args.duration is None or due < args.duration:
            now = (time.monotonic() - t0) / scale
            if now >= due:
                bus.send(can.Message(arbitration_id=ecu.cmd.frame_id, data=ecu.frame(now), is_extended_id=False))
                due += period
                if due < now:  # far behind: skip, do not burst
                    due = now + period
                continue
            msg = bus.recv(timeout=(due - now) * scale)
            if msg is not None and not msg.is_error_frame:
                ecu.receive((time.monotonic() - t0) / scale, msg.arbitration_id, bytes(msg.data))
    except KeyboardInterrupt:
        pass
    finally:
        bus.shutdown()
    return 0


if __name__ == "__main__":
    sys.exit(main())
