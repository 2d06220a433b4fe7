"""Tune the PTA PID baseline (``ecu.pta_controller.PtaPidGains``) by a stated, reproducible procedure.

The fair baseline of ``pta_step`` (issue #13): its gains minimise, on the
**nominal** actuator (``vehicle={}``, the model the ECU is calibrated on) and
over the scenario's own profile (steps 7 -> 40 -> 20 -> 60 -> 30 deg), the sum of
the scenario's four key numbers, each over its verdict limit::

    J = settle/0.4 s + steady/1 deg + overshoot/2 deg + switches/(10 1/s)
        + 10 * sum(max(0, number/limit - 1))          (a failed verdict costs extra)

averaged over the noise seeds 0, 1, 2 (one seed rewards a lucky noise draw).
The search is scipy's differential evolution (seed 0, bounds below), polished by
Nelder-Mead; the result is printed and is what ``PtaPidGains`` holds::

    nice -n 10 python bench/tune_pta_pid.py            # about 2 minutes on one core
"""

from __future__ import annotations

import argparse
import math
import tempfile
from dataclasses import replace
from pathlib import Path

import numpy as np
from scipy.optimize import differential_evolution

from canhil.runner.scenario import RunConfig, load_scenarios

NAMES = ("kp", "ki", "kd", "deadband")
BOUNDS = ((0.2, 5.0), (0.0, 5.0), (0.0, 0.5), (0.3, 4.0))
KEYS = {"settle time +-2 deg (worst step)": 0.4, "steady error (worst step)": 1.0,
        "overshoot (worst step)": 2.0, "valve switching rate": 10.0}
SEEDS = (0, 1, 2)


def cost(x: np.ndarray, tmp: Path, seeds: tuple[int, ...] = SEEDS) -> float:
    scenario = replace(load_scenarios()["pta_step"], plot=None)
    total = 0.0
    for seed in seeds:
        params = {f"ecu.{n}": float(v) for n, v in zip(NAMES, x, strict=True)}
        res = scenario.run(RunConfig(seed=seed, controller="pid", vehicle={}, params=params), tmp)
        for v in res.verdicts:
            if v.name in KEYS:
                ratio = float(v.measured) / KEYS[v.name]
                ratio = 10.0 if not math.isfinite(ratio) else ratio
                total += ratio + 10.0 * max(0.0, ratio - 1.0)
    return total / len(seeds)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--maxiter", type=int, default=8)
    ap.add_argument("--popsize", type=int, default=5)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="pta-pid-") as tmp:
        result = differential_evolution(cost, BOUNDS, args=(Path(tmp),), seed=0, maxiter=args.maxiter,
                                        popsize=args.popsize, polish=False, tol=1e-3, updating="immediate")
        from scipy.optimize import minimize

        polished = minimize(cost, result.x, args=(Path(tmp),), method="Nelder-Mead",
                            bounds=BOUNDS, options={"maxfev": 60, "xatol": 1e-3, "fatol": 1e-3})
        best = polished if polished.fun < result.fun else result
        default = cost(np.array([1.0, 0.5, 0.08, 1.2]), Path(tmp))
    print(f"cost of the previous gains (kp 1, ki 0.5, kd 0.08, deadband 1.2): {default:.4f}")
    print(f"cost of the tuned gains: {best.fun:.4f}")
    print("PtaPidGains(" + ", ".join(f"{n}={v:.3g}" for n, v in zip(NAMES, best.x, strict=True)) + ")")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
