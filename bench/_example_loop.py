"""A minimal closed loop on the virtual bus (an example for node authors)."""

from __future__ import annotations

import time

from canhil.codec import Network, Reception
from canhil.node import Node
from canhil.virtual import FrameRecorder, VirtualRuntime

NET = Network()


class Plant(Node):
    def __init__(self) -> None:
        super().__init__(NET, "PLANT")
        self.voltage = 0.0
        self.on("ETC_Cmd", self.command)
        self.transmit("ETC_Sensor", self.sensors)

    def command(self, t_ns: int, rx: Reception) -> None:
        if rx.ok:
            self.voltage = rx.values["MotorVoltage"]

    def sensors(self, t_ns: int) -> dict[str, float]:
        return {"ThrottlePosition": 11 + self.voltage, "ThrottleSensor2": 4.0, "MotorCurrent": self.voltage / 3}


class Ecu(Node):
    def __init__(self) -> None:
        super().__init__(NET, "ECU")
        self.on("ETC_Sensor")
        self.transmit("ETC_Cmd", lambda t_ns: {"MotorVoltage": 1.0}, phase_s=0.0005)


if __name__ == "__main__":
    recorder = FrameRecorder()
    runtime = VirtualRuntime([Plant(), Ecu()], log="/tmp/example.blf", listeners=[recorder])
    t0 = time.perf_counter()
    runtime.run(10.0)
    runtime.close()
    wall = time.perf_counter() - t0
    print(f"{len(recorder.frames)} frames in {wall:.2f} s: {len(recorder.frames) / wall:.0f} frames/s")
