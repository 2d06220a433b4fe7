"""Tune the ETC PID baseline (``ecu.etc_controller.EtcPidGains``) by a stated, reproducible procedure.

Procedure: Nelder–Mead (:func:`scipy.optimize.minimize`, fixed start, ``maxfev`` evaluations) over
``kp, ki, kd, friction_share, c_friction`` on the **nominal** plant (``RunConfig(vehicle={})``, virtual
time, seed 0) over the profiles of ``etc_step``, ``etc_tracking`` and ``etc_stiction``. The cost is
the sum of each scenario's key numbers over their limits (settle time, steady error, overshoot;
tracking RMS and max; stiction settle time and steady error, an infinite settle time counted as 0.5 s)
plus 1 for every failed verdict of the PID. The PID is tuned where the ECU was calibrated (the nominal
model), as the SMC is; neither is re-tuned on the vehicle instances.

``python -m tools.tune_etc_pid [--maxfev 40]`` prints the gains to commit as the defaults.
"""

from __future__ import annotations

import argparse
import math
import tempfile
from pathlib import Path

NAMES = ("kp", "ki", "kd", "friction_share", "c_friction")
KEYS = {
    "etc_step": (("settle time +-0.5 deg (worst step)", 0.12), ("steady error (worst step)", 0.1),
                 ("overshoot (worst step)", 2.0)),
    "etc_tracking": (("tracking error RMS", 1.0), ("tracking error max", 2.5)),
    "etc_stiction": (("settle time +-0.1 deg (worst step, truth)", 0.05), ("steady error (worst step)", 0.1)),
}


def cost(x: list[float], out: Path) -> float:
    from canhil.runner.scenario import RunConfig, load_scenarios

    reg = load_scenarios()
    params = {f"ecu.{n}": float(v) for n, v in zip(NAMES, x, strict=True)}
    if min(x) < 0.0:
        return 1e3
    total = 0.0
    for name, keys in KEYS.items():
        result = reg[name].run(RunConfig(vehicle={}, controller="pid", params=params), out / name)
        by_name = {v.name: v for v in result.verdicts}
        for key, scale in keys:
            m = by_name[key].measured
            total += min(m if math.isfinite(m) else 0.5, 0.5) / scale
        total += sum(not v.passed for v in result.verdicts)
    return total


def main(argv: list[str] | None = None) -> int:
    import numpy as np
    from scipy.optimize import minimize

    from ecu.etc_controller import EtcPidGains

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--maxfev", type=int, default=40)
    args = ap.parse_args(argv)
    g = EtcPidGains()
    x0 = [300.0, 600.0, 2.5, 0.7, 50.0]  # the previous grid-search gains, the feed-forward at its design values
    with tempfile.TemporaryDirectory(prefix="tune-etc-pid-") as tmp:
        out = Path(tmp)
        start = cost(x0, out)
        res = minimize(lambda x: cost(list(x), out), np.array(x0), method="Nelder-Mead",
                       options={"maxfev": args.maxfev, "initial_simplex": None, "xatol": 1e-3, "fatol": 1e-3})
        print(f"cost at the start {start:.4f}, tuned {res.fun:.4f} after {res.nfev} evaluations")
        print("current defaults: " + ", ".join(f"{n}={getattr(g, n):.4g}" for n in NAMES))
        print("tuned: " + ", ".join(f"{n}={v:.4g}" for n, v in zip(NAMES, res.x, strict=True)))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
