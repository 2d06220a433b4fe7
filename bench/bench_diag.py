"""What the ECU's UDS server costs when no request comes: the 1 ms throttle loop in virtual time,
with and without :func:`ecu.diagnostics.attach_diagnostics`.

Usage: ``python bench/bench_diag.py [--seconds 2] [--repeat 3]``; prints the CPU seconds of each
run and the ratio of the best ones (the server's ISO-TP timer task, raw receive handler and
10 ms monitors).
"""

from __future__ import annotations

import argparse
import time

from canhil.runner.scenario import RunConfig
from canhil.virtual import VirtualRuntime
from ecu.diagnostics import attach_diagnostics
from hil_tests import etc_scenarios as etc
from hil_tests.tester import steps


def run_once(diagnostics: bool, seconds: float) -> float:
    nodes = etc.etc_nodes(RunConfig(vehicle={}), steps([0.0, 0.05], [etc.LIMP_HOME_DEG, 30.0]))
    if diagnostics:
        attach_diagnostics(nodes[1])
    cpu = time.process_time()
    with VirtualRuntime(nodes) as rt:
        rt.run(seconds)
    return time.process_time() - cpu


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=2.0)
    parser.add_argument("--repeat", type=int, default=3)
    args = parser.parse_args()
    runs: dict[bool, list[float]] = {False: [], True: []}
    for _ in range(args.repeat):
        for diagnostics in (False, True):
            runs[diagnostics].append(run_once(diagnostics, args.seconds))
    for diagnostics, cpu in runs.items():
        label = "with the UDS server" if diagnostics else "without"
        print(f"{label:20s} CPU s per run: {', '.join(f'{c:.3f}' for c in cpu)}")
    print(f"ratio of the best runs: {min(runs[True]) / min(runs[False]):.3f}")


if __name__ == "__main__":
    main()
