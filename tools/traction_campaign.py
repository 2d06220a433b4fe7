"""Traction robustness campaign: the traction scenarios over vehicle instances of the box.

``python -m tools.traction_campaign [--instances N] [--seeds 0,1] [--controllers smc,...]
[--param name=value ...] [--scenarios traction_snow,...]``

For every scenario: the default vehicle (``DEFAULT_VEHICLES["traction"]``), the nominal one
and ``TRACTION_BOX.sample(N, seed)`` for each seed (corners plus a Latin hypercube), each run
through ``Scenario.run_group`` (the controller under test and the listed baselines, with the
comparison verdicts). Prints one line per failed instance, then per scenario the pass rate and
the worst value of every verdict, and per controller the mean force ratio and the multiplier
activity (mean |Δu| per cycle) on the default and the nominal vehicle. Exit code 1 when any
run of the controller under test fails. Runs in virtual time, deterministically.
"""

from __future__ import annotations

import argparse
import dataclasses
import math
import sys
import tempfile
from pathlib import Path

from canhil.runner.scenario import RunConfig, RunResult, load_scenarios
from plant_emulator.tolerances import DEFAULT_VEHICLES, TRACTION_BOX

SCENARIOS = ("traction_snow", "traction_wet", "traction_mu_jump", "traction_dry")


def vehicles(instances: int, seeds: list[int]) -> list[tuple[str, dict[str, float]]]:
    """The default and nominal vehicle, then the sampled instances of every seed."""
    out = [("default", dict(DEFAULT_VEHICLES["traction"])), ("nominal", {})]
    for seed in seeds:
        out += [(f"s{seed}-{k}", v) for k, v in enumerate(TRACTION_BOX.sample(instances, seed=seed))]
    return out


def worse(a: float, b: float, comparison: str) -> bool:
    """Whether ``a`` is further on the failing side than ``b``."""
    if math.isnan(a):
        return True
    return a < b if comparison.startswith(">") else a > b


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--instances", type=int, default=50)
    ap.add_argument("--seeds", default="0")
    ap.add_argument("--scenarios", default=",".join(SCENARIOS))
    ap.add_argument("--controllers", default="smc,optimal-dofsac,dofsac,none",
                    help="the one under test first, then its baselines")
    ap.add_argument("--param", action="append", default=[], help="name=value (as canhil run --param)")
    ap.add_argument("--out", default="", help="where the logs go (default: a temporary directory)")
    args = ap.parse_args(argv)
    params = {}
    for item in args.param:
        name, _, value = item.partition("=")
        params[name] = float(value)
    controllers = args.controllers.split(",")
    registry = load_scenarios()
    fleet = vehicles(args.instances, [int(s) for s in args.seeds.split(",") if s])
    failed = 0
    with tempfile.TemporaryDirectory(prefix="traction-campaign-") as tmp:
        root = Path(args.out or tmp)
        for name in args.scenarios.split(","):
            scenario = dataclasses.replace(registry[name], plot=None)
            worst: dict[str, tuple[float, str, str]] = {}
            named: dict[str, list[RunResult]] = {}
            passes = 0
            for label, vehicle in fleet:
                results = scenario.run_group(RunConfig(vehicle=vehicle, params=params), root / name / label,
                                             controllers=controllers)
                main_run = results[0]
                passes += main_run.passed
                if label in ("default", "nominal"):
                    named[label] = results
                for v in main_run.verdicts:
                    w = worst.get(v.name)
                    if w is None or worse(v.measured, w[0], v.comparison):
                        worst[v.name] = (v.measured, label, f"{v.comparison} {v.limit:.4g}")
                if not main_run.passed:
                    bad = ", ".join(str(v) for v in main_run.verdicts if not v.passed)
                    print(f"{name} {label} FAIL {vehicle}: {bad}", flush=True)
            failed += len(fleet) - passes
            print(f"== {name}: {passes}/{len(fleet)} pass ({controllers[0]})")
            for vname, (value, label, limit) in worst.items():
                print(f"   worst {vname}: {value:.4g} ({limit}) on {label}")
            for label, results in named.items():
                cells = "  ".join(f"{r.controller}: force {r.metrics.get('force_ratio', math.nan):.3f} "
                                  f"|du| {r.metrics.get('multiplier_activity', math.nan):.3f}" for r in results)
                print(f"   {label}: {cells}")
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())


def render_controller_table() -> str:
    """The traction controllers side by side on the default and the nominal vehicle (virtual time,
    seed 0): mean force / TireForceMax after 1 s, multiplier activity (mean |Δu| per cycle), and,
    for the estimating controllers, the force-estimate RMS / TireForceMax; a ``*`` marks a run whose
    own verdicts fail (reported for the baselines, judged for the SMC). Section
    ``ecu-traction-controllers`` of ``docs/ecu.md`` (``python -m tools.docsync``)."""
    registry = load_scenarios()
    controllers = ("smc", "optimal-dofsac", "dofsac", "none")
    lines = ["| scenario | vehicle | " + " | ".join(controllers) + " |",
             "|---|---|" + "---|" * len(controllers)]
    with tempfile.TemporaryDirectory(prefix="traction-table-") as tmp:
        for name in SCENARIOS:
            scenario = dataclasses.replace(registry[name], plot=None)
            for label, vehicle in (("default", None), ("nominal", {})):
                results = scenario.run_group(RunConfig(vehicle=vehicle), Path(tmp) / name / label,
                                             controllers=controllers)
                cells = []
                for r in results:
                    m = r.metrics
                    cell = f"{m.get('force_ratio', math.nan):.3f} / {m.get('multiplier_activity', math.nan):.3f}"
                    est = next((v.measured for v in r.verdicts if v.name.startswith("force estimate")), None)
                    if est is not None:
                        cell += f" / {est:.2f}"
                    cells.append(cell + ("" if r.passed else " *"))
                lines.append(f"| `{name}` | {label} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"
