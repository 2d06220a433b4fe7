"""Frame lengths with real bit stuffing, and bus load arithmetic."""

from __future__ import annotations

import random

import pytest

from canhil.frames import (
    INTERMISSION_BITS,
    bus_load,
    crc15,
    frame_length_bits,
    frame_length_fast,
)


def _stuffed(bits: str) -> int:
    """Stuff bits in a bit string, counted the plain way (independent of canhil.frames)."""
    count, run, last = 0, 0, ""
    out = []
    for b in bits:
        out.append(b)
        run = run + 1 if b == last else 1
        last = b
        if run == 5:
            count += 1
            last = "1" if b == "0" else "0"
            out.append(last)
            run = 1
    return count


def _frame_string(ident: int, data: bytes) -> str:
    head = "0" + format(ident, "011b") + "000" + format(len(data), "04b")
    body = head + "".join(format(b, "08b") for b in data)
    crc = crc15([int(c) for c in body])
    return body + format(crc, "015b")


def test_all_zeros_counted_by_hand() -> None:
    # id 0x000, DLC 0: SOF, 11 id bits, RTR, IDE, r0, 4 DLC bits and the CRC of
    # all-zero bits (0) are 34 zeros -> a stuff bit after every 5: 6 stuff bits.
    # 34 + 6 + 10 tail (CRC delimiter, ACK, EOF) + 3 intermission = 53
    assert crc15([0] * 19) == 0
    assert frame_length_bits(0x000, b"") == 53
    assert frame_length_bits(0x000, b"", intermission=False) == 50


def test_eight_zero_bytes_counted_by_hand() -> None:
    # SOF + id 0x000 + RTR/IDE/r0 = 15 zeros -> 3 stuff bits (the last one a 1, so
    # the DLC's leading 1 makes a run of two); then DLC 1000 + 64 data zeros are
    # 67 zeros -> 13 stuff bits, the 13th after zero 65 leaves a run of 2 zeros.
    # The CRC (from crc15) then continues that run.
    bits = "0" * 15 + "1000" + "0" * 64
    crc = format(crc15([int(b) for b in bits]), "015b")
    assert crc == "001010001011011"
    # CRC: "00" makes the run of zeros 4, then "1"; the rest has no run of 5,
    # so no stuff bit in the CRC: 98 bits + 16 stuff + 10 tail + 3 intermission
    assert frame_length_bits(0x000, bytes(8)) == 98 + 3 + 13 + 10 + 3 == 127


@pytest.mark.parametrize(
    ("ident", "data"),
    [(0x000, bytes(8)), (0x7FF, b"\xff" * 8), (0x555, b"\x55" * 8), (0x2AA, b"\xaa" * 8),
     (0x100, bytes(range(8))), (0x080, b""), (0x123, b"\x0f")],
)
def test_lengths_match_an_independent_count(ident: int, data: bytes) -> None:
    bits = _frame_string(ident, data)
    expected = len(bits) + _stuffed(bits) + 10 + INTERMISSION_BITS
    assert frame_length_bits(ident, data) == expected
    assert frame_length_fast(ident, data) == expected


def test_eight_byte_frames_lie_in_the_textbook_range() -> None:
    rng = random.Random(7)
    lengths = {frame_length_fast(rng.getrandbits(11), rng.randbytes(8)) for _ in range(3000)}
    assert min(lengths) >= 111 and max(lengths) <= 135
    # alternating bits never stuff in the data field: shorter than all zeros/ones
    assert frame_length_bits(0x555, b"\x55" * 8) < frame_length_bits(0x000, bytes(8))
    assert frame_length_bits(0x7FF, b"\xff" * 8) > 111 + 12


def test_fast_path_equals_reference_on_random_frames() -> None:
    rng = random.Random(3)
    for _ in range(5000):
        ext = rng.random() < 0.5
        ident = rng.getrandbits(29 if ext else 11)
        remote = rng.random() < 0.1
        data = rng.randbytes(rng.randint(0, 8))
        assert frame_length_fast(ident, data, ext, remote) == frame_length_bits(ident, data, ext, remote)


def test_extended_frames_are_longer() -> None:
    # 20 more arbitration/control bits (SRR, IDE, 18-bit extension, r1)
    for data in (b"", bytes(8), b"\x55" * 8):
        std = frame_length_bits(0x123, data)
        ext = frame_length_bits(0x123 << 18, data, is_extended=True)
        assert ext - std >= 20 - 5  # 20 more bits, stuffing may differ by a few


def test_bus_load_of_a_known_mix() -> None:
    # one 8-byte frame every 1 ms and two every 10 ms, for 1 s at 500 kbit/s
    f1 = (0x100, bytes(8), False)
    f2 = (0x300, b"\xaa" * 8, False)
    frames = [f1] * 1000 + [f2] * 200
    expected_bits = 1000 * frame_length_bits(0x100, bytes(8)) + 200 * frame_length_bits(0x300, b"\xaa" * 8)
    load = bus_load(frames, 1.0, 500_000)
    assert load.bits == expected_bits
    assert load.load == pytest.approx(expected_bits / 500_000)
    assert 0.25 < load.load < 0.35


def test_bad_frames_raise() -> None:
    with pytest.raises(ValueError, match="standard identifier"):
        frame_length_bits(0x800, b"")
    with pytest.raises(ValueError, match="DLC"):
        frame_length_bits(0x1, b"", dlc=16)
