"""``canhil ecu {etc,pta,traction}``: run one ECU loop in real time on a bus.

Examples
--------
::

    canhil ecu etc --interface udp_multicast --controller smc --duration 10 --log ecu.asc
    canhil ecu etc --controller pid --setpoint 30          # no tester: hold 30 deg
    canhil ecu traction --controller optimal-dofsac --param gear_ratio=7
    canhil ecu pta --list-params
"""

from __future__ import annotations

import argparse
import sys
from dataclasses import fields
from typing import Any

from canhil.cli.common import add_node_run_arguments, parse_params, run_node_realtime
from canhil.codec import default_network
from canhil.errors import UserError
from ecu.etc_controller import EtcPidGains, EtcSmcGains
from ecu.node import LOOP_CONTROLLERS, EcuNode, make_ecu_node
from ecu.nominal import EtcNominal, PtaNominal, TractionNominal
from ecu.pta_controller import PtaPidGains, PtaSmcGains
from ecu.traction_controller import DofsacGains, OptimalDofsacGains, TractionSmcGains

PARAMETER_SOURCES: dict[str, tuple[Any, ...]] = {
    "etc": (EtcNominal(), EtcSmcGains(), EtcPidGains()),
    "pta": (PtaNominal(), PtaSmcGains(), PtaPidGains()),
    "traction": (TractionNominal(), TractionSmcGains(), DofsacGains(), OptimalDofsacGains()),
}
ALL_CONTROLLERS = ("smc", "pid", "dofsac", "optimal-dofsac", "none")


def parameter_table(loop: str) -> str:
    """Name, default and owner of every ``--param`` of a loop."""
    lines = [f"{'name':28s} {'default':>14s}  in"]
    for obj in PARAMETER_SOURCES[loop]:
        for f in fields(obj):
            value = getattr(obj, f.name)
            lines.append(f"{f.name:28s} {value!s:>14s}  {type(obj).__name__}")
    return "\n".join(lines)


def build_node(args: argparse.Namespace) -> EcuNode:
    """The ECU node the options describe."""
    if args.controller not in LOOP_CONTROLLERS[args.loop]:
        raise UserError(f"--controller {args.controller}: the {args.loop} loop has "
                        f"{', '.join(LOOP_CONTROLLERS[args.loop])}")
    if args.period is not None and not 0.0 < args.period <= 1.0:
        raise UserError(f"--period must be in (0, 1] s, got {args.period}")
    kwargs = {}
    if args.setpoint is not None:
        if args.loop == "traction":
            raise UserError("--setpoint applies to the etc and pta loops only")
        kwargs["default_setpoint_deg"] = args.setpoint
    node = make_ecu_node(args.loop, args.controller, network=default_network(),
                         period_s=args.period, params=parse_params(args.param), **kwargs)
    if not args.no_diag:
        from ecu.diagnostics import attach_diagnostics

        attach_diagnostics(node)
    return node


def _run(args: argparse.Namespace) -> int:
    if args.list_params:
        print(parameter_table(args.loop))
        return 0
    node = build_node(args)
    runtime = run_node_realtime(node, args, f"ecu {args.loop} ({args.controller}, {node.period_s * 1e3:g} ms)")
    late = max((s.p99_us for s in runtime.lateness()), default=0.0)
    overruns = sum(s.overruns for s in runtime.lateness())
    print(f"ecu {args.loop}: {runtime.tx_frames} frames sent, {runtime.rx_frames} received, "
          f"{node.steps} steps, mode {node.mode}, {node.fallbacks} fallbacks, "
          f"{node.recoveries} recoveries, lateness p99 {late:.0f} us, {overruns} overruns, "
          f"{runtime.wall_s:.2f} s", file=sys.stderr)
    server = node.diagnostics
    if server is not None:
        from ecu.diagnostics import dtc_text, status_words

        stored = [f"{dtc_text(st.spec.code)} ({', '.join(status_words(st.status))})"
                  for st in server.memory.by_mask(0x2F)]
        print(f"ecu {args.loop}: {server.requests} diagnostic requests; DTCs: "
              f"{'; '.join(stored) if stored else 'none'}", file=sys.stderr)
    return 0


def add_subparser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``ecu`` to the ``canhil`` command line."""
    parser = subparsers.add_parser(
        "ecu",
        help="run an ECU control loop (etc, pta, traction) in real time on a bus",
        description=(
            "Run one ECU loop as the DBC node ECU in real time: it reads the latest valid "
            "sensor frames (CRC, counter, timeout checked), runs the chosen controller on its "
            "own period and sends the actuator command, ECU_Status and ECU_Estimates. Invalid "
            "input: safe command and Mode=FALLBACK until the inputs are valid again."
        ),
    )
    parser.add_argument("loop", choices=sorted(LOOP_CONTROLLERS),
                        help="etc: electronic throttle (1 ms); pta: pneumatic throttle actuator "
                             "(10 ms); traction: spark-advance traction control (10 ms)")
    parser.add_argument("--controller", choices=ALL_CONTROLLERS, default="smc",
                        help="smc (default), pid (etc, pta), dofsac and optimal-dofsac "
                             "(traction), none (safe command, closed loop off)")
    add_node_run_arguments(parser)
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        help="override a nominal-model parameter or a gain (repeatable; "
                             "see --list-params)")
    parser.add_argument("--period", type=float, default=None, metavar="SECONDS",
                        help="control period (default 0.001 for etc, 0.01 otherwise)")
    parser.add_argument("--setpoint", type=float, default=None, metavar="DEG",
                        help="etc/pta: setpoint while no Driver_Cmd arrives (default: none, "
                             "a missing Driver_Cmd is a fault)")
    parser.add_argument("--list-params", action="store_true",
                        help="print the loop's parameters and their defaults, and exit")
    parser.add_argument("--no-diag", action="store_true",
                        help="without the UDS server (default: it answers on 0x7E0/0x7DF -> 0x7E8, "
                             "see canhil diag)")
    parser.set_defaults(func=_run)


__all__ = ["add_subparser", "build_node", "parameter_table"]
