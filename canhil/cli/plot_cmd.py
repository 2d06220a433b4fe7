"""``canhil plot LOG SIGNAL...``: decoded signals of a CAN log as a PNG."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

from canhil.cli.decode_cmd import add_log_arguments, split_patterns
from canhil.errors import UserError


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "plot", help="plot decoded signals of a log to a PNG",
        description="Plot signals of a CAN log over time (one subplot each, or --overlay), with "
                    "the DBC units. Name a signal as Signal, Message.Signal or a glob of either.",
        epilog="exit codes: 0 done; 1 problems in the log with --strict; 2 user error "
               "(no CAN frame in the log among them); 130 interrupted.")
    parser.add_argument("log", help="the log file")
    parser.add_argument("signals", nargs="+", metavar="SIGNAL", help="Signal, Message.Signal or a glob")
    parser.add_argument("-o", "--output", help="PNG file (default: the log's name with .png)")
    parser.add_argument("--overlay", action="store_true", help="all signals on one axis")
    parser.add_argument("--messages", action="append", metavar="GLOB",
                        help="look for the signals only in messages matching these globs")
    parser.add_argument("--title", help="figure title (default: the log's name)")
    add_log_arguments(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    from tools.decode import load_dbc
    from tools.plot import collect, plot_traces, resolve_signals
    from tools.problems import Problems, exit_code

    if args.max_problems < 0:
        raise UserError("--max-problems must be >= 0")
    problems = Problems(max_shown=args.max_problems)
    db = load_dbc(args.dbc, problems)
    pairs = resolve_signals(db, args.signals, split_patterns(args.messages))
    output = Path(args.output) if args.output else Path(args.log).with_suffix(".png")
    if output.suffix.lower() != ".png":
        raise UserError(f"{output}: the plot is written as PNG; give a .png name")
    try:
        traces = collect(args.log, db, pairs, problems, fmt=args.log_format)
    finally:
        problems.report(sys.stderr)
    _, samples = plot_traces(traces, output, overlay=args.overlay, title=args.title or Path(args.log).name)
    print(f"plotted {len(traces)} signal{'s' if len(traces) != 1 else ''} ({samples} samples) into {output}",
          file=sys.stderr)
    return exit_code(problems, args.strict)
