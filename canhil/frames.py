"""Classic CAN frame lengths with real bit stuffing, and bus load.

A CAN controller inserts a complementary *stuff bit* after five identical
bits in the stuffed region (start of frame through the CRC sequence); stuff
bits count towards the next run. The fixed-form tail (CRC delimiter, ACK
slot and delimiter, 7-bit end of frame) is not stuffed, and 3 bits of
intermission separate two frames.

For a standard data frame of 8 bytes the length lies in 111..135 bits with
intermission (108 + 3 unstuffed, at most 24 stuff bits).
"""

from __future__ import annotations

from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from typing import Final

INTERMISSION_BITS: Final = 3
"""Interframe space between two frames on a busy bus (bits)."""
TAIL_BITS: Final = 1 + 2 + 7
"""CRC delimiter, ACK slot + delimiter, end of frame (bits, never stuffed)."""
ERROR_FRAME_BITS = 6 + 8
"""Active error flag plus error delimiter (bits), without superposition."""

_CRC15_POLY: Final = 0x4599


def crc15(bits: Sequence[int]) -> int:
    """CAN CRC-15 (polynomial 0x4599) over a bit sequence, MSB first."""
    crc = 0
    for bit in bits:
        nxt = bit ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= _CRC15_POLY
    return crc


def _bits(value: int, width: int) -> list[int]:
    return [(value >> (width - 1 - i)) & 1 for i in range(width)]


def frame_bits_unstuffed(
    arbitration_id: int, data: bytes, is_extended: bool = False, is_remote: bool = False,
    dlc: int | None = None,
) -> list[int]:
    """The stuffed region of a classic CAN frame (SOF .. CRC sequence) as bits.

    Parameters
    ----------
    arbitration_id
        11-bit (standard) or 29-bit (extended) identifier.
    data
        Payload, 0..8 bytes (ignored for a remote frame).
    is_extended, is_remote
        Frame format and type.
    dlc
        Data length code; defaults to ``len(data)``.
    """
    if dlc is None:
        dlc = len(data)
    if not 0 <= dlc <= 15:
        raise ValueError(f"DLC {dlc} out of range 0..15")
    n_data = 0 if is_remote else min(dlc, 8)
    if len(data) < n_data:
        raise ValueError(f"frame 0x{arbitration_id:X}: DLC {dlc} but {len(data)} data bytes")
    rtr = 1 if is_remote else 0
    bits = [0]  # start of frame (dominant)
    if is_extended:
        if not 0 <= arbitration_id < 1 << 29:
            raise ValueError(f"extended identifier 0x{arbitration_id:X} out of range")
        bits += _bits(arbitration_id >> 18, 11)
        bits += [1, 1]  # SRR, IDE (recessive)
        bits += _bits(arbitration_id & 0x3FFFF, 18)
        bits += [rtr, 0, 0]  # RTR, r1, r0
    else:
        if not 0 <= arbitration_id < 1 << 11:
            raise ValueError(f"standard identifier 0x{arbitration_id:X} out of range")
        bits += _bits(arbitration_id, 11)
        bits += [rtr, 0, 0]  # RTR, IDE (dominant), r0
    bits += _bits(dlc, 4)
    for byte in data[:n_data]:
        bits += _bits(byte, 8)
    bits += _bits(crc15(bits), 15)
    return bits


def count_stuff_bits(bits: Iterable[int]) -> int:
    """Number of stuff bits a transmitter inserts into ``bits``."""
    stuffed = 0
    run_bit = -1
    run = 0
    for bit in bits:
        if bit == run_bit:
            run += 1
        else:
            run_bit, run = bit, 1
        if run == 5:
            stuffed += 1
            # the stuff bit is the complement and starts a new run of one
            run_bit, run = 1 - bit, 1
    return stuffed


def frame_length_bits(
    arbitration_id: int, data: bytes, is_extended: bool = False, is_remote: bool = False,
    dlc: int | None = None, intermission: bool = True,
) -> int:
    """Exact length of a classic CAN frame on the wire, in bits.

    Counts the real stuff bits of this frame's own bits (identifier, control
    field, data and CRC), plus the unstuffed tail and, by default, the
    3-bit intermission.
    """
    bits = frame_bits_unstuffed(arbitration_id, data, is_extended, is_remote, dlc)
    total = len(bits) + count_stuff_bits(bits) + TAIL_BITS
    return total + INTERMISSION_BITS if intermission else total


@dataclass(frozen=True)
class BusLoad:
    """Bus load over a window."""

    bits: int
    seconds: float
    bitrate: int

    @property
    def load(self) -> float:
        """Fraction of the bus time occupied, 0..1."""
        return self.bits / (self.seconds * self.bitrate) if self.seconds > 0 else 0.0


def bus_load(frames: Iterable[tuple[int, bytes, bool]], seconds: float, bitrate: int = 500_000) -> BusLoad:
    """Bus load of ``(arbitration_id, data, is_extended)`` frames sent within ``seconds``."""
    bits = sum(frame_length_bits(i, d, e) for i, d, e in frames)
    return BusLoad(bits, seconds, bitrate)


# --- fast path -------------------------------------------------------------
# The virtual bus computes a length for every frame it carries, so the
# reference implementation above (bit lists) is replaced on the hot path by
# byte-wise tables: a CRC-15 table and a stuffing state machine whose state is
# (value of the current run, run length).


def _crc15_table() -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = 0
        for i in range(8):
            bit = (byte >> (7 - i)) & 1
            nxt = bit ^ ((crc >> 14) & 1)
            crc = (crc << 1) & 0x7FFF
            if nxt:
                crc ^= _CRC15_POLY
        table.append(crc)
    return tuple(table)


_CRC15_TABLE = _crc15_table()
CRC15_TABLE: tuple[int, ...] = _CRC15_TABLE
"""CAN CRC-15 of each byte value, MSB first (a byte-wise CRC step)."""


def _stuff_table(width: int = 8) -> tuple[tuple[int, int], ...]:
    """For state s = run_bit * 8 + run_len and a ``width``-bit chunk: (new state, stuff bits)."""
    out: list[tuple[int, int]] = []
    for state in range(16):
        run_bit, run = state >> 3, state & 7
        for chunk in range(1 << width):
            rb, rn, stuffed = run_bit, run, 0
            for i in range(width):
                bit = (chunk >> (width - 1 - i)) & 1
                if bit == rb:
                    rn += 1
                else:
                    rb, rn = bit, 1
                if rn == 5:
                    stuffed += 1
                    rb, rn = 1 - bit, 1
            out.append(((rb << 3) | rn, stuffed))
    return tuple(out)


_STUFF_TABLE = _stuff_table()
STUFF_TABLE: tuple[tuple[int, int], ...] = _STUFF_TABLE
"""Stuffing state machine: index ``state * 256 + byte`` -> (next state, stuff bits)."""


_STUFF7_TABLE = _stuff_table(7)
_IDLE_STATE = 0b1000  # a recessive idle bus before SOF: run of zero length


def _header_state(arbitration_id: int, is_extended: bool, is_remote: bool, dlc: int) -> tuple[int, int, int, int]:
    """CRC-15 and stuffing state after SOF..DLC: (crc, stuff state, stuff bits, bit count)."""
    rtr = 1 if is_remote else 0
    if is_extended:
        bits = [0] + _bits(arbitration_id >> 18, 11) + [1, 1] + _bits(arbitration_id & 0x3FFFF, 18)
        bits += [rtr, 0, 0]
    else:
        bits = [0] + _bits(arbitration_id, 11) + [rtr, 0, 0]
    bits += _bits(dlc, 4)
    crc = 0
    rb, rn, stuffed = 1, 0, 0
    for bit in bits:
        nxt = bit ^ ((crc >> 14) & 1)
        crc = (crc << 1) & 0x7FFF
        if nxt:
            crc ^= _CRC15_POLY
        if bit == rb:
            rn += 1
        else:
            rb, rn = bit, 1
        if rn == 5:
            stuffed += 1
            rb, rn = 1 - bit, 1
    return crc, (rb << 3) | rn, stuffed, len(bits)


_HEADER_CACHE: Final[dict[int, tuple[int, int, int, int]]] = {}
_FIXED_BITS: Final = 15 + TAIL_BITS + INTERMISSION_BITS
# the tables as bytes: an index into bytes is a native read in compiled code
_CRC15_HI: Final = bytes(c >> 8 for c in _CRC15_TABLE)
_CRC15_LO: Final = bytes(c & 0xFF for c in _CRC15_TABLE)
_STUFF_NEXT: Final = bytes(state for state, _ in _STUFF_TABLE)
_STUFF_COUNT: Final = bytes(n for _, n in _STUFF_TABLE)
_STUFF7_COUNT: Final = bytes(n for _, n in _STUFF7_TABLE)


def frame_length_fast(
    arbitration_id: int, data: bytes, is_extended: bool = False, is_remote: bool = False,
    dlc: int | None = None,
) -> int:
    """Same value as :func:`frame_length_bits` (with intermission), computed with tables.

    The CRC and stuffing state after the header is cached per identifier and
    DLC; the data bytes and the CRC then take one table step per byte.
    """
    if dlc is None:
        dlc = len(data)
    head: tuple[int, int, int, int] | None
    if 0 <= dlc < 16:
        key = ((arbitration_id * 2 + (1 if is_extended else 0)) * 2 + (1 if is_remote else 0)) * 16 + dlc
        head = _HEADER_CACHE.get(key)
        if head is None:
            if len(_HEADER_CACHE) > 1 << 16:
                _HEADER_CACHE.clear()
            head = _HEADER_CACHE[key] = _header_state(arbitration_id, is_extended, is_remote, dlc)
    else:
        head = _header_state(arbitration_id, is_extended, is_remote, dlc)
    crc, state, stuffed, nbits = head
    if not is_remote:
        n = dlc if dlc < 8 else 8
        hi = _CRC15_HI
        lo = _CRC15_LO
        nxt = _STUFF_NEXT
        count = _STUFF_COUNT
        for i in range(n if len(data) >= n else len(data)):
            byte = data[i]
            j = ((crc >> 7) ^ byte) & 0xFF
            crc = ((crc << 8) & 0x7FFF) ^ (hi[j] << 8 | lo[j])
            k = (state << 8) | byte
            state = nxt[k]
            stuffed += count[k]
        nbits += 8 * n
    k = (state << 8) | (crc >> 7)
    stuffed += _STUFF_COUNT[k]
    stuffed += _STUFF7_COUNT[(_STUFF_NEXT[k] << 7) | (crc & 0x7F)]
    return nbits + stuffed + _FIXED_BITS
