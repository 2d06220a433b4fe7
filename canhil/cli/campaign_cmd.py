"""``canhil campaign [SCENARIO...]``: vehicle instances of each scenario's tolerance box, judged as ``canhil run``."""

from __future__ import annotations

import argparse
import os
import shlex
import sys
from collections.abc import Sequence
from contextlib import ExitStack
from pathlib import Path
from typing import Any

from canhil.cli.common import parse_params
from canhil.errors import UserError
from canhil.runner.scenario import Scenario


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "campaign", help="robustness campaign: N vehicle instances of each scenario's tolerance box",
        description="Draw N vehicle instances per scenario from its tolerance box (corners, then a seeded "
                    "Latin hypercube), run each as `canhil run` would (controller under test, baselines, "
                    "comparison verdicts), print the pass rate and the worst instance per scenario, write "
                    "OUT/campaign.csv and OUT/index.html with a robustness plot per scenario. Exit 0 only "
                    "when every run passed. --margin instead searches, per dimension, how far outside the "
                    "box the scenario still passes.")
    p.add_argument("scenarios", nargs="*", metavar="SCENARIO", help="scenario names (default: every one with a box)")
    p.add_argument("-n", "--instances", type=int, default=20, help="vehicle instances per scenario (default 20)")
    p.add_argument("--seed", type=int, default=0,
                   help="seed of the sample; instance K's runs take the noise seed SEED+K (default 0)")
    p.add_argument("--out", type=Path, default=Path("out/campaign"), help="output folder (default out/campaign)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                   help="parameter override for every run (as canhil run)")
    p.add_argument("--controller", default=None,
                   help="run only this controller (no baselines, no comparison verdicts)")
    p.add_argument("--keep-logs", action="store_true",
                   help="keep every run's BLF log and plots under OUT/<scenario>/instance-K (default: judged "
                        "in a temporary folder and deleted)")
    p.add_argument("--jobs", type=int, default=os.cpu_count() or 1, help="local worker processes")
    p.add_argument("--dask", default=None, metavar="ADDRESS",
                   help="submit the runs to this Dask distributed scheduler instead")
    p.add_argument("--monitor", nargs="?", const="open", choices=("open", "print"), default=None,
                   help="serve a page of the campaign's progress (runs done, pass rate so far, each scenario's "
                        "worst case, each worker's state) and open it ('print': only print its URL); local "
                        "workers only")
    p.add_argument("--monitor-port", type=int, default=0, metavar="PORT",
                   help="the page's port on 127.0.0.1 (default 0: a free one)")
    m = p.add_argument_group("margins outside the box")
    m.add_argument("--margin", action="store_true",
                   help="instead of sampling: per dimension, the smallest and largest value at which the "
                        "scenario passes (the others at the default vehicle's), by bisection")
    m.add_argument("--tolerance", type=float, default=0.01, metavar="REL",
                   help="bisection stops when the bracket is this share of the box's width (default 0.01)")
    m.add_argument("--max-steps", type=int, default=10, help="probes per search at most (default 10)")
    m.add_argument("--dimension", action="append", default=[], metavar="NAME",
                   help="search only this dimension (repeatable)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from canhil.campaign.report import plot, summary_table, worst_vehicle, write_csv, write_index
    from canhil.campaign.runner import campaign_base, campaign_scenarios, execute, plan, preflight, summarize
    from canhil.runner.sweep import timed

    if args.jobs < 1:
        raise UserError(f"--jobs must be at least 1, got {args.jobs}")
    scenarios = campaign_scenarios(args.scenarios)
    params = parse_params(args.param)
    preflight(scenarios, params, args.controller)
    base = campaign_base(args.seed, params, controller=args.controller, plots=args.keep_logs)
    where = f"dask {args.dask}" if args.dask else f"{args.jobs} local processes"
    out_dir = str(args.out) if args.keep_logs else None
    if args.margin:
        return _margins(args, scenarios, base, where)
    tasks = plan(scenarios, args.instances, args.seed)
    command = "canhil campaign " + shlex.join(sys.argv[2:] if sys.argv[1:2] == ["campaign"] else args.scenarios)
    with ExitStack() as stack:
        events = _monitor(args, stack, tasks, command) if args.monitor else None
        results, wall = timed(lambda: execute(tasks, base, jobs=args.jobs, dask=args.dask, out_dir=out_dir,
                                              events=events))
    summaries = summarize(scenarios, results)
    print(summary_table(summaries))
    for s in summaries:
        print(f"{s.scenario}: worst vehicle {worst_vehicle(s)}")
        errors = [f for r in s.results for f in r["failed"] if f.startswith("error: ")]
        if errors:
            print(f"{s.scenario}: {len(errors)} of {s.runs} runs raised an error (first: {errors[0]})")
    args.out.mkdir(parents=True, exist_ok=True)
    write_csv(summaries, args.out / "campaign.csv")
    plots = [plot(s, args.out / s.scenario / "robustness.png") for s in summaries]
    index = write_index(summaries, args.out, command=command, plots=plots, wall_s=wall, where=where)
    total = sum(s.runs for s in summaries)
    passed = sum(s.passed for s in summaries)
    kinds = f"{len(summaries)} scenario{'s' if len(summaries) != 1 else ''}"
    print(f"\n{total} runs ({kinds} x {args.instances} instances, seed {args.seed}) on {where} in {wall:.1f} s; "
          f"{args.out / 'campaign.csv'}, {index}")
    print(f"{passed} passed, {total - passed} failed")
    return 0 if passed == total else 1


def _monitor(args: argparse.Namespace, stack: ExitStack, tasks: Sequence[Any], command: str) -> Any:
    """Start the progress page; the runner's event callback."""
    from canhil.monitor.campaign import CampaignProgress, serve_campaign
    from canhil.monitor.server import plotly_js_path

    if args.dask:
        raise UserError("--monitor follows local workers: drop --dask (the Dask dashboard shows those)")
    plotly_js_path()
    progress = CampaignProgress(tasks, args.jobs, command)
    url = stack.enter_context(serve_campaign(progress, args.monitor_port))
    print(f"canhil campaign monitor on {url}", file=sys.stderr, flush=True)
    if args.monitor == "open":
        import webbrowser

        webbrowser.open(url)
    return progress.event


def _margins(args: argparse.Namespace, scenarios: Sequence[Scenario], base: dict[str, Any], where: str) -> int:
    from canhil.campaign.runner import MarginRow, Result, execute, margin_table, margins
    from canhil.runner.sweep import Task, timed

    rows: list[MarginRow] = []
    failed_default: list[str] = []

    def runner(tasks: Sequence[Task]) -> list[Result]:
        return execute(tasks, base, jobs=args.jobs, dask=args.dask, desc="margin")

    def search() -> list[Any]:
        for s in scenarios:
            found, first = margins(s, runner, rel_tol=args.tolerance, max_steps=args.max_steps,
                                   dimensions=args.dimension or None)
            if not first["passed"]:
                failed_default.append(f"{s.name}: fails on its default vehicle ({'; '.join(first['failed'])})")
            rows.extend(found)
        return rows

    _, wall = timed(search)
    print(margin_table(rows))
    for line in failed_default:
        print(line)
    print(f"\n{len(rows)} dimensions of {len(scenarios)} scenarios on {where} in {wall:.1f} s "
          f"(tolerance {args.tolerance:g} of the box's width, at most {args.max_steps} probes per search)")
    return 1 if failed_default else 0
