"""Choose the numbers of the reference ETC ECUs' law (``examples/c_ecu/etc_ecu.c``, ``examples/py_ecu/etc_ecu.py``).

Procedure (what produced the committed defaults; docs/dut.md, "How its numbers were chosen"): a random
search over the law's numbers, each a ``-DNAME=VALUE`` of the C build (``-DCANHIL_CORE``, judged in
virtual time by :func:`canhil.dut.virtual.run_virtual_dut` as ``canhil run --dut ecu`` judges it). A
candidate is judged on ``etc_step`` at 10 ECU phases (0-0.9 ms) times the training noise seeds, on the
default vehicle and (``--nominal-seeds``) on the nominal one. It replaces the best one when it passes more
runs, or as many at a lower cost (per failed verdict: how far it missed its limit, relative, at most 3, plus
0.2; an infinite one 3). A candidate moves each number with probability 1/2: the gains by a log-normal
factor (sigma ``--scale``), the hold band by N(0, 0.01) deg within 0.03-0.09, the release band by
N(0, 0.02) deg within 0.08-0.2. The search stops when a candidate passes every training run or after
``--iterations``.

The committed numbers came from two stages::

    python -m tools.tune_c_etc_ecu --seed 2 --train-seeds 0 1 6 7            # from START below
    python -m tools.tune_c_etc_ecu --seed 3 --train-seeds 0 1 6 7 --nominal-seeds 0 1 --start STAGE1

(stage 1 stopped at iteration 15, stage 2 at iteration 8), then were rounded and checked on
runs neither stage saw: ``--validate`` (20 phases, seeds 2-5 and 8-23 on the default vehicle, 2-6 on the
nominal one). Each run takes about 0.25 s; a stage is a few minutes on two cores.
"""

from __future__ import annotations

import argparse
import json
import math
import random
import shutil
import subprocess
import sys
import tempfile
from concurrent.futures import ProcessPoolExecutor
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
SOURCE = ROOT / "examples" / "c_ecu" / "etc_ecu.c"
START = {"KV": 0.0367, "K_LIN": 89.88, "KI": 326.0, "DEADBAND_DEG": 0.05, "HOLD_BAND_DEG": 0.06, "KO_V": 164.9,
         "KO_D": 26892.0, "HOLD_SPEED": 30.0, "FRICTION": 2.475, "RELEASE_DEG": 0.12, "REST_BAND_DEG": 0.07}
"""The hand-set start: the previous law's gains, the observer's steady-state Kalman gains (sensor noise 0.053 deg,
acceleration noise and disturbance walk 2000 deg/s^2), the bands from the 8-sample mean's noise."""
LOG = {"KV", "K_LIN", "KI", "DEADBAND_DEG", "HOLD_SPEED", "FRICTION", "REST_BAND_DEG", "KO_V", "KO_D"}
PHASES = [k * 1e-4 for k in range(10)]

Job = tuple[str, float, int, bool]


def build(params: dict[str, float], out: Path) -> Path:
    cc = shutil.which("cc")
    if cc is None:
        raise SystemExit("tune_c_etc_ecu: no C compiler (cc) on this host")
    flags = [f"-D{k}={v!r}" for k, v in params.items()]
    subprocess.run([cc, "-O2", "-std=c11", "-Wall", "-Wextra", "-Werror", "-DCANHIL_CORE", "-shared", "-fPIC",
                    *flags, "-o", str(out), str(SOURCE), "-lm"], check=True)
    return out


def run(job: Job) -> tuple[bool, float, list[str]]:
    """One virtual-time run of ``etc_step`` against the library: passed, cost, the failed verdicts."""
    from canhil.codec import Network
    from canhil.dut.native import SharedLibraryNode
    from canhil.dut.virtual import run_virtual_dut
    from canhil.runner.scenario import RunConfig, select

    lib, phase, seed, nominal = job
    net = Network()
    with tempfile.TemporaryDirectory() as tmp:
        r = run_virtual_dut(select(["etc_step"])[0], RunConfig(seed=seed, network=net, vehicle={} if nominal else None),
                            "ecu", [SharedLibraryNode(net, "ECU", lib, phase_s=phase)], Path(tmp))
    cost = 0.0
    for v in r.verdicts:
        if v.passed or v.limit == 0:
            continue
        if not math.isfinite(v.measured):
            cost += 3.0
        elif v.comparison in ("<=", "<"):
            cost += min(3.0, v.measured / v.limit - 1.0) + 0.2
        else:
            cost += 1.0
    return r.passed, cost, [str(v) for v in r.verdicts if not v.passed]


def evaluate(ex: ProcessPoolExecutor, lib: Path, phases: list[float], seeds: list[int],
             nominal_seeds: list[int]) -> tuple[int, float, list[tuple[Job, list[str]]]]:
    jobs: list[Job] = [(str(lib), p, s, False) for p in phases for s in seeds]
    jobs += [(str(lib), p, s, True) for p in phases for s in nominal_seeds]
    res = list(ex.map(run, jobs))
    return (sum(ok for ok, _, _ in res), sum(c for _, c, _ in res),
            [(j, bad) for j, (ok, _, bad) in zip(jobs, res, strict=True) if not ok])


def candidate(best: dict[str, float], rng: random.Random, scale: float) -> dict[str, float]:
    out = {}
    for k, v in best.items():
        if rng.random() < 0.5:
            out[k] = v
        elif k in LOG:
            out[k] = v * math.exp(rng.gauss(0, scale))
        elif k == "HOLD_BAND_DEG":
            out[k] = min(0.09, max(0.03, v + rng.gauss(0, 0.01)))
        else:
            out[k] = min(0.2, max(0.08, v + rng.gauss(0, 0.02)))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seed", type=int, default=2, help="the search's random seed")
    p.add_argument("--iterations", type=int, default=80)
    p.add_argument("--scale", type=float, default=0.2, help="sigma of a gain's log-normal move")
    p.add_argument("--train-seeds", type=int, nargs="+", default=[0, 1, 6, 7])
    p.add_argument("--nominal-seeds", type=int, nargs="*", default=[])
    p.add_argument("--start", type=json.loads, default=None, help="JSON of the start (default: START)")
    p.add_argument("--validate", action="store_true",
                   help="judge the source's own numbers on the check runs instead of searching")
    p.add_argument("--jobs", type=int, default=2)
    args = p.parse_args(argv)
    with tempfile.TemporaryDirectory() as tmp, ProcessPoolExecutor(args.jobs) as ex:
        if args.validate:
            lib = build({}, Path(tmp) / "committed.so")
            phases = [k * 5e-5 for k in range(20)]
            checks: tuple[tuple[str, list[int], list[int]], ...] = (
                ("default", [2, 3, 4, 5, *range(8, 24)], []), ("nominal", [], [2, 3, 4, 5, 6]))
            for label, seeds, nominal in checks:
                n, _, bad = evaluate(ex, lib, phases, seeds, nominal)
                print(f"{label}: {n} of {len(phases) * len(seeds or nominal)} passed")
                for (_, phase, seed, _), failed in bad:
                    print(f"  phase {phase * 1e3:.2f} ms, seed {seed}: {'; '.join(failed)}")
            return 0
        rng = random.Random(args.seed)
        best = dict(args.start or START)
        total = len(PHASES) * (len(args.train_seeds) + len(args.nominal_seeds))
        lib = build(best, Path(tmp) / "start.so")
        bp, bc, _ = evaluate(ex, lib, PHASES, args.train_seeds, args.nominal_seeds)
        print(f"start: {bp} of {total} passed, cost {bc:.3f}", flush=True)
        for it in range(args.iterations):
            if bp == total:
                break
            cand = candidate(best, rng, args.scale)
            lib = build(cand, Path(tmp) / f"c{it}.so")  # a new path each time: dlopen caches by path
            n, c, _ = evaluate(ex, lib, PHASES, args.train_seeds, args.nominal_seeds)
            if (n, -c) > (bp, -bc):
                best, bp, bc = cand, n, c
                print(f"{it}: {bp} of {total} passed, cost {bc:.3f}", flush=True)
        print(json.dumps({k: round(v, 4) for k, v in best.items()}))
    return 0


if __name__ == "__main__":
    sys.exit(main())
