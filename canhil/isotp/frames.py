"""ISO 15765-2 protocol control information: the four frame types and their fields.

Byte 0's high nibble is the frame type (N_PCItype):

==========  ==========================================================================
``0x0_``    single frame (SF): ``SF_DL`` in the low nibble (CAN_DL <= 8), or 0 there and
            ``SF_DL`` in byte 1 (CAN FD, CAN_DL > 8)
``0x1_``    first frame (FF): 12-bit ``FF_DL`` in the low nibble and byte 1, or 0 there and a
            32-bit ``FF_DL`` in bytes 2..5 (messages over 4095 bytes)
``0x2_``    consecutive frame (CF): sequence number ``SN`` (1, 2, ... 15, 0, 1, ...)
``0x3_``    flow control (FC): flow status ``FS`` (0 continue to send, 1 wait, 2 overflow),
            block size ``BS`` in byte 1, ``STmin`` in byte 2
==========  ==========================================================================

STmin's byte: 0x00-0x7F milliseconds, 0xF1-0xF9 100-900 microseconds, anything else is
reserved and read as 127 ms (ISO 15765-2:2016, 9.6.5.4). CAN FD frames are 8, 12, 16, 20,
24, 32, 48 or 64 bytes long: a frame is padded up to the next of them.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Final

SINGLE: Final = 0
FIRST: Final = 1
CONSECUTIVE: Final = 2
FLOW_CONTROL: Final = 3
FRAME_TYPES: Final = {SINGLE: "SF", FIRST: "FF", CONSECUTIVE: "CF", FLOW_CONTROL: "FC"}

FS_CONTINUE: Final = 0
FS_WAIT: Final = 1
FS_OVERFLOW: Final = 2
FLOW_STATUS: Final = {FS_CONTINUE: "CTS", FS_WAIT: "WAIT", FS_OVERFLOW: "OVFLW"}

CAN_DL: Final = (0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64)
"""The data lengths a CAN (FD) frame can have, by DLC code."""
FD_LENGTHS: Final = (8, 12, 16, 20, 24, 32, 48, 64)
MAX_FF_DL_12BIT: Final = 4095
STMIN_RESERVED_MS: Final = 127


def stmin_to_ns(raw: int) -> int:
    """The minimum separation time an ``STmin`` byte asks for, in nanoseconds."""
    if 0 <= raw <= 0x7F:
        return raw * 1_000_000
    if 0xF1 <= raw <= 0xF9:
        return (raw - 0xF0) * 100_000
    return STMIN_RESERVED_MS * 1_000_000


def stmin_from_s(seconds: float) -> int:
    """The ``STmin`` byte for a separation of ``seconds`` (rounded up to what the byte can say)."""
    if seconds < 0 or seconds > 0.127:
        raise ValueError(f"STmin {seconds} s is outside 0..0.127 s")
    us = round(seconds * 1e6)
    if us == 0:
        return 0
    if us < 1000:
        return 0xF0 + -(-us // 100)
    return -(-us // 1000)


def padded_length(n: int, tx_dl: int) -> int:
    """The CAN_DL a frame of ``n`` payload bytes goes out with (the next valid FD length above 8)."""
    if n <= 8:
        return 8
    for length in FD_LENGTHS:
        if length >= n and length <= tx_dl:
            return length
    raise ValueError(f"{n} bytes do not fit a frame of TX_DL {tx_dl}")


def check_tx_dl(tx_dl: int) -> int:
    if tx_dl not in FD_LENGTHS:
        raise ValueError(f"TX_DL {tx_dl} is not one of {', '.join(map(str, FD_LENGTHS))}")
    return tx_dl


def single_frame_capacity(tx_dl: int) -> int:
    """Largest message a single frame carries: 7 bytes on classic CAN, TX_DL - 2 with the FD escape."""
    return 7 if tx_dl == 8 else tx_dl - 2


def pad(data: bytes, tx_dl: int, padding: int | None) -> bytes:
    """``data`` padded with ``padding`` to 8 bytes (classic) or to the next FD length.

    Without ``padding`` a classic frame keeps its own length (CAN frame data
    optimisation); an FD frame longer than 8 bytes is always padded (with 0xCC).
    """
    n = len(data)
    if n > 8:
        return data + bytes([0xCC if padding is None else padding]) * (padded_length(n, tx_dl) - n)
    if padding is None:
        return data
    return data + bytes([padding]) * (8 - n)


def single_frame(payload: bytes, tx_dl: int = 8) -> bytes:
    n = len(payload)
    if n == 0 or n > single_frame_capacity(tx_dl):
        raise ValueError(f"{n} bytes do not fit a single frame of TX_DL {tx_dl}")
    if n <= 7:
        return bytes([n]) + payload
    return bytes([0, n]) + payload


def first_frame(total: int, payload: bytes, tx_dl: int = 8) -> bytes:
    """A first frame announcing ``total`` bytes and carrying as many of ``payload`` as fit."""
    if total <= MAX_FF_DL_12BIT:
        head = bytes([0x10 | total >> 8, total & 0xFF])
    else:
        head = bytes([0x10, 0]) + total.to_bytes(4, "big")
    return head + payload[: tx_dl - len(head)]


def first_frame_capacity(total: int, tx_dl: int) -> int:
    return tx_dl - (2 if total <= MAX_FF_DL_12BIT else 6)


def consecutive_frame(sn: int, chunk: bytes) -> bytes:
    return bytes([0x20 | (sn & 0xF)]) + chunk


def flow_control(status: int, block_size: int, stmin: int) -> bytes:
    return bytes([0x30 | (status & 0xF), block_size & 0xFF, stmin & 0xFF])


@dataclass(frozen=True)
class Pdu:
    """One received N_PDU, parsed. ``error`` names why a frame is ignored (``None``: valid)."""

    kind: int
    length: int = 0
    """SF_DL or FF_DL."""
    data: bytes = b""
    """The message bytes this frame carries (for a CF: everything after the PCI, padding included)."""
    sn: int = 0
    flow_status: int = 0
    block_size: int = 0
    stmin: int = 0
    error: str | None = None


def parse(frame: bytes) -> Pdu:
    """Parse one CAN frame's data as an ISO-TP N_PDU (normal addressing)."""
    dl = len(frame)
    if dl == 0:
        return Pdu(-1, error="empty frame")
    kind = frame[0] >> 4
    low = frame[0] & 0xF
    if kind == SINGLE:
        if dl <= 8:
            if low == 0 or low > dl - 1:
                return Pdu(kind, error=f"SF_DL {low} invalid for CAN_DL {dl}")
            return Pdu(kind, low, bytes(frame[1: 1 + low]))
        if low != 0 or dl < 2:
            return Pdu(kind, error="FD single frame without the escape byte")
        n = frame[1]
        if n <= single_frame_capacity(8) or n > dl - 2:
            return Pdu(kind, error=f"SF_DL {n} invalid for CAN_DL {dl}")
        return Pdu(kind, n, bytes(frame[2: 2 + n]))
    if kind == FIRST:
        if dl < 8:
            return Pdu(kind, error=f"first frame with CAN_DL {dl} (< 8)")
        total = low << 8 | frame[1]
        start = 2
        if total == 0:
            if dl < 6:
                return Pdu(kind, error="first frame escape too short")
            total = int.from_bytes(frame[2:6], "big")
            start = 6
            if total <= MAX_FF_DL_12BIT:
                return Pdu(kind, error=f"32-bit FF_DL {total} fits 12 bits")
        if total <= single_frame_capacity(dl):
            return Pdu(kind, error=f"FF_DL {total} fits a single frame of CAN_DL {dl}")
        return Pdu(kind, total, bytes(frame[start:]))
    if kind == CONSECUTIVE:
        return Pdu(kind, data=bytes(frame[1:]), sn=low)
    if kind == FLOW_CONTROL:
        if dl < 3:
            return Pdu(kind, error=f"flow control with CAN_DL {dl} (< 3)")
        if low > FS_OVERFLOW:
            return Pdu(kind, error=f"flow status {low} reserved")
        return Pdu(kind, flow_status=low, block_size=frame[1], stmin=frame[2])
    return Pdu(kind, error=f"frame type {kind} reserved")


def describe(frame: bytes) -> str:
    """One-line description of a frame's PCI, for logs: ``SF 3``, ``FF 20``, ``CF 1``, ``FC CTS BS=8 ST=0x00``."""
    pdu = parse(frame)
    if pdu.error is not None:
        return f"invalid ({pdu.error})"
    name = FRAME_TYPES[pdu.kind]
    if pdu.kind == CONSECUTIVE:
        return f"{name} {pdu.sn}"
    if pdu.kind == FLOW_CONTROL:
        return f"{name} {FLOW_STATUS[pdu.flow_status]} BS={pdu.block_size} ST=0x{pdu.stmin:02X}"
    return f"{name} {pdu.length}"
