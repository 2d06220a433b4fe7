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
    The time scale is ``auto``: on a machine whose timer wakes a process more
    than a quarter period late at p99 (a virtual machine whose host steals CPU:
    1.2 ms measured on the 2-core CI machine), the run goes in slow motion until
    it can hold the fastest period, and doubles it while the processes' own
    timing reports say they did not keep up; the failure message says why.
    """
    import os

    from canhil.rtrun import run_realtime_auto

    scenario = SCENARIOS[name]
    config = RunConfig(controller=scenario.controllers[0])
    group = f"239.74.{180 + os.getpid() % 40}.{os.getpid() % 200 + 20}"
    port = 43200 + os.getpid() % 20000  # its own port: other udp_multicast runs on the host stay out
    result, _, notes = run_realtime_auto(scenario, config, tmp_path, interface="udp_multicast", channel=group,
                                         bus_options=[f"port={port}"], priority=REALTIME_PRIORITY)
    assert result.passed, "\n".join([*notes, verdict_table([[result]]), failures([[result]])])
