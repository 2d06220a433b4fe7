"""``canhil run [SCENARIO...]``: run HIL scenarios, print the verdict table, write reports."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from canhil.cli.common import add_bus_arguments, parse_params
from canhil.faults import parse_faults
from canhil.report import failures, verdict_table, write_json, write_junit
from canhil.rtrun import run_realtime
from canhil.scenario import RunConfig, RunResult, select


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
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    scenarios = select(args.scenarios)
    if args.bitrate is None:
        args.bitrate = 500_000
    base = RunConfig(seed=args.seed, params=parse_params(args.param), bitrate=args.bitrate, realtime=args.realtime)
    base.faults = parse_faults(args.faults, base.net())
    groups: list[list[RunResult]] = []
    for scenario in scenarios:
        controllers = (args.controller,) if args.controller else scenario.controllers
        results = []
        for k, controller in enumerate(controllers):
            config = RunConfig(seed=base.seed, controller=controller, params=dict(base.params),
                               bitrate=base.bitrate, faults=base.faults, network=base.network,
                               realtime=args.realtime)
            sub = args.out / scenario.name
            if k > 0:
                sub = sub / f"baseline-{controller}"
            if args.realtime:
                result, _ = run_realtime(scenario, config, sub, interface=args.interface, channel=args.channel,
                                         bitrate=args.bitrate if args.bitrate != 500_000 else None,
                                         faults=args.faults, params=args.param, priority=args.rt_priority)
                results.append(result)
            else:
                results.append(scenario.run(config, sub))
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
    passed = sum(1 for g in groups if g[0].passed)
    print(f"\n{passed} passed, {len(groups) - passed} failed")
    return 0 if passed == len(groups) else 1
