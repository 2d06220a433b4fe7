"""The plant nodes on the bus: ZOH timing, safe states, frames, the CLI, real time."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path

import can
import numpy as np
import pytest

from canhil.cli import main
from canhil.codec import Network, Reception
from canhil.errors import UserError
from canhil.faults import Corrupt, FaultPlan, Window
from canhil.node import Node
from canhil.realtime import RealtimeRuntime
from canhil.virtual import FrameRecorder, VirtualRuntime
from plant_emulator import (
    HOLD,
    VACUUM,
    VENT,
    ElectronicThrottle,
    EtcParams,
    EtcPlantNode,
    PtaPlantNode,
    SurfaceSchedule,
    TractionParams,
    TractionPlantNode,
    with_overrides,
)

MS = 1_000_000


class Commander(Node):
    """A test ECU/tester: sends one message at its DBC cycle with ``values(t_ns)``; records inputs."""

    def __init__(self, network: Network, message: str, values: Callable[[int], dict | None],
                 name: str = "ECU", listen: tuple[str, ...] = (), phase_s: float = 0.0005) -> None:
        super().__init__(network, name)
        self.received: dict[str, list[tuple[int, dict]]] = {m: [] for m in listen}
        for m in listen:
            self.on(m, self._got)
        self.transmit(message, values, phase_s=phase_s)

    def _got(self, t_ns: int, rx: Reception) -> None:
        if rx.ok:
            self.received[rx.message].append((t_ns, rx.values))


def arrivals(recorder: FrameRecorder, network: Network, message: str) -> list[tuple[int, dict]]:
    codec = network[message]
    return [(t, codec.decode(f.data)) for t, f in recorder.frames if f.arbitration_id == codec.frame_id]


def test_etc_command_is_held_from_its_frame_arrival(network: Network) -> None:
    def volts(t_ns: int) -> dict:
        return {"MotorVoltage": 12.0 if t_ns >= 20 * MS else (2.0 if t_ns >= 10 * MS else 0.0)}

    plant = EtcPlantNode(network, EtcParams(), seed=1)
    ecu = Commander(network, "ETC_Cmd", volts)
    recorder = FrameRecorder()
    rt = VirtualRuntime([plant, ecu], listeners=[recorder])
    rt.run(0.06)
    # replay offline: the voltage changes exactly at the frames' arrival instants; the first
    # frame only starts the counter check (valid from the second good frame on)
    offline = ElectronicThrottle(EtcParams())
    frames = arrivals(recorder, network, "ETC_Cmd")
    assert frames[0][0] > 0.5 * MS  # arrival = transmit + frame time, not the transmit instant
    for k, (t, values) in enumerate(frames):
        offline.advance_to(t)
        if k >= 1:
            offline.set_voltage(values["MotorVoltage"])
    end = frames[-1][0] + 300_000
    offline.advance_to(end)
    plant.advance(end)
    assert plant.plant.state == pytest.approx(offline.state, rel=1e-12, abs=1e-12)
    assert plant.plant.angle_deg > 30.0  # and it did move
    # one frame later would be a different trajectory: the timing is what is checked
    late = ElectronicThrottle(EtcParams())
    for k, (t, values) in enumerate(frames):
        late.advance_to(t + 20_000)
        if k >= 1:
            late.set_voltage(values["MotorVoltage"])
    late.advance_to(end)
    assert abs(late.angle_deg - offline.angle_deg) > 1e-3


def test_etc_timeout_gives_zero_volts_three_cycles_after_the_last_frame(network: Network) -> None:
    stop_ns = 300 * MS

    def volts(t_ns: int) -> dict | None:
        return {"MotorVoltage": 12.0} if t_ns < stop_ns else None

    plant = EtcPlantNode(network, EtcParams(), seed=1)
    ecu = Commander(network, "ETC_Cmd", volts, listen=("Plant_TruthThrottle", "ETC_Sensor"))
    recorder = FrameRecorder()
    rt = VirtualRuntime([plant, ecu], listeners=[recorder])
    rt.run(0.25)
    assert plant.plant.angle_deg == 85.0 and not plant.safe_state
    rt.run(1.75)
    last_ns = arrivals(recorder, network, "ETC_Cmd")[-1][0]
    timeout_ns = last_ns + 3 * MS + 1
    # the plant switched to 0 V at the timeout instant exactly: replay offline
    offline = ElectronicThrottle(EtcParams())
    offline.set_voltage(12.0)
    offline.advance_to(timeout_ns)
    offline.set_voltage(0.0)
    offline.advance_to(rt.now_ns)
    plant.advance(rt.now_ns)
    assert plant.plant.state == pytest.approx(offline.state, abs=1e-9)
    # the tester sees it: SafeState within 3 cycles (+ one truth period), current gone at once,
    # and the spring brings the plate back to limp-home
    truth = ecu.received["Plant_TruthThrottle"]
    flagged = [t for t, v in truth if v["SafeState"] == 1 and t > stop_ns]
    assert flagged and flagged[0] - last_ns <= 3 * MS + 10 * MS + MS
    sensors = [(t, v) for t, v in ecu.received["ETC_Sensor"] if t > timeout_ns + 5 * MS]
    assert abs(sensors[0][1]["MotorCurrent"]) < 1.0  # from 8 A: L/R = 1 ms
    assert truth[-1][1]["PlateAngle"] == pytest.approx(11.0, abs=0.01)
    assert sensors[-1][1]["ThrottlePosition"] == pytest.approx(11.0, abs=0.3)
    assert sensors[-1][1]["ThrottleSensor2"] == pytest.approx(4.5 - 0.04 * 11.0, abs=0.01)


def test_etc_corrupted_command_is_not_applied(network: Network) -> None:
    window = Window(100 * MS, 100 * MS + 600_000)  # one ETC_Cmd frame
    faults = FaultPlan([Corrupt(ids=frozenset({network["ETC_Cmd"].frame_id}), window=window)])
    plant = EtcPlantNode(network, EtcParams(), seed=1)
    ecu = Commander(network, "ETC_Cmd", lambda t: {"MotorVoltage": 3.0})
    seen: list[tuple[int, float, bool]] = []

    def watch(t_ns: int, frame: object) -> None:
        seen.append((t_ns, plant.plant.voltage, plant.safe_state))

    rt = VirtualRuntime([plant, ecu], faults=faults, listeners=[watch])
    rt.run(0.2)
    assert plant.voltage.monitor.errors["crc"] == 1
    during = [v for t, v, safe in seen if 100 * MS < t < 101 * MS]
    assert 0.0 in during  # invalid for the recovery frames: the safe 0 V, never a garbled value
    assert all(v in (0.0, 3.0) for _, v, _ in seen)
    assert plant.plant.voltage == 3.0 and not plant.safe_state  # recovered


def test_pta_valve_commands_and_vent_on_timeout(network: Network) -> None:
    def valve(t_ns: int) -> dict | None:
        if t_ns < 600 * MS:
            return {"Valve": "VACUUM"}
        if t_ns < 900 * MS:
            return {"Valve": "HOLD"}
        if t_ns < 1000 * MS:
            return {"Valve": "RESERVED"}
        return None

    plant = PtaPlantNode(network, seed=2)
    ecu = Commander(network, "PTA_ValveCmd", valve, listen=("PTA_Sensor", "Plant_TruthThrottle"))
    rt = VirtualRuntime([plant, ecu])
    rt.run(0.59)
    assert plant.plant.valve == VACUUM and plant.plant.angle_deg == 85.0
    rt.run(0.3)
    assert plant.plant.valve == HOLD and 80.0 < plant.plant.angle_deg < 85.0
    rt.run(0.05)
    assert plant.plant.valve == VENT and plant.safe_state  # RESERVED: not a usable command
    rt.run(1.0)
    assert plant.plant.valve == VENT and plant.safe_state
    assert plant.plant.angle_deg == pytest.approx(7.0, abs=0.01)
    sensed = np.array([v["ThrottleAngle"] for t, v in ecu.received["PTA_Sensor"] if t > 1.5e9])
    assert sensed.mean() == pytest.approx(7.0, abs=0.1)
    assert 0.1 < sensed.std() < 0.3  # sigma 0.2 deg (quantized at 0.01 deg)


def test_traction_node_frames_and_spark_safe_state(network: Network) -> None:
    p = TractionParams(initial_speed_m_s=8.0)
    plant = TractionPlantNode(network, p, seed=3, schedule=SurfaceSchedule.parse("DRY,ICE@0.5"))
    ecu = Commander(network, "Spark_Cmd",
                    lambda t: {"SparkTorqueMultiplier": 0.7} if t < 400 * MS else None,
                    listen=("Engine_Status", "Wheel_Speeds", "Plant_Truth"))
    tester = Commander(network, "Driver_Cmd", lambda t: {"ThrottleSetpoint": 0.0,
                                                        "PedalPosition": 40.0}, name="TESTER")
    rt = VirtualRuntime([plant, ecu, tester])
    rt.run(0.3)
    assert plant.plant.spark_multiplier == pytest.approx(0.7) and not plant.safe_state
    assert plant.plant.throttle_deg == pytest.approx(p.throttle_from_pedal(40.0))
    assert plant.pedal.changes == 1  # 0 % (safe) to 40 %: the repeated frames cost nothing
    rt.run(0.4)
    assert plant.plant.spark_multiplier == 1.0 and plant.safe_state  # timed out
    t_engine, engine = ecu.received["Engine_Status"][-1]
    plant.advance(t_engine)
    assert engine["EngineSpeed"] == pytest.approx(plant.plant.engine_speed_rpm, abs=10)
    assert engine["ThrottleAngle"] == pytest.approx(plant.plant.throttle_deg, abs=0.3)
    truth = ecu.received["Plant_Truth"]
    assert truth[0][1]["Surface"] == 0 and truth[-1][1]["Surface"] == 3  # DRY, then ICE
    assert truth[-1][1]["TireForceMax"] == pytest.approx(0.05 * p.normal_load_n, abs=0.5)
    assert truth[-1][1]["Slip"] > 0.3  # spinning on the ice
    wheels = ecu.received["Wheel_Speeds"][-1][1]
    assert wheels["DrivenWheelSpeed"] > 1.3 * wheels["UndrivenWheelSpeed"]


def test_same_seed_same_frames_different_seed_different_noise(network: Network) -> None:
    def record(seed: int) -> list[bytes]:
        plant = EtcPlantNode(network, seed=seed)
        recorder = FrameRecorder()
        VirtualRuntime([plant], listeners=[recorder]).run(0.05)
        return [f.data for _, f in recorder.frames]

    assert record(5) == record(5)
    assert record(5) != record(6)


def test_parameter_overrides(network: Network) -> None:
    params = with_overrides(EtcParams(), {"gear_ratio": 25.0})
    assert params.gear_ratio == 25.0
    with pytest.raises(UserError, match=r"unknown parameter 'gear'.*valid names: .*gear_ratio"):
        with_overrides(EtcParams(), {"gear": 25.0})
    with pytest.raises(UserError, match="lower_stop_deg"):
        with_overrides(EtcParams(), {"lower_stop_deg": 50.0})


def test_cli_runs_a_plant_and_closes_its_log(tmp_path: Path,
                                            capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "plant.blf"
    code = main(["plant", "etc", "--interface", "virtual", "--channel", f"plant-{os.getpid()}",
                 "--duration", "0.3", "--log", str(log), "--param", "tps_noise_deg=0"])
    assert code == 0
    ids = [m.arbitration_id for m in can.LogReader(str(log))]
    # ETC_Sensor every 1 ms, Plant_TruthThrottle every 10 ms: a loaded machine may skip activations
    # (wall clock), but the closed log holds every frame the plant says it sent
    assert 1 <= ids.count(0x100) <= 301 and ids.count(0x318) <= 31
    sent = re.search(r"(\d+) frames sent", capsys.readouterr().err)
    assert sent is not None and int(sent.group(1)) == len(ids)


def test_cli_rejects_unknown_parameter(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plant", "traction", "--interface", "virtual", "--param", "mass=3"]) == 2
    err = capsys.readouterr().err
    assert "unknown parameter 'mass'" in err and "vehicle_mass_kg" in err
    assert main(["plant", "traction", "--surface", "GRAVEL", "--interface", "virtual"]) == 2
    assert "GRAVEL" in capsys.readouterr().err
    assert main(["plant", "pta", "--list-params"]) == 0
    assert "position_noise_deg" in capsys.readouterr().out


def _group() -> str:
    return f"239.74.{163 + os.getpid() % 50}.{(os.getpid() // 7) % 200 + 20}"


PLANT_CMD = [sys.executable, "-c", "import sys; from canhil.cli import main; sys.exit(main())"]


PHYSICS_SCALES = (1.0, 4.0, 8.0)
"""Time scales of ``test_realtime_plant_process_follows_the_physics``: slower only while a run did not keep up."""


def _plant_pulse_run(network: Network, tmp_path: Path, scale: float) -> tuple[np.ndarray, Path, int, str]:
    """``canhil plant etc`` in its own process at time scale ``scale``; this process sends ETC_Cmd
    (0 V, a 12 V pulse 0.2-0.4 s after the plant's first frame, 0 V) and reads ETC_Sensor for 1.6 s
    of the plant's time. Returns the frames received (time since the first, TPS1, TPS2), the plant's
    log, its exit status and its standard error."""
    group = _group()
    log = tmp_path / f"plant-x{scale:g}.asc"
    plant = subprocess.Popen(PLANT_CMD + ["plant", "etc", "--interface", "udp_multicast",
                                          "--channel", group, "--duration", "2.5", "--time-scale", f"{scale:g}",
                                          "--log", str(log)], stderr=subprocess.PIPE, text=True)
    first: list[int] = []

    def schedule(t_ns: int) -> dict:
        if not ecu.received["ETC_Sensor"]:
            return {"MotorVoltage": 0.0}
        if not first:
            first.append(t_ns)
        since = t_ns - first[0]
        if since > 1600 * MS:
            runtime.stop()
        return {"MotorVoltage": 12.0 if 200 * MS <= since < 400 * MS else 0.0}

    ecu = Commander(network, "ETC_Cmd", schedule, listen=("ETC_Sensor",))
    bus = can.Bus(interface="udp_multicast", channel=group)
    runtime = RealtimeRuntime([ecu], bus, time_scale=scale)
    try:
        # ends 1.6 s after the plant's first frame; up to 30 s of wall clock for the plant process to start
        runtime.run(30.0 / scale + 2.0, handle_signals=False)
    finally:
        runtime.close()
    _, err = plant.communicate(timeout=20 * scale)
    rx = np.array([(t - first[0], v["ThrottlePosition"], v["ThrottleSensor2"])
                   for t, v in ecu.received["ETC_Sensor"]]) if first else np.zeros((0, 3))
    return rx, log, plant.returncode, err


@pytest.mark.realtime
def test_realtime_plant_process_follows_the_physics(network: Network, tmp_path: Path,
                                                    record_realtime: Callable[..., None]) -> None:
    """``canhil plant etc`` in its own process; this process sends ETC_Cmd and reads ETC_Sensor.

    About 2.5 s of bus time (plus the plant process's start-up): 0 V, a 12 V
    pulse, 0 V again. A run that did not keep up (fewer than 1,200 of the 1,600
    1 ms sensor frames arrived: a busy machine) is run again in slow motion
    (:data:`PHYSICS_SCALES`), and the test records the scale it passed at; the
    physics is judged on the first run that kept up, never retried.
    """
    notes = []
    for scale in PHYSICS_SCALES:
        rx, log, returncode, err = _plant_pulse_run(network, tmp_path, scale)
        assert returncode == 0, err
        assert rx.size, "no ETC_Sensor frame from the plant process"
        notes.append(f"x{scale:g}: {len(rx)} of 1600 sensor frames")
        if len(rx) > 1200:  # 1 ms frames: this run kept up
            break
    record_realtime(scale, runs=len(notes), held=len(rx) > 1200, notes=notes)
    assert len(rx) > 1200, f"the plant process did not keep up even in slow motion: {notes}"
    rest = rx[(rx[:, 0] > 50 * MS) & (rx[:, 0] < 200 * MS)]
    assert np.abs(rest[:, 1] - 11.0).max() < 0.5  # limp-home with 0 V
    opened = rx[(rx[:, 0] > 200 * MS) & (rx[:, 0] < 400 * MS)]
    at_stop = opened[opened[:, 1] > 84.5, 0]
    assert at_stop.size, "the plate never reached the upper stop"
    assert 60 * MS <= at_stop[0] - 200 * MS <= 160 * MS  # 78 ms + bus and process latency
    np.testing.assert_allclose(rx[:, 2], 4.5 - 0.04 * rx[:, 1], atol=0.03)  # the TPS pair agrees
    closing = rx[rx[:, 0] > 450 * MS, 1]
    assert closing[-1] == pytest.approx(11.0, abs=0.5)  # 0 V: the spring returns it
    assert np.all(np.diff(closing[closing > 12]) < 0.5)
    assert log.read_text().count(" 100 ") > 1000  # the log was written and closed


@pytest.mark.realtime
def test_realtime_plant_exits_cleanly_on_ctrl_c(tmp_path: Path, record_realtime: Callable[..., None]) -> None:
    record_realtime(1.0)  # the plant process runs at x1 (no --time-scale)
    log = tmp_path / "plant.blf"
    plant = subprocess.Popen(PLANT_CMD + ["plant", "pta", "--interface", "udp_multicast",
                                          "--channel", _group(), "--log", str(log)],
                             stderr=subprocess.PIPE, text=True)
    try:
        assert plant.stderr is not None
        assert "plant pta on" in plant.stderr.readline()  # printed when it starts running
        time.sleep(1.0)
        plant.send_signal(signal.SIGINT)
        _, err = plant.communicate(timeout=20)
    finally:
        if plant.poll() is None:  # a failed assertion must not leave the plant sending
            plant.kill()
            plant.wait()
    assert plant.returncode == 0, err
    assert "frames sent" in err
    frames = list(can.LogReader(str(log)))  # a BLF that was not closed does not read back
    assert sum(1 for m in frames if m.arbitration_id == 0x110) > 50
