"""``canhil test``: run the HIL scenarios as pytest tests (``pytest hil_tests``)."""

from __future__ import annotations

import argparse
from pathlib import Path


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("test", help="run the HIL scenarios as pytest tests")
    p.add_argument("pytest_args", nargs=argparse.REMAINDER, help="extra pytest arguments")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    import pytest

    import hil_tests

    folder = str(Path(hil_tests.__file__).parent)
    return int(pytest.main([folder, "-q", *args.pytest_args]))
