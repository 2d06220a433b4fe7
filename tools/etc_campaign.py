"""Robustness campaign of the ETC loop over its tolerance box (issue #13), one process.

Runs ``etc_step``, ``etc_tracking`` and ``etc_stiction`` (SMC under test, the tuned PID as
baseline) on the nominal vehicle, the default vehicle ``DEFAULT_VEHICLES["etc"]``, the named
worst corners of the box and ``ETC_BOX.sample(n, seed)`` for each seed; prints per scenario the
pass rate, the failed verdicts and the worst value of every verdict (with its limit).

``python -m tools.etc_campaign --instances 50 --seeds 0 1 2 --out /tmp/etc-campaign``
"""

from __future__ import annotations

import argparse
import json
import math
import sys
from pathlib import Path

NAMED = {
    "nominal": {},
    "default": None,  # the scenario's default vehicle
    # the slow mixed corner of issue #13: weak motor, hot copper, sticky, heavy
    "slow_mixed": {"torque_constant": 0.9, "armature_resistance": 1.3, "coulomb_friction": 2.0,
                   "static_to_coulomb": 1.3, "plate_inertia": 1.2, "viscous_friction": 1.5,
                   "spring_stiffness": 1.15, "spring_preload": 1.2, "position_noise": 2.0,
                   "setpoint_ramp": 300.0},
    "fast_light": {"torque_constant": 1.1, "armature_resistance": 0.9, "coulomb_friction": 0.5,
                   "static_to_coulomb": 1.0, "plate_inertia": 0.8, "viscous_friction": 0.5,
                   "spring_stiffness": 0.85, "spring_preload": 0.8, "position_noise": 2.0,
                   "setpoint_ramp": 300.0},
    "sticky_light": {"torque_constant": 1.1, "armature_resistance": 0.9, "coulomb_friction": 2.0,
                     "static_to_coulomb": 1.3, "plate_inertia": 0.8, "viscous_friction": 0.5,
                     "spring_stiffness": 0.85, "spring_preload": 0.8, "position_noise": 2.0,
                     "setpoint_ramp": 300.0},
    "slippery_heavy": {"torque_constant": 0.9, "armature_resistance": 1.3, "coulomb_friction": 0.5,
                       "static_to_coulomb": 1.0, "plate_inertia": 1.2, "viscous_friction": 1.5,
                       "spring_stiffness": 1.15, "spring_preload": 1.2, "position_noise": 2.0,
                       "setpoint_ramp": 300.0},
}
SCENARIOS = ("etc_step", "etc_tracking", "etc_stiction")


def instances(n: int, seeds: list[int]) -> list[tuple[str, dict[str, float] | None]]:
    from plant_emulator.tolerances import ETC_BOX

    out: list[tuple[str, dict[str, float] | None]] = list(NAMED.items())
    for seed in seeds:
        out += [(f"s{seed}-{k}", v) for k, v in enumerate(ETC_BOX.sample(n, seed=seed))]
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--instances", type=int, default=50)
    ap.add_argument("--seeds", type=int, nargs="*", default=[0])
    ap.add_argument("--scenarios", nargs="*", default=list(SCENARIOS))
    ap.add_argument("--named-only", action="store_true")
    ap.add_argument("--param", action="append", default=[], help="NAME=VALUE, as canhil run's --param")
    ap.add_argument("--named", nargs="*", default=None, help="only these named instances")
    ap.add_argument("--only", nargs="*", default=None, help="only these instance labels (e.g. s0-4 default)")
    ap.add_argument("--out", type=Path, default=Path("/tmp/etc-campaign"))
    args = ap.parse_args(argv)

    from canhil.runner.scenario import RunConfig, load_scenarios

    reg = load_scenarios()
    params = {k: float(v) for k, _, v in (p.partition("=") for p in args.param)}
    todo = list(NAMED.items()) if args.named_only else instances(args.instances, args.seeds)
    if args.only is not None:
        todo = [(k, v) for k, v in todo if k in args.only]
    if args.named is not None:
        todo = [(k, v) for k, v in NAMED.items() if k in args.named]
    rows = []
    for name in args.scenarios:
        sc = reg[name]
        dims = set(sc.box.names) if sc.box is not None else set()
        fails: list[str] = []
        worst: dict[str, tuple[float, float, str, str]] = {}
        n_pass = 0
        for label, vehicle in todo:
            v = None if vehicle is None else {k: x for k, x in vehicle.items() if k in dims}
            results = sc.run_group(RunConfig(vehicle=v, params=params), args.out / name / label)
            main_r = results[0]
            n_pass += main_r.passed
            for verdict in main_r.verdicts:
                m = verdict.measured
                key = verdict.name
                sign = -1.0 if verdict.comparison in (">=", ">") else 1.0
                score = sign * (m if m == m else math.inf)
                if key not in worst or score > worst[key][0]:
                    worst[key] = (score, m, f"{verdict.comparison} {verdict.limit:.4g}", label)
                if not verdict.passed:
                    fails.append(f"{label}: {verdict}")
            rows.append({"scenario": name, "instance": label, "vehicle": v, "passed": main_r.passed,
                         "verdicts": [x.as_dict() for x in main_r.verdicts],
                         "metrics": main_r.metrics,
                         "baseline": [x.as_dict() for x in results[1].verdicts] if len(results) > 1 else []})
            print(f"{name} {label}: {'PASS' if main_r.passed else 'FAIL'}", file=sys.stderr, flush=True)
        print(f"\n== {name}: {n_pass}/{len(todo)} passed")
        for key, (_, m, lim, label) in worst.items():
            print(f"   worst {key}: {m:.4g} ({lim}) at {label}")
        for line in fails:
            print(f"   FAIL {line}")
        sys.stdout.flush()
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "campaign.json").write_text(json.dumps(rows, indent=1, default=str))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
