"""Cost of one controller step, alone (no bus, no plant): microseconds per call, best of rounds.

The ETC SMC runs every 1 ms, so its step must stay a small share of the period; the closed loops'
speed (``bench/bench_hil.py``) is what users see, this separates the law's own cost from the bus and
the codec. Run it with ``CANHIL_PURE_PYTHON=1`` too for the pure-Python fall-back. A target is a
number printed beside the measurement, never a timed unit test (the machines are shared).

    python bench/bench_step.py [--calls 2000] [--repeat 5]
"""

from __future__ import annotations

import argparse
import math
import time
from collections.abc import Callable

import canhil

BUDGET_US = {"etc smc (1 ms)": 10.0, "etc pid (1 ms)": 10.0}
"""Budgets of the 1 ms laws: 1 % of the period each."""


def _best_us(step: Callable[[int], object], calls: int, repeat: int) -> float:
    best = math.inf
    for _ in range(repeat):
        t0 = time.perf_counter()
        for k in range(calls):
            step(k)
        best = min(best, (time.perf_counter() - t0) / calls)
    return best * 1e6


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=2000)
    parser.add_argument("--repeat", type=int, default=5)
    args = parser.parse_args(argv)
    from ecu.etc_controller import EtcPidController, EtcSlidingModeController

    smc, pid = EtcSlidingModeController(), EtcPidController()
    cases: dict[str, Callable[[int], object]] = {
        "etc smc (1 ms)": lambda k: smc.step(30.0 + 0.01 * (k % 5), 1.2, 30.0),
        "etc pid (1 ms)": lambda k: pid.step(30.0 + 0.01 * (k % 5), 1.2, 30.0),
    }
    print(f"core: {canhil.NATIVE}")
    print(f"{'law':<16} {'us per step':>12} {'budget':>8}")
    for name, step in cases.items():
        us = _best_us(step, args.calls, args.repeat)
        budget = BUDGET_US[name]
        verdict = "met" if us <= budget else "NOT met"
        print(f"{name:<16} {us:>12.2f} {budget:>8.1f} {verdict}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
