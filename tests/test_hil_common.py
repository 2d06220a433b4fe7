"""The HIL scenarios' support: parameter routing, numbers from logs, baseline comparison, references."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pytest

from canhil.codec import Network
from canhil.errors import UserError
from canhil.faults import parse_faults
from canhil.node import Node
from canhil.runner.report import verdict_table, write_index
from canhil.runner.scenario import RunConfig, RunResult, Scenario, Verdict
from canhil.virtual import VirtualRuntime
from hil_tests import tester as hil_tester
from hil_tests.common import (
    better_than,
    faulted_messages,
    no_worse_than,
    ratio,
    route_params,
    setpoint_steps,
    settled_from,
)
from hil_tests.fault_scenarios import etc_return_s, gaps, pta_vent_angle, pta_vent_s
from hil_tests.logdata import load_log
from hil_tests.tester import piecewise_linear, steps
from plant_emulator import EtcParams, PtaParams


def test_params_go_to_whoever_knows_them() -> None:
    p = route_params("traction", {"gear_ratio": 7, "engine_torque_scale": 5, "torque_scale": 4.5,
                                  "plant.initial_speed_m_s": 3, "ecu.gear_ratio": 6.5, "ecu_period_s": 0.005})
    assert p.plant == {"gear_ratio": 7, "engine_torque_scale": 5, "initial_speed_m_s": 3}
    assert p.ecu == {"gear_ratio": 6.5, "torque_scale": 4.5}  # ecu.gear_ratio came later and wins
    assert p.ecu_period_s == 0.005
    with pytest.raises(UserError, match="unknown --param bogus.*gear_ratio"):
        route_params("traction", {"bogus": 1})
    with pytest.raises(UserError):
        route_params("etc", {"plant.c1": 100})  # c1 is an ECU gain, not a plant parameter
    assert route_params("traction", {"surface": 2}, scenario_names=("surface",)).scenario == {"surface": 2}


def test_defaults_are_overridden_by_the_user() -> None:
    p = route_params("etc", {"coulomb_friction_nm": 0.4}, plant_defaults={"coulomb_friction_nm": 0.2,
                                                                        "gear_ratio": 20})
    assert p.plant == {"coulomb_friction_nm": 0.4, "gear_ratio": 20}
    assert p.ecu == {}


def test_ratio_and_comparisons() -> None:
    assert ratio(0.0, 0.0) == 1.0 and ratio(1.0, 0.0) == math.inf and ratio(math.inf, math.inf) == 1.0
    assert ratio(2.0, 4.0) == 0.5 and math.isnan(ratio(math.nan, 1.0))
    main = RunResult("s", "smc", [Verdict("settle", 0.09, "<=", 0.12), Verdict("steady", 0.0, "<=", 0.1)],
                     {"force": 0.95}, Path("x"), 1.0, 0.1)
    pid = RunResult("s", "pid", [Verdict("settle", 0.08, "<=", 0.12), Verdict("steady", 0.13, "<=", 0.1)],
                    {"force": 0.90}, Path("y"), 1.0, 0.1)
    v = better_than(main, [pid], ("settle", "steady"), against="pid")
    assert v.passed and v.measured == 0.0  # better on steady error (0 / 0.13), worse on settle time
    assert not better_than(main, [pid], ("settle",), against="pid").passed
    assert math.isnan(better_than(main, [], ("settle",), against="pid").measured)
    assert no_worse_than(main, [pid], "force", against="pid").measured == pytest.approx(0.05)
    assert not no_worse_than(pid, [main], "force", against="smc", tolerance=0.01).passed


def _run_nodes(tmp_path: Path, nodes: list[Node], duration: float, faults: str = "") -> Path:
    log = tmp_path / "log.blf"
    with VirtualRuntime(nodes, faults=parse_faults(faults, nodes[0].network), seed=3, log=log) as rt:
        rt.run(duration)
    return log


def test_steps_and_settling_from_a_log(tmp_path: Path, network: Network) -> None:
    log_path = _run_nodes(tmp_path, [hil_tester.Tester(network, setpoint=steps([0, 0.1, 0.3], [11, 40, 20]))], 0.5)
    log = load_log(log_path, network)
    found = setpoint_steps(log)
    assert [(s.start, s.target) for s in found] == [(11.0, 40.0), (40.0, 20.0)]
    assert found[0].t == pytest.approx(0.1, abs=1e-3) and found[0].t_end == found[1].t
    t = np.arange(0, 1, 0.01)
    y = np.where(t < 0.3, 0.0, 1.0) + np.where((t > 0.5) & (t < 0.52), 1.0, 0.0)
    assert settled_from(t, y, 1.0, 0.1, 0.0, 1.0) == pytest.approx(0.52)
    assert settled_from(t, y, 5.0, 0.1, 0.0, 1.0) == math.inf
    assert gaps(np.array([0.0, 1.0, 2.0, 5.0, 6.0]), 1.5) == [(2.0, 5.0)]


def test_log_counts_lost_and_corrupted_frames(tmp_path: Path, network: Network) -> None:
    tester = hil_tester.Tester(network, setpoint=lambda t: 30.0)
    log = load_log(_run_nodes(tmp_path, [tester], 1.0, "drop:id=Driver_Cmd,start=0.3,end=0.32;"
                                                        "corrupt:id=Driver_Cmd,start=0.6,end=0.65"), network)
    m = log["Driver_Cmd"]
    assert m.lost_frames == 2  # 0.30 and 0.31: the counter skips two
    # log times count from the end of the first frame, 0.24 ms after time zero
    assert m.error_t.size == 5 and np.all((m.error_t > 0.599) & (m.error_t < 0.65))
    assert m.t.size == 100 - 2 - 5
    plan = parse_faults("drop:id=Driver_Cmd;silence:node=ECU", network)
    ecu = {c.name for c in network.sent_by("ECU")}
    assert faulted_messages(plan, RunConfig(network=network)) == {"Driver_Cmd", *ecu}


def test_plant_references_follow_the_models() -> None:
    """The safe-state references: slower from further away, and as the plant documents."""
    t30, t50 = etc_return_s(EtcParams(), 30.0), etc_return_s(EtcParams(), 50.0)
    assert 0.1 < t30 < t50 < 1.0
    held = etc_return_s(EtcParams(), 30.0, hold_voltage=2.9)  # the holding current decays first
    assert held >= t30
    vent = pta_vent_s(PtaParams(), 50.0)
    assert 0.25 < vent < 0.6  # 90 % of the vent stroke takes 0.28 s (docs/plants.md); 1 deg from the stop more
    assert pta_vent_s(PtaParams(), 50.0, closed_within_deg=0.1) > vent
    # the angle along the same VENT stroke: above 1 deg from the stop a millisecond before, within it at
    # the closing time (what pta_sensor_fault judges when the stop is out of reach in its window)
    stop = PtaParams().lower_stop_deg
    assert pta_vent_angle(PtaParams(), 50.0, vent - 0.001) > stop + 1.0 >= pta_vent_angle(PtaParams(), 50.0, vent)
    assert pta_vent_angle(PtaParams(), 52.5, 0.3) > pta_vent_angle(PtaParams(), 50.0, 0.3)


def test_profiles() -> None:
    s = steps([0.0, 1.0], [5.0, 6.0])
    assert [s(-1), s(0.5), s(1.0), s(9)] == [5.0, 5.0, 6.0, 6.0]
    p = piecewise_linear([0.0, 1.0, 2.0], [0.0, 10.0, 10.0])
    assert [p(-1), p(0.25), p(1.5), p(3)] == [0.0, 2.5, 10.0, 10.0]
    with pytest.raises(ValueError):
        steps([0.0], [1.0, 2.0])


def _fake_scenario(calls: list[str]) -> Scenario:
    def build(config: RunConfig) -> list[Node]:
        calls.append(config.controller or "?")
        return [hil_tester.Tester(config.net(), setpoint=lambda t: 10.0)]

    def judge(log_path: Path, config: RunConfig) -> tuple[list[Verdict], dict[str, float]]:
        frames = load_log(log_path, config.net())["Driver_Cmd"].t.size
        value = 1.0 if config.controller == "a" else 2.0
        return [Verdict("frames", frames, ">=", 1), Verdict(f"only {config.controller}", value, "<=", 5)], {}

    def compare(main: RunResult, baselines: list[RunResult], config: RunConfig) -> list[Verdict]:
        return [better_than(main, baselines, ("only a", "only b"), against="b")]

    return Scenario("fake", "a fake", 0.05, build, judge, controllers=("a", "b"), compare=compare)  # type: ignore[arg-type]


def test_run_group_runs_baselines_beside_and_compares(tmp_path: Path, network: Network) -> None:
    calls: list[str] = []
    scenario = _fake_scenario(calls)
    results = scenario.run_group(RunConfig(network=network), tmp_path)
    assert calls == ["a", "b"]
    assert [r.controller for r in results] == ["a", "b"]
    assert results[1].log_path.parent == tmp_path / "baseline-b"
    assert results[0].verdicts[-1].name.startswith("better than b")
    assert len(results[1].verdicts) == 2  # the baseline is not compared with anything
    table = verdict_table([results])
    assert "fake" in table and "b: 5" in table
    page = write_index([results], tmp_path, {"fake": "a fake"}).read_text()
    # rows by name: 'only a' has no value for b, 'only b' none for a
    assert page.count("<td>-</td>") >= 2 and "baseline-b" in page
