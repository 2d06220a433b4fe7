"""The fair fixed-threshold DOFSAC baseline: the single threshold ρ best over the traction scenarios.

``python -m tools.dofsac_threshold [--grid -2000:4000:250] [--vehicle nominal|default]``

Procedure (what ``DofsacGains.threshold_rpm_s`` is set to): for every ρ of a grid, run the
fixed-threshold DOFSAC (``--param threshold_rpm_s=ρ``, the gain K unchanged) on
``traction_snow``, ``traction_wet`` and ``traction_mu_jump`` on the nominal vehicle (the one a
calibrator tunes on, ``RunConfig(vehicle={})``), and score ρ by the *worst* of the three mean
force ratios (``force / TireForceMax`` after 1 s): one calibration must serve every surface, so
the baseline is the best single ρ for its weakest surface, under the constraint the SMC is held to
as well: ``traction_dry`` (a launch the engine cannot take to the peak) must not be cut (mean
multiplier ≥ ``NO_INTERVENTION_MULTIPLIER``). Ties (within 0.001) go to the higher mean force
ratio of the three. The best ρ without that constraint is printed too (it cuts the dry launch).
Prints the table and the choice; the runs are in virtual time, deterministic.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import tempfile
from pathlib import Path

import numpy as np

from canhil.runner.scenario import RunConfig, load_scenarios
from hil_tests.traction_scenarios import NO_INTERVENTION_MULTIPLIER
from plant_emulator.tolerances import DEFAULT_VEHICLES

TUNED_ON = ("traction_snow", "traction_wet", "traction_mu_jump")


def score(threshold: float, vehicle: dict[str, float], root: Path) -> dict[str, float]:
    """Mean force ratio of the fixed-threshold DOFSAC at ``threshold`` per scenario (+ dry's multiplier)."""
    registry = load_scenarios()
    out: dict[str, float] = {}
    for name in (*TUNED_ON, "traction_dry"):
        scenario = dataclasses.replace(registry[name], plot=None)
        config = RunConfig(vehicle=vehicle, controller="dofsac", params={"threshold_rpm_s": threshold})
        r = scenario.run(config, root / f"{name}-{threshold:g}")
        out[name] = r.metrics.get("force_ratio", math.nan)
        if name == "traction_dry":
            out["dry_multiplier"] = r.metrics.get("multiplier_mean", math.nan)
        out[f"{name}_activity"] = r.metrics.get("multiplier_activity", math.nan)
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--grid", default="-2000:4000:250",
                    help="start:stop:step (rpm/s), stop included; a negative start: --grid=-2000:4000:50")
    ap.add_argument("--vehicle", choices=("nominal", "default"), default="nominal")
    args = ap.parse_args(argv)
    start, stop, step = (float(x) for x in args.grid.split(":"))
    grid = np.arange(start, stop + step / 2, step)
    vehicle = {} if args.vehicle == "nominal" else dict(DEFAULT_VEHICLES["traction"])
    rows = []
    with tempfile.TemporaryDirectory(prefix="dofsac-threshold-") as tmp:
        for rho in grid:
            s = score(float(rho), vehicle, Path(tmp))
            worst = min(s[n] for n in TUNED_ON)
            rows.append((float(rho), worst, s))
            cells = "  ".join(f"{n.removeprefix('traction_')} {s[n]:.3f}" for n in TUNED_ON)
            print(f"rho {rho:7.0f} rpm/s  worst {worst:.3f}  {cells}  dry u {s['dry_multiplier']:.3f}", flush=True)
    def pick(candidates: list[tuple[float, float, dict[str, float]]]) -> tuple[float, float, dict[str, float]]:
        best = max(r[1] for r in candidates)
        return max((r for r in candidates if r[1] >= best - 0.001),
                   key=lambda r: float(np.mean([r[2][n] for n in TUNED_ON])))

    free = pick(rows)
    print(f"unconstrained best threshold_rpm_s = {free[0]:g} (worst force ratio {free[1]:.3f}; "
          f"cuts traction_dry: mean multiplier {free[2]['dry_multiplier']:.3f})")
    feasible = [r for r in rows if r[2]["dry_multiplier"] >= NO_INTERVENTION_MULTIPLIER]
    if not feasible:
        print("no threshold of the grid leaves traction_dry uncut")
        return 1
    chosen = pick(feasible)
    print(f"chosen threshold_rpm_s = {chosen[0]:g} (worst force ratio {chosen[1]:.3f}; "
          f"dry mean multiplier {chosen[2]['dry_multiplier']:.3f})")
    return 0


if __name__ == "__main__":
    sys.exit(main())
