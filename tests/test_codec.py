"""The codec against cantools, round trips and range handling."""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from canhil.codec import EncodeStats, Network, RxMonitor
from canhil.errors import DbcError, EncodeError


def test_every_message_has_e2e_fields(network: Network) -> None:
    assert len(network.messages) >= 10
    for codec in network.messages.values():
        if codec.frame_id in (0x7DF, 0x7E0, 0x7E8):  # ISO-TP diagnostic frames: no E2E, no cycle
            assert not codec.protected and codec.cycle_time_ns is None, codec.name
            continue
        assert codec.protected, codec.name
        assert codec.fields["Counter"].length == 4
        assert codec.cycle_time_ns is not None and codec.cycle_time_ns > 0


def test_architecture_ids(network: Network) -> None:
    expected = {
        "ETC_Cmd": 0x080, "PTA_ValveCmd": 0x090, "Spark_Cmd": 0x0A0, "ETC_Sensor": 0x100,
        "PTA_Sensor": 0x110, "Engine_Status": 0x120, "Wheel_Speeds": 0x130, "Driver_Cmd": 0x200,
        "ECU_Status": 0x300, "Plant_Truth": 0x310,
    }
    for name, frame_id in expected.items():
        assert network[name].frame_id == frame_id


@st.composite
def _message_values(draw: st.DrawFn, network: Network) -> tuple[str, dict[str, float]]:
    name = draw(st.sampled_from(sorted(n for n, c in network.messages.items() if c.protected)))
    codec = network[name]
    values = {}
    for f in codec.signal_fields:
        assert f.minimum is not None and f.maximum is not None
        values[f.name] = draw(st.floats(f.minimum, f.maximum, allow_nan=False))
    return name, values


NETWORK = Network()


@settings(max_examples=400, deadline=None)
@given(_message_values(NETWORK), st.integers(0, 15))
def test_round_trip_quantization_and_cantools(case: tuple[str, dict[str, float]], counter: int) -> None:
    name, values = case
    codec = NETWORK[name]
    data = codec.encode(values, counter)
    decoded = codec.decode(data)
    for f in codec.signal_fields:
        assert abs(decoded[f.name] - values[f.name]) <= f.scale / 2 + 1e-9 * max(1.0, abs(values[f.name]))
    reference: Any = NETWORK.db.decode_message(codec.frame_id, data, decode_choices=False)
    assert reference["Counter"] == counter
    for key, value in decoded.items():
        assert value == reference[key], key
    assert codec.check(data) is None


def test_out_of_range_strict_names_message_signal_bound_value(network: Network) -> None:
    codec = network["ETC_Cmd"]
    with pytest.raises(EncodeError, match=r"ETC_Cmd\.MotorVoltage: 20\.0 is above the maximum 16\.0 V"):
        codec.encode({"MotorVoltage": 20.0})
    with pytest.raises(EncodeError, match="no value for signal MotorVoltage"):
        codec.encode({})
    with pytest.raises(EncodeError, match="NaN"):
        codec.encode({"MotorVoltage": math.nan})


def test_clamp_and_count(network: Network) -> None:
    codec = network["ETC_Cmd"]
    stats = EncodeStats()
    data = codec.encode({"MotorVoltage": -99.0}, clamp=True, stats=stats)
    assert codec.decode(data)["MotorVoltage"] == -16.0
    assert stats.clamped == {("ETC_Cmd", "MotorVoltage"): 1}


def test_value_table_labels(network: Network) -> None:
    codec = network["PTA_ValveCmd"]
    data = codec.encode({"Valve": "VENT"})
    assert codec.decode(data)["Valve"] == 2
    assert codec.decode(data, choices=True)["Valve"] == "VENT"
    with pytest.raises(EncodeError, match="not one of"):
        codec.encode({"Valve": "OPEN"})


def test_missing_and_bad_dbc(tmp_path: Path) -> None:
    with pytest.raises(DbcError, match="no such DBC file"):
        Network(tmp_path / "nope.dbc")
    bad = tmp_path / "bad.dbc"
    bad.write_text('VERSION ""\nBU_: A\nBO_ 1 X: 8 A\n SG_ S : 0|80@1+ (1,0) [0|0] "" A\n')
    with pytest.raises(DbcError, match="bad.dbc: cannot load DBC.*does not fit"):
        Network(bad)


def test_timeout_after_three_cycles_and_recovery(network: Network) -> None:
    codec = network["ETC_Sensor"]
    monitor = RxMonitor(codec)
    values = {"ThrottlePosition": 11.0, "ThrottleSensor2": 4.06, "MotorCurrent": 0.0}
    ms = 1_000_000
    counter = 0
    assert not monitor.is_valid(0)  # nothing received yet
    for k in range(10):
        monitor.receive(k * ms, codec.encode(values, counter))
        counter += 1
    assert monitor.is_valid(9 * ms)
    # sender silenced after t = 9 ms: valid up to 3 cycles, invalid after
    assert monitor.is_valid(12 * ms)
    assert not monitor.is_valid(12 * ms + 1)
    assert monitor.timeouts == 1
    # frames return (counter resynchronises); valid after two good frames
    monitor.receive(20 * ms, codec.encode(values, counter + 7))
    assert not monitor.is_valid(20 * ms)
    monitor.receive(21 * ms, codec.encode(values, counter + 8))
    assert monitor.is_valid(21 * ms)
    assert monitor.error_count == 0
