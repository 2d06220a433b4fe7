"""``canhil run [SCENARIO...]``: run HIL scenarios, print the verdict table, write reports."""

from __future__ import annotations

import argparse
import os
import sys
from contextlib import ExitStack
from dataclasses import replace
from pathlib import Path

from canhil.campaign.box import resolve_vehicle, vehicle_label
from canhil.cli.common import add_bus_arguments, parse_params
from canhil.dut.contract import DUT_ROLES
from canhil.errors import UserError
from canhil.faults import parse_faults
from canhil.runner.report import (
    VehicleInfo,
    failures,
    not_judged_lines,
    vehicle_json,
    vehicle_lines,
    verdict_table,
    write_index,
    write_json,
    write_junit,
)
from canhil.runner.rtrun import DUT_WAIT_S, run_realtime, run_realtime_auto
from canhil.runner.scenario import RunConfig, RunResult, Scenario, select
from canhil.runner.sweep import cases, parse_sweep, run_dask, run_local, table, timed, write_csv


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("run", help="run HIL scenarios (default: all) in virtual time",
                              description="Run HIL scenarios, print verdicts, write logs, reports and plots.")
    p.add_argument("scenarios", nargs="*", metavar="SCENARIO", help="scenario names (default: all)")
    p.add_argument("--out", type=Path, default=Path("out"), help="output folder (default: out/)")
    p.add_argument("--seed", type=int, default=0, help="seed of noise and faults (default 0)")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE", help="parameter override")
    p.add_argument("--faults", default="", help="extra faults, e.g. 'drop:id=ETC_Sensor,p=0.05'")
    p.add_argument("--controller", default=None, help="run only this controller instead of the scenario's list")
    p.add_argument("--vehicle", default="default", metavar="default|nominal|NAME=FACTOR,...",
                   help="the plant's vehicle instance: the scenario's stated off-nominal default vehicle "
                        "(default), the nominal model, or factors of the scenario's tolerance box (the rest "
                        "nominal; 'default,NAME=FACTOR' changes the default vehicle); the ECU is never told")
    p.add_argument("--junit", type=Path, default=None, help="write JUnit XML here")
    p.add_argument("--realtime", action="store_true",
                   help="run plant, ECU and tester as three processes on the configured bus")
    add_bus_arguments(p)
    p.add_argument("--rt-priority", type=int, default=None, metavar="N",
                   help="with --realtime: SCHED_FIFO priority of the three processes")
    p.add_argument("--time-scale", type=_time_scale, default=1.0, metavar="K|auto",
                   help="with --realtime: slow motion, K wall-clock seconds per scenario second (default 1); "
                        "'auto' probes this machine's timer and slows down until the fastest period is held")
    p.add_argument("--monitor", nargs="?", const="open", choices=("open", "print"), default=None,
                   help="with --realtime: serve the live page of `canhil monitor` on the run's bus and open it "
                        "in the browser ('print': only print its URL); it stops with the run")
    p.add_argument("--monitor-port", type=int, default=0, metavar="PORT",
                   help="the page's port on 127.0.0.1 (default 0: a free one)")
    dut = p.add_argument_group("device under test (docs/dut.md)")
    dut.add_argument("--dut", choices=DUT_ROLES, default=None,
                     help="with --realtime: the ECU (or plant) is a device on the bus, not the bench's: the bench "
                          "runs the other side and the tester only, on the bus exactly as given; `canhil contract` "
                          "prints what the DUT must do")
    dut.add_argument("--dut-wait", type=float, default=DUT_WAIT_S, metavar="S",
                     help=f"with --dut: wait this long for the DUT's frames before giving up (default {DUT_WAIT_S:g})")
    sweep = p.add_argument_group("sweeps (robustness campaigns)")
    sweep.add_argument("--sweep", action="append", default=[], metavar="NAME=V1,V2,...",
                       help="vary a parameter (or seed, controller, drop_rate, faults, vehicle.DIMENSION: one "
                            "factor of the vehicle, the others at --vehicle's); repeat for a grid; "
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
    chosen = select(args.scenarios)[0]
    scenario = chosen.name
    all_cases = cases(parse_sweep(args.sweep))
    vehicle = scenario_vehicle(chosen, args.vehicle)
    base = {"seed": args.seed, "params": parse_params(args.param), "bitrate": args.bitrate or 500_000,
            "faults": args.faults, "controller": args.controller, "vehicle": vehicle}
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
    print(vehicle_lines([scenario], [(vehicle_label(vehicle, chosen.vehicle), vehicle)])
          + (" (sweep's vehicle.* axes over it)" if any(a.startswith("vehicle.") for a in all_cases[0]) else ""))
    print(f"{passed} passed, {len(results) - passed} failed")
    return 0 if passed == len(results) else 1


def scenario_vehicle(scenario: Scenario, spec: str) -> dict[str, float]:
    """The vehicle ``--vehicle spec`` names for ``scenario`` (its box and default vehicle)."""
    try:
        return resolve_vehicle(spec, scenario.box, scenario.vehicle)
    except UserError as exc:
        raise UserError(f"{scenario.name}: {exc}") from None


def check_dut_args(args: argparse.Namespace) -> None:
    """``--dut`` needs ``--realtime`` and a fixed time scale (the DUT's clock is its own)."""
    if args.dut is None:
        return
    if not args.realtime:
        raise UserError("--dut runs on a real bus: add --realtime (and the bus: --interface, --channel, --bus-option)")
    if args.time_scale == "auto":
        raise UserError("--dut: the DUT runs on its own clock, so the bench cannot retry at another time scale: "
                        "give --time-scale K, the same K the DUT runs at (1 for real time)")
    if not args.dut_wait > 0:
        raise UserError(f"--dut-wait must be positive, got {args.dut_wait:g}")


def run(args: argparse.Namespace) -> int:
    if args.bitrate is None:
        args.bitrate = 500_000
    if args.sweep:
        return run_sweep(args)
    check_dut_args(args)
    if args.monitor is not None:
        if not args.realtime:
            raise UserError("--monitor watches a real-time run's bus: add --realtime (a virtual-time run has no "
                            "bus to watch; `canhil monitor out/SCENARIO/log.blf` replays its log)")
        with ExitStack() as stack:
            _start_monitor(args, stack)
            return _run(args)
    return _run(args)


def _start_monitor(args: argparse.Namespace, stack: ExitStack) -> None:
    """The monitor's page on the bus the run will use (a private port on udp_multicast, chosen here and
    given to the run's processes too)."""
    from canhil.buses import open_bus, resolve
    from canhil.cli.common import _parse_value
    from canhil.monitor.core import MonitorCore
    from canhil.monitor.server import plotly_js_path, serve_in_thread
    from canhil.monitor.sources import BusSource
    from canhil.runner.rtrun import private_port
    from tools.decode import load_dbc

    plotly_js_path()
    interface, channel = resolve(args.interface, args.channel)
    if interface == "udp_multicast" and not any(o.partition("=")[0].strip() == "port" for o in args.bus_option):
        args.bus_option = [*args.bus_option, f"port={private_port()}"]
    args.interface, args.channel = interface, channel
    extra = {k: _parse_value(v) for k, _, v in (o.partition("=") for o in args.bus_option)}
    bus = open_bus(interface, channel, args.bitrate if args.bitrate != 500_000 else None, **extra)
    source = BusSource(bus, f"{interface} {channel or ''}".strip())
    scale = float(args.time_scale) if args.time_scale != "auto" else 1.0  # auto: the factor is found later
    core = MonitorCore(load_dbc(None), bitrate=args.bitrate or 500_000, time_scale=scale)
    server = stack.enter_context(serve_in_thread(core,
                                                 source, f"canhil run: {' '.join(args.scenarios) or 'all'}",
                                                 args.monitor_port))
    slow = f", times divided by the slow motion x{scale:g}" if scale != 1.0 else ""
    print(f"canhil monitor on {server.url} ({source.name}{slow})", file=sys.stderr, flush=True)
    if args.monitor == "open":
        import webbrowser

        webbrowser.open(server.url)


def _run(args: argparse.Namespace) -> int:
    scenarios = select(args.scenarios)
    base = RunConfig(seed=args.seed, params=parse_params(args.param), bitrate=args.bitrate, realtime=args.realtime)
    base.faults = parse_faults(args.faults, base.net())
    groups: list[list[RunResult]] = []
    vehicles: list[VehicleInfo] = []
    for scenario in scenarios:
        vehicle = scenario_vehicle(scenario, args.vehicle)
        vehicles.append((vehicle_label(vehicle, scenario.vehicle), vehicle))
    for scenario, info in zip(scenarios, vehicles, strict=True):
        controllers = (args.controller,) if args.controller else scenario.controllers
        if args.dut is not None:
            if not scenario.realtime_ok:
                raise UserError(f"{scenario.name} needs the simulated bus (a bus-level fault): it cannot run "
                                "against a DUT")
            controllers = controllers[:1]  # the DUT is under test; the bench's baselines do not apply
        config = RunConfig(seed=base.seed, params=dict(base.params), bitrate=base.bitrate, faults=base.faults,
                           network=base.network, realtime=args.realtime, vehicle=dict(info[1]))
        out = args.out / scenario.name
        if args.realtime:
            results: list[RunResult] = []
            for k, controller in enumerate(controllers):
                sub = out if k == 0 else scenario.baseline_dir(out, controller)
                options = dict(interface=args.interface, channel=args.channel,
                               bitrate=args.bitrate if args.bitrate != 500_000 else None,
                               faults=args.faults, params=args.param, priority=args.rt_priority,
                               bus_options=args.bus_option)
                if args.dut is not None:
                    options.update(dut=args.dut, dut_wait_s=args.dut_wait)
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
                   {"scenario": scenario.name, "description": scenario.description, "seed": args.seed,
                    "vehicle": vehicle_json(info)})
        groups.append(results)
        print(f"{scenario.name}: {'PASS' if results[0].passed else 'FAIL'}", file=sys.stderr)
    print(verdict_table(groups))
    print(vehicle_lines([s.name for s in scenarios], vehicles))
    failed = failures(groups)
    if failed:
        print("\n" + failed)
    skipped = not_judged_lines(groups)
    if skipped:
        print("\n" + skipped)
    if args.junit is not None:
        write_junit(groups, args.junit, vehicles)
    index = write_index(groups, args.out, {s.name: s.description for s in scenarios})
    print(f"report: {index}", file=sys.stderr)
    passed = sum(1 for g in groups if g[0].passed)
    print(f"\n{passed} passed, {len(groups) - passed} failed")
    return 0 if passed == len(groups) else 1
