"""``canhil run [SCENARIO...]``: run HIL scenarios, print the verdict table, write reports."""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import replace
from pathlib import Path

from canhil.cli.common import add_bus_arguments, parse_params
from canhil.errors import UserError
from canhil.faults import parse_faults
from canhil.report import failures, verdict_table, write_index, write_json, write_junit
from canhil.rtrun import run_realtime, run_realtime_auto
from canhil.scenario import RunConfig, RunResult, select
from canhil.sweep import cases, parse_sweep, run_dask, run_local, table, timed, write_csv


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("run", help="run HIL scenarios (default: all) in virtual time",
                              description="Run HIL scenarios, print verdicts, write logs, reports and plots.")
    p.add_argument("scenarios", nargs="*", metavar="SCENARIO", help="scenario names (default: all)")
    p.add_argument("--out", type=Path, default=Path("out"), help="output folder (default: out/)")
    p.add_argument("--seed", type=int, default=0, help="seed of noise and faults (default 0)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE", help="parameter override")
    p.add_argument("--faults", default="", help="extra faults, e.g. 'drop:id=ETC_Sensor,p=0.05'")
    p.add_argument("--controller", default=None, help="run only this controller instead of the scenario's list")
    p.add_argument("--junit", type=Path, default=None, help="write JUnit XML here")
    p.add_argument("--realtime", action="store_true",
                   help="run plant, ECU and tester as three processes on the configured bus")
    add_bus_arguments(p)
    p.add_argument("--rt-priority", type=int, default=None, metavar="N",
                   help="with --realtime: SCHED_FIFO priority of the three processes")
    p.add_argument("--time-scale", type=_time_scale, default=1.0, metavar="K|auto",
                   help="with --realtime: slow motion, K wall-clock seconds per scenario second (default 1); "
                        "'auto' probes this machine's timer and slows down until the fastest period is held")
    sweep = p.add_argument_group("sweeps (robustness campaigns)")
    sweep.add_argument("--sweep", action="append", default=[], metavar="NAME=V1,V2,...",
                       help="vary a parameter (or seed, controller, drop_rate, faults); repeat for a grid; "
                            "a:b:n gives n values from a to b")
    sweep.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="local worker processes")
    sweep.add_argument("--dask", default=None, metavar="ADDRESS",
                       help="submit the cases to this Dask distributed scheduler instead")
    p.set_defaults(func=run)


def _time_scale(text: str) -> float | str:
    if text == "auto":
        return text
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a number >= 1 or 'auto', got {text!r}") from None
    if not value >= 1.0:
        raise argparse.ArgumentTypeError(f"expected a number >= 1 or 'auto', got {text!r}")
    return value


def run_sweep(args: argparse.Namespace) -> int:
    if len(args.scenarios) != 1:
        raise UserError("--sweep runs one scenario: name it")
    if args.realtime:
        raise UserError("--sweep runs in virtual time; drop --realtime")
    scenario = select(args.scenarios)[0].name
    all_cases = cases(parse_sweep(args.sweep))
    base = {"seed": args.seed, "params": parse_params(args.param), "bitrate": args.bitrate or 500_000,
            "faults": args.faults, "controller": args.controller}
    if args.dask:
        results, wall = timed(lambda: run_dask(scenario, all_cases, base, args.dask))
    else:
        results, wall = timed(lambda: run_local(scenario, all_cases, base, args.jobs))
    print(table(results))
    path = args.out / scenario / "sweep.csv"
    write_csv(results, path)
    passed = sum(1 for r in results if r["passed"])
    where = f"dask {args.dask}" if args.dask else f"{args.jobs} local processes"
    print(f"\n{len(results)} cases on {where} in {wall:.1f} s; {path}")
    print(f"{passed} passed, {len(results) - passed} failed")
    return 0 if passed == len(results) else 1


def run(args: argparse.Namespace) -> int:
    if args.sweep:
        return run_sweep(args)
    scenarios = select(args.scenarios)
    if args.bitrate is None:
        args.bitrate = 500_000
    base = RunConfig(seed=args.seed, params=parse_params(args.param), bitrate=args.bitrate, realtime=args.realtime)
    base.faults = parse_faults(args.faults, base.net())
    groups: list[list[RunResult]] = []
    for scenario in scenarios:
        controllers = (args.controller,) if args.controller else scenario.controllers
        config = RunConfig(seed=base.seed, params=dict(base.params), bitrate=base.bitrate, faults=base.faults,
                           network=base.network, realtime=args.realtime)
        out = args.out / scenario.name
        if args.realtime:
            results: list[RunResult] = []
            for k, controller in enumerate(controllers):
                sub = out if k == 0 else scenario.baseline_dir(out, controller)
                options = dict(interface=args.interface, channel=args.channel,
                               bitrate=args.bitrate if args.bitrate != 500_000 else None,
                               faults=args.faults, params=args.param, priority=args.rt_priority,
                               bus_options=args.bus_option)
                if args.time_scale == "auto":
                    result, _, notes = run_realtime_auto(scenario, replace(config, controller=controller), sub,
                                                         **options)
                    for note in notes:
                        print(f"{scenario.name} ({controller}): {note}", file=sys.stderr)
                else:
                    result, _ = run_realtime(scenario, replace(config, controller=controller), sub,
                                             time_scale=float(args.time_scale), **options)
                results.append(result)
            scenario.finish(results, config)
        else:
            results = scenario.run_group(config, out, controllers)
        write_json(results, args.out / scenario.name / "report.json",
                   {"scenario": scenario.name, "description": scenario.description, "seed": args.seed})
        groups.append(results)
        print(f"{scenario.name}: {'PASS' if results[0].passed else 'FAIL'}", file=sys.stderr)
    print(verdict_table(groups))
    failed = failures(groups)
    if failed:
        print("\n" + failed)
    if args.junit is not None:
        write_junit(groups, args.junit)
    index = write_index(groups, args.out, {s.name: s.description for s in scenarios})
    print(f"report: {index}", file=sys.stderr)
    passed = sum(1 for g in groups if g[0].passed)
    print(f"\n{passed} passed, {len(groups) - passed} failed")
    return 0 if passed == len(groups) else 1
