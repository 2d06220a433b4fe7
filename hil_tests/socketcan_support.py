"""What the ``socketcan`` tests share: the ``vcan0`` skip rule, can-utils, receivers.

A ``socketcan`` test needs a real, up ``vcan0``. Where this host can bring one
up (root or ``CAP_NET_ADMIN`` and a kernel with ``CONFIG_CAN_VCAN``; e.g. the VM
of ``.ci/vm-tier.sh``) it does, otherwise the test is skipped with the reason.
With ``CANHIL_REQUIRE_SOCKETCAN=1`` (set by the CI tier) a missing ``vcan0`` or
can-utils program is a failure instead, so a broken tier cannot pass by
skipping everything.

Test modules (``tests/`` and ``hil_tests/``) import it from here and wrap
:func:`require_vcan` in a fixture of their own.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path
from typing import Any

import can
import pytest

from tools.vcan import VcanError, vcan_available, vcan_up

CHANNEL = "vcan0"
REQUIRE_SOCKETCAN = os.environ.get("CANHIL_REQUIRE_SOCKETCAN") == "1"
TOOL_TIMEOUT_S = 60.0
"""Generous: the VM runs under software emulation."""


def unavailable(reason: str) -> None:
    """Skip, or fail where the CI tier requires SocketCAN."""
    if REQUIRE_SOCKETCAN:
        pytest.fail(f"CANHIL_REQUIRE_SOCKETCAN=1 but: {reason}")
    pytest.skip(reason)


def require_vcan(channel: str = CHANNEL) -> str:
    """The name of an up ``channel``, brought up if this host can; else skip (or fail)."""
    available, reason = vcan_available(channel)
    if available:
        try:
            vcan_up(channel)
        except VcanError as exc:
            available, reason = False, str(exc)
    if not available:
        unavailable(reason)
    return channel


def can_utility(name: str) -> str:
    """Path of a can-utils program, or skip (fail under the CI tier)."""
    path = shutil.which(name)
    if path is None:
        unavailable(f"{name} not found: install can-utils")
    assert path is not None
    return path


def socketcan_bus(channel: str, **kwargs: Any) -> can.BusABC:
    """A python-can socketcan bus on ``channel``."""
    return can.Bus(interface="socketcan", channel=channel, **kwargs)


def id_filters(*can_ids: int) -> list[can.typechecking.CanFilter]:
    """Receive filters that pass exactly these standard identifiers."""
    return [{"can_id": can_id, "can_mask": 0x7FF, "extended": False} for can_id in can_ids]


def raw_receivers(channel: str) -> int | None:
    """Number of CAN_RAW receivers on ``channel`` that take every frame, if known."""
    try:
        text = Path("/proc/net/can/rcvlist_all").read_text()
    except OSError:
        return None
    return sum(1 for line in text.splitlines() if line.split()[:1] == [channel])


def wait_for_new_receiver(channel: str, before: int | None, timeout_s: float = 20.0) -> None:
    """Block until one more raw socket listens on ``channel`` (a started candump)."""
    if before is None:
        time.sleep(1.0)
        return
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        now = raw_receivers(channel)
        if now is not None and now > before:
            return
        time.sleep(0.02)
    pytest.fail(f"no new receiver on {channel} within {timeout_s} s")
