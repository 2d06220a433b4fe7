"""Every scenario as a pytest test (virtual time); the verdict table is the failure message."""

from __future__ import annotations

from pathlib import Path

import pytest

from canhil.report import failures, verdict_table
from canhil.scenario import RunConfig, load_scenarios

SCENARIOS = load_scenarios()


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_scenario_virtual(name: str, tmp_path: Path) -> None:
    results = SCENARIOS[name].run_group(RunConfig(), tmp_path)
    assert results[0].passed, verdict_table([results]) + "\n" + failures([results])


REALTIME = [n for n, s in SCENARIOS.items() if s.realtime_ok]


@pytest.mark.realtime
@pytest.mark.parametrize("name", REALTIME)
def test_scenario_realtime(name: str, tmp_path: Path) -> None:
    """Plant, ECU and tester as three processes on udp_multicast, verdicts widened for real timing."""
    import os

    from canhil.rtrun import run_realtime

    scenario = SCENARIOS[name]
    group = f"239.74.{180 + os.getpid() % 40}.{os.getpid() % 200 + 20}"
    result, _ = run_realtime(scenario, RunConfig(controller=scenario.controllers[0]), tmp_path,
                             interface="udp_multicast", channel=group)
    assert result.passed, verdict_table([[result]]) + "\n" + failures([[result]])
