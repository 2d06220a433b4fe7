"""The canhil E2E profile: 4-bit alive counter and CRC-8 SAE J1850.

The profile follows AUTOSAR E2E profile 1 in spirit:

* CRC-8 SAE J1850: polynomial 0x1D, initial value 0xFF, final xor 0xFF
  (check value 0x4B for the ASCII string ``"123456789"``);
* computed over the message's 16-bit data id (low byte first, then high
  byte), followed by every payload byte except the CRC byte, in ascending
  byte order;
* the data id is the DBC message attribute ``E2E_DataID``;
* the alive counter is 4 bits wide and wraps from 15 to 0.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Final

CRC8_POLY = 0x1D
CRC8_INIT: Final = 0xFF
CRC8_XOR_OUT: Final = 0xFF
COUNTER_MODULO: Final = 16


def _make_table(poly: int) -> tuple[int, ...]:
    table = []
    for byte in range(256):
        crc = byte
        for _ in range(8):
            crc = ((crc << 1) ^ poly) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
        table.append(crc)
    return tuple(table)


CRC8_TABLE: Final[tuple[int, ...]] = _make_table(CRC8_POLY)
CRC8_BYTES: bytes = bytes(CRC8_TABLE)
"""``CRC8_TABLE`` as bytes (a cheaper lookup in compiled code)."""


def crc8_j1850(data: Iterable[int], init: int = CRC8_INIT, xor_out: int = CRC8_XOR_OUT) -> int:
    """CRC-8 SAE J1850 of a byte sequence.

    Parameters
    ----------
    data
        Bytes (any iterable of ints in 0..255).
    init, xor_out
        Initial value and final xor (0xFF and 0xFF for SAE J1850).

    Returns
    -------
    int
        The CRC, 0..255. ``crc8_j1850(b"123456789") == 0x4B``.
    """
    table = CRC8_TABLE
    crc = init
    for byte in data:
        crc = table[crc ^ byte]
    return crc ^ xor_out


def e2e_crc(data_id: int, payload: bytes | bytearray, crc_index: int) -> int:
    """CRC of a frame under the canhil profile.

    Parameters
    ----------
    data_id
        16-bit ``E2E_DataID`` of the message.
    payload
        The frame's data bytes (the CRC byte's content is ignored).
    crc_index
        Index of the byte that holds the CRC.

    Returns
    -------
    int
        CRC-8 SAE J1850 over ``data_id`` (low byte, high byte) and every
        payload byte but ``payload[crc_index]``.
    """
    table = CRC8_TABLE
    crc = table[CRC8_INIT ^ (data_id & 0xFF)]
    crc = table[crc ^ ((data_id >> 8) & 0xFF)]
    for i, byte in enumerate(payload):
        if i != crc_index:
            crc = table[crc ^ byte]
    return crc ^ CRC8_XOR_OUT


def counter_delta(previous: int, current: int) -> int:
    """Counter increment from ``previous`` to ``current`` modulo 16 (0 = repeated)."""
    return (current - previous) % COUNTER_MODULO
