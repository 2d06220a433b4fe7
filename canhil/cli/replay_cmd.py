"""``canhil replay LOG --loop LOOP``: replay a recorded log's tester-side frames against the loop.

The frames of the replayed messages (default: the periodic messages the DBC's ``TESTER`` sends,
``Driver_Cmd``) are sent again at their recorded spacing with fresh counters and CRCs, with
``--override Message.Signal=VALUE`` and ``--remap FROM=TO``, against the loop's plant and ECU in
virtual time (deterministic: the same seed gives the same log, byte for byte) or, with
``--realtime``, on a python-can bus. Writes ``log.blf`` and ``report.json`` under ``--out``.
"""

from __future__ import annotations

import argparse
from pathlib import Path

from canhil.cli.common import add_bus_arguments, parse_params
from canhil.errors import UserError


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "replay", help="replay a recorded log's tester frames against a loop (fresh counters and CRCs)",
        description="Replay the tester-side frames of a recorded log (BLF, ASC, candump, ...) against the "
                    "loop's plant and ECU, re-encoded with fresh alive counters and CRCs.")
    p.add_argument("log", type=Path, help="the recorded log")
    p.add_argument("--loop", default="etc", help="the loop to drive (default etc; pta)")
    p.add_argument("--message", action="append", default=[], metavar="NAME",
                   help="replay this message (repeatable; default: the DBC's periodic TESTER messages)")
    p.add_argument("--override", action="append", default=[], metavar="MESSAGE.SIGNAL=VALUE",
                   help="replace a signal of the replayed frames (repeatable)")
    p.add_argument("--remap", action="append", default=[], metavar="FROM=TO",
                   help="decode recorded id FROM as DBC message TO (ids or names, e.g. 0x201=Driver_Cmd)")
    p.add_argument("--duration", type=float, default=None,
                   help="run this long (s; default: the replay's span plus 0.1 s)")
    p.add_argument("--out", type=Path, default=Path("out/replay"), help="output folder (default out/replay)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--controller", default=None, help="the ECU's controller (default: the loop's first)")
    p.add_argument("--vehicle", default="default", metavar="default|nominal|NAME=FACTOR,...")
    p.add_argument("--param", action="append", default=[], metavar="NAME=VALUE")
    p.add_argument("--realtime", action="store_true", help="plant and ECU as processes on the configured bus")
    p.add_argument("--time-scale", default="1", metavar="K|auto", help="with --realtime: slow motion")
    add_bus_arguments(p)
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from canhil.campaign.box import resolve_vehicle
    from canhil.runner.report import write_json
    from canhil.testing.bench import Bench, RealBus
    from canhil.testing.loops import get_loop
    from canhil.testing.replay import parse_overrides, parse_remap

    loop = get_loop(args.loop)
    if args.time_scale != "auto":
        try:
            scale: float | str = float(args.time_scale)
            if not float(scale) >= 1.0:
                raise ValueError
        except ValueError:
            raise UserError(f"--time-scale {args.time_scale!r}: a number >= 1 or auto") from None
    else:
        scale = "auto"
    bench = Bench(loop, args.out, clock="real" if args.realtime else "virtual", seed=args.seed,
                  controller=args.controller, params=parse_params(args.param),
                  vehicle=resolve_vehicle(args.vehicle, loop.box, loop.vehicle),
                  bus=RealBus(args.interface, args.channel, args.bitrate, tuple(args.bus_option), scale),
                  name="replay")
    net = bench.net
    start = bench.replay(args.log, messages=args.message or None, overrides=parse_overrides(args.override, net),
                         remap=parse_remap(args.remap, net))
    span = bench.metrics["replay_duration_s"]
    bench.run(args.duration if args.duration is not None else span + 0.1)
    replayed = start.bench.plan.replayed()
    frames = int(bench.metrics["replay_frames"])
    sent = sum(bench.log[m].t.size for m in replayed)
    e2e = sum(bench.log[m].crc_errors + bench.log[m].counter_errors for m in replayed)
    bench.check("replayed frames in the new log", sent, ">=", frames if args.duration is None else 0, soft=True)
    bench.check("counter/CRC errors of the replayed messages", e2e, "<=", 0, soft=True)
    write_json([bench.result(f"replay {args.log.name}")], args.out / "report.json",
               {"source": str(args.log), "loop": loop.name, "messages": sorted(replayed)})
    print(f"replayed {frames} frames of {', '.join(sorted(replayed))} from {args.log} "
          f"({span:.3f} s) against the {loop.name} loop")
    for v in bench.verdicts:
        print(f"{'PASS' if v.passed else 'FAIL'} {v}")
    print(f"log: {bench.log_path}\nreport: {args.out / 'report.json'}")
    return 0 if all(v.passed for v in bench.verdicts) else 1
