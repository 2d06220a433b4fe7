"""Wait, bounded, until a device under test is on the bus: its must-send frames seen."""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from typing import Any

from canhil.buses import open_bus
from canhil.codec import Network
from canhil.errors import UserError

FRAMES_NEEDED = 3
"""Frames of each message the bench must see before it starts (any content: a DUT with a wrong CRC
is started and fails its named verdicts, it is not refused here)."""


def wait_for_dut(network: Network, messages: Sequence[str], *, interface: str, channel: str | None,
                 bitrate: int | None = None, bus_kwargs: Mapping[str, Any] | None = None,
                 timeout_s: float = 10.0, what: str = "the DUT") -> dict[str, Any]:
    """Listen on the bus until :data:`FRAMES_NEEDED` frames of every one of ``messages`` have arrived.

    Returns what was seen: ``waited_s``, and per message ``frames`` and ``e2e_errors`` (frames that
    fail the CRC or DLC check). Raises :class:`~canhil.errors.UserError` after ``timeout_s`` naming
    the messages (id, cycle) waited for and what did arrive.
    """
    want = {network[m].frame_id: m for m in messages}
    seen: dict[str, int] = dict.fromkeys(messages, 0)
    bad: dict[str, int] = dict.fromkeys(messages, 0)
    other = 0
    bus = open_bus(interface, channel, bitrate, **dict(bus_kwargs or {}))
    t0 = time.monotonic()
    try:
        while True:
            left = timeout_s - (time.monotonic() - t0)
            if all(n >= FRAMES_NEEDED for n in seen.values()):
                break
            if left <= 0:
                missing = [m for m in messages if seen[m] < FRAMES_NEEDED]
                got = ", ".join(f"{m} {seen[m]}" for m in messages)
                names = ", ".join(f"{m} (0x{network[m].frame_id:03X}, every "
                                  f"{(network[m].cycle_time_ns or 0) / 1e6:g} ms)" for m in missing)
                where = f"{interface}" + (f" channel {channel}" if channel else "") + (
                    f" {dict(bus_kwargs)}" if bus_kwargs else "")
                raise UserError(
                    f"{what} did not appear on {where} within {timeout_s:g} s: waited for {FRAMES_NEEDED} frames "
                    f"each of {names}; frames seen: {got}, other frames {other}. Is the DUT running on this "
                    "bus (same interface, channel and port), and sending from power-up? (--dut-wait S waits "
                    "longer; `canhil contract` prints what it must send)")
            msg = bus.recv(timeout=min(left, 0.1))
            if msg is None:
                continue
            name = want.get(msg.arbitration_id)
            if name is None or msg.is_extended_id or msg.is_error_frame:
                other += 1
                continue
            seen[name] += 1
            if network[name].check(bytes(msg.data)) is not None:
                bad[name] += 1
    finally:
        bus.shutdown()
    return {"waited_s": time.monotonic() - t0, "other_frames": other,
            **{f"frames[{m}]": seen[m] for m in messages}, **{f"e2e_errors[{m}]": bad[m] for m in messages}}
