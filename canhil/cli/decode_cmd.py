"""``canhil decode LOG``: decode a CAN log with the DBC (text, CSV, NPZ, Parquet, MF4)."""

from __future__ import annotations

import argparse
import sys

from canhil.errors import UserError


def split_patterns(items: list[str] | None) -> list[str] | None:
    """``--messages A,B --messages C`` as ``["A", "B", "C"]`` (``None`` when not given)."""
    if not items:
        return None
    out = [p.strip() for item in items for p in item.split(",") if p.strip()]
    return out or None


def add_log_arguments(parser: argparse.ArgumentParser) -> None:
    """Options every log tool shares: ``--dbc``, ``--format``, ``--strict``, ``--max-problems``."""
    parser.add_argument("--dbc", help="DBC file (default: the project's dbc/canhil.dbc)")
    parser.add_argument("--format", dest="log_format", metavar="SUFFIX",
                        help="read the log as this format (.log, .blf, .asc, .trc, .csv, .mf4), "
                             "whatever its name")
    parser.add_argument("--strict", action="store_true",
                        help="exit 1 if the log had any problem (bad lines, unknown ids, ...)")
    parser.add_argument("--max-problems", type=int, default=10, metavar="N",
                        help="problems named one by one before the rest are only counted (default 10)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar on stderr")


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "decode", help="decode a CAN log with the DBC",
        description="Decode every frame of a CAN log (candump .log, .blf, .asc, .trc, .csv, .mf4, "
                    "optionally .gz) with a DBC. Without -o, a line per frame goes to stdout; "
                    "with -o, the suffix picks CSV (long form), NPZ, Parquet or MF4.",
        epilog="exit codes: 0 done; 1 problems in the log with --strict; 2 user error "
               "(missing/malformed DBC, unreadable log, no CAN frame in the log, no frame of the DBC, "
               "bad option); 130 interrupted.")
    parser.add_argument("log", help="the log file")
    parser.add_argument("-o", "--output", help="output file: .csv, .npz, .parquet or .mf4 "
                                               "(default: text on stdout)")
    parser.add_argument("--messages", action="append", metavar="GLOB",
                        help="only messages matching these globs (comma-separated, repeatable)")
    parser.add_argument("--signals", action="append", metavar="GLOB",
                        help="only signals matching these globs (Signal or Message.Signal)")
    parser.add_argument("--choices", action="store_true",
                        help="value-table names instead of numbers (text and CSV output)")
    parser.add_argument("--uds", action="store_true",
                        help="instead of the frames: the diagnostic messages, ISO-TP reassembled "
                             "(0x7DF/0x7E0/0x7E8), with UDS service, response and NRC names")
    add_log_arguments(parser)
    parser.set_defaults(func=run)


def run_uds(args: argparse.Namespace) -> int:
    """``--uds``: the reassembled UDS messages of the log, one line each."""
    from tools.problems import Problems, exit_code
    from tools.readers import read_log
    from tools.uds import UdsCollector, uds_lines

    problems = Problems(max_shown=args.max_problems)
    collector = UdsCollector()
    t0: float | None = None
    try:
        for chunk in read_log(args.log, problems, fmt=args.log_format):
            if t0 is None and chunk.n:
                t0 = float(chunk.timestamp[0])
            collector.add(chunk)
    finally:
        problems.report(sys.stderr)
    result = collector.reassemble()
    lines = uds_lines(result, t0 or 0.0)
    print("\n".join(lines) if lines else "no diagnostic messages in the log")
    for name, count in sorted(result.problems.items()):
        print(f"ISO-TP: {name} ({count})", file=sys.stderr)
    return exit_code(problems, args.strict)


def run(args: argparse.Namespace) -> int:
    from tools.decode import decode_log, load_dbc, open_sink
    from tools.problems import Problems, exit_code

    if args.max_problems < 0:
        raise UserError("--max-problems must be >= 0")
    if args.uds:
        return run_uds(args)
    problems = Problems(max_shown=args.max_problems)
    db = load_dbc(args.dbc, problems)
    sink = open_sink(args.output, args.choices)
    try:
        result = decode_log(
            args.log, db, sink, problems, messages=split_patterns(args.messages),
            signals=split_patterns(args.signals), choices=args.choices,
            progress=False if args.no_progress else None, fmt=args.log_format)
    finally:
        problems.report(sys.stderr)
    if args.output:
        print(f"decoded {result.decoded} of {result.frames} frames into {args.output}", file=sys.stderr)
    return exit_code(problems, args.strict)
