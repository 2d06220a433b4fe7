"""PTA robustness campaign: ``pta_step`` over vehicle instances of ``PTA_BOX`` (issue #13).

Draws ``PTA_BOX.sample(n, seed)`` for each seed, runs each instance through
``Scenario.run_group`` (the SMC under test and its PID baseline, the comparison
verdicts included) and prints the pass rate, the failed verdicts and the worst
case of each key number::

    nice -n 10 python bench/pta_campaign.py --instances 50 --seeds 0 1 2
"""

from __future__ import annotations

import argparse
import tempfile
from dataclasses import replace
from pathlib import Path

from canhil.runner.scenario import RunConfig, load_scenarios
from plant_emulator.tolerances import DEFAULT_VEHICLES, PTA_BOX

KEYS = ("settle time +-2 deg (worst step)", "steady error (worst step)", "overshoot (worst step)",
        "valve switching rate")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instances", type=int, default=50)
    ap.add_argument("--seeds", type=int, nargs="+", default=[0])
    ap.add_argument("--scenario", default="pta_step")
    ap.add_argument("--run-seed", type=int, default=0, help="the run's noise seed")
    ap.add_argument("--params", nargs="*", default=[], help="name=value ECU/plant overrides")
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args(argv)
    scenario = replace(load_scenarios()[args.scenario], plot=None)
    params = {k: float(v) for k, v in (p.split("=", 1) for p in args.params)}
    vehicles = [("default", DEFAULT_VEHICLES["pta"])]
    for seed in args.seeds:
        vehicles += [(f"s{seed}-{i}", v) for i, v in enumerate(PTA_BOX.sample(args.instances, seed=seed))]
    passed = 0
    own: dict[str, int] = {}
    worst: dict[str, dict[str, tuple[float, str]]] = {}
    with tempfile.TemporaryDirectory(prefix="pta-campaign-") as tmp:
        for name, vehicle in vehicles:
            config = RunConfig(seed=args.run_seed, vehicle=dict(vehicle), params=dict(params))
            results = scenario.run_group(config, Path(tmp) / name)
            main_result = results[0]
            ok = main_result.passed
            passed += ok
            for res in results:
                own_ok = all(v.passed for v in res.verdicts if not v.name.startswith("better than"))
                own[res.controller] = own.get(res.controller, 0) + own_ok
            for res in results:
                table = worst.setdefault(res.controller, {})
                for v in res.verdicts:
                    if v.name in KEYS:
                        if v.name not in table or float(v.measured) > table[v.name][0]:
                            table[v.name] = (float(v.measured), name)
            if not ok or args.verbose:
                bad = [str(v) for v in main_result.verdicts if not v.passed]
                print(f"{name}: {'PASS' if ok else 'FAIL'} {vehicle_text(vehicle)} {'; '.join(bad)}", flush=True)
    print(f"\n{args.scenario}: {passed}/{len(vehicles)} passed ({100.0 * passed / len(vehicles):.0f} %)")
    for controller, count in own.items():
        print(f"  {controller}: its own verdicts (no comparison) pass on {count}/{len(vehicles)}")
    for controller, table in worst.items():
        for key, (value, name) in table.items():
            print(f"  worst {controller:4s} {key}: {value:.4g} ({name})")
    return 0 if passed == len(vehicles) else 1


def vehicle_text(vehicle: dict[str, float]) -> str:
    return ",".join(f"{k}={v:.3g}" for k, v in vehicle.items())


if __name__ == "__main__":
    raise SystemExit(main())
