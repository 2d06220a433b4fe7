"""Every scenario as a pytest test (virtual time); the verdict table is the failure message."""

from __future__ import annotations

from pathlib import Path

import pytest

from canhil.report import failures, verdict_table
from canhil.scenario import RunConfig, load_scenarios

SCENARIOS = load_scenarios()


@pytest.mark.parametrize("name", list(SCENARIOS))
def test_scenario_virtual(name: str, tmp_path: Path) -> None:
    scenario = SCENARIOS[name]
    results = []
    for k, controller in enumerate(scenario.controllers):
        sub = tmp_path if k == 0 else tmp_path / f"baseline-{controller}"
        results.append(scenario.run(RunConfig(controller=controller), sub))
    assert results[0].passed, verdict_table([results]) + "\n" + failures([results])
