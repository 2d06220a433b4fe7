"""Options shared by several subcommands."""

from __future__ import annotations

import argparse
import os
import sys
from collections.abc import Sequence
from typing import Any

import can

from canhil.buses import open_bus
from canhil.errors import UserError
from canhil.node import Node
from canhil.realtime import RealtimeRuntime


def add_bus_arguments(parser: argparse.ArgumentParser) -> None:
    """``--interface``, ``--channel``, ``--bitrate`` and ``--bus-option``, as python-can's tools."""
    group = parser.add_argument_group("bus (python-can)")
    group.add_argument("-i", "--interface", help="python-can interface (socketcan, udp_multicast, virtual, pcan, ...); "
                       "default: python-can's configuration, else socketcan:vcan0 if it exists, else udp_multicast")
    group.add_argument("-c", "--channel", help="interface channel (vcan0, a multicast group, ...)")
    group.add_argument("-b", "--bitrate", type=int, default=None,
                       help="bit rate in bit/s (hardware interfaces; default 500000)")
    group.add_argument("--bus-option", action="append", default=[], metavar="KEY=VALUE",
                       help="extra keyword argument for can.Bus (repeatable)")


TIME_SCALE_ENV = "CANHIL_TIME_SCALE"
"""Environment default of ``--time-scale`` for the node commands: one setting for every node of a rig."""


def add_realtime_arguments(parser: argparse.ArgumentParser) -> None:
    """``--rt-priority``, ``--spin-us`` and ``--time-scale`` for the real-time runtime."""
    group = parser.add_argument_group("real-time scheduling")
    group.add_argument("--rt-priority", type=int, default=None, metavar="N",
                       help="run under SCHED_FIFO priority N (needs root or CAP_SYS_NICE)")
    group.add_argument("--spin-us", type=float, default=0.0, metavar="US",
                       help="busy-wait the last US microseconds before each deadline (less lateness, more CPU)")
    group.add_argument("--time-scale", type=float, default=None, metavar="K",
                       help="slow motion: K wall-clock seconds per second of the node's time (default: "
                            f"${TIME_SCALE_ENV} or 1); every node on the bus needs the same K")


def _parse_value(text: str) -> Any:
    for conv in (int, float):
        try:
            return conv(text)
        except ValueError:
            pass
    if text.lower() in ("true", "false"):
        return text.lower() == "true"
    return text


def bus_kwargs(options: Sequence[str]) -> dict[str, Any]:
    """``--bus-option KEY=VALUE`` items as keyword arguments for ``can.Bus``."""
    extra = {}
    for item in options:
        key, eq, value = item.partition("=")
        if not eq:
            raise UserError(f"--bus-option {item!r}: expected KEY=VALUE")
        extra[key] = _parse_value(value)
    return extra


def bus_from_args(args: argparse.Namespace) -> can.BusABC:
    """Open the bus the options name."""
    return open_bus(args.interface, args.channel, args.bitrate, **bus_kwargs(args.bus_option))


def parse_params(items: list[str]) -> dict[str, float]:
    """``--param name=value`` pairs as a dict of floats."""
    out: dict[str, float] = {}
    for item in items:
        key, eq, value = item.partition("=")
        if not eq or not key:
            raise UserError(f"--param {item!r}: expected name=value")
        try:
            out[key.strip()] = float(value)
        except ValueError:
            raise UserError(f"--param {item!r}: {value!r} is not a number") from None
    return out


def add_node_run_arguments(parser: argparse.ArgumentParser) -> None:
    """Options of a command that runs one node in real time: bus, scheduling, duration, log."""
    add_bus_arguments(parser)
    add_realtime_arguments(parser)
    parser.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                        help="run this long (default: until Ctrl-C)")
    parser.add_argument("--log", metavar="FILE",
                        help="log every frame (format by suffix: .asc, .blf, .log, ...)")


def time_scale(args: argparse.Namespace) -> float:
    """``--time-scale``, else ``$CANHIL_TIME_SCALE``, else 1; a value below 1 is a user error."""
    value = args.time_scale
    if value is None:
        text = os.environ.get(TIME_SCALE_ENV, "1")
        try:
            value = float(text)
        except ValueError:
            raise UserError(f"${TIME_SCALE_ENV} must be a number >= 1, got {text!r}") from None
    if not value >= 1.0:
        raise UserError(f"--time-scale must be >= 1, got {value:g}")
    return float(value)


def run_node_realtime(node: Node, args: argparse.Namespace, banner: str, detail: str = "") -> RealtimeRuntime:
    """Run ``node`` on the bus the options name until ``--duration`` or Ctrl-C; the log is closed."""
    if args.duration is not None and args.duration <= 0:
        raise UserError(f"--duration must be positive, got {args.duration}")
    bus = bus_from_args(args)
    scale = time_scale(args)
    runtime = RealtimeRuntime([node], bus, log=args.log, spin_us=args.spin_us, priority=args.rt_priority,
                              time_scale=scale)
    slow = f", slow motion x{scale:g}" if scale != 1.0 else ""
    print(f"{banner} on {bus.channel_info}{detail}{slow}{'' if args.duration else ' (Ctrl-C to stop)'}",
          file=sys.stderr)
    try:
        runtime.run(args.duration)
    finally:
        runtime.close()
    for warning in runtime.warnings:
        print(f"warning: {warning}", file=sys.stderr)
    return runtime
