"""The vectorized decoder gives cantools' ``decode_message`` values, bit for bit.

Property tests with hypothesis over random DBC layouts (signal lengths 1-64,
both byte orders, signed and unsigned, integer and float scales and offsets,
IEEE float signals, value tables, message lengths up to 64 bytes) and random
payloads, plus multiplexed messages from DBC text.
"""

from __future__ import annotations

import math
from typing import Any

import cantools
import numpy as np
import pytest
from cantools.database.can import Message, Signal
from cantools.database.conversion import BaseConversion
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from tools.vdecode import MessagePlan, value_list

LENGTHS = [1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64]


def _same(a: Any, b: Any) -> bool:
    """Identical Python values: same type, and for floats the same repr (NaN, -0.0 included)."""
    if type(a) is not type(b):
        return False
    if isinstance(a, float):
        return repr(a) == repr(b)
    return bool(a == b)


def _abs_bits(little: bool, start: int, length: int) -> list[int]:
    """Absolute bit numbers (8 * byte + bit, LSB = 0) a signal occupies."""
    if little:
        return list(range(start, start + length))
    msb = 8 * (start // 8) + (7 - start % 8)
    return [8 * (p // 8) + 7 - p % 8 for p in range(msb, msb + length)]


scales = st.one_of(
    st.just(1), st.integers(-1000, 1000).filter(bool), st.sampled_from([0.1, 0.01, 0.001, 0.5, 2.0, 1e-7, 0.25]),
    st.floats(-1e4, 1e4, allow_nan=False, allow_infinity=False).filter(lambda x: x != 0),
)
offsets = st.one_of(
    st.just(0), st.integers(-10**6, 10**6), st.integers(-(2**70), 2**70),
    st.floats(-1e6, 1e6, allow_nan=False, allow_infinity=False), st.sampled_from([0.5, -40.0, 273.15]),
)


@st.composite
def messages(draw: st.DrawFn) -> Message:
    length = draw(st.sampled_from(LENGTHS))
    nbits = 8 * length
    used: set[int] = set()
    signals = []
    for i in range(draw(st.integers(1, 8))):
        size = min(draw(st.one_of(st.integers(1, 64), st.sampled_from([1, 8, 16, 31, 32, 33, 63, 64]))),
                   nbits)
        little = draw(st.booleans())
        if little:
            start = draw(st.integers(0, nbits - size))
        else:
            msb = draw(st.integers(0, nbits - size))
            start = 8 * (msb // 8) + 7 - msb % 8
        bits = _abs_bits(little, start, size)
        if used.intersection(bits):
            continue
        used.update(bits)
        is_float = size in (32, 64) and draw(st.integers(0, 3)) == 0
        signed = False if is_float else draw(st.booleans())
        scale, offset = draw(scales), draw(offsets)
        choices = None
        if not is_float and draw(st.integers(0, 4)) == 0:
            keys = draw(st.lists(st.integers(0, min((1 << size) - 1, 20)), min_size=1, max_size=4, unique=True))
            choices = {k: f"V{k}" for k in keys}
        conversion = BaseConversion.factory(scale=scale, offset=offset, choices=choices,  # type: ignore[arg-type]
                                            is_float=is_float)
        signals.append(Signal(name=f"S{i}", start=start, length=size,
                              byte_order="little_endian" if little else "big_endian",
                              is_signed=signed, conversion=conversion, unit="u"))
    if not signals:
        signals.append(Signal(name="S", start=0, length=1))
    return Message(frame_id=0x123, name="M", length=length, signals=signals, strict=True,
                   is_fd=length > 8)


def _decode_both(message: Message, payloads: list[bytes], choices: bool) -> None:
    plan = MessagePlan(message, choices=choices)
    rows = np.frombuffer(b"".join(payloads), np.uint8).reshape(len(payloads), message.length)
    columns, bad = plan.decode(rows)
    assert not bad.any()
    got = {name: value_list(col, choices) for name, col in columns.items()}
    for i, data in enumerate(payloads):
        ref = message.decode(data, decode_choices=choices)
        assert isinstance(ref, dict)
        for name, value in ref.items():
            mine = got[name][i]
            if choices and not isinstance(value, (int, float)):
                value = str(value)
            assert _same(mine, value), (name, data.hex(), mine, value, message.get_signal_by_name(name))


@settings(max_examples=300, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(message=messages(), data=st.data())
def test_random_layouts_equal_cantools(message: Message, data: st.DataObject) -> None:
    payloads = data.draw(st.lists(st.binary(min_size=message.length, max_size=message.length),
                                  min_size=1, max_size=12))
    _decode_both(message, payloads, choices=False)


@settings(max_examples=100, deadline=None, suppress_health_check=[HealthCheck.too_slow])
@given(message=messages(), data=st.data())
def test_random_layouts_with_choices_equal_cantools(message: Message, data: st.DataObject) -> None:
    payloads = data.draw(st.lists(st.binary(min_size=message.length, max_size=message.length),
                                  min_size=1, max_size=6))
    _decode_both(message, payloads, choices=True)


def test_extreme_payloads_of_64_bit_signals() -> None:
    """All-ones and sign-bit-only payloads at the ends of the 64-bit ranges."""
    for signed in (False, True):
        for little in (True, False):
            for scale, offset in ((1, 0), (3, 0), (1, 5), (2, 0.5), (0.001, -7)):
                sig = Signal("X", 0 if little else 7, 64, "little_endian" if little else "big_endian",
                             signed, conversion=BaseConversion.factory(scale, offset))
                msg = Message(0x1, "M", 8, [sig])
                payloads = [b"\xff" * 8, b"\x80" + bytes(7), bytes(7) + b"\x80", bytes(8),
                            b"\x7f" + b"\xff" * 7, b"\xff" * 7 + b"\x7f"]
                _decode_both(msg, payloads, choices=False)


@pytest.mark.parametrize("length", [8, 16])
def test_every_offset_of_long_signals(length: int) -> None:
    """Signals of 57-64 bits at every bit offset, both byte orders, over 8 and 16 bytes."""
    rng = np.random.default_rng(3)
    payloads = [rng.integers(0, 256, length, dtype=np.uint8).tobytes() for _ in range(20)]
    payloads += [b"\xff" * length, bytes(length)]
    for size in (57, 63, 64):
        for shift in range(0, 8 * length - size + 1):
            for little in (True, False):
                start = shift if little else 8 * (shift // 8) + 7 - shift % 8
                for signed in (False, True):
                    sig = Signal("X", start, size, "little_endian" if little else "big_endian", signed)
                    msg = Message(0x3, "L", length, [sig], is_fd=length > 8)
                    _decode_both(msg, payloads, choices=False)


MUX_DBC = """VERSION ""
BS_:
BU_: N
BO_ 100 Mux: 8 N
 SG_ Sel M : 0|4@1+ (1,0) [0|15] "" N
 SG_ A m0 : 8|16@1- (0.5,1) [-16000|16000] "V" N
 SG_ B m1 : 8|8@1+ (1,0) [0|255] "" N
 SG_ C m1 : 23|16@0+ (0.01,0) [0|655] "deg" N
 SG_ D m2 : 8|32@1- (1,0) [0|0] "" N
 SG_ E : 56|8@1+ (1,0) [0|255] "" N
BO_ 101 MuxScaled: 8 N
 SG_ Page M : 0|8@1+ (2,0) [0|510] "" N
 SG_ P0 m0 : 8|8@1+ (1,0) [0|255] "" N
 SG_ P4 m4 : 8|16@1+ (1,0) [0|0] "" N
VAL_ 100 Sel 0 "ZERO" 1 "ONE" 2 "TWO";
"""


@pytest.fixture(scope="module")
def mux_db() -> Any:
    return cantools.database.load_string(MUX_DBC, "dbc")


@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(payloads=st.lists(st.binary(min_size=8, max_size=8), min_size=1, max_size=20),
       choices=st.booleans(), name=st.sampled_from(["Mux", "MuxScaled"]))
def test_multiplexed_equal_cantools(mux_db: Any, payloads: list[bytes], choices: bool, name: str) -> None:
    message = mux_db.get_message_by_name(name)
    plan = MessagePlan(message, choices=choices)
    rows = np.frombuffer(b"".join(payloads), np.uint8).reshape(len(payloads), 8)
    columns, bad = plan.decode(rows)
    got = {n: value_list(c, choices) for n, c in columns.items()}
    for i, data in enumerate(payloads):
        try:
            ref = mux_db.decode_message(message.frame_id, data, decode_choices=choices)
        except cantools.database.DecodeError:
            assert bad[i], data.hex()
            continue
        assert not bad[i]
        for sig in message.signals:
            mine = got[sig.name][i]
            if sig.name in ref:
                value = ref[sig.name]
                if choices and not isinstance(value, (int, float)):
                    value = str(value)
                assert _same(mine, value), (sig.name, data.hex(), mine, value)
            else:
                assert mine is None, (sig.name, data.hex())


def test_project_dbc_every_message(rng_seed: int = 7) -> None:
    """Random payloads through every message of dbc/canhil.dbc."""
    from dbc import DBC_PATH

    db = cantools.database.load_file(str(DBC_PATH))
    assert isinstance(db, cantools.database.can.Database)
    rng = np.random.default_rng(rng_seed)
    for message in db.messages:
        payloads = [rng.integers(0, 256, message.length, dtype=np.uint8).tobytes() for _ in range(50)]
        _decode_both(message, payloads, choices=False)
        _decode_both(message, payloads, choices=True)


def test_nan_payload_of_float_signal() -> None:
    sig = Signal("F", 0, 32, conversion=BaseConversion.factory(1, 0, None, True))
    msg = Message(0x2, "F", 4, [sig])
    nan32 = np.array([math.nan], np.float32).tobytes()
    _decode_both(msg, [nan32, b"\x00\x00\x80\x7f", b"\x00\x00\x80\xff", bytes(4)], choices=False)
