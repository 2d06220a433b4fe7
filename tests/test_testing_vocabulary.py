"""The test vocabulary (canhil.testing): profiles, the bench's plan under virtual time, waits,
faults, expectations, and the scenarios written on it."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from canhil.errors import UserError
from canhil.runner.scenario import RunConfig, Verdict
from canhil.testing import Bench, VerdictFailed, from_csv, get_loop, load_loops, ramp, steps
from canhil.testing.scenarios import plan_of, spec_nodes
from canhil.virtual import VirtualRuntime

SETPOINT = "Driver_Cmd.ThrottleSetpoint"
PLATE = "Plant_TruthThrottle.PlateAngle"
SENSOR = "ETC_Sensor.ThrottlePosition"


def test_the_loops_come_through_the_entry_point() -> None:
    loops = load_loops()
    assert {"etc", "pta"} <= set(loops)
    assert loops["etc"].stimulus["Driver_Cmd"]["ThrottleSetpoint"] == pytest.approx(11.0)
    with pytest.raises(UserError, match="unknown loop 'nope'; loops: .*etc"):
        get_loop("nope")


def test_profiles() -> None:
    p = steps([0.0, 0.1], [11.0, 40.0])
    assert (p(0.05), p(0.1), p(5.0)) == (11.0, 40.0, 40.0)
    r = ramp(10.0, 20.0, 0.5)
    assert (r(-1.0), r(0.25), r(0.5), r(9.0)) == (10.0, 15.0, 20.0, 20.0)


def test_csv_profile_by_column_name_and_errors(tmp_path: Path) -> None:
    path = tmp_path / "stim.csv"
    path.write_text("time_s,angle_deg\n0,10\n1,30\n")
    assert from_csv(path, "time_s", "angle_deg")(0.5) == pytest.approx(20.0)
    assert from_csv(path, hold=True)(0.5) == 10.0
    with pytest.raises(UserError, match=r"stim.csv: no column 'angle' \(header: time_s, angle_deg\)"):
        from_csv(path, "time_s", "angle")
    path.write_text("0,10\n1,abc\n")
    with pytest.raises(UserError, match=r"stim.csv:2: .* is not a number"):
        from_csv(path)
    with pytest.raises(UserError, match="cannot read the stimulus CSV"):
        from_csv(tmp_path / "missing.csv")


def test_a_step_is_judged_from_the_log(tmp_path: Path) -> None:
    bench = Bench("etc", tmp_path)
    bench.run(0.1)
    step = bench.set(SETPOINT, 40.0)
    bench.run(0.4)
    held = bench.expect(PLATE, within=(40.0, 0.5), after=0.15, for_s=0.2, since=step)
    assert isinstance(held, Verdict) and held.passed and held.unit == "deg" and held.limit == 0.5
    assert step.t == pytest.approx(0.1)
    # the setpoint frames: 11 deg before the mark, 40 from it
    t, sp = bench.signal(SETPOINT)
    assert set(sp[t < 0.1]) == {11.0} and set(sp[t >= 0.1]) == {40.0}
    with pytest.raises(VerdictFailed, match=r"FAIL .* = \d+(\.\d+)? deg \(<= 0.1\)"):
        bench.expect(PLATE, within=(40.0, 0.1), since=step)  # the plate is still moving just after the step
    assert [v.passed for v in bench.verdicts] == [True, False]
    with pytest.raises(UserError, match="the plan already ran"):
        bench.run(0.1)


def test_a_window_without_frames_fails_and_says_why(tmp_path: Path) -> None:
    bench = Bench("etc", tmp_path)
    bench.run(0.2)
    with pytest.raises(VerdictFailed, match="no Plant_TruthThrottle frame between 5 and"):
        bench.expect(PLATE, above=0.0, since=5.0)
    assert math.isnan(bench.verdicts[-1].measured)


def test_the_plan_continues_where_a_wait_ended(tmp_path: Path) -> None:
    bench = Bench("etc", tmp_path)
    bench.set(SETPOINT, 40.0)
    up = bench.wait_until(SENSOR, above=39.0, timeout=0.3)
    down = bench.set(SETPOINT, 20.0)
    never = bench.wait_until(SENSOR, above=60.0, timeout=0.05)
    bench.run(0.1)
    assert 0.01 < up.t < 0.3 and not up.timed_out
    assert down.t == up.t
    # the sensor frame that ended the wait is above 39 deg, the one before it is not
    t, y = bench.signal(SENSOR)
    k = int(np.argmin(np.abs(t - up.t)))  # the log's times are POSIX (2026) seconds: 0.2 us resolution
    assert t[k] == pytest.approx(up.t, abs=1e-6) and y[k] >= 39.0 and y[k - 1] < 39.0
    # the tester's next frame carries the new setpoint
    t_cmd, sp = bench.signal(SETPOINT)
    assert sp[t_cmd < up.t][-1] == 40.0 and sp[t_cmd > up.t + 0.0011][0] == 20.0
    assert never.timed_out and never.t == pytest.approx(up.t + 0.05)
    assert bench.log.duration == pytest.approx(up.t + 0.15, abs=0.0015)
    waits = [v for v in bench.verdicts if v.name.startswith("wait until")]
    assert [v.passed for v in waits] == [True, False] and waits[1].measured == math.inf
    assert bench.unraised_failures == [waits[1]]


def test_a_fault_acts_in_its_window(tmp_path: Path) -> None:
    bench = Bench("etc", tmp_path)
    bench.set(SETPOINT, 30.0)
    bench.run(0.2)
    lost = bench.fault("drop", id="ETC_Sensor", duration=0.05)
    fallback = bench.wait_until("ECU_Status.Mode", equals="FALLBACK", timeout=0.05)
    bench.run(0.2)
    assert bench.faults == ["drop:id=ETC_Sensor,start=0.2,end=0.25"]
    t, _ = bench.signal(SENSOR)
    assert not np.any((t > 0.2005) & (t < 0.25)) and np.any(t > 0.25)
    assert lost.t == 0.2 and 0.2 + 0.003 < fallback.t < 0.2 + 0.015
    with pytest.raises(UserError, match="fault 'explode': one of drop, delay"):
        Bench("etc", tmp_path).fault("explode")
    with pytest.raises(UserError, match="no value named 'SLEEPING'"):
        Bench("etc", tmp_path).wait_until("ECU_Status.Mode", equals="SLEEPING", timeout=1.0)


def test_signal_mistakes_name_the_signal(tmp_path: Path) -> None:
    bench = Bench("etc", tmp_path)
    with pytest.raises(UserError, match="Driver_Cmd has no signal 'Setpoint'"):
        bench.set("Driver_Cmd.Setpoint", 1.0)
    with pytest.raises(UserError, match="ETC_Sensor is sent by PLANT, not by the tester"):
        bench.set(SENSOR, 1.0)
    with pytest.raises(UserError, match="write it as Message.Signal"):
        bench.set("ThrottleSetpoint", 1.0)


def _bench_log(tmp_path: Path, name: str, seed: int = 3) -> bytes:
    bench = Bench("etc", tmp_path / name, seed=seed)
    bench.steps(SETPOINT, [0.0, 0.05, 0.2], [11.0, 50.0, 25.0])
    bench.wait_until(SENSOR, below=26.0, timeout=0.2)
    bench.fault("corrupt", id="ETC_Sensor", p=0.3, at=0.1, duration=0.05)
    bench.run(0.1)
    bench.execute()
    assert bench.log_path is not None
    return bench.log_path.read_bytes()


def test_virtual_time_benches_are_deterministic(tmp_path: Path) -> None:
    assert _bench_log(tmp_path, "a") == _bench_log(tmp_path, "b")
    assert _bench_log(tmp_path, "c", seed=4) != _bench_log(tmp_path, "a")


def _old_style_nodes(config: RunConfig) -> list:
    from hil_tests.etc_scenarios import STEP_ANGLES, STEP_TIMES, etc_nodes

    return etc_nodes(config, steps(STEP_TIMES, STEP_ANGLES))


def test_a_spec_scenario_sends_what_the_old_tester_sent(tmp_path: Path) -> None:
    from hil_tests import etc_scenarios as etc
    from hil_tests import fault_scenarios as faults

    config = etc.ETC_STEP.config_for(RunConfig())
    logs = []
    for k, nodes in enumerate((_old_style_nodes(config), spec_nodes(etc.ETC_LOOP, etc.step_spec, config))):
        path = tmp_path / f"{k}.blf"
        with VirtualRuntime(nodes, seed=0, log=path) as rt:
            rt.run(0.3)
        logs.append(path.read_bytes())
    assert logs[0] == logs[1]
    assert etc.ETC_STEP.duration_s == 1.0
    plan = plan_of(etc.ETC_LOOP, faults.cmd_timeout_spec)
    assert (plan.duration_s, plan.faults) == (1.0, "silence:node=ECU,start=0.3,end=0.7")
    assert faults.ETC_CMD_TIMEOUT.faults == plan.faults


def test_a_recorded_signal_plays_as_a_profile(tmp_path: Path) -> None:
    recording = Bench("etc", tmp_path / "rec")
    recording.steps(SETPOINT, [0.0, 0.05, 0.15], [11.0, 33.0, 22.0])
    recording.run(0.3)
    recording.execute()
    assert recording.log_path is not None
    bench = Bench("etc", tmp_path / "play")
    bench.from_log(SETPOINT, recording.log_path)
    bench.run(0.3)
    t, sent = bench.signal(SETPOINT)
    # the recorded frames are ~0.5 ms after each 10 ms tick: the played staircase is one frame late
    np.testing.assert_array_equal(sent[1:], recording.signal(SETPOINT)[1][:-1])
    only_driver = tmp_path / "only_driver.log"
    only_driver.write_text("(1.000000) can0 200#0000000000000000\n")
    with pytest.raises(UserError, match="only_driver.log: no good ETC_Cmd frame in the log"):
        Bench("etc", tmp_path).from_log(SETPOINT, only_driver, source="ETC_Cmd.MotorVoltage")


def test_the_pneumatic_loop_on_the_same_vocabulary(tmp_path: Path) -> None:
    bench = Bench("pta", tmp_path, vehicle={})
    step = bench.set(SETPOINT, 40.0)
    bench.run(1.0)
    bench.expect(PLATE, within=(40.0, 2.0), after=0.5, since=step)
    t, valve = bench.signal("PTA_ValveCmd.Valve")
    assert t.size >= 95 and set(np.unique(valve)) <= {0.0, 1.0, 2.0}
    assert bench.value_at(SETPOINT, 0.5) == 40.0 and math.isnan(bench.value_at(SETPOINT, -1.0))
