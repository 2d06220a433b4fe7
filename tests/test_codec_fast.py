"""The codec's fast paths (compiled with the bench core) against its general paths and cantools.

The fast encoder and decoder walk precomputed per-signal layouts; the general
ones (``_encode_generic``, ``_decode_generic``) are the reference. Besides the
project DBC, a test DBC has what the project's lacks: Motorola signals, signed
signals, a value table, a 64-bit signal and an unprotected message.
"""

from __future__ import annotations

import math
import random
from typing import Any

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from canhil.codec import EncodeStats, MessageCodec, Network
from canhil.errors import EncodeError

TEST_DBC = '''VERSION ""

NS_ :

BS_:

BU_: A B

BO_ 80 MIX: 8 A
 SG_ CRC : 0|8@1+ (1,0) [0|255] "" B
 SG_ Counter : 8|4@1+ (1,0) [0|15] "" B
 SG_ Small : 12|4@1- (1,0) [-8|7] "" B
 SG_ Moto : 23|16@0+ (0.5,-10) [-10|32757.5] "" B
 SG_ MotoSigned : 39|12@0- (0.25,0) [-512|511.75] "" B
 SG_ Mode : 40|4@1+ (1,0) [0|15] "" B
 SG_ Fine : 48|16@1- (0.01,1) [-326.68|328.67] "" B

BO_ 96 WIDE: 8 A
 SG_ Word : 0|64@1+ (1,0) [0|18446744073709551615] "" B

BO_ 97 WIDEB: 8 A
 SG_ WordB : 7|64@0+ (1,0) [0|18446744073709551615] "" B

BO_ 98 PLAIN: 4 A
 SG_ Lo : 0|12@1+ (0.1,0) [0|409.5] "" B
 SG_ Hi : 12|20@1- (2,0) [-1048576|1048574] "" B

BA_DEF_ BO_  "E2E_DataID" INT 0 65535;
BA_DEF_ BO_  "GenMsgCycleTime" INT 0 65535;
BA_DEF_DEF_  "E2E_DataID" 0;
BA_DEF_DEF_  "GenMsgCycleTime" 0;
BA_ "E2E_DataID" BO_ 80 4660;
BA_ "GenMsgCycleTime" BO_ 80 10;

VAL_ 80 Mode 0 "OFF" 1 "ON" 3 "FAULT" ;
'''


@pytest.fixture(scope="module")
def test_network(tmp_path_factory: pytest.TempPathFactory) -> Network:
    path = tmp_path_factory.mktemp("dbc") / "fast.dbc"
    path.write_text(TEST_DBC)
    return Network(path)


def _networks(test_network: Network) -> list[Network]:
    return [Network(), test_network]


def _random_value(rng: random.Random, codec: MessageCodec, name: str) -> Any:
    f = codec.fields[name]
    lo = f.minimum if f.minimum is not None else -100.0
    hi = f.maximum if f.maximum is not None else 100.0
    r = rng.random()
    if r < 0.5:
        return rng.uniform(lo, hi)
    if r < 0.6:  # exactly half a step: round half to even
        return (rng.randint(0, 1000) + 0.5) * f.scale + f.offset
    if r < 0.7:
        return rng.randint(math.ceil(lo), math.floor(hi)) if hi - lo < 1e15 else rng.getrandbits(63)
    if r < 0.75 and f.choices:
        return rng.choice([*f.choices.values(), "NO_SUCH_LABEL"])
    if r < 0.85:
        return rng.uniform(lo - 10.0, hi + 10.0)
    if r < 0.88:
        return math.nan
    if r < 0.9:
        return True
    return lo if rng.random() < 0.5 else hi


def _outcome(codec: MessageCodec, generic: bool, values: dict[str, Any], counter: int,
             clamp: bool) -> tuple[Any, Any]:
    stats = EncodeStats()
    try:
        if generic:
            data = codec._encode_generic(values, counter, clamp=clamp, stats=stats)
        else:
            data = codec.encode(values, counter, clamp=clamp, stats=stats)
    except EncodeError as exc:
        return "error", str(exc)
    return data, stats.clamped


def test_fast_encode_equals_generic_on_random_values(test_network: Network) -> None:
    rng = random.Random(5)
    for network in _networks(test_network):
        for _ in range(4000):
            codec = network[rng.choice(sorted(network.messages))]
            values = {f.name: _random_value(rng, codec, f.name) for f in codec.signal_fields}
            if values and rng.random() < 0.02:
                values.pop(rng.choice(sorted(values)))
            counter = rng.randint(0, 40)
            clamp = rng.random() < 0.5
            fast = _outcome(codec, False, values, counter, clamp)
            assert fast == _outcome(codec, True, values, counter, clamp), (codec.name, values)


def test_fast_decode_equals_generic_on_random_payloads(test_network: Network) -> None:
    rng = random.Random(6)
    for network in _networks(test_network):
        for codec in network.messages.values():
            for _ in range(500):
                data = rng.randbytes(codec.length + rng.choice([0, 0, 0, 1, 2]))
                fast = codec.decode(data)
                generic = codec._decode_generic(data)
                assert fast == generic
                assert [type(v) for v in fast.values()] == [type(v) for v in generic.values()]
                reference: Any = network.db.decode_message(codec.frame_id, data[: codec.length],
                                                           decode_choices=False)
                assert all(fast[k] == reference[k] for k in fast)
                # integers for integer scaling, as cantools, in both paths and both builds
                assert [type(v) for v in fast.values()] == [
                    int if codec.fields[k].integer_scaling else float for k in fast]
                assert codec.check(data[: codec.length]) == (
                    None if not codec.protected or data[codec.crc_index] == codec._crc_of(data)
                    else "crc")


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_test_dbc_against_cantools(test_network: Network, data: st.DataObject) -> None:
    name = data.draw(st.sampled_from(sorted(test_network.messages)))
    codec = test_network[name]
    values: dict[str, float] = {}
    for f in codec.signal_fields:
        assert f.minimum is not None and f.maximum is not None
        hi = min(f.maximum, 2.0**63)  # float(2**64 - 1) is 2**64, which does not fit
        values[f.name] = data.draw(st.floats(f.minimum, hi, allow_nan=False))
    counter = data.draw(st.integers(0, 15))
    payload = codec.encode(values, counter)
    assert payload == codec._encode_generic(values, counter)
    decoded = codec.decode(payload)
    reference: Any = test_network.db.decode_message(codec.frame_id, payload, decode_choices=False)
    for key, value in decoded.items():
        assert value == reference[key], key
    if codec.protected:
        assert reference["Counter"] == counter
        assert codec.check(payload) is None


def test_labels_encode_in_the_fast_path(test_network: Network) -> None:
    codec = test_network["MIX"]
    values: dict[str, float | str] = {"Small": -3.0, "Moto": 100.5, "MotoSigned": -7.25, "Mode": "FAULT",
                                      "Fine": 2.5}
    data = codec.encode(values, 7)
    assert data == codec._encode_generic(values, 7)
    assert codec.decode(data, choices=True)["Mode"] == "FAULT"
    assert codec.decode(data)["Small"] == -3
    with pytest.raises(EncodeError, match="not one of"):
        codec.encode({**values, "Mode": "SOMETIMES"})


def test_wide_signals_use_the_whole_payload(test_network: Network) -> None:
    for name, signal in (("WIDE", "Word"), ("WIDEB", "WordB")):
        codec = test_network[name]
        for word in (0, 1, 2**63, 2**64 - 2048):  # doubles: the codec encodes through float
            data = codec.encode({signal: word})
            assert codec.decode(data) == {signal: word}
            assert data == codec._encode_generic({signal: word})
