"""Every scenario as a pytest test (virtual time); the verdict table is the failure message."""

from __future__ import annotations

from collections.abc import Callable
from pathlib import Path

import pytest

from canhil.runner.report import failures, verdict_table
from canhil.runner.scenario import RunConfig, load_scenarios

SCENARIOS = load_scenarios()

KNOWN_FAILURES: dict[str, str] = {}
"""Scenarios that fail on their stated off-nominal default vehicle today: the ECU's defect, shown, not hidden.
Strict in virtual time (a fix makes the test fail until the entry goes); in real time the limits are wider."""


def _params(names: list[str], *, strict: bool) -> list:
    return [pytest.param(n, marks=pytest.mark.xfail(reason=KNOWN_FAILURES[n], strict=strict))
            if n in KNOWN_FAILURES else n for n in names]


@pytest.mark.parametrize("name", _params(list(SCENARIOS), strict=True))
def test_scenario_virtual(name: str, tmp_path: Path) -> None:
    results = SCENARIOS[name].run_group(RunConfig(), tmp_path)
    assert results[0].passed, verdict_table([results]) + "\n" + failures([results])


REALTIME = [n for n, s in SCENARIOS.items() if s.realtime_ok]
REALTIME_PRIORITY = 50


@pytest.mark.realtime
@pytest.mark.parametrize("name", _params(REALTIME, strict=False))
def test_scenario_realtime(name: str, tmp_path: Path, record_realtime: Callable[..., None]) -> None:
    """Plant, ECU and tester as three processes on udp_multicast, verdicts widened for real timing.

    The processes ask for SCHED_FIFO priority 50 (granted to root or with
    CAP_SYS_NICE, otherwise they run at normal priority and say so in their
    reports): a 1 ms loop on a machine whose other core is busy needs it.
    The time scale is ``auto``: measured before the run (the timer's p99 wake-up
    delay, within a quarter of the fastest period, and the CPU the rest of the
    machine leaves), then doubled while the processes' own timing reports say
    they did not hold the schedule (:func:`canhil.runner.rtrun.run_realtime_auto`). The
    scale and every retry are recorded (JUnit properties, the "real time" summary);
    a run that held its schedule and failed a verdict is run once more at the same scale
    (``rerun_failed``: the ECU's phase against the plant's sample and the bus jitter are
    whatever they are in real time; virtual time judges the law at every phase,
    ``tests/test_ecu_phase.py``), and the rerun is counted in the summary;
    a run whose schedule was not held even at the slowest scale cannot judge the
    ECU in real time and is skipped with the measured reason.
    """
    import os

    from canhil.runner.rtrun import MAX_TIME_SCALE, run_realtime_auto

    scenario = SCENARIOS[name]
    config = RunConfig(controller=scenario.controllers[0])
    group = f"239.74.{180 + os.getpid() % 40}.{os.getpid() % 200 + 20}"
    port = 43200 + os.getpid() % 20000  # its own port: other udp_multicast runs on the host stay out
    result, timing, notes = run_realtime_auto(scenario, config, tmp_path, interface="udp_multicast",
                                              channel=group, bus_options=[f"port={port}"],
                                              priority=REALTIME_PRIORITY, rerun_failed=True)
    scale = result.metrics["time_scale"]
    held = result.metrics["schedule_held"] == 1.0
    record_realtime(scale, int(result.metrics["time_scale_runs"]), held, notes,
                    reruns=int(result.metrics["reruns"]))
    # the result states its time scale, and it is the one every process ran at
    assert {timing[role]["time_scale"] for role in ("PLANT", "ECU", "TESTER")} == {scale}
    assert f"x{scale:g}" in notes[-1] and ("slow" in verdict_table([[result]])) == (scale != 1.0)
    if not held:
        assert scale == MAX_TIME_SCALE
        pytest.skip(f"schedule not held even at x{scale:g}: {notes[-1]}")
    assert result.passed, "\n".join([*notes, verdict_table([[result]]), failures([[result]])])
