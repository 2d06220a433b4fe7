"""``canhil contract ecu|plant [--loop etc|pta|traction]``: what a device under test must do, from the DBC."""

from __future__ import annotations

import argparse
from pathlib import Path

from canhil.codec import Network, default_network
from canhil.dut.contract import DUT_ROLES, LOOPS, contract_text


def add_subparser(subparsers: argparse._SubParsersAction) -> None:
    p = subparsers.add_parser(
        "contract", help="print what an ECU or plant under test must receive and send (from the DBC)",
        description="The DUT contract of `canhil run --realtime --dut ROLE`: messages to receive and send, cycle "
                    "times, E2E (CRC-8 and alive counter, with a worked example frame), timeouts and safe states, "
                    "start-up. More: docs/dut.md.")
    p.add_argument("role", choices=DUT_ROLES, help="the side the device under test takes")
    p.add_argument("--loop", choices=tuple(LOOPS), default="etc", help="the control loop (default etc)")
    p.add_argument("--dbc", type=Path, default=None, help="DBC file (default: the project's dbc/canhil.dbc)")
    p.set_defaults(func=run)


def run(args: argparse.Namespace) -> int:
    network = default_network() if args.dbc is None else Network(args.dbc)
    print(contract_text(args.role, args.loop, network))
    return 0
