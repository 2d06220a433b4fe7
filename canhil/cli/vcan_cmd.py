"""``canhil vcan up`` / ``canhil vcan down``: a SocketCAN virtual CAN interface.

Examples
--------
::

    sudo canhil vcan up                 # vcan0, classic CAN (MTU 16)
    sudo canhil vcan up --channel vcan1 --fd
    sudo canhil vcan down --channel vcan1
"""

from __future__ import annotations

import argparse

from canhil.errors import UserError
from tools.vcan import VcanError, vcan_down, vcan_up

DEFAULT_CHANNEL = "vcan0"


def _up(args: argparse.Namespace) -> int:
    """Create (if needed) and raise the interface; print its state."""
    try:
        link = vcan_up(args.channel, fd=args.fd)
    except (VcanError, ValueError) as exc:
        raise UserError(str(exc)) from exc
    print(link.describe())
    return 0


def _down(args: argparse.Namespace) -> int:
    """Remove the interface if it exists; print what happened."""
    try:
        removed = vcan_down(args.channel)
    except (VcanError, ValueError) as exc:
        raise UserError(str(exc)) from exc
    print(f"{args.channel}: removed" if removed else f"{args.channel}: not present, nothing to do")
    return 0


def add_subparser(subparsers: argparse._SubParsersAction[argparse.ArgumentParser]) -> None:
    """Add ``vcan up`` and ``vcan down`` to the ``canhil`` command line."""
    parser = subparsers.add_parser(
        "vcan",
        help="create or remove a SocketCAN virtual CAN (vcan) interface",
        description=(
            "Create, raise or remove a SocketCAN vcan interface (Linux; needs root or "
            "CAP_NET_ADMIN and a kernel with CONFIG_CAN_VCAN). Idempotent: an existing "
            "interface is reused. Where the kernel has no SocketCAN, run canhil with "
            "--interface udp_multicast instead."
        ),
    )
    actions = parser.add_subparsers(title="actions", dest="vcan_action", metavar="ACTION")
    actions.required = True

    up = actions.add_parser(
        "up",
        help="load the vcan module, create the interface and set it up",
        description="Load the vcan module, create the interface if needed and set it up.",
    )
    up.add_argument(
        "--channel",
        default=DEFAULT_CHANNEL,
        help=f"interface name (default: {DEFAULT_CHANNEL})",
    )
    up.add_argument(
        "--fd",
        action="store_true",
        help="CAN FD capable (MTU 72); default classic CAN (MTU 16)",
    )
    up.set_defaults(func=_up)

    down = actions.add_parser(
        "down",
        help="remove the interface (nothing to do if it does not exist)",
        description="Remove a vcan interface; a real CAN adapter is never removed.",
    )
    down.add_argument(
        "--channel",
        default=DEFAULT_CHANNEL,
        help=f"interface name (default: {DEFAULT_CHANNEL})",
    )
    down.set_defaults(func=_down)
