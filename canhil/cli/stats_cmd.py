"""``canhil stats LOG``: periods, cycle-time checks, E2E errors and bus load of a CAN log."""

from __future__ import annotations

import argparse
import json
import sys

from canhil.cli.decode_cmd import add_log_arguments, split_patterns
from canhil.errors import UserError


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    parser = subparsers.add_parser(
        "stats", help="per-message periods, cycle-time violations, E2E errors and bus load of a log",
        description="Per DBC message: count, period mean/p50/p99/max and jitter, cycle-time "
                    "violations (period > --violation x GenMsgCycleTime) and timeouts "
                    "(> --timeout x cycle), late frames, DLC mismatches, CRC errors, repeated "
                    "counters and lost frames (canhil E2E profile); unknown ids; bus load per "
                    "window from each frame's exact stuffed length.",
        epilog="exit codes: 0 done; 1 problems in the log with --strict; 2 user error "
               "(no CAN frame in the log among them); 130 interrupted.")
    parser.add_argument("log", help="the log file")
    parser.add_argument("--bitrate", type=int, default=500_000, help="bus bit rate in bit/s (default 500000)")
    parser.add_argument("--window", type=float, default=1.0, metavar="SECONDS",
                        help="bus load window (default 1 s)")
    parser.add_argument("--violation", type=float, default=1.5, metavar="FACTOR",
                        help="a period above FACTOR x cycle time is a violation (default 1.5)")
    parser.add_argument("--timeout", type=float, default=3.0, metavar="FACTOR",
                        help="a period above FACTOR x cycle time is a timeout (default 3)")
    parser.add_argument("--messages", action="append", metavar="GLOB",
                        help="only messages matching these globs (comma-separated, repeatable)")
    parser.add_argument("--json", action="store_true", help="JSON on stdout instead of a table")
    add_log_arguments(parser)
    parser.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import fnmatch

    from tools.decode import load_dbc, progress_bar
    from tools.problems import Problems, exit_code
    from tools.readers import read_log
    from tools.stats import LogStats, format_report

    if args.bitrate <= 0:
        raise UserError(f"--bitrate must be positive, got {args.bitrate}")
    if args.window <= 0:
        raise UserError(f"--window must be positive, got {args.window}")
    if not 0 < args.violation <= args.timeout:
        raise UserError("need 0 < --violation <= --timeout")
    if args.max_problems < 0:
        raise UserError("--max-problems must be >= 0")
    problems = Problems(max_shown=args.max_problems)
    db = load_dbc(args.dbc, problems)
    patterns = split_patterns(args.messages)
    names = None
    if patterns is not None:
        names = [m.name for m in db.messages if any(fnmatch.fnmatchcase(m.name, p) for p in patterns)]
        if not names:
            raise UserError("no message of the DBC matches --messages")
    stats = LogStats(db, args.bitrate, args.window, args.violation, args.timeout, names)
    from tools.uds import UdsCollector, format_counts, uds_counts

    uds = UdsCollector()
    try:
        with progress_bar(args.log, False if args.no_progress else None) as update:
            for chunk in read_log(args.log, problems, progress=update, fmt=args.log_format):
                stats.add(chunk)
                uds.add(chunk)
    finally:
        res = stats.result()
        if uds.frames:
            res["diagnostics"] = uds_counts(uds.reassemble())
        _problems_from_stats(res, problems, str(args.log))
        problems.report(sys.stderr)
    if args.json:
        res["problems"] = problems.as_dict()
        json.dump(res, sys.stdout, indent=1)
        sys.stdout.write("\n")
    else:
        print(format_report(res))
        if "diagnostics" in res:
            print("\n".join(format_counts(res["diagnostics"])))
    return exit_code(problems, args.strict)


def _problems_from_stats(res: dict, problems: object, name: str) -> None:
    """Unknown ids, error and remote frames count as problems of the log (for --strict)."""
    from tools import problems as pk
    from tools.problems import Problems

    assert isinstance(problems, Problems)
    for ident, count in res["unknown_ids"].items():
        problems.add(pk.UNKNOWN_ID, name, "", f"id {ident} is not in the DBC ({count} frames)",
                     detail=ident, count=count)
    for message, count in res["fd_frames_of_classic_messages"].items():
        problems.add(pk.FD_CLASSIC, name, "", f"{count} CAN FD frames with the id of {message}, a classic "
                     "CAN message in the DBC; not counted as it", detail=message, count=count)
    if res["error_frames"]:
        problems.add(pk.ERROR_FRAME, name, "", f"{res['error_frames']} error frames",
                     count=res["error_frames"])
    if res["remote_frames"]:
        problems.add(pk.REMOTE_FRAME, name, "", f"{res['remote_frames']} remote frames",
                     count=res["remote_frames"])
