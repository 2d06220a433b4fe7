"""``canhil scenarios``: list the HIL scenarios with their descriptions."""

from __future__ import annotations

import argparse

from canhil.runner.scenario import load_scenarios


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser("scenarios", help="list HIL scenarios")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    registry = load_scenarios()
    width = max(len(n) for n in registry)
    for name, s in registry.items():
        controllers = ", ".join(s.controllers)
        print(f"{name.ljust(width)}  {s.description} [{controllers}; {s.duration_s:g} s]")
    return 0
