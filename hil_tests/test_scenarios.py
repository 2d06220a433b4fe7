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
REALTIME_PRIORITY = 50


@pytest.mark.realtime
@pytest.mark.parametrize("name", REALTIME)
def test_scenario_realtime(name: str, tmp_path: Path) -> None:
    """Plant, ECU and tester as three processes on udp_multicast, verdicts widened for real timing.

    The processes ask for SCHED_FIFO priority 50 (granted to root or with
    CAP_SYS_NICE, otherwise they run at normal priority and say so in their
    reports): a 1 ms loop on a machine whose other core is busy needs it.
    """
    import os

    from canhil.rtrun import run_realtime

    scenario = SCENARIOS[name]
    group = f"239.74.{180 + os.getpid() % 40}.{os.getpid() % 200 + 20}"
    port = 43200 + os.getpid() % 20000  # its own port: other udp_multicast runs on the host stay out
    result, _ = run_realtime(scenario, RunConfig(controller=scenario.controllers[0]), tmp_path,
                             interface="udp_multicast", channel=group, bus_options=[f"port={port}"],
                             priority=REALTIME_PRIORITY)
    assert result.passed, verdict_table([[result]]) + "\n" + failures([[result]])
