"""Memory of long virtual-time runs: frames stream to the log writer, nothing grows.

Runs the ``bus_timing`` traffic (every message of the network at its DBC
cycle, 3 000 frames/s, 73 % bus load) for 1 and for 10 simulated minutes,
each in a fresh process, logging to BLF, and reports peak RSS.

    python bench/bench_memory.py [--minutes 1 10]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile

CHILD = r"""
import json, resource, sys, time
from pathlib import Path
from canhil.runner.scenario import RunConfig
from canhil.virtual import VirtualRuntime
from hil_tests.bus_timing import build
minutes = float(sys.argv[1])
log = Path(sys.argv[2])
config = RunConfig()
rt = VirtualRuntime(build(config), log=log)
rss0 = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
t0 = time.perf_counter()
rt.run(minutes * 60)
rt.close()
wall = time.perf_counter() - t0
print(json.dumps({"minutes": minutes, "frames": rt.bus.stats.frames, "wall_s": wall,
                  "rss_before_run_mib": rss0 / 1024,
                  "peak_rss_mib": resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024,
                  "log_mib": log.stat().st_size / 2**20}))
"""


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--minutes", type=float, nargs="+", default=[1.0, 10.0])
    args = parser.parse_args()
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for minutes in args.minutes:
            out = subprocess.run([sys.executable, "-c", CHILD, str(minutes), f"{tmp}/run.blf"],
                                 capture_output=True, text=True, check=True)
            rows.append(json.loads(out.stdout))
    print("| simulated | frames | wall (s) | RSS before run (MiB) | peak RSS (MiB) | BLF size (MiB) |")
    print("|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['minutes']:g} min | {r['frames']} | {r['wall_s']:.1f} | {r['rss_before_run_mib']:.1f} | "
              f"{r['peak_rss_mib']:.1f} | {r['log_mib']:.1f} |")


if __name__ == "__main__":
    main()
