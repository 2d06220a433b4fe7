"""``canhil monitor [LOG]``: the loop live in the browser (or the terminal), on a bus or a replayed log."""

from __future__ import annotations

import argparse
import math
import sys
from typing import Any

from canhil.cli.common import add_bus_arguments
from canhil.errors import UserError


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "monitor", help="watch a bus or replay a log live: plots, message table, ECU state (browser or --tui)",
        description="Serve a local page (127.0.0.1) with live plots of chosen signals (zoom, pan, a time "
                    "window, pause), the message table of `canhil stats` (count, period, jitter, cycle-time "
                    "violations, CRC and counter errors, lost frames, last values), the ECU's state "
                    "(ECU_Status: mode, fault flags, controller, overruns; DTCs of the diagnostic responses "
                    "on the bus) and the bus load over time. Without LOG it listens on a python-can bus "
                    "(it never sends); with LOG it replays the file at --speed, with pause and seek.",
        epilog="exit codes: 0 done; 2 user error (bad option, unknown signal, unreadable log); 130 interrupted.")
    parser.add_argument("log", nargs="?", help="a log file to replay instead of listening on a bus")
    parser.add_argument("--speed", default="1", metavar="1|10|max",
                        help="replay speed of LOG, times its own pace, or max (default 1)")
    parser.add_argument("--port", type=int, default=0, help="TCP port on 127.0.0.1 (default 0: a free one)")
    parser.add_argument("--open", action="store_true", help="open the page in the default browser")
    parser.add_argument("--signals", metavar="SPEC",
                        help="plotted signals: panels separated by ',', the signals of a panel joined by '+' "
                             "(Message.Signal or a glob), e.g. "
                             "'ETC_Sensor.ThrottlePosition+Driver_Cmd.ThrottleSetpoint,ETC_Cmd.MotorVoltage'; "
                             "default: one panel per loop (setpoint vs angle, motor voltage, valve, force vs "
                             "TireForceMax, multiplier)")
    parser.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                        help="stop after this long (default: until Ctrl-C)")
    parser.add_argument("--tui", action="store_true", help="a terminal view (message table and sparklines) "
                        "instead of the page")
    parser.add_argument("--dbc", help="DBC file (default: the project's dbc/canhil.dbc)")
    parser.add_argument("--format", dest="log_format", metavar="SUFFIX", help="read LOG as this format")
    parser.add_argument("--time-scale", type=float, default=None, metavar="K",
                        help="the nodes' slow motion (as their --time-scale; default $CANHIL_TIME_SCALE or 1): "
                             "times are divided by K, so periods and cycle checks are in the nodes' time")
    parser.add_argument("--load-bitrate", type=int, default=500_000, metavar="BIT/S",
                        help="bit rate the bus load is computed at (default 500000)")
    add_bus_arguments(parser)
    parser.set_defaults(func=run)


def parse_speed(text: str) -> float:
    if text == "max":
        return math.inf
    try:
        value = float(text)
    except ValueError:
        raise UserError(f"--speed must be a number or max, got {text!r}") from None
    if not value > 0:
        raise UserError(f"--speed must be positive, got {text}")
    return value


def open_source(args: argparse.Namespace) -> Any:
    from canhil.monitor.sources import BusSource, LogSource

    if args.log is not None:
        return LogSource(args.log, parse_speed(args.speed), args.log_format)
    from canhil.buses import resolve
    from canhil.cli.common import bus_from_args

    interface, channel = resolve(args.interface, args.channel)
    return BusSource(bus_from_args(args), f"{interface} {channel or ''}".strip())


def run(args: argparse.Namespace) -> int:
    import asyncio

    from canhil.monitor.core import MonitorCore, parse_panels
    from tools.decode import load_dbc

    if args.duration is not None and args.duration <= 0:
        raise UserError(f"--duration must be positive, got {args.duration}")
    if not 0 <= args.port <= 65535:
        raise UserError(f"--port must be 0..65535, got {args.port}")
    if args.load_bitrate <= 0:
        raise UserError(f"--load-bitrate must be positive, got {args.load_bitrate}")
    bitrate = args.bitrate or args.load_bitrate
    db = load_dbc(args.dbc)
    from canhil.cli.common import time_scale

    core = MonitorCore(db, parse_panels(args.signals), bitrate, time_scale(args))
    if args.tui:
        from canhil.monitor.tui import run_tui

        source = open_source(args)
        try:
            run_tui(core, source, args.duration)
        finally:
            source.close()
        return 0
    from canhil.monitor.server import plotly_js_path, serve

    plotly_js_path()  # fail early, before opening the bus
    source = open_source(args)
    title = f"canhil monitor: {source.name}"

    def on_url(url: str) -> None:
        print(f"canhil monitor on {url} ({source.kind} {source.name}; Ctrl-C to stop)", file=sys.stderr,
              flush=True)
        print(url, flush=True)

    try:
        asyncio.run(serve(core, source, "127.0.0.1", args.port, args.duration, args.open, title, on_url))
    except OSError as exc:
        raise UserError(f"cannot serve on 127.0.0.1:{args.port}: {exc.strerror or exc}") from None
    finally:
        source.close()
    return 0
