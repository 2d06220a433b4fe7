"""The ECU's phase: canhil's controllers hold their scenarios wherever in its period the ECU runs.

A real ECU does not choose when, against the plant's sensor frames, its task runs: its clock is its own.
canhil's ECU runs at a fixed phase by default (the ETC loop 0.5 ms after the 1 ms sensor frame, the PTA
and traction loops 2 ms into their 10 ms period), and ``--param ecu_phase_s=S`` moves it. Each control
scenario's controller under test must pass at the start of the period (it then acts on a sensor frame one
period old, the frame of this period still on the bus), at a phase just after the frame has arrived, and
at the period's end (the oldest fresh sample), on the scenario's default (off-nominal) vehicle.

The C reference ECU of ``examples/c_ecu`` does not: ``docs/dut.md`` ("C firmware in virtual time").
"""

from __future__ import annotations

from pathlib import Path

import pytest

from canhil.errors import UserError
from canhil.runner.scenario import RunConfig, select

PHASES = {
    "etc_step": (0.0, 0.2e-3, 0.9e-3),
    "etc_stiction": (0.0, 0.2e-3, 0.9e-3),
    "etc_tracking": (0.0, 0.2e-3, 0.9e-3),
    "pta_step": (0.0, 5e-3, 9.5e-3),
    "traction_wet": (0.0, 5e-3, 9.5e-3),
    "traction_mu_jump": (0.0, 5e-3, 9.5e-3),
}
"""Phases (s) of the ECU's control task within its period, per scenario."""


@pytest.mark.parametrize(("scenario", "phase_s"), [(s, p) for s, ps in PHASES.items() for p in ps])
def test_controller_under_test_passes_at_any_phase(scenario: str, phase_s: float, tmp_path: Path) -> None:
    sc = select([scenario])[0]
    config = RunConfig(seed=0, params={"ecu_phase_s": phase_s}, controller=sc.controllers[0])
    result = sc.run(config, tmp_path)
    failed = [str(v) for v in result.verdicts if not v.passed]
    assert result.passed, f"{scenario} with the ECU at {phase_s * 1e3:g} ms: {failed}"


def test_the_ecu_phase_is_checked() -> None:
    sc = select(["etc_step"])[0]
    with pytest.raises(UserError, match=r"ecu_phase_s=0.002 must be at least 0 and shorter than the ECU's period"):
        sc.build(sc.config_for(RunConfig(seed=0, params={"ecu_phase_s": 0.002})))
