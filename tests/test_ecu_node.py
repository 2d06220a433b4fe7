"""The ECU nodes on the simulated bus: closed loop, fallback on invalid input, recovery."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import pytest
from ecu_sim_plants import DriverNode, EtcSensors, EtcTestPlantNode

from canhil.cli import main as canhil_main
from canhil.codec import Network
from canhil.errors import UserError
from canhil.faults import FaultPlan, Silence, Window, parse_faults
from canhil.node import Node
from canhil.virtual import FrameRecorder, VirtualRuntime
from ecu.node import (
    MODE_CLOSED_LOOP,
    MODE_FALLBACK,
    EtcEcuNode,
    PtaEcuNode,
    TractionEcuNode,
    make_ecu_node,
    samples_since,
)

MS = 1_000_000


def decoded(network: Network, recorder: FrameRecorder, message: str) -> list[tuple[int, dict]]:
    """(t_ns, values) of every good frame of ``message`` on the bus."""
    codec = network[message]
    out = []
    for t, frame in recorder.frames:
        if frame.arbitration_id == codec.frame_id and codec.check(frame.data) is None:
            out.append((t, codec.decode(frame.data, choices=True)))
    return out


def corrupted_times(network: Network, recorder: FrameRecorder, message: str) -> list[int]:
    codec = network[message]
    return [t for t, f in recorder.frames
            if f.arbitration_id == codec.frame_id and codec.check(f.data) is not None]


def etc_loop(network: Network, faults: FaultPlan | None = None, setpoint: float = 30.0,
             **ecu_kwargs: Any) -> tuple[VirtualRuntime, FrameRecorder, EtcTestPlantNode,
                                         EtcEcuNode]:
    plant = EtcTestPlantNode(network, sensors=EtcSensors(0.02, 0.01))
    ecu = EtcEcuNode(network, **ecu_kwargs)
    tester = DriverNode(network, lambda t: setpoint)
    recorder = FrameRecorder()
    runtime = VirtualRuntime([plant, ecu, tester], faults=faults, seed=3, listeners=[recorder])
    return runtime, recorder, plant, ecu


def test_samples_since_counts_each_sensor_sample_once() -> None:
    """The E2E counter of the newest good ``ETC_Sensor`` frame, period by period: 1 new sample as a
    rule; a late frame leaves the period with the last sample again (0) and the next with two; lost
    frames count (the observer advances over them); the counter wraps at 16."""
    assert samples_since(None, 5) == (1, 5)
    assert samples_since(5, 6) == (1, 6)
    assert samples_since(15, 0) == (1, 0)
    # frame 7 is late: the period sees 6 again, the next one 8 (7 came in between)
    assert samples_since(6, 6) == (0, 6)
    assert samples_since(6, 8) == (2, 8)
    # frames lost: 3 samples in one period
    assert samples_since(14, 1) == (3, 1)


def test_closed_loop_over_the_bus(network: Network) -> None:
    runtime, recorder, plant, ecu = etc_loop(network)
    runtime.run(0.4)
    assert ecu.mode == MODE_CLOSED_LOOP
    assert plant.plant.theta * 57.29578 == pytest.approx(30.0, abs=0.1)
    commands = decoded(network, recorder, "ETC_Cmd")
    gaps = np.diff([t for t, _ in commands])  # end-of-frame times: arbitration jitter
    assert np.all(np.abs(gaps[1:] - 1 * MS) < 0.3 * MS)
    assert np.mean(gaps[1:]) == pytest.approx(1 * MS, rel=1e-3)
    status = decoded(network, recorder, "ECU_Status")
    assert status[-1][1]["Mode"] == MODE_CLOSED_LOOP
    assert status[-1][1]["Controller"] == "SMC"
    assert status[-1][1]["Setpoint"] == pytest.approx(30.0)
    estimates = decoded(network, recorder, "ECU_Estimates")
    moving = [v["PlateSpeedEstimate"] for t, v in estimates if 40 * MS < t < 80 * MS]
    assert max(moving) > 100.0  # deg/s while the plate swings from 11° to 30°


def test_corrupted_sensor_stream_falls_back_and_recovers(network: Network) -> None:
    """Corrupted ETC_Sensor → 0 V within 3 cycles, Mode FALLBACK + FaultCrc; valid frames → back."""
    faults = parse_faults("corrupt:id=ETC_Sensor,start=0.3,end=0.4", network)
    runtime, recorder, plant, ecu = etc_loop(network, faults)
    runtime.run(0.7)
    bad = corrupted_times(network, recorder, "ETC_Sensor")
    assert bad and 300 * MS <= bad[0] < 302 * MS
    first_bad, last_bad = bad[0], bad[-1]
    commands = decoded(network, recorder, "ETC_Cmd")
    zero_after = [t for t, v in commands if t > first_bad and v["MotorVoltage"] == 0.0]
    assert zero_after and zero_after[0] - first_bad <= 3 * MS
    assert all(v["MotorVoltage"] == 0.0 for t, v in commands
               if first_bad + 3 * MS <= t <= last_bad)
    status = decoded(network, recorder, "ECU_Status")
    in_fault = [v for t, v in status if first_bad + 3 * MS < t <= first_bad + 14 * MS]
    assert in_fault and in_fault[0]["Mode"] == MODE_FALLBACK and in_fault[0]["FaultCrc"] == 1
    # recovery: valid frames again → closed loop, flags cleared, the plate back at 30°
    recovered = [t for t, v in commands if t > last_bad and v["MotorVoltage"] != 0.0]
    assert recovered and recovered[0] - last_bad <= 4 * MS
    late = [v for t, v in status if t > last_bad + 25 * MS]
    assert late[0]["Mode"] == MODE_CLOSED_LOOP and late[0]["FaultCrc"] == 0
    assert ecu.fallbacks == 1 and ecu.recoveries == 1
    assert plant.plant.theta * 57.29578 == pytest.approx(30.0, abs=0.15)


def test_silent_plant_times_out(network: Network) -> None:
    faults = FaultPlan([Silence("PLANT", Window(300 * MS, 350 * MS))])
    runtime, recorder, _, ecu = etc_loop(network, faults)
    runtime.run(0.5)
    commands = decoded(network, recorder, "ETC_Cmd")
    last_sensor = max(t for t, _ in decoded(network, recorder, "ETC_Sensor") if t < 300 * MS)
    zero = [t for t, v in commands if t > last_sensor and v["MotorVoltage"] == 0.0]
    assert zero and zero[0] - last_sensor <= 4 * MS   # 3 cycles + the ECU's phase
    status = decoded(network, recorder, "ECU_Status")
    assert any(v["FaultTimeout"] == 1 and v["Mode"] == MODE_FALLBACK
               for t, v in status if 300 * MS < t < 360 * MS)
    assert ecu.mode == MODE_CLOSED_LOOP


class _DisagreeingPlant(EtcTestPlantNode):
    """The second position sensor reads 5° off between 0.2 s and 0.25 s."""

    def _sample(self, t_ns: int) -> dict[str, float]:
        values = super()._sample(t_ns)
        if 200 * MS <= t_ns < 250 * MS:
            values["ThrottleSensor2"] -= 0.2
        return values


def test_implausible_sensor_pair(network: Network) -> None:
    plant = _DisagreeingPlant(network)
    ecu = EtcEcuNode(network)
    recorder = FrameRecorder()
    runtime = VirtualRuntime([plant, ecu, DriverNode(network, lambda t: 40.0)], listeners=[recorder])
    runtime.run(0.35)
    status = decoded(network, recorder, "ECU_Status")
    assert any(v["FaultPlausibility"] == 1 and v["Mode"] == MODE_FALLBACK
               for t, v in status if 200 * MS < t < 260 * MS)
    commands = decoded(network, recorder, "ETC_Cmd")
    assert all(v["MotorVoltage"] == 0.0 for t, v in commands if 201 * MS < t < 250 * MS)
    assert ecu.mode == MODE_CLOSED_LOOP


def test_missing_driver_command(network: Network) -> None:
    """No tester: a fault (safe 0 V) unless a default setpoint is configured."""
    for default, expect_voltage in ((None, False), (25.0, True)):
        plant = EtcTestPlantNode(network)
        ecu = EtcEcuNode(network, default_setpoint_deg=default)
        recorder = FrameRecorder()
        VirtualRuntime([plant, ecu], listeners=[recorder]).run(0.2)
        volts = [v["MotorVoltage"] for _, v in decoded(network, recorder, "ETC_Cmd")]
        assert any(abs(u) > 0.1 for u in volts) == expect_voltage
        if default is not None:
            assert plant.plant.theta * 57.29578 == pytest.approx(25.0, abs=0.2)


def test_period_is_a_constructor_parameter(network: Network) -> None:
    runtime, recorder, plant, _ = etc_loop(network, period_s=2e-3)
    runtime.run(0.4)
    times = [t for t, _ in decoded(network, recorder, "ETC_Cmd")]
    assert np.mean(np.diff(times)[1:]) == pytest.approx(2 * MS, rel=1e-3)
    assert plant.plant.theta * 57.29578 == pytest.approx(30.0, abs=0.15)


class _Sender(Node):
    """A ``PLANT`` stand-in that sends fixed values of some messages."""

    def __init__(self, network: Network, messages: dict[str, Callable[[int], dict]]) -> None:
        super().__init__(network, "PLANT")
        for name, producer in messages.items():
            self.transmit(name, producer)


def test_pta_node_vents_on_timeout(network: Network) -> None:
    sender = _Sender(network, {"PTA_Sensor": lambda t: {"ThrottleAngle": 30.0}})
    ecu = PtaEcuNode(network)
    recorder = FrameRecorder()
    faults = FaultPlan([Silence("PLANT", Window(300 * MS, 400 * MS))])
    runtime = VirtualRuntime([sender, ecu, DriverNode(network, lambda t: 50.0)], faults=faults,
                             listeners=[recorder])
    runtime.run(0.6)
    valves = decoded(network, recorder, "PTA_ValveCmd")
    assert any(v["Valve"] == "VACUUM" for t, v in valves if t < 300 * MS)
    assert all(v["Valve"] == "VENT" for t, v in valves if 335 * MS < t < 400 * MS)
    status = decoded(network, recorder, "ECU_Status")
    assert any(v["FaultTimeout"] == 1 for t, v in status if 300 * MS < t < 400 * MS)
    assert ecu.mode == MODE_CLOSED_LOOP
    assert ecu.recoveries == 1


def test_traction_node_releases_spark_on_crc_errors(network: Network) -> None:
    state = {"rpm": 1500.0}

    def engine(t_ns: int) -> dict:
        state["rpm"] += 40.0  # a fast rise: DOFSAC retards
        return {"EngineSpeed": state["rpm"], "ThrottleAngle": 40.0}

    sender = _Sender(network, {
        "Engine_Status": engine,
        "Wheel_Speeds": lambda t: {"DrivenWheelSpeed": 20.0, "UndrivenWheelSpeed": 15.0},
    })
    ecu = TractionEcuNode(network, "dofsac")
    recorder = FrameRecorder()
    faults = parse_faults("corrupt:id=Engine_Status,start=0.3,end=0.4", network)
    VirtualRuntime([sender, ecu], faults=faults, listeners=[recorder]).run(0.6)
    sparks = decoded(network, recorder, "Spark_Cmd")
    assert any(v["SparkTorqueMultiplier"] < 0.99 for t, v in sparks if t < 300 * MS)
    assert all(v["SparkTorqueMultiplier"] == 1.0 for t, v in sparks if 312 * MS < t < 400 * MS)
    status = decoded(network, recorder, "ECU_Status")
    assert any(v["FaultCrc"] == 1 and v["Controller"] == "DOFSAC"
               for t, v in status if 300 * MS < t < 410 * MS)
    assert ecu.mode == MODE_CLOSED_LOOP


def test_make_ecu_node_params(network: Network) -> None:
    node = make_ecu_node("etc", "smc", network=network, params={"c1": 120.0, "mu": 3000.0})
    assert isinstance(node, EtcEcuNode)
    assert node.controller.gains.c1 == 120.0  # type: ignore[union-attr]
    assert node.nominal.mu == 3000.0
    traction = make_ecu_node("traction", "optimal-dofsac", network=network,
                             params={"gear_ratio": 7.0, "switching_gain": 5.0})
    assert traction.nominal.gear_ratio == 7.0  # type: ignore[attr-defined]
    with pytest.raises(UserError, match="unknown --param bogus"):
        make_ecu_node("pta", "smc", network=network, params={"bogus": 1.0})
    with pytest.raises(UserError, match="not one of"):
        make_ecu_node("etc", "dofsac", network=network)
    with pytest.raises(UserError, match="unknown loop"):
        make_ecu_node("abs", network=network)


def test_cli(capsys: pytest.CaptureFixture[str]) -> None:
    assert canhil_main(["ecu", "traction", "--list-params"]) == 0
    assert "reference_ratio" in capsys.readouterr().out
    assert canhil_main(["ecu", "etc", "--controller", "dofsac"]) == 2
    assert "the etc loop has smc, pid, none" in capsys.readouterr().err
    assert canhil_main(["ecu", "etc", "--param", "nope=1", "--interface", "virtual"]) == 2
    assert canhil_main(["ecu", "etc", "--duration", "-1"]) == 2


def test_cli_runs_on_a_virtual_bus(capsys: pytest.CaptureFixture[str], tmp_path: Any) -> None:
    log = tmp_path / "ecu.asc"
    code = canhil_main(["ecu", "etc", "--interface", "virtual", "--channel", "ecu-test",
                        "--duration", "0.2", "--setpoint", "20", "--log", str(log)])
    assert code == 0
    err = capsys.readouterr().err
    assert "ecu etc:" in err and "steps" in err
    assert log.stat().st_size > 0


def test_a_bad_frame_between_two_steps_is_reported_even_when_validity_returned(network: Network) -> None:
    """A sensor 10x faster than the 10 ms loop: one corrupted frame, then good ones. By the next step
    two good frames have made the input valid again (no fallback), but ECU_Status still says FaultCrc."""
    sender = _Sender(network, {})
    sender.transmit("PTA_Sensor", lambda t: {"ThrottleAngle": 30.0}, period_s=0.001)
    ecu = PtaEcuNode(network)
    recorder = FrameRecorder()
    faults = parse_faults("corrupt:id=PTA_Sensor,start=0.3029,end=0.3036", network)  # the frame of 0.303 s
    VirtualRuntime([sender, ecu, DriverNode(network, lambda t: 30.0)], faults=faults,
                   listeners=[recorder]).run(0.5)
    status = decoded(network, recorder, "ECU_Status")
    flagged = [(t, v) for t, v in status if v["FaultCrc"] == 1]
    assert flagged, "the CRC error was not reported"
    # once, in the first status after the next step (loop at 2 ms phase, status at 0.3 ms)
    assert [t // (10 * MS) for t, _ in flagged] == [32], [t for t, _ in flagged]
    assert all(v["Mode"] == MODE_CLOSED_LOOP for t, v in status if t > 100 * MS)
    assert ecu.fallbacks == 0
    assert ecu.monitors["PTA_Sensor"].rejected == 1


def test_param_overrides_keep_the_field_types() -> None:
    """``--param`` gives floats: a count field gets an int (the compiled build would refuse a float),
    a fraction for a count is a user error naming the field."""
    from canhil.errors import UserError
    from ecu.node import _apply
    from ecu.pta_controller import PtaSmcGains

    gains, rest = _apply(PtaSmcGains(), {"rest_wait": 4.0, "pulse_max": 2.0, "not_a_field": 1.0})
    assert (gains.rest_wait, gains.pulse_max) == (4, 2) and type(gains.rest_wait) is int
    assert rest == {"not_a_field": 1.0}
    with pytest.raises(UserError, match="rest_wait=4.5"):
        _apply(PtaSmcGains(), {"rest_wait": 4.5})


def test_a_timeout_noted_only_on_the_late_frame_is_reported_in_the_fallback(network: Network) -> None:
    """The ECU's own process was late: no step ran while ``PTA_Sensor`` timed out, so the late frame itself
    notes the timeout (``RxMonitor.receive``) and the next step finds the input valid in time but still
    recovering (one good frame of the two). It falls back, and reports ``FaultTimeout`` for it, as for a
    timeout a step saw (a fallback with no fault flag at all was what a VM run of the README recipe showed)."""
    ecu = PtaEcuNode(network, default_setpoint_deg=30.0)
    class Port:  # the ECU's frames go nowhere: the test reads its state and status values
        def send(self, frame: object) -> None:
            pass

    ecu.attach(Port())
    codec = network["PTA_Sensor"]

    def frame(t_ms: int, counter: int) -> None:
        ecu.sensor.receive(t_ms * MS, codec.encode({"ThrottleAngle": 30.0}, counter))

    for k in range(5):  # in time: closed loop
        frame(10 * k, k)
        ecu._run(10 * k * MS + 2 * MS)
    assert ecu.mode == MODE_CLOSED_LOOP
    ecu._status(45 * MS)
    frame(90, 5)  # 50 ms after the last one (the timeout is 3 cycles); no step ran in between
    ecu._run(92 * MS)
    status = ecu._status(95 * MS)
    assert ecu.mode == MODE_FALLBACK and ecu.sensor.timeouts == 1
    assert (status["Mode"], status["FaultTimeout"], status["FaultCrc"], status["FaultCounter"]) == (
        MODE_FALLBACK, 1.0, 0.0, 0.0)
    frame(100, 6)  # the second good frame: recovered, and the next status frames are clean
    ecu._run(102 * MS)
    assert ecu.mode == MODE_CLOSED_LOOP
    ecu._status(105 * MS)
    assert ecu._status(115 * MS)["FaultTimeout"] == 0.0
