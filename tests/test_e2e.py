"""The E2E profile: CRC-8 SAE J1850 and the alive counter."""

from __future__ import annotations

import pytest

from canhil.codec import Network, RxMonitor
from canhil.e2e import counter_delta, crc8_j1850, e2e_crc


def test_crc8_check_value() -> None:
    assert crc8_j1850(b"123456789") == 0x4B


def _crc_bitwise(data: bytes) -> int:
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


@pytest.mark.parametrize("data", [b"", b"\x00", b"\xff" * 8, bytes(range(16)), b"canhil"])
def test_crc8_table_matches_bitwise_definition(data: bytes) -> None:
    assert crc8_j1850(data) == _crc_bitwise(data)


def test_known_crc_values() -> None:
    # AUTOSAR's published CRC8 (SAE J1850) examples
    assert crc8_j1850(bytes(4)) == 0x59
    assert crc8_j1850(bytes([0xF2, 0x01, 0x83])) == 0x37
    assert crc8_j1850(bytes([0x0F, 0xAA, 0x00, 0x55])) == 0x79
    assert crc8_j1850(bytes([0xFF] * 4)) == 0x74


def test_frame_crc_by_hand(network: Network) -> None:
    codec = network["ETC_Cmd"]
    assert codec.data_id == 0x1080 and codec.crc_index == 0
    data = codec.encode({"MotorVoltage": 1.5}, counter=3)
    # MotorVoltage 1.5 V = 1500 mV = 0x05DC little endian in bytes 2-3
    assert data[1:] == bytes([0x03, 0xDC, 0x05, 0, 0, 0, 0])
    by_hand = crc8_j1850(bytes([0x80, 0x10]) + data[1:])
    assert data[0] == by_hand == e2e_crc(0x1080, data, 0)


def test_counter_wraps_at_16(network: Network) -> None:
    codec = network["Spark_Cmd"]
    counters = [codec.counter_of(codec.encode({"SparkTorqueMultiplier": 1.0}, c)) for c in range(40)]
    assert counters == [c % 16 for c in range(40)]
    assert counter_delta(15, 0) == 1 and counter_delta(3, 3) == 0


def test_flipped_bit_is_a_crc_error(network: Network) -> None:
    codec = network["ETC_Sensor"]
    data = codec.encode({"ThrottlePosition": 42.0, "ThrottleSensor2": 2.82, "MotorCurrent": 1.0}, 7)
    assert codec.check(data) is None
    for bit in range(64):
        bad = bytearray(data)
        bad[bit // 8] ^= 1 << (bit % 8)
        assert codec.check(bytes(bad)) == "crc", bit


def test_repeated_and_skipped_counters_are_flagged(network: Network) -> None:
    codec = network["ETC_Sensor"]
    monitor = RxMonitor(codec)
    values = {"ThrottlePosition": 11.0, "ThrottleSensor2": 4.06, "MotorCurrent": 0.0}
    t = 0
    results = []
    for counter in [0, 1, 2, 2, 3, 5, 6]:
        t += 1_000_000
        results.append(monitor.receive(t, codec.encode(values, counter)).error)
    assert results == [None, None, None, "counter_repeated", None, None, None]
    assert monitor.errors["counter_repeated"] == 1 and monitor.errors["counter_skipped"] == 1


def test_a_counter_jump_beyond_max_delta_is_a_wrong_sequence(network: Network) -> None:
    """Steps of 2 and 3 within the timeout are frames lost (the frame is used); a step of 4 or more
    cannot be lost frames of a sender that keeps its cycle (the timeout would have come first): the
    frame is rejected, the counter resynchronises to it, and the message is valid after 2 good frames."""
    codec = network["ETC_Sensor"]
    monitor = RxMonitor(codec)
    values = {"ThrottlePosition": 11.0, "ThrottleSensor2": 4.06, "MotorCurrent": 0.0}
    t = 0
    results = []
    valid = []
    for counter in [0, 1, 3, 6, 13, 14, 15, 0]:
        t += 1_000_000
        results.append(monitor.receive(t, codec.encode(values, counter)))
        valid.append(monitor.is_valid(t))
    assert [r.error for r in results] == [None, None, None, None, "counter_jump", None, None, None]
    assert [r.lost for r in results] == [0, 0, 1, 2, 0, 0, 0, 0]
    assert valid == [False, True, True, True, False, False, True, True]
    assert monitor.errors["counter_jump"] == 1 and monitor.errors["counter_skipped"] == 2
    # after a timeout any counter only resynchronises
    t += 10_000_000
    assert monitor.receive(t, codec.encode(values, 9)).error is None


def test_wrong_dlc_is_flagged(network: Network) -> None:
    codec = network["ETC_Cmd"]
    monitor = RxMonitor(codec)
    assert monitor.receive(0, codec.encode({"MotorVoltage": 0.0}, 0)[:6]).error == "dlc"
