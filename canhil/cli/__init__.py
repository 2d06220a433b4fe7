"""The ``canhil`` command line: one module per subcommand.

Each module in :data:`SUBCOMMANDS` has ``add_subparser(subparsers)``, which
adds its parser and sets ``func`` to a function taking the parsed namespace
and returning an exit code. A module that fails to import is listed as
unavailable instead of breaking the other commands. A :class:`UserError`
prints ``error: <message>`` and exits 2; ``--debug`` shows the traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
import traceback
from collections.abc import Sequence

from canhil import __version__
from canhil.errors import CanhilError

SUBCOMMANDS = (
    "run_cmd",
    "campaign_cmd",
    "scenarios_cmd",
    "plant_cmd",
    "ecu_cmd",
    "vcan_cmd",
    "decode_cmd",
    "stats_cmd",
    "plot_cmd",
    "test_cmd",
    "diag_cmd",
    "replay_cmd",
    "monitor_cmd",
    "contract_cmd",
)

EXIT_OK = 0
EXIT_FAILED = 1
"""A run whose verdicts failed, or a log with problems under ``--strict``."""
EXIT_USAGE = 2
"""A user error: bad option, file or value."""
EXIT_INTERRUPTED = 130


def build_parser() -> tuple[argparse.ArgumentParser, dict[str, str]]:
    parser = argparse.ArgumentParser(
        prog="canhil",
        description="HIL-style CAN bus emulator: plants and sliding-mode ECUs over a DBC network.",
    )
    parser.add_argument("--version", action="version", version=f"canhil {__version__}")
    parser.add_argument("--debug", action="store_true", help="show tracebacks on errors")
    subparsers = parser.add_subparsers(title="commands", dest="command", metavar="COMMAND")
    unavailable: dict[str, str] = {}
    for name in SUBCOMMANDS:
        try:
            module = importlib.import_module(f"canhil.cli.{name}")
        except ImportError as exc:
            unavailable[name.removesuffix("_cmd")] = str(exc)
            continue
        module.add_subparser(subparsers)
    return parser, unavailable


def main(argv: Sequence[str] | None = None) -> int:
    """Entry point of the ``canhil`` console script."""
    parser, unavailable = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        if unavailable:
            print("\nunavailable commands: " + ", ".join(
                f"{k} ({v})" for k, v in unavailable.items()), file=sys.stderr)
        return EXIT_USAGE
    try:
        code = args.func(args)
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except CanhilError as exc:
        if args.debug:
            traceback.print_exc()
        print(f"error: {exc}", file=sys.stderr)
        return EXIT_USAGE
    except BrokenPipeError:
        return EXIT_OK
    return int(code or 0)


if __name__ == "__main__":
    sys.exit(main())
