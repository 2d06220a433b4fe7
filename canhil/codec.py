"""DBC codec with the canhil E2E profile.

:class:`Network` loads a DBC with cantools (strict checking) and compiles every
message into a :class:`MessageCodec`: a flat list of bit fields that encodes
and decodes with integer shifts, so the virtual-time loop does not pay for a
general-purpose codec on every frame. Values are the ones cantools computes
(``tests/test_codec.py`` checks them against ``cantools`` frame by frame).

E2E (see :mod:`canhil.e2e`): :meth:`MessageCodec.encode` fills ``Counter`` and
``CRC``; :meth:`MessageCodec.check` verifies DLC and CRC; :class:`RxMonitor`
adds counter continuity, timeouts after 3 cycle times and recovery.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Final

import cantools
import cantools.database

from canhil.e2e import COUNTER_MODULO, CRC8_BYTES, CRC8_INIT, CRC8_XOR_OUT, e2e_crc
from canhil.errors import DbcError, DecodeError, EncodeError

COUNTER_SIGNAL: Final = "Counter"
CRC_SIGNAL: Final = "CRC"
TIMEOUT_CYCLES: Final = 3
"""A message is timed out after this many cycle times without a valid frame."""
MAX_DELTA_COUNTER: Final = 3
"""The largest counter step a receiver accepts from one good frame to the next (AUTOSAR E2E's
``MaxDeltaCounter``): within the timeout (3 cycles) a sender of one frame per cycle can have lost at
most two frames, so a larger step is a wrong sequence (another sender, an injected or replayed frame),
not lost frames."""


@dataclass(frozen=True)
class SignalField:
    """Where one signal sits in the frame and how it scales.

    ``shift`` counts from the least significant bit of the payload read as a
    little-endian integer (Intel signals) or as a big-endian integer
    (Motorola signals), so extraction is ``(raw >> shift) & mask`` either way.
    """

    name: str
    little_endian: bool
    shift: int
    length: int
    signed: bool
    scale: float
    offset: float
    minimum: float | None
    maximum: float | None
    unit: str
    choices: Mapping[int, str] | None
    is_float: bool
    integer_scaling: bool

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1

    def raw_to_physical(self, raw: int) -> int | float:
        """``raw * scale + offset``; an integer under integer scaling, as cantools (``int | float``, not
        ``float``: compiled code would turn the integer into a float)."""
        if self.integer_scaling:
            return raw * int(self.scale) + int(self.offset)
        return raw * self.scale + self.offset


class _FastField:
    """One signal as the fast encode and decode paths use it (plain attributes, no properties)."""

    def __init__(self, f: SignalField, lo: float, hi: float, labels: dict[str, int], length_bytes: int) -> None:
        self.name = f.name
        first, last = f.shift // 8, (f.shift + f.length - 1) // 8
        self.bit = f.shift % 8
        """Shift of the signal's least significant bit within its bytes."""
        self.byte_order: list[int] = (list(range(last, first - 1, -1)) if f.little_endian else
                                      [length_bytes - 1 - k for k in range(last, first - 1, -1)])
        """Indices of the signal's payload bytes, most significant first."""
        self.little_endian = f.little_endian
        self.shift = f.shift
        self.mask = f.mask
        self.signed = f.signed
        self.sign_bit = f.length - 1
        self.wrap = 1 << f.length
        self.scale = f.scale
        self.offset = f.offset
        self.integer_scaling = f.integer_scaling
        self.int_scale = int(f.scale) if f.integer_scaling else 0
        self.int_offset = int(f.offset) if f.integer_scaling else 0
        self.lo = lo
        """Smallest value the fast path encodes (DBC minimum and raw range)."""
        self.hi = hi
        self.labels = labels
        """Value-table label -> raw value (the first raw value of a repeated label, as ``_raw``)."""


def _shift_of(signal: Any, length_bytes: int) -> int:
    if signal.byte_order == "little_endian":
        return int(signal.start)
    # Motorola: start is the MSB in DBC "sawtooth" numbering
    msb_pos = 8 * (signal.start // 8) + (7 - signal.start % 8)
    lsb_pos = msb_pos + signal.length - 1
    return 8 * length_bytes - 1 - lsb_pos


def _field(signal: Any, length_bytes: int) -> SignalField:
    choices = None
    if signal.choices:
        choices = {int(k): str(v) for k, v in signal.choices.items()}
    scale = float(signal.scale)
    offset = float(signal.offset)
    return SignalField(
        name=signal.name,
        little_endian=signal.byte_order == "little_endian",
        shift=_shift_of(signal, length_bytes),
        length=int(signal.length),
        signed=bool(signal.is_signed),
        scale=scale,
        offset=offset,
        minimum=None if signal.minimum is None else float(signal.minimum),
        maximum=None if signal.maximum is None else float(signal.maximum),
        unit=signal.unit or "",
        choices=choices,
        is_float=bool(signal.is_float),
        integer_scaling=scale.is_integer() and offset.is_integer() and not signal.is_float,
    )


@dataclass
class EncodeStats:
    """Counts of values clamped to their DBC range, per ``(message, signal)``."""

    clamped: dict[tuple[str, str], int] = field(default_factory=dict)

    def count(self, message: str, signal: str) -> None:
        key = (message, signal)
        self.clamped[key] = self.clamped.get(key, 0) + 1

    @property
    def total(self) -> int:
        return sum(self.clamped.values())


class MessageCodec:
    """Encoder and decoder of one DBC message, with E2E fields.

    Parameters
    ----------
    message
        The cantools message.
    """

    def __init__(self, message: Any) -> None:
        self.name: str = message.name
        self.frame_id: int = message.frame_id
        self.is_extended: bool = bool(message.is_extended_frame)
        self.length: int = int(message.length)
        self.senders: list[str] = list(message.senders)
        self.cycle_time_ns: int | None = (
            int(message.cycle_time) * 1_000_000 if message.cycle_time else None
        )
        if message.is_multiplexed():
            raise DbcError(
                f"message {self.name}: multiplexed messages are not supported by the runtime codec"
            )
        floats = [s.name for s in message.signals if s.is_float]
        if floats:
            raise DbcError(
                f"message {self.name}: signal {floats[0]} is an IEEE float; float signals are not "
                "supported by the runtime codec"
            )
        fields = [_field(s, self.length) for s in message.signals]
        self.fields: dict[str, SignalField] = {f.name: f for f in fields}
        attrs = message.dbc.attributes if message.dbc is not None else {}
        data_id = attrs.get("E2E_DataID")
        self.data_id: int | None = int(data_id.value) if data_id is not None else None
        crc = self.fields.get(CRC_SIGNAL)
        counter = self.fields.get(COUNTER_SIGNAL)
        self.protected = crc is not None and counter is not None and self.data_id is not None
        self.crc_index = -1
        self._counter_field = counter
        if self.protected:
            assert crc is not None
            if crc.length != 8 or not crc.little_endian or crc.shift % 8:
                raise DbcError(f"message {self.name}: CRC must fill one whole byte")
            self.crc_index = crc.shift // 8
        self.signal_fields: list[SignalField] = [
            f for f in fields if f.name not in (CRC_SIGNAL, COUNTER_SIGNAL)
        ] if self.protected else fields
        self._needs_big = any(not f.little_endian for f in fields)
        self._needs_little = any(f.little_endian for f in fields)
        if self.protected:
            assert counter is not None
            if counter.length != 4 or not counter.little_endian or counter.shift % 8 > 4:
                raise DbcError(f"message {self.name}: Counter must be a 4-bit Intel signal within one byte")
        self.counter_byte = counter.shift // 8 if counter is not None else 0
        self.counter_bit = counter.shift % 8 if counter is not None else 0
        self._layout()

    # -- fast paths -----------------------------------------------------------

    def _layout(self) -> None:
        """Precompute the per-signal layout the fast paths walk (compiled with the bench core).

        The arithmetic is the general path's (and cantools'): ``round((value -
        offset) / scale)`` to encode, ``raw * scale + offset`` to decode. The
        encoder's fast path takes in-range numbers and labels; anything else
        (out-of-range values, NaN, missing signals, unknown labels) goes to
        :meth:`_encode_generic`, which clamps, counts or raises.
        """
        fast: list[_FastField] = []
        self._encode_fast_ok = True
        for f in self.signal_fields:
            lo = f.minimum if f.minimum is not None else -math.inf
            hi = f.maximum if f.maximum is not None else math.inf
            if f.signed:
                lo = max(lo, f.offset + f.scale * -(1 << (f.length - 1)) if f.scale > 0 else lo)
                hi = min(hi, f.offset + f.scale * ((1 << (f.length - 1)) - 1) if f.scale > 0 else hi)
            elif f.scale > 0:
                lo = max(lo, f.offset)
                hi = min(hi, f.offset + f.scale * f.mask)
            if not f.scale > 0 or f.is_float or f.length > 52:
                # beyond 52 bits the float bounds round past the raw range: the general path checks
                self._encode_fast_ok = False
            labels: dict[str, int] = {}
            if f.choices is not None:
                for raw_choice, label in f.choices.items():
                    labels.setdefault(label, raw_choice & f.mask)
            fast.append(_FastField(f, float(lo), float(hi), labels, self.length))
        self._fast_fields: list[_FastField] = fast
        # a signal spanning more than 7 bytes would leave the machine-word integers of compiled code
        self._wide = any(len(f.byte_order) > 7 for f in fast)
        cf = self._counter_field
        self._counter_shift = cf.shift if self.protected and cf is not None else -1
        self._crc_start = 0
        self._crc_shift = 8 * self.crc_index if self.protected else 0
        self._crc_clear = ~(0xFF << self._crc_shift) if self.protected else -1
        if self.protected:
            assert self.data_id is not None
            self._crc_start = CRC8_BYTES[CRC8_BYTES[CRC8_INIT ^ (self.data_id & 0xFF)] ^ ((self.data_id >> 8) & 0xFF)]

    def _encode_fast(
        self, values: Mapping[str, float | str], counter: int, clamp: bool, stats: EncodeStats | None,
    ) -> bytes:
        if not self._encode_fast_ok:
            return self._encode_generic(values, counter, clamp=clamp, stats=stats)
        little = 0
        big = 0
        for f in self._fast_fields:
            try:
                v: Any = values[f.name]
            except KeyError:
                return self._encode_generic(values, counter, clamp=clamp, stats=stats)
            raw: int
            if type(v) is float:
                x: float = v
                if not (f.lo <= x <= f.hi):
                    return self._encode_generic(values, counter, clamp=clamp, stats=stats)
                # round(q), half to even, without calling the builtin (q is finite here)
                q = (x - f.offset) / f.scale
                raw = math.floor(q)
                d = q - raw
                if d > 0.5 or (d == 0.5 and raw & 1):
                    raw += 1
            elif isinstance(v, str):
                code = f.labels.get(v)
                if code is None:
                    return self._encode_generic(values, counter, clamp=clamp, stats=stats)
                raw = code
            else:  # int, bool, numpy scalars: Python's own arithmetic on the object
                try:
                    if not (f.lo <= v <= f.hi):
                        return self._encode_generic(values, counter, clamp=clamp, stats=stats)
                    raw = round((v - f.offset) / f.scale)
                except (TypeError, ValueError, OverflowError):
                    return self._encode_generic(values, counter, clamp=clamp, stats=stats)
            if f.little_endian:
                little |= (raw & f.mask) << f.shift
            else:
                big |= (raw & f.mask) << f.shift
        if self._counter_shift >= 0:
            little |= (counter & 15) << self._counter_shift
        n = self.length
        if big:
            # a big-endian signal's bits in the little-endian reading of the same bytes
            little |= int.from_bytes(big.to_bytes(n, "big"), "little")
        if not self.protected:
            return little.to_bytes(n, "little")
        little &= self._crc_clear
        crc = self._crc_of(little.to_bytes(n, "little"))
        return (little | crc << self._crc_shift).to_bytes(n, "little")

    def _crc_of(self, data: bytes) -> int:
        """E2E CRC of the first ``length`` bytes of ``data`` (skipping the CRC byte)."""
        table = CRC8_BYTES
        c = self._crc_start
        skip = self.crc_index
        for i in range(self.length):
            if i != skip:
                c = table[c ^ data[i]]
        return c ^ CRC8_XOR_OUT

    def _decode_fast(self, data: bytes) -> dict[str, Any]:
        n = self.length
        if len(data) < n:
            return self._decode_generic(data)
        x = y = 0
        if self._wide:
            payload = data if len(data) == n else data[:n]
            x = int.from_bytes(payload, "little") if self._needs_little else 0
            y = int.from_bytes(payload, "big") if self._needs_big else 0
        out: dict[str, Any] = {}
        for f in self._fast_fields:
            if self._wide:
                r = ((x if f.little_endian else y) >> f.shift) & f.mask
            else:
                # the signal's bytes, most significant first, then shift and mask
                acc = 0
                for i in f.byte_order:
                    acc = acc << 8 | data[i]
                r = (acc >> f.bit) & f.mask
            if f.signed and r >> f.sign_bit:
                r -= f.wrap
            if f.integer_scaling:
                out[f.name] = r * f.int_scale + f.int_offset
            else:
                out[f.name] = r * f.scale + f.offset
        return out

    def encode(
        self, values: Mapping[str, float | str], counter: int = 0, *, clamp: bool = False,
        stats: EncodeStats | None = None,
    ) -> bytes:
        """Encode physical values into a payload, filling ``Counter`` and ``CRC``.

        Parameters
        ----------
        values
            Physical value (or value-table label) of every application signal.
        counter
            Alive counter for this frame (taken modulo 16).
        clamp
            Clamp out-of-range values to the DBC range (and count them in
            ``stats``) instead of raising :class:`EncodeError`.
        """
        return self._encode_fast(values, counter, clamp, stats)

    def decode(self, data: bytes, *, choices: bool = False, e2e_fields: bool = False) -> dict[str, Any]:
        """Physical values of the application signals in ``data`` (labels with ``choices``).

        Raises :class:`DecodeError` when ``data`` is shorter than the message.
        """
        if choices or e2e_fields:
            return self._decode_generic(data, choices=choices, e2e_fields=e2e_fields)
        return self._decode_fast(data)

    @property
    def signal_names(self) -> list[str]:
        """Names of the application signals (without ``Counter`` and ``CRC``)."""
        return [f.name for f in self.signal_fields]

    # -- encoding -----------------------------------------------------------

    def _raw(self, f: SignalField, value: int | float | str, clamp: bool, stats: EncodeStats | None) -> int:
        """Raw value of one signal (cantools' ``numeric_scaled_to_raw`` and range check).

        Integers stay exact under integer scaling (64-bit signals, as cantools'
        integer conversion); a number whose raw value is in the value table is
        valid outside the DBC range (cantools skips the range check for it:
        "SNA" codes); other values outside ``[minimum, maximum]`` raise or clamp.
        """
        if isinstance(value, str):
            if f.choices is None:
                raise EncodeError(f"{self.name}.{f.name}: text value {value!r} but no value table")
            for raw_choice, label in f.choices.items():
                if label == value:
                    return raw_choice & f.mask
            raise EncodeError(
                f"{self.name}.{f.name}: {value!r} is not one of {sorted(f.choices.values())}"
            )
        number: int | float
        if f.integer_scaling and isinstance(value, int):
            number = int(value)
        else:
            number = float(value)
            if math.isnan(number):
                raise EncodeError(f"{self.name}.{f.name}: value is NaN")
        if f.choices is not None and math.isfinite(number):
            raw_choice = self._quantize(f, number)
            if raw_choice in f.choices:
                return raw_choice & f.mask
        lo, hi = f.minimum, f.maximum
        if lo is not None and number < lo:
            if not clamp:
                raise EncodeError(
                    f"{self.name}.{f.name}: {number!r} is below the minimum {lo!r}{f.unit and ' ' + f.unit}"
                )
            number = lo
            if stats is not None:
                stats.count(self.name, f.name)
        elif hi is not None and number > hi:
            if not clamp:
                raise EncodeError(
                    f"{self.name}.{f.name}: {number!r} is above the maximum {hi!r}{f.unit and ' ' + f.unit}"
                )
            number = hi
            if stats is not None:
                stats.count(self.name, f.name)
        if math.isinf(number):
            raise EncodeError(f"{self.name}.{f.name}: value is {number!r}")
        return self._fit(f, self._quantize(f, number), number, clamp, stats)

    @staticmethod
    def _quantize(f: SignalField, number: int | float) -> int:
        """``round((number - offset) / scale)``, exact for integers under integer scaling."""
        if f.integer_scaling and isinstance(number, int):
            q, r = divmod(number - int(f.offset), int(f.scale))
            return q if r == 0 else round((number - int(f.offset)) / int(f.scale))
        return round((number - f.offset) / f.scale)

    def _fit(self, f: SignalField, raw: int, value: int | float, clamp: bool, stats: EncodeStats | None) -> int:
        """``raw`` within the signal's bits (clamped with ``clamp``, else an :class:`EncodeError`)."""
        if f.signed:
            lo_raw, hi_raw = -(1 << (f.length - 1)), (1 << (f.length - 1)) - 1
        else:
            lo_raw, hi_raw = 0, f.mask
        if raw < lo_raw or raw > hi_raw:
            if not clamp:
                raise EncodeError(
                    f"{self.name}.{f.name}: {value!r} does not fit in {f.length} bits"
                )
            raw = min(max(raw, lo_raw), hi_raw)
            if stats is not None:
                stats.count(self.name, f.name)
        return raw & f.mask

    def _encode_generic(
        self, values: Mapping[str, float | str], counter: int = 0, *, clamp: bool = False,
        stats: EncodeStats | None = None,
    ) -> bytes:
        """The general path of :meth:`encode`: labels, clamping, errors.

        The generated fast path handles in-range numbers and hands anything
        else (labels, out-of-range values, missing signals) to this one.
        """
        little = 0
        big = 0
        for f in self.signal_fields:
            try:
                value = values[f.name]
            except KeyError:
                raise EncodeError(f"{self.name}: no value for signal {f.name}") from None
            raw = self._raw(f, value, clamp, stats)
            if f.little_endian:
                little |= raw << f.shift
            else:
                big |= raw << f.shift
        if self.protected:
            cf = self._counter_field
            assert cf is not None
            little |= (counter % COUNTER_MODULO) << cf.shift
        data = bytearray(little.to_bytes(self.length, "little"))
        if big:
            for i, b in enumerate(big.to_bytes(self.length, "big")):
                data[i] |= b
        if self.protected:
            assert self.data_id is not None
            data[self.crc_index] = e2e_crc(self.data_id, data, self.crc_index)
        return bytes(data)

    # -- decoding -----------------------------------------------------------

    def _decode_generic(self, data: bytes, *, choices: bool = False, e2e_fields: bool = False) -> dict[str, Any]:
        """Physical values of the signals in ``data``.

        Raises :class:`DecodeError` when ``data`` is shorter than the message.
        """
        if len(data) < self.length:
            raise DecodeError(
                f"{self.name} (0x{self.frame_id:X}): {len(data)} data bytes, DBC says {self.length}"
            )
        payload = data[: self.length]
        little = int.from_bytes(payload, "little") if self._needs_little else 0
        big = int.from_bytes(payload, "big") if self._needs_big else 0
        out: dict[str, Any] = {}
        fields = self.fields.values() if e2e_fields or not self.protected else self.signal_fields
        for f in fields:
            raw = ((little if f.little_endian else big) >> f.shift) & f.mask
            if f.signed and raw >> (f.length - 1):
                raw -= 1 << f.length
            if choices and f.choices is not None and raw in f.choices:
                out[f.name] = f.choices[raw]
            else:
                out[f.name] = f.raw_to_physical(raw)
        return out

    def counter_of(self, data: bytes) -> int:
        cf = self._counter_field
        if cf is None:
            return 0
        return (data[cf.shift // 8] >> (cf.shift % 8)) & cf.mask if cf.shift % 8 + cf.length <= 8 \
            else (int.from_bytes(data, "little") >> cf.shift) & cf.mask

    def check(self, data: bytes) -> str | None:
        """E2E check of one frame: ``None`` if good, else ``"dlc"`` or ``"crc"``."""
        if len(data) != self.length:
            return "dlc"
        if self.protected and data[self.crc_index] != self._crc_of(data):
            return "crc"
        return None


class Network:
    """The CAN network of a DBC file: message codecs by name and by id.

    Parameters
    ----------
    dbc
        Path of the DBC file; defaults to the project's ``dbc/canhil.dbc``.
    """

    def __init__(self, dbc: str | Path | None = None) -> None:
        if dbc is None:
            from dbc import DBC_PATH

            dbc = DBC_PATH
        self.path = Path(dbc)
        if not self.path.is_file():
            raise DbcError(f"{self.path}: no such DBC file")
        try:
            db = cantools.database.load_file(str(self.path), strict=True)
        except Exception as exc:  # cantools raises several types for a bad file
            raise DbcError(f"{self.path}: cannot load DBC: {exc}") from exc
        if not isinstance(db, cantools.database.can.Database):
            raise DbcError(f"{self.path}: not a CAN database")
        self.db: cantools.database.can.Database = db
        self.messages: dict[str, MessageCodec] = {}
        self.by_id: dict[tuple[int, bool], MessageCodec] = {}
        for m in self.db.messages:
            codec = MessageCodec(m)
            self.messages[codec.name] = codec
            self.by_id[(codec.frame_id, codec.is_extended)] = codec
        bitrate = self.db.dbc.attributes.get("Baudrate") if self.db.dbc is not None else None
        self.bitrate: int = int(bitrate.value) if bitrate is not None else 500_000

    def __getitem__(self, name: str) -> MessageCodec:
        try:
            return self.messages[name]
        except KeyError:
            raise DbcError(f"{self.path.name}: no message named {name!r}") from None

    def lookup(self, frame_id: int, is_extended: bool = False) -> MessageCodec | None:
        """Codec of an identifier, or ``None`` for an id the DBC does not define."""
        return self.by_id.get((frame_id, is_extended))

    def sent_by(self, node: str) -> list[MessageCodec]:
        return [m for m in self.messages.values() if node in m.senders]


_DEFAULT: Network | None = None


def default_network() -> Network:
    """The project DBC, loaded once per process."""
    global _DEFAULT
    if _DEFAULT is None:
        _DEFAULT = Network()
    return _DEFAULT


class Reception:
    """Result of receiving one frame of a known message.

    A plain class rather than a dataclass (one is built per frame; compiled, its
    constructor is native). Equality and ``repr`` are a dataclass's.
    """

    __slots__ = ("message", "t_ns", "values", "error", "lost")

    def __init__(self, message: str, t_ns: int, values: dict[str, Any], error: str | None, lost: int = 0) -> None:
        self.message = message
        self.t_ns = t_ns
        self.values = values
        self.error = error
        """``None`` for a good frame, else ``"dlc"``, ``"crc"``, ``"counter_repeated"`` or ``"counter_jump"``."""
        self.lost = lost
        """Frames lost before this one, from a skipped counter (the frame itself is good)."""

    @property
    def ok(self) -> bool:
        return self.error is None

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Reception):
            return NotImplemented
        return (self.message, self.t_ns, self.values, self.error, self.lost) == (
            other.message, other.t_ns, other.values, other.error, other.lost)

    __hash__ = None  # type: ignore[assignment]  # mutable, as a dataclass with eq

    def __repr__(self) -> str:
        return (f"Reception(message={self.message!r}, t_ns={self.t_ns!r}, values={self.values!r}, "
                f"error={self.error!r}, lost={self.lost!r})")


class RxMonitor:
    """Receive-side E2E and timeout state of one message.

    A frame is *good* when its DLC and CRC are right and its counter is new.
    A repeated counter (stale data) makes the frame bad; a counter that skipped
    one or two values is counted as an error (frames were lost) but the frame's
    values are used, as AUTOSAR's "OK, some lost"; a step larger than
    :data:`MAX_DELTA_COUNTER` is a wrong sequence: the frame is rejected and the
    counter resynchronises to it. The first frame, and the first after a
    timeout, only resynchronise the counter. The message is *valid* at time ``t``
    when at least ``recovery_frames`` consecutive good frames have arrived
    since the last bad one and the last good frame is no older than
    ``TIMEOUT_CYCLES`` cycle times.

    Parameters
    ----------
    codec
        The message.
    timeout_ns
        Override of the timeout (default ``TIMEOUT_CYCLES`` × DBC cycle time).
    recovery_frames
        Consecutive good frames needed to become valid again.
    """

    def __init__(self, codec: MessageCodec, timeout_ns: int | None = None, recovery_frames: int = 2) -> None:
        self.codec = codec
        cycle = codec.cycle_time_ns
        self.timeout_ns: int | None = timeout_ns if timeout_ns is not None else (
            TIMEOUT_CYCLES * cycle if cycle else None
        )
        self.recovery_frames = max(1, recovery_frames)
        self.last_counter: int | None = None
        self.last_good_ns: int | None = None
        self.last_rx_ns: int | None = None
        self.good_streak = 0
        self.values: dict[str, Any] = {}
        self.frames = 0
        self.errors: dict[str, int] = {"dlc": 0, "crc": 0, "counter_repeated": 0, "counter_skipped": 0,
                                       "counter_jump": 0}
        self.rejected = 0
        """Frames rejected so far (DLC, CRC, repeated counter): a receiver that looks only now and
        then sees from this that a bad frame came, even when good frames have restored validity since."""
        self.timeouts = 0
        self._timed_out = False

    def receive(self, t_ns: int, data: bytes) -> Reception:
        """Check one frame and update the state; returns what was received."""
        codec = self.codec
        self.frames += 1
        if not self._timed_out and self.last_good_ns is not None and self.timeout_ns is not None \
                and t_ns - self.last_good_ns > self.timeout_ns:
            self._note_timeout(t_ns)
        error = codec.check(data)
        lost = 0
        if error is not None:
            self.errors[error] += 1
            self.rejected += 1
            self.good_streak = 0
            self.last_rx_ns = t_ns
            return Reception(codec.name, t_ns, {}, error, 0)
        values = codec._decode_fast(data)
        if codec.protected:
            counter = (data[codec.counter_byte] >> codec.counter_bit) & 15
            last = self.last_counter
            self.last_counter = counter
            if last is not None and not self._timed_out:
                delta = (counter - last) & 15
                if delta == 0:
                    self.errors["counter_repeated"] += 1
                    self.rejected += 1
                    self.good_streak = 0
                    self.last_rx_ns = t_ns
                    return Reception(codec.name, t_ns, values, "counter_repeated", 0)
                if delta > MAX_DELTA_COUNTER:
                    # a wrong sequence: rejected, and the next frame is judged against this one
                    self.errors["counter_jump"] += 1
                    self.rejected += 1
                    self.good_streak = 0
                    self.last_rx_ns = t_ns
                    return Reception(codec.name, t_ns, values, "counter_jump", 0)
                if delta != 1:
                    # frames were lost but this one is intact and new
                    # (AUTOSAR's "OK, some lost"): counted, values used
                    self.errors["counter_skipped"] += 1
                    lost = delta - 1
        self.last_rx_ns = t_ns
        self.good_streak += 1
        self.last_good_ns = t_ns
        self.values = values
        self._timed_out = False
        return Reception(codec.name, t_ns, values, None, lost)

    def _note_timeout(self, t_ns: int) -> None:
        if not self._timed_out and self.last_good_ns is not None and self.is_timed_out(t_ns):
            self._timed_out = True
            self.timeouts += 1
            self.good_streak = 0

    def is_timed_out(self, t_ns: int) -> bool:
        """True when no good frame arrived for the timeout (or none ever)."""
        if self.last_good_ns is None:
            return True
        return self.timeout_ns is not None and t_ns - self.last_good_ns > self.timeout_ns

    def is_valid(self, t_ns: int) -> bool:
        """True when the latest values may be used at time ``t_ns``."""
        if self.is_timed_out(t_ns):
            self._note_timeout(t_ns)
            return False
        return self.good_streak >= self.recovery_frames

    @property
    def error_count(self) -> int:
        return sum(self.errors.values())


def encode_all(network: Network, frames: Iterable[tuple[str, Mapping[str, float | str], int]]) -> list[bytes]:
    """Encode ``(message, values, counter)`` triples (a convenience for tests and tools)."""
    return [network[name].encode(values, counter) for name, values, counter in frames]
