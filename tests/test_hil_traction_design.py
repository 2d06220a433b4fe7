"""Every traction scenario is solvable: a constant spark multiplier in [u_min, 1] holds the peak force.

From the plant's own quasi-steady equations (:func:`plant_emulator.peak_hold_authority`)
over the speed window each launch can be in (:meth:`TractionDesign.speed_window`),
with the vehicle each scenario states; and the authority range the
description quotes is the one computed here.
"""

from __future__ import annotations

import re

import numpy as np
import pytest

from canhil.runner.scenario import load_scenarios
from hil_tests.traction_scenarios import DESIGNS, DRY, TractionDesign
from plant_emulator import TractionParams, peak_hold_authority
from plant_emulator.traction import TIRE_CURVES

FEASIBLE = [name for name in DESIGNS if name != "traction_dry"]
MARGIN = 0.02
"""u* must sit this far inside [u_min, 1]: the controller needs room on both sides."""


@pytest.mark.parametrize("name", FEASIBLE)
def test_peak_is_holdable_over_the_speed_window(name: str) -> None:
    design = DESIGNS[name]
    params = design.plant_params()
    for surface, (u_lo, u_hi, rpm) in design.authority().items():
        assert rpm < params.rev_limit_rpm, f"{name}: {surface} reaches the fuel cut at the peak slip"
        if TIRE_CURVES[surface].c3 == 0.0:
            # no interior maximum (ice): the force stays within 1 % of its supremum past the
            # peak slip, so any multiplier at or above u* holds it; u* must be reachable
            assert u_hi <= 1.0 - MARGIN, f"{name}: {surface} u* {u_hi:.3f}"
        else:
            assert design.u_min + MARGIN <= u_lo and u_hi <= 1.0 - MARGIN, \
                f"{name}: {surface} u* {u_lo:.3f}-{u_hi:.3f} not inside [{design.u_min}, 1]"


@pytest.mark.parametrize("name", FEASIBLE)
def test_description_quotes_the_computed_authority(name: str) -> None:
    description = load_scenarios()[name].description
    for surface, (u_lo, u_hi, _) in DESIGNS[name].authority().items():
        m = re.search(rf"{surface.lower()} u\* (\d\.\d\d)(?:-(\d\.\d\d))?", description)
        assert m, f"{name}: no {surface} authority in {description!r}"
        assert float(m.group(1)) == pytest.approx(u_lo, abs=0.006)
        assert float(m.group(2) or m.group(1)) == pytest.approx(u_hi, abs=0.006)


def test_dry_launch_cannot_reach_the_peak() -> None:
    """traction_dry: u* > 1 at every speed, so no intervention is the right answer."""
    u_lo, _, _ = DRY.authority()["DRY"]
    assert u_lo > 1.0


def test_default_vehicle_is_why_the_designs_differ() -> None:
    """With the defaults (1st gear, 2.2 L, u_min 0.6) wet has no window at all, snow only a narrow one."""
    p = TractionParams()
    wet = [peak_hold_authority("WET", float(th), 5.0, p).feasible for th in np.arange(0, 86, 1.0)]
    snow = [peak_hold_authority("SNOW", float(th), 8.0, p).feasible for th in np.arange(0, 86, 0.5)]
    assert not any(wet)
    assert 0 < sum(snow) <= 8


def test_speed_window_brackets_the_peak_force_launch() -> None:
    design = TractionDesign("SNOW", 12.0, 5.0, 7.0, 2.0, 0.6, 2.0)
    t, lo, hi, surfaces = design.speed_window(dt=0.01)
    accel = TIRE_CURVES["SNOW"].peak_mu * 8500.0 / 1450.0
    assert set(surfaces) == {"SNOW"}
    assert hi[-1] == pytest.approx(5.0 + accel * t[-1], rel=0.01)  # drag is small at 5-7 m/s
    assert lo[-1] == pytest.approx(5.0 + 0.5 * accel * t[-1], rel=0.01)


def _paired_log(truth_phase_s: float, change_s: float = 1.5, duration_s: float = 3.0):
    """A log whose estimate is exact but one truth frame late, the surface (force 7000 N -> 476 N)
    changing at the first truth frame from ``change_s``; estimates at 10 ms + 5.5 ms, truth at
    10 ms + ``truth_phase_s``."""
    from pathlib import Path

    from canhil.logdata import LogData, MessageLog

    n = int(duration_s / 0.01)
    t_truth = np.arange(n) * 0.01 + truth_phase_s
    new = t_truth >= change_s
    force = np.where(new, 476.0, 7000.0)
    truth = MessageLog("Plant_Truth", t_truth, {"TireForce": force, "TireForceMax": np.where(new, 476.0, 7600.0),
                                                "Surface": np.where(new, 3.0, 0.0)})
    t_est = np.arange(n) * 0.01 + 0.0055
    seen = np.clip(np.searchsorted(t_truth, t_est, side="right") - 1, 0, n - 1)
    est = MessageLog("ECU_Estimates", t_est, {"TireForceEstimate": force[seen]})
    return LogData(Path("synthetic"), {"Plant_Truth": truth, "ECU_Estimates": est}, 0.0, duration_s, 0, 0, 0, 2 * n)


@pytest.mark.parametrize("truth_phase_s", [0.0037, 0.008], ids=["truth-before-estimate", "truth-after-estimate"])
def test_force_estimate_error_pairs_across_a_surface_change(truth_phase_s: float) -> None:
    """An estimate sent just before a surface change is not judged against the new surface.

    In real time the plant's and the ECU's frames come from two processes with jittered phases:
    the truth frame nearest an estimate sent just before the change can be the first one after it
    (here 2.5 ms after), which once made the exact-but-causal estimate read 13.7 x TireForceMax off
    for that frame (RMS 0.94 in traction_mu_jump at x1 real time, 0.11 in virtual time)."""
    from hil_tests.traction_scenarios import force_estimate_error

    rel, err = force_estimate_error(_paired_log(truth_phase_s))
    assert rel < 1e-9 and err < 1e-6
