"""Virtual-time speed of the three closed loops: simulated seconds per wall second, on one core.

Each loop is a HIL scenario's nodes (plant, ECU, tester) on the simulated
bus, exactly as ``canhil run`` builds them: the 1 ms electronic throttle
(``etc_step``: SMC, sensor and command frames every millisecond), the 10 ms
pneumatic actuator (``pta_step``) and the 10 ms traction loop
(``traction_snow``). The scenario is run back to back with fresh nodes until
``--seconds`` of virtual time have passed, without a log (the loop) and with
the BLF log ``canhil run`` writes; the best of ``--repeat`` rounds counts.
The process is pinned to one CPU.

Where the time goes (on by default, ``--no-profile`` skips it): a sampling
profiler. An interval timer (``SIGALRM``) fires every 0.2 ms; its handler
charges the sample to the innermost frame of the interrupted stack
whose file belongs to a component:

* plant: ``plant_emulator/``
* ECU: ``ecu/``
* codec: ``canhil/codec.py``, ``canhil/e2e.py`` (encode, decode, CRC, counters)
* bus: ``canhil/simbus.py``, ``canhil/virtual.py``, ``canhil/frames.py``, ``canhil/faults.py``
  (scheduler, arbitration, frame lengths, delivery)
* node: ``canhil/node.py`` (the node API between them), tester: ``hil_tests/``
* log: ``canhil/buslog.py``, ``canhil/logsink.py``, python-can's writer

C functions (math, heapq, struct) have no frame and count for their Python
caller (Python runs the handler once the C call returns, so the sample lands
on the caller's next bytecode). The same holds for the mypyc-compiled
modules (the bench core, the plants, the ECU nodes and controllers: see
``setup.py``): in a compiled build nearly every sample lands on the few
interpreted frames left (the tester's stimulus profiles), so the shares mean
something only with ``CANHIL_PURE_PYTHON=1``; ``valgrind --tool=callgrind``
(deterministic instruction counts per C function) splits a compiled run. Sampling does not slow the calls it measures
the way cProfile's per-call hooks do (which inflate the many small functions
of the codec and the bus); the speed factor is measured in separate,
unsampled rounds all the same.

    python bench/bench_hil.py [--seconds 10] [--repeat 3] [--cpu 0] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path
from types import FrameType
from typing import Any

from canhil.runner.scenario import RunConfig, Scenario, load_scenarios
from canhil.virtual import VirtualRuntime

LOOPS = {"etc (1 ms)": ("etc_step", 50.0), "pta (10 ms)": ("pta_step", 500.0),
         "traction (10 ms)": ("traction_snow", 500.0)}
"""Loop name: scenario and the target speed factor."""
MIN_SAMPLES = 5000
"""The profile runs the loop until it has this many samples (about 1 s of wall time)."""
COMPONENTS = (
    ("plant", ("plant_emulator/",)),
    ("ECU", ("/ecu/",)),
    ("codec", ("canhil/codec.py", "canhil/e2e.py")),
    ("bus", ("canhil/simbus.py", "canhil/virtual.py", "canhil/frames.py", "canhil/faults.py")),
    ("node", ("canhil/node.py",)),
    ("tester", ("hil_tests/",)),
    ("log", ("canhil/buslog.py", "canhil/logsink.py", "/can/io/")),
)


def component_of(frame: FrameType | None) -> str:
    """The component of the innermost frame that belongs to one (``other`` if none does)."""
    while frame is not None:
        path = frame.f_code.co_filename.replace(os.sep, "/")
        for name, parts in COMPONENTS:
            if any(p in path for p in parts):
                return name
        frame = frame.f_back
    return "other"


class Sampler:
    """Counts samples per component: a ``SIGALRM`` every ``interval_s`` charges the frame it interrupted
    (the handler runs in the main thread, between two bytecodes, so a sample does not wait for a
    release of the GIL; the wall-clock timer has microsecond resolution, the CPU-time one only the
    kernel's tick; the process is alone on its CPU, so wall time is its CPU time)."""

    def __init__(self, interval_s: float = 0.0002) -> None:
        self.interval_s = interval_s
        self.counts: Counter[str] = Counter()

    def _sample(self, signum: int, frame: FrameType | None) -> None:
        self.counts[component_of(frame)] += 1

    def __enter__(self) -> Sampler:
        self._old = signal.signal(signal.SIGALRM, self._sample)
        signal.setitimer(signal.ITIMER_REAL, self.interval_s, self.interval_s)
        return self

    def __exit__(self, *exc: object) -> None:
        signal.setitimer(signal.ITIMER_REAL, 0.0, 0.0)
        signal.signal(signal.SIGALRM, self._old)

    def shares(self) -> dict[str, float]:
        total = sum(self.counts.values()) or 1
        return {name: 100.0 * self.counts.get(name, 0) / total for name, _ in (*COMPONENTS, ("other", ()))}


def run_loop(scenario: Scenario, seconds: float, log_dir: Path | None) -> tuple[float, float]:
    """Run ``scenario`` back to back for ``seconds`` of virtual time; returns (simulated s, wall s)."""
    simulated = wall = 0.0
    k = 0
    while simulated < seconds:
        config = RunConfig(seed=k, controller=scenario.controllers[0])
        nodes = scenario.build(config)
        log = log_dir / f"{scenario.name}-{k}.blf" if log_dir is not None else None
        t0 = time.perf_counter()
        with VirtualRuntime(nodes, bitrate=config.bitrate, seed=k, log=log) as rt:
            rt.run(scenario.duration_s)
        wall += time.perf_counter() - t0
        simulated += scenario.duration_s
        k += 1
    return simulated, wall


def bench(seconds: float, repeat: int, profile: bool) -> dict[str, Any]:
    scenarios = load_scenarios()
    out: dict[str, Any] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for loop, (name, target) in LOOPS.items():
            scenario = scenarios[name]
            run_loop(scenario, scenario.duration_s, None)  # warm-up: imports, maps, caches
            best = {"no log": 0.0, "BLF log": 0.0}
            for _ in range(repeat):
                for mode in best:
                    sim, wall = run_loop(scenario, seconds, Path(tmp) if mode == "BLF log" else None)
                    best[mode] = max(best[mode], sim / wall)
            entry: dict[str, Any] = {"scenario": name, "target": target,
                                     "speed_no_log": best["no log"], "speed_blf_log": best["BLF log"]}
            if profile:
                with Sampler() as sampler:
                    while sum(sampler.counts.values()) < MIN_SAMPLES:
                        run_loop(scenario, seconds, None)
                entry["shares_pct"] = sampler.shares()
                entry["samples"] = sum(sampler.counts.values())
            out[loop] = entry
    out["core"] = core_build()
    return out


def core_build() -> str:
    """Whether the bench's hot modules run compiled (mypyc, see setup.py) or as Python sources."""
    import importlib

    names = ("canhil.codec", "canhil.node", "canhil.simbus", "canhil.virtual", "plant_emulator.etc",
             "plant_emulator.node", "ecu.node", "ecu.etc_controller")
    mods = [importlib.import_module(name) for name in names]
    native = [m.__name__ for m in mods if not (m.__file__ or "").endswith(".py")]
    return f"compiled ({', '.join(native)})" if native else "Python sources (no current mypyc build)"


def table(results: dict[str, Any]) -> str:
    names = [name for name, _ in COMPONENTS if name != "log"] + ["other"]
    head = f"{'loop':18s} {'scenario':14s} {'target':>7s} {'no log':>8s} {'BLF log':>8s}  " + " ".join(
        f"{n:>6s}" for n in names)
    lines = [head, "-" * len(head)]
    for loop, e in results.items():
        if not isinstance(e, dict):
            continue
        shares = e.get("shares_pct", {})
        lines.append(f"{loop:18s} {e['scenario']:14s} {e['target']:6.0f}x {e['speed_no_log']:7.1f}x "
                     f"{e['speed_blf_log']:7.1f}x  " + " ".join(f"{shares.get(n, float('nan')):5.1f}%" for n in names))
    return "\n".join(lines)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=10.0, help="virtual seconds per round and loop")
    parser.add_argument("--repeat", type=int, default=3, help="rounds; the best counts")
    parser.add_argument("--cpu", type=int, default=None, help="pin to this CPU (default: the first allowed)")
    parser.add_argument("--no-profile", action="store_true", help="skip the sampling profile")
    parser.add_argument("--json", type=Path, default=None, help="also write the results here")
    args = parser.parse_args()
    if hasattr(os, "sched_setaffinity"):
        cpu = args.cpu if args.cpu is not None else min(os.sched_getaffinity(0))
        os.sched_setaffinity(0, {cpu})
    results = bench(args.seconds, args.repeat, not args.no_profile)
    print(table(results))
    print(f"\nbench core: {core_build()}")
    print("\nspeed: simulated seconds per wall second, best of "
          f"{args.repeat} x {args.seconds:g} s; shares: sampled every 0.2 ms, without the log")
    if args.json is not None:
        args.json.write_text(json.dumps(results, indent=2) + "\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
