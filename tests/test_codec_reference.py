"""The runtime codec against an independent reference: cantools, byte for byte.

``canhil.codec`` compiles every message into shifts and masks of its own. Here
``cantools.database.Database.encode_message`` / ``decode_message`` are the
reference, on every message of ``dbc/canhil.dbc`` and on random DBC layouts
(generated DBC text: Intel and Motorola signals, signed and unsigned, 1 to 64
bits at any bit position, scales and offsets, classic and CAN FD lengths, with
and without the E2E fields). The E2E bytes are computed here from the profile
text of the README (a bitwise CRC-8 SAE J1850, not the codec's table), so the
codec's CRC is checked against the profile and not against itself.

A layout the codec does not support (multiplexed messages, IEEE float signals,
a CRC that does not fill a whole byte) must be refused with a
:class:`~canhil.errors.DbcError` that names the message, never mis-encoded.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import cantools
import pytest
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st

from canhil.codec import MessageCodec, Network
from canhil.errors import DbcError, EncodeError

NETWORK = Network()


# --- the E2E profile, from the README's text -------------------------------------------------


def profile_crc(data_id: int, payload: bytes, crc_index: int) -> int:
    """CRC-8 SAE J1850 (poly 0x1D, init 0xFF, final xor 0xFF), bit by bit, over the data id
    (low byte first) and every payload byte but the CRC byte, in ascending order."""
    crc = 0xFF
    for byte in [data_id & 0xFF, data_id >> 8, *(b for i, b in enumerate(payload) if i != crc_index)]:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


def test_profile_crc_check_value() -> None:
    """The README's check value: 0x4B for ASCII ``123456789`` (no data id: init folded in)."""
    crc = 0xFF
    for byte in b"123456789":
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    assert crc ^ 0xFF == 0x4B


def reference_encode(db: Any, codec: MessageCodec, values: dict[str, Any], counter: int) -> bytes:
    """What the codec must produce: cantools' bytes, with the profile's Counter and CRC."""
    full = dict(values)
    if codec.protected:
        full["Counter"] = counter % 16
        full["CRC"] = 0
    data = bytearray(db.encode_message(codec.frame_id, full, strict=True))
    if codec.protected:
        assert codec.data_id is not None
        data[codec.crc_index] = profile_crc(codec.data_id, bytes(data), codec.crc_index)
    return bytes(data)


def _outcome(fn: Any) -> Any:
    try:
        return fn()
    except (EncodeError, OverflowError, ValueError, cantools.database.EncodeError) as exc:
        return ("refused", type(exc).__name__)


def assert_encodes_like_cantools(db: Any, codec: MessageCodec, values: dict[str, Any], counter: int) -> None:
    ours = _outcome(lambda: codec.encode(values, counter))
    ref = _outcome(lambda: reference_encode(db, codec, values, counter))
    if isinstance(ref, bytes) and not isinstance(ours, bytes) and _beyond_range(codec, values):
        # cantools accepts a value up to 1e-6 steps beyond [minimum, maximum]; the codec keeps the
        # DBC range exactly (and clamps with clamp=True, to the same bytes as the bound)
        return
    if isinstance(ref, bytes):
        assert ours == ref, (codec.name, values, counter)
        # the general path (labels, clamping) gives the same bytes
        assert codec._encode_generic(values, counter) == ref
    else:
        # cantools refuses (out of range, does not fit): so must the codec, with its own error
        assert not isinstance(ours, bytes), (codec.name, values, ref)
        assert ours[1] == "EncodeError"


def _beyond_range(codec: MessageCodec, values: dict[str, Any]) -> bool:
    for name, value in values.items():
        f = codec.fields[name]
        if isinstance(value, str):
            continue
        if (f.minimum is not None and value < f.minimum) or (f.maximum is not None and value > f.maximum):
            return True
    return False


def same_value(ours: Any, ref: Any, wide: bool) -> bool:
    """Equal; for a scaled signal wider than a double's 53-bit mantissa, equal to within 2 ulp: its raw
    value has no exact float, and cantools scales it as an integer (``raw * 3`` exact, one rounding)
    where the codec scales the float (two roundings)."""
    if wide and isinstance(ours, float) and isinstance(ref, float):
        return math.isclose(ours, ref, rel_tol=2.0**-51, abs_tol=0.0)
    return bool(ours == ref)


def assert_decodes_like_cantools(db: Any, codec: MessageCodec, data: bytes) -> None:
    ref = db.decode_message(codec.frame_id, data[: codec.length], decode_choices=False, scaling=True)
    ours = codec.decode(data, e2e_fields=True)
    assert set(ours) == set(ref)
    wide = {sig.name for sig in db.get_message_by_frame_id(codec.frame_id).signals if sig.length > 53}
    for name, value in ours.items():
        assert same_value(value, ref[name], name in wide) and type(value) is type(ref[name]), (
            codec.name, name, value, ref[name])
    fast = codec.decode(data)
    assert set(fast) <= set(ref)
    for name, value in fast.items():
        assert same_value(value, ref[name], name in wide), (codec.name, name, value, ref[name])
    assert [type(v) for v in fast.values()] == [type(ref[k]) for k in fast]
    ref_labels = db.decode_message(codec.frame_id, data[: codec.length], decode_choices=True)
    labels = codec.decode(data, choices=True)
    for name, value in labels.items():
        if name in wide and isinstance(value, float) and isinstance(ref_labels[name], float):
            assert same_value(value, ref_labels[name], True), (codec.name, name)
        else:
            assert str(value) == str(ref_labels[name]), (codec.name, name)


# --- values of a message ---------------------------------------------------------------------


def _signal_value(draw: st.DrawFn, sig: Any) -> Any:
    """A physical value of a cantools signal: a float in range, a raw step, an integer, a label,
    or a value just outside the range (which both codecs must refuse)."""
    scale, offset = float(sig.scale), float(sig.offset)
    lo_raw = -(1 << (sig.length - 1)) if sig.is_signed else 0
    hi_raw = (1 << (sig.length - 1)) - 1 if sig.is_signed else (1 << sig.length) - 1
    lo = float(sig.minimum) if sig.minimum is not None else lo_raw * scale + offset
    hi = float(sig.maximum) if sig.maximum is not None else hi_raw * scale + offset
    kind = draw(st.sampled_from(["float", "float", "step", "half", "int", "label", "edge", "outside"]))
    if kind == "float":
        return draw(st.floats(lo, min(hi, 2.0**63), allow_nan=False, allow_infinity=False))
    if kind in ("step", "half"):
        raw = draw(st.integers(lo_raw, hi_raw))
        value = (raw + (0.5 if kind == "half" else 0.0)) * scale + offset
        assume(lo <= value <= hi)
        return value
    if kind == "int":
        int_lo, int_hi = math.ceil(lo), math.floor(hi)
        assume(int_lo <= int_hi)
        if scale == 1 and offset == 0:  # exact integers, up to the raw range (64-bit signals)
            int_lo, int_hi = max(int_lo, lo_raw), min(int_hi, hi_raw)
        return draw(st.integers(int_lo, int_hi))
    if kind == "label":
        assume(bool(sig.choices))
        return str(draw(st.sampled_from(sorted(sig.choices.values(), key=str))))
    if kind == "edge":
        return draw(st.sampled_from([lo, hi]))
    return draw(st.sampled_from([lo - abs(scale), hi + abs(scale), math.nan]))


@st.composite
def message_values(draw: st.DrawFn, codec: MessageCodec, message: Any) -> dict[str, Any]:
    return {s.name: _signal_value(draw, s) for s in message.signals if s.name in codec.signal_names}


# --- the project DBC -------------------------------------------------------------------------


@pytest.mark.parametrize("name", sorted(NETWORK.messages))
@settings(max_examples=150, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])
@given(data=st.data(), counter=st.integers(0, 40))
def test_project_message_encodes_like_cantools(name: str, data: st.DataObject, counter: int) -> None:
    codec = NETWORK[name]
    message = NETWORK.db.get_message_by_name(name)
    values = data.draw(message_values(codec, message))
    assert_encodes_like_cantools(NETWORK.db, codec, values, counter)


@pytest.mark.parametrize("name", sorted(NETWORK.messages))
@settings(max_examples=100, deadline=None)
@given(payload=st.binary(min_size=8, max_size=12))
def test_project_message_decodes_like_cantools(name: str, payload: bytes) -> None:
    codec = NETWORK[name]
    assert_decodes_like_cantools(NETWORK.db, codec, payload)
    good = codec.check(payload[: codec.length]) is None
    if codec.protected:
        assert good == (payload[0] == profile_crc(codec.data_id or 0, payload[:8], 0))
    else:  # a diagnostic frame (ISO-TP): no CRC, no counter; only its length is checked
        assert good
    # a frame longer than the DBC's DLC is decoded from its first bytes but fails the E2E check
    if len(payload) > codec.length:
        assert codec.check(payload) == "dlc"


def test_every_cyclic_project_message_is_protected_by_the_profile() -> None:
    for codec in NETWORK.messages.values():
        if codec.name.startswith("Diag_"):  # ISO-TP diagnostics: no E2E by design (ISO 15765-2 frames)
            assert not codec.protected and codec.data_id is None, codec.name
            continue
        assert codec.protected and codec.crc_index == 0 and codec.data_id is not None, codec.name


# --- random layouts --------------------------------------------------------------------------

FD_LENGTHS = [12, 16, 20, 24, 32, 48, 64]
SCALES = [1, 1, 2, 3, -1, -0.5, 0.5, 0.25, 0.1, 0.01, 0.001, 1e-4, 0.3, 7.5]
OFFSETS = [0, 0, 1, -1, 10, -40, 0.5, -273.15, 1000]


@dataclass
class SignalSpec:
    name: str
    start: int
    length: int
    little_endian: bool
    signed: bool
    scale: float
    offset: float
    minimum: float | None
    maximum: float | None

    def line(self) -> str:
        order = 1 if self.little_endian else 0
        sign = "-" if self.signed else "+"
        lo = 0 if self.minimum is None else self.minimum
        hi = 0 if self.maximum is None else self.maximum
        return (f' SG_ {self.name} : {self.start}|{self.length}@{order}{sign} ({self.scale!r},{self.offset!r}) '
                f'[{lo!r}|{hi!r}] "" B')


def _bits(little_endian: bool, start: int, length: int) -> set[tuple[int, int]] | None:
    """(byte, bit) cells of a signal, or None when it leaves an 64-byte payload."""
    if little_endian:
        cells = [(p // 8, p % 8) for p in range(start, start + length)]
    else:
        msb = 8 * (start // 8) + 7 - start % 8
        cells = [(q // 8, 7 - q % 8) for q in range(msb, msb + length)]
    return set(cells)


@st.composite
def layouts(draw: st.DrawFn, frame_id: int = 0x123) -> tuple[str, list[SignalSpec], bool]:
    """DBC text of one message with random signals (and maybe the E2E fields)."""
    length = draw(st.sampled_from([1, 2, 3, 4, 5, 6, 7, 8, 8, 8]) | st.sampled_from(FD_LENGTHS))
    nbits = 8 * length
    used: set[tuple[int, int]] = set()
    specs: list[SignalSpec] = []
    e2e = length >= 2 and draw(st.booleans())
    if e2e:
        crc_byte = draw(st.integers(0, length - 1))
        counter_byte = draw(st.integers(0, length - 1).filter(lambda b: b != crc_byte))
        counter_bit = draw(st.integers(0, 4))
        specs.append(SignalSpec("CRC", 8 * crc_byte, 8, True, False, 1, 0, 0, 255))
        specs.append(SignalSpec("Counter", 8 * counter_byte + counter_bit, 4, True, False, 1, 0, 0, 15))
        for s in specs:
            cells = _bits(True, s.start, s.length)
            assert cells is not None
            used |= cells
    for k in range(draw(st.integers(1, 6))):
        little = draw(st.booleans())
        sig_len = draw(st.integers(1, min(64, nbits)))
        start = draw(st.integers(0, nbits - 1))
        cells = _bits(little, start, sig_len)
        if cells is None or any(b >= length for b, _ in cells) or cells & used:
            continue
        signed = sig_len > 1 and draw(st.booleans())
        scale = draw(st.sampled_from(SCALES))
        offset = draw(st.sampled_from(OFFSETS))
        lo_raw = -(1 << (sig_len - 1)) if signed else 0
        hi_raw = (1 << (sig_len - 1)) - 1 if signed else (1 << sig_len) - 1
        if draw(st.booleans()):  # the whole raw range
            minimum, maximum = lo_raw * scale + offset, hi_raw * scale + offset
        else:  # a narrower range, as DBCs often give
            a, b = sorted(draw(st.lists(st.integers(lo_raw, hi_raw), min_size=2, max_size=2)))
            minimum, maximum = a * scale + offset, b * scale + offset
        minimum, maximum = sorted((float(round(minimum, 6)), float(round(maximum, 6))))
        if isinstance(scale, int) and isinstance(offset, int):
            minimum, maximum = float(math.ceil(minimum)), float(math.floor(maximum))
        if minimum > maximum:
            continue
        used |= cells
        specs.append(SignalSpec(f"S{k}", start, sig_len, little, signed, scale, offset, minimum, maximum))
    assume(any(s.name.startswith("S") for s in specs))
    data_id = draw(st.integers(0, 0xFFFF))
    lines = [
        'VERSION ""', "", "NS_ :", "", "BS_:", "", "BU_: A B", "",
        f"BO_ {frame_id} M: {length} A", *(s.line() for s in specs), "",
        'BA_DEF_ BO_  "E2E_DataID" INT 0 65535;',
        'BA_DEF_DEF_  "E2E_DataID" 0;',
    ]
    if e2e:
        lines.append(f'BA_ "E2E_DataID" BO_ {frame_id} {data_id};')
    if any(s.name.startswith("S") and s.length <= 8 for s in specs) and draw(st.booleans()):
        first = next(s for s in specs if s.name.startswith("S") and s.length <= 8)
        lo_raw = -(1 << (first.length - 1)) if first.signed else 0
        hi_raw = (1 << (first.length - 1)) - 1 if first.signed else (1 << first.length) - 1
        raws = sorted(set(draw(st.lists(st.integers(lo_raw, hi_raw), min_size=1, max_size=4))))
        lines.append(f"VAL_ {frame_id} {first.name} " + " ".join(f'{r} "L{r & 0xFF}"' for r in raws) + " ;")
    return "\n".join(lines) + "\n", specs, e2e


def _load_string(text: str) -> Any:
    db = cantools.database.load_string(text, database_format="dbc", strict=True)
    assert isinstance(db, cantools.database.can.Database)
    return db


def _load(text: str) -> tuple[Any, MessageCodec]:
    db = _load_string(text)
    return db, MessageCodec(db.messages[0])


@settings(max_examples=1500, deadline=None, suppress_health_check=[HealthCheck.filter_too_much,
                                                                     HealthCheck.too_slow])
@given(layout=layouts(), data=st.data(), counter=st.integers(0, 15))
def test_random_layout_encodes_like_cantools(layout: tuple[str, list[SignalSpec], bool], data: st.DataObject,
                                             counter: int) -> None:
    text, _, e2e = layout
    db, codec = _load(text)
    assert codec.protected == e2e
    message = db.messages[0]
    for _ in range(3):
        values = data.draw(message_values(codec, message))
        assert_encodes_like_cantools(db, codec, values, counter)


@settings(max_examples=1000, deadline=None, suppress_health_check=[HealthCheck.filter_too_much,
                                                                     HealthCheck.too_slow])
@given(layout=layouts(), data=st.data())
def test_random_layout_decodes_like_cantools(layout: tuple[str, list[SignalSpec], bool],
                                             data: st.DataObject) -> None:
    text, _, _ = layout
    db, codec = _load(text)
    for _ in range(3):
        payload = data.draw(st.binary(min_size=codec.length, max_size=codec.length + 2))
        assert_decodes_like_cantools(db, codec, payload)
        if codec.protected:
            assert codec.data_id is not None
            good = payload[codec.crc_index] == profile_crc(codec.data_id, payload[: codec.length], codec.crc_index)
            assert (codec.check(payload[: codec.length]) is None) == good


# --- layouts the codec refuses ---------------------------------------------------------------

_HEAD = 'VERSION ""\n\nNS_ :\n\nBS_:\n\nBU_: A B\n\n'
_E2E_ATTR = 'BA_DEF_ BO_  "E2E_DataID" INT 0 65535;\nBA_DEF_DEF_  "E2E_DataID" 0;\nBA_ "E2E_DataID" BO_ 291 7;\n'


@pytest.mark.parametrize(("body", "needle"), [
    (" SG_ Sel M : 0|4@1+ (1,0) [0|15] \"\" B\n SG_ A m0 : 8|8@1+ (1,0) [0|255] \"\" B\n",
     "multiplexed messages are not supported"),
    (" SG_ F : 0|32@1- (1,0) [0|0] \"\" B\n", "float signals are not supported"),
    (" SG_ CRC : 4|8@1+ (1,0) [0|255] \"\" B\n SG_ Counter : 12|4@1+ (1,0) [0|15] \"\" B\n",
     "CRC must fill one whole byte"),
    (" SG_ CRC : 0|8@1+ (1,0) [0|255] \"\" B\n SG_ Counter : 8|6@1+ (1,0) [0|63] \"\" B\n",
     "Counter must be a 4-bit Intel signal"),
])
def test_unsupported_layouts_are_refused_by_name(body: str, needle: str) -> None:
    text = _HEAD + "BO_ 291 Odd: 8 A\n" + body + "\n" + _E2E_ATTR
    if "F :" in body:
        text += "SIG_VALTYPE_ 291 F : 1;\n"
    db = _load_string(text)
    with pytest.raises(DbcError, match=needle) as info:
        MessageCodec(db.messages[0])
    assert "Odd" in str(info.value)


# --- identifiers -----------------------------------------------------------------------------


def test_standard_and_extended_ids_are_different_messages(tmp_path: Any) -> None:
    """0x100 standard and 0x100 extended are two messages; neither is looked up as the other."""
    text = (_HEAD + "BO_ 256 Std: 8 A\n SG_ X : 0|8@1+ (1,0) [0|255] \"\" B\n\n"
            f"BO_ {0x100 | 0x80000000} Ext: 8 A\n SG_ Y : 8|8@1+ (1,0) [0|255] \"\" B\n")
    path = tmp_path / "ids.dbc"
    path.write_text(text)
    net = Network(path)
    std, ext = net.lookup(0x100, False), net.lookup(0x100, True)
    assert std is not None and ext is not None
    assert (std.name, ext.name) == ("Std", "Ext")
    only_std = tmp_path / "std.dbc"
    only_std.write_text(_HEAD + "BO_ 256 Std: 8 A\n SG_ X : 0|8@1+ (1,0) [0|255] \"\" B\n")
    net = Network(only_std)
    assert net.lookup(0x100, True) is None and net.lookup(0x100, False) is not None
    # the project DBC is all standard ids: none of them is an extended id
    for codec in NETWORK.messages.values():
        assert NETWORK.lookup(codec.frame_id, True) is None
