import time
from canhil.codec import Network
from canhil.node import Node
from canhil.virtual import VirtualRuntime, FrameRecorder
net = Network()
class Plant(Node):
    def __init__(s):
        super().__init__(net, "PLANT"); s.v=0.0
        s.on("ETC_Cmd", s.cmd)
        s.transmit("ETC_Sensor", lambda t: {"ThrottlePosition": 11+s.v, "ThrottleSensor2": 4.0, "MotorCurrent": s.v/3})
    def cmd(s, t, rx):
        if rx.ok: s.v = rx.values["MotorVoltage"]
class Ecu(Node):
    def __init__(s):
        super().__init__(net, "ECU"); s.on("ETC_Sensor"); s.transmit("ETC_Cmd", lambda t: {"MotorVoltage": 1.0}, phase_s=0.0005)
rec=FrameRecorder()
rt=VirtualRuntime([Plant(), Ecu()], log="/tmp/smoke.blf", listeners=[rec])
t0=time.perf_counter(); rt.run(10.0); rt.close(); dt=time.perf_counter()-t0
print(len(rec.frames), rt.bus.stats.frames, dt, len(rec.frames)/dt, 'frames/s', rt.bus.stats.busy_bits/10/500000)
print(rec.frames[:3])
