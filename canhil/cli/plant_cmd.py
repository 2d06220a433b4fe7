"""``canhil plant {etc,pta,traction}``: run one plant node in real time on a bus.

Examples
--------
::

    canhil plant etc --interface udp_multicast --duration 10 --log etc.asc
    canhil plant traction --surface WET,ICE@2,DRY@4 --param initial_speed_m_s=8
    canhil plant pta --list-params
"""

from __future__ import annotations

import argparse
import sys

from canhil.cli.common import add_node_run_arguments, parse_params, run_node_realtime
from canhil.codec import default_network
from canhil.errors import UserError
from plant_emulator._common import parameter_table, with_overrides
from plant_emulator.node import PLANTS, PlantNode, TractionPlantNode
from plant_emulator.traction import SurfaceSchedule


def build_node(args: argparse.Namespace) -> PlantNode:
    """The plant node the options describe (parameters overridden, seeded)."""
    node_type, params_type = PLANTS[args.plant]
    params = with_overrides(params_type(), parse_params(args.param))
    network = default_network()
    if node_type is TractionPlantNode:
        try:
            schedule = SurfaceSchedule.parse(args.surface, args.surface_by)
        except ValueError as exc:
            raise UserError(f"--surface {args.surface!r}: {exc}") from exc
        return TractionPlantNode(network, params, args.seed, schedule=schedule)
    if args.surface is not None and args.surface != "DRY":
        raise UserError("--surface applies to the traction plant only")
    return node_type(network, params, args.seed)  # type: ignore[call-arg]


def _run(args: argparse.Namespace) -> int:
    if args.list_params:
        print(parameter_table(PLANTS[args.plant][1]()))
        return 0
    node = build_node(args)
    sends = ", ".join(sorted({t.name.split(":", 1)[1] for t in node.tasks}))
    runtime = run_node_realtime(node, args, f"plant {args.plant}", f": sending {sends}")
    late = max((s.p99_us for s in runtime.lateness()), default=0.0)
    print(f"plant {args.plant}: {runtime.tx_frames} frames sent, {runtime.rx_frames} received, "
          f"{runtime.tx_errors} send errors, {runtime.wall_s:.2f} s, task lateness p99 "
          f"{late:.0f} us", file=sys.stderr)
    return 0


def add_subparser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``plant`` to the ``canhil`` command line."""
    parser = subparsers.add_parser(
        "plant",
        help="run a plant emulator node (etc, pta, traction) in real time on a bus",
        description=(
            "Run one plant as the DBC node PLANT in real time: it holds the actuator commands "
            "it receives (safe state on timeout), integrates its model and sends its sensor "
            "and truth frames at their DBC cycles."
        ),
    )
    parser.add_argument("plant", choices=sorted(PLANTS),
                        help="etc: electronic throttle; pta: pneumatic throttle actuator; "
                             "traction: vehicle, engine and tires")
    add_node_run_arguments(parser)
    parser.add_argument("--param", action="append", default=[], metavar="NAME=VALUE",
                        help="override a plant parameter (repeatable; see --list-params)")
    parser.add_argument("--seed", type=int, default=0, help="seed of the sensor noise (default 0)")
    parser.add_argument("--surface", default="DRY", metavar="SCHEDULE",
                        help="traction: road surface, e.g. DRY or WET,ICE@2,DRY@4 "
                             "(changes at seconds or metres, see --surface-by)")
    parser.add_argument("--surface-by", choices=("time", "distance"), default="time",
                        help="traction: surface change points in seconds or metres")
    parser.add_argument("--list-params", action="store_true",
                        help="print the plant's parameters (defaults, units, sources) and exit")
    parser.set_defaults(func=_run)


__all__ = ["add_subparser", "build_node"]
