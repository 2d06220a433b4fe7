"""Opening python-can buses the way python-can's own tools do.

An explicit ``interface``/``channel`` wins; otherwise python-can's
configuration (``~/can.ini``, ``CAN_INTERFACE``/``CAN_CHANNEL`` ...) is used;
with nothing configured canhil picks SocketCAN ``vcan0`` where it exists and
``udp_multicast`` (IPv4 group :data:`DEFAULT_MULTICAST_GROUP`) elsewhere.
"""

from __future__ import annotations

import os
from typing import Any

import can

from canhil.errors import UserError

DEFAULT_MULTICAST_GROUP = "239.74.163.2"
"""The group python-can's ``udp_multicast`` uses by default (IPv4)."""


def vcan_exists(channel: str = "vcan0") -> bool:
    """True when a SocketCAN interface ``channel`` exists on this host."""
    return os.path.exists(f"/sys/class/net/{channel}")


def default_interface() -> tuple[str, str]:
    """``(interface, channel)`` to use when neither option nor configuration names one."""
    if vcan_exists("vcan0"):
        return "socketcan", "vcan0"
    return "udp_multicast", DEFAULT_MULTICAST_GROUP


def resolve(interface: str | None, channel: str | None) -> tuple[str, str | None]:
    """Fill in interface and channel from python-can's configuration or the defaults."""
    if interface is None:
        config: dict[str, Any] = {}
        try:
            config = dict(can.util.load_config())
        except Exception:  # a malformed can.ini: fall back to the defaults
            pass
        interface = config.get("interface")
        if channel is None:
            channel = config.get("channel")
    if interface is None:
        interface, default_channel = default_interface()
        channel = channel or default_channel
    if channel is None and interface == "udp_multicast":
        channel = DEFAULT_MULTICAST_GROUP
    if channel is None and interface == "socketcan":
        channel = "vcan0"
    if channel is None and interface == "virtual":
        channel = "canhil"
    return interface, channel


def open_bus(
    interface: str | None = None, channel: str | None = None, bitrate: int | None = None,
    **kwargs: Any,
) -> can.BusABC:
    """Open a python-can bus; errors become :class:`UserError` naming the interface."""
    interface, channel = resolve(interface, channel)
    options: dict[str, Any] = dict(kwargs)
    if bitrate is not None and interface not in ("udp_multicast", "virtual", "socketcan"):
        options["bitrate"] = bitrate
    try:
        return can.Bus(interface=interface, channel=channel, **options)
    except (can.CanError, OSError, ValueError, ImportError, NotImplementedError) as exc:
        hint = ""
        if interface == "socketcan":
            hint = " (is the interface up? try `canhil vcan up`, or --interface udp_multicast)"
        raise UserError(f"cannot open bus {interface}:{channel}: {exc}{hint}") from exc
