"""Vectorized DBC decoding: every signal of a message for all its frames at once.

A :class:`MessagePlan` compiles one cantools message into numpy bit
operations. For a message of up to 8 bytes the payload rows are read as one
64-bit word, little-endian for Intel and big-endian for Motorola signals, so
a signal is ``(word >> shift) & mask``; longer (CAN FD) payloads are
assembled byte by byte. Sign extension, IEEE floats, scaling and value
tables then act on whole columns; multiplexed signals are decoded on the rows
whose multiplexer selects them, recursively.

The values are *identical* to cantools' ``decode_message``: the arithmetic
follows the Python types of cantools' conversion of each signal (an integer
scale and offset give exact integers, a float scale ``float(raw) * scale +
offset``, an integer product plus a float offset is added after the exact
product), and ``tests/test_tools_vdecode.py`` checks it with hypothesis over
random layouts.

:class:`Decoder` streams: it takes :class:`~tools.readers.FrameChunk` objects,
groups their frames by identifier and returns one :class:`DecodedBlock` per
message and chunk, recording unknown ids, short frames, error and remote
frames and unknown multiplexer values as problems.
"""

from __future__ import annotations

import fnmatch
from collections.abc import Iterable, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import Any

import numpy as np

from tools import problems as pk
from tools.problems import Problems
from tools.readers import FrameChunk

INT64_MIN = -(1 << 63)
INT64_MAX = (1 << 63) - 1
UINT64_MAX = (1 << 64) - 1

_U64 = np.uint64


@dataclass
class SignalPlan:
    """How one signal is cut out of the payload and scaled."""

    name: str
    unit: str
    little_endian: bool
    start: int
    length: int
    signed: bool
    is_float: bool
    conversion: str
    """``"identity"``, ``"integer"`` (exact int scale and offset) or ``"linear"``."""
    scale: Any
    offset: Any
    choices: dict[int, str] | None
    comment: str | None
    word_shift: int
    """Shift in the 64-bit word (payloads of up to 8 bytes)."""
    pieces: list[tuple[int, int]]
    """``(byte index, left shift)`` pairs for longer payloads (negative: right shift)."""
    is_multiplexer: bool = False

    @property
    def mask(self) -> int:
        return (1 << self.length) - 1

    def raw_range(self) -> tuple[int, int]:
        if self.signed:
            return -(1 << (self.length - 1)), (1 << (self.length - 1)) - 1
        return 0, self.mask

    # -- extraction ------------------------------------------------------------

    def extract(self, payload: np.ndarray, words: dict[str, np.ndarray]) -> np.ndarray:
        """Raw values (uint64) of the rows of ``payload`` (``(n, length)`` uint8)."""
        if "le" in words or "be" in words:
            word = words["le" if self.little_endian else "be"]
            raw = word >> _U64(self.word_shift) if self.word_shift else word.copy()
        else:
            raw = np.zeros(payload.shape[0], np.uint64)
            for byte_index, shift in self.pieces:
                col = payload[:, byte_index].astype(np.uint64)
                if shift >= 0:
                    raw |= col << _U64(shift)
                else:
                    raw |= col >> _U64(-shift)
        if self.length < 64:
            raw &= _U64(self.mask)
        return raw

    def raw_values(self, raw: np.ndarray) -> np.ndarray:
        """Raw as cantools unpacks it: int64 (signed), uint64, or float64 for float signals."""
        if self.is_float:
            if self.length == 32:
                return raw.astype(np.uint32).view(np.float32).astype(np.float64)
            if self.length == 64:
                return raw.view(np.float64)
            return raw.astype(np.uint16).view(np.float16).astype(np.float64)
        if self.signed:
            if self.length == 64:
                return raw.view(np.int64)
            sign = _U64(1 << (self.length - 1))
            return (raw ^ sign).view(np.int64) - np.int64(1 << (self.length - 1))
        if self.length < 64:
            return raw.view(np.int64)
        return raw

    def scaled(self, raw: np.ndarray) -> np.ndarray:
        """Physical values of raw values (from :meth:`raw_values`), as cantools computes them."""
        if self.conversion == "identity":
            return raw
        scale, offset = self.scale, self.offset
        if raw.dtype == np.float64:  # float signal: float arithmetic throughout
            return raw * float(scale) + float(offset)
        lo, hi = self.raw_range()
        if isinstance(scale, int) and not isinstance(scale, bool):
            products = (lo * scale, hi * scale)
            pmin, pmax = min(products), max(products)
            if isinstance(offset, int):
                vmin, vmax = pmin + offset, pmax + offset
                if INT64_MIN <= min(pmin, vmin) and max(pmax, vmax) <= INT64_MAX and hi <= INT64_MAX:
                    return raw.astype(np.int64) * np.int64(scale) + np.int64(offset)
                if 0 <= min(pmin, vmin) and max(pmax, vmax) <= UINT64_MAX and scale >= 0:
                    return raw.astype(np.uint64) * _U64(scale) + _U64(offset)
                return _object_array(raw) * scale + offset
            # exact integer product, then one rounding when the float offset is added
            if INT64_MIN <= pmin and pmax <= INT64_MAX and hi <= INT64_MAX:
                signed_product = raw.astype(np.int64) * np.int64(scale)
                return signed_product.astype(np.float64) + float(offset)
            if 0 <= pmin and pmax <= UINT64_MAX and scale >= 0:
                unsigned_product = raw.astype(np.uint64) * _U64(scale)
                return unsigned_product.astype(np.float64) + float(offset)
            exact = _object_array(raw) * scale
            return np.array([float(v) for v in exact], np.float64) + float(offset)
        # float scale: float(raw) * scale (+ offset, converted to float by Python if int)
        return raw.astype(np.float64) * float(scale) + float(offset)


def _object_array(raw: np.ndarray) -> np.ndarray:
    out = np.empty(raw.shape[0], object)
    out[:] = raw.tolist()
    return out


def _conversion_kind(signal: Any) -> tuple[str, Any, Any]:
    conv = signal.conversion
    base = getattr(conv, "_conversion", conv)
    kind = type(base).__name__
    if kind == "IdentityConversion":
        return "identity", 1, 0
    if kind == "LinearIntegerConversion":
        return "integer", base.scale, base.offset
    return "linear", base.scale, base.offset


def _plan_signal(signal: Any, length_bytes: int) -> SignalPlan:
    start, length = int(signal.start), int(signal.length)
    little = signal.byte_order == "little_endian"
    pieces: list[tuple[int, int]] = []
    if little:
        word_shift = start
        b0, b1 = start // 8, (start + length - 1) // 8
        for j in range(b0, b1 + 1):
            pieces.append((j, 8 * (j - b0) - start % 8))
    else:
        msb = 8 * (start // 8) + (7 - start % 8)
        lsb = msb + length - 1
        word_shift = 63 - lsb
        b0, b1 = msb // 8, lsb // 8
        for j in range(b0, b1 + 1):
            pieces.append((j, 8 * (b1 - j) - (7 - lsb % 8)))
    pieces = [(j, s) for j, s in pieces if -8 < s < 64]
    kind, scale, offset = _conversion_kind(signal)
    choices = {int(k): str(v) for k, v in signal.choices.items()} if signal.choices else None
    return SignalPlan(
        name=signal.name, unit=signal.unit or "", little_endian=little, start=start, length=length,
        signed=bool(signal.is_signed), is_float=bool(signal.is_float), conversion=kind,
        scale=scale, offset=offset, choices=choices, comment=signal.comment,
        word_shift=word_shift, pieces=pieces, is_multiplexer=bool(signal.is_multiplexer),
    )


@dataclass
class _Node:
    signals: list[SignalPlan]
    multiplexers: dict[str, dict[int, _Node]]


@dataclass
class Column:
    """The decoded values of one signal in a block of frames."""

    signal: SignalPlan
    values: np.ndarray
    """int64, uint64, float64 or (exact big integers) object; one per frame of the block."""
    present: np.ndarray | None = None
    """For multiplexed signals: which frames carry the signal (``None``: all)."""

    def labels(self) -> np.ndarray | None:
        """Value-table names (``""`` where the raw value has none), or ``None`` without a table."""
        return None if self.signal.choices is None else self._labels

    _labels: np.ndarray | None = None


@dataclass
class DecodedBlock:
    """The frames of one message in one chunk, decoded."""

    plan: MessagePlan
    timestamp: np.ndarray
    columns: dict[str, Column]
    rows: np.ndarray
    """Row of each frame in its chunk (to interleave messages in time order)."""
    where: np.ndarray

    @property
    def n(self) -> int:
        return int(self.timestamp.shape[0])


class MessagePlan:
    """One DBC message compiled for vectorized decoding.

    Parameters
    ----------
    message
        The cantools message.
    signals
        Names of the signals to output (default all); multiplexers are
        decoded anyway when a selected signal depends on them.
    choices
        Decode value-table names (as cantools' ``decode_choices``); it also
        decides, as in cantools, how a multiplexer with a value table selects.
    """

    def __init__(self, message: Any, signals: Iterable[str] | None = None, choices: bool = False) -> None:
        self.name: str = message.name
        self.frame_id: int = int(message.frame_id)
        self.is_extended: bool = bool(message.is_extended_frame)
        self.length: int = int(message.length)
        self.cycle_time_ms: float | None = float(message.cycle_time) if message.cycle_time else None
        self.choices = choices
        self.comment: str | None = message.comment
        self.senders: list[str] = list(message.senders)
        self.all_signals: list[SignalPlan] = [_plan_signal(s, self.length) for s in message.signals]
        by_name = {s.name: s for s in self.all_signals}
        self.output: list[str] = [s.name for s in self.all_signals] if signals is None else [
            s.name for s in self.all_signals if s.name in set(signals)]
        if message._codecs is None:
            message.refresh()
        self.tree = self._node(message._codecs, by_name)
        top = {s.name for s in self.tree.signals}
        self.multiplexed_names: set[str] = {s.name for s in self.all_signals} - top
        self.multiplexed = message.is_multiplexed()
        self._words = self.length <= 8

    def _node(self, codec: dict[str, Any], by_name: dict[str, SignalPlan]) -> _Node:
        muxes: dict[str, dict[int, _Node]] = {}
        for mux_name, branches in codec["multiplexers"].items():
            muxes[mux_name] = {int(k): self._node(v, by_name) for k, v in branches.items()}
        return _Node([by_name[s.name] for s in codec["signals"]], muxes)

    @property
    def signals(self) -> list[SignalPlan]:
        by_name = {s.name: s for s in self.all_signals}
        return [by_name[n] for n in self.output]

    def decode(self, payload: np.ndarray) -> tuple[dict[str, Column], np.ndarray]:
        """Decode ``(n, >= length)`` payload rows.

        Returns
        -------
        columns
            The output signals.
        bad_mux
            Boolean per row: a multiplexer value with no branch in the DBC
            (cantools raises ``DecodeError`` for such a frame); the caller
            drops those rows.
        """
        n = payload.shape[0]
        payload = payload[:, : self.length]
        words: dict[str, np.ndarray] = {}
        if self._words:
            padded = np.zeros((n, 8), np.uint8)
            padded[:, : self.length] = payload
            words["le"] = padded.view("<u8")[:, 0]
            words["be"] = padded.view(">u8")[:, 0].astype(np.uint64)
        out: dict[str, Column] = {}
        bad = np.zeros(n, bool)
        wanted = set(self.output)
        with np.errstate(over="ignore", invalid="ignore"):  # inf and NaN as Python's floats give them
            self._decode_node(self.tree, payload, words, np.arange(n), n, out, bad, wanted, top=True)
        ordered = {name: out[name] for name in self.output if name in out}
        for name in self.output:
            if name not in ordered:  # a multiplexed signal no frame of the block selected
                sp = next(s for s in self.all_signals if s.name == name)
                ordered[name] = Column(sp, np.zeros(n, np.float64), np.zeros(n, bool))
        return ordered, bad

    def _decode_node(self, node: _Node, payload: np.ndarray, words: dict[str, np.ndarray],
                     rows: np.ndarray, n: int, out: dict[str, Column], bad: np.ndarray,
                     wanted: set[str], top: bool) -> None:
        sub_words = words if top else {k: v[rows] for k, v in words.items()}
        sub_payload = payload if top or self._words else payload[rows]
        needed = [s for s in node.signals if s.name in wanted or s.name in node.multiplexers]
        scaled_of: dict[str, tuple[np.ndarray, np.ndarray]] = {}
        for sp in needed:
            raw = sp.raw_values(sp.extract(sub_payload, sub_words))
            values = sp.scaled(raw)
            scaled_of[sp.name] = (raw, values)
            if sp.name not in wanted:
                continue
            col = Column(sp, values) if top else _scatter(sp, values, rows, n, out.get(sp.name))
            if sp.choices is not None and self.choices:
                lab = _labels(sp, raw)
                if top:
                    col._labels = lab
                else:
                    full = col._labels if col._labels is not None else np.full(n, "", lab.dtype)
                    if full.dtype.itemsize < lab.dtype.itemsize:
                        full = full.astype(lab.dtype)
                    full[rows] = lab
                    col._labels = full
            out[sp.name] = col
        for mux_name, branches in node.multiplexers.items():
            raw, values = scaled_of[mux_name]
            sp = next(s for s in node.signals if s.name == mux_name)
            number = _mux_number(sp, raw, values, self.choices)
            known = np.zeros(rows.shape[0], bool)
            for mux_id, child in branches.items():
                sel = number == mux_id
                known |= sel
                if sel.any():
                    self._decode_node(child, payload, words, rows[sel], n, out, bad, wanted, top=False)
            bad[rows[~known]] = True


def _mux_number(sp: SignalPlan, raw: np.ndarray, values: np.ndarray, choices: bool) -> np.ndarray:
    """The multiplexer id cantools' ``_get_mux_number`` derives for each row."""
    if values.dtype == object:
        number = np.array([int(v) for v in values], object)
    elif values.dtype.kind == "f":
        with np.errstate(invalid="ignore"):
            number = np.where(np.isfinite(values), values, -1).astype(np.int64)
    else:
        number = values
    if choices and sp.choices:
        keys = np.array(sorted(sp.choices), dtype=np.int64)
        if raw.dtype.kind in "iu":
            labelled = np.isin(raw, keys)
            number = np.where(labelled, raw, number)
        else:
            with np.errstate(invalid="ignore"):
                as_int = np.where(np.isfinite(raw), raw, -1).astype(np.int64)
            number = np.where(np.isin(as_int, keys), as_int, number)
    return number


def _labels(sp: SignalPlan, raw: np.ndarray) -> np.ndarray:
    assert sp.choices is not None
    if raw.dtype.kind == "f":
        with np.errstate(invalid="ignore"):
            keys_of = np.where(np.isfinite(raw), np.trunc(raw), -1.5)
    else:
        keys_of = raw
    labels = np.array([""] + list(sp.choices.values()))
    keys = np.array(list(sp.choices.keys()), dtype=object if raw.dtype == object else np.float64)
    index = np.zeros(raw.shape[0], np.int64)
    for i, k in enumerate(keys.tolist()):
        index[keys_of == k] = i + 1
    return labels[index]


def _scatter(sp: SignalPlan, values: np.ndarray, rows: np.ndarray, n: int, prev: Column | None) -> Column:
    if prev is None:
        full = np.zeros(n, values.dtype)
        present = np.zeros(n, bool)
    else:
        full, present = prev.values, prev.present if prev.present is not None else np.ones(n, bool)
        if full.dtype != values.dtype:
            common = np.result_type(full.dtype, values.dtype)
            full = full.astype(common)
    full[rows] = values
    present[rows] = True
    col = Column(sp, full, present)
    if prev is not None:
        col._labels = prev._labels
    return col


def _match(name: str, patterns: Sequence[str] | None) -> bool:
    return patterns is None or any(fnmatch.fnmatchcase(name, p) for p in patterns)


def _key(arbitration_id: np.ndarray, is_extended: np.ndarray) -> np.ndarray:
    return arbitration_id.astype(np.uint32) | (is_extended.astype(np.uint32) << np.uint32(31))


def group_rows(key: np.ndarray, known: np.ndarray) -> tuple[np.ndarray, np.ndarray, list[int], list[int]]:
    """Rows grouped by key, each group in log order: ``(order, sorted keys, starts, ends)``.

    ``known`` (sorted) are the keys expected; the frames are sorted by their
    index among them with a stable radix sort, the unknown keys after them.
    """
    n = key.shape[0]
    if known.size and known.size < 65535:
        code = np.searchsorted(known, key)
        np.minimum(code, known.size - 1, out=code)
        code = np.where(known[code] == key, code, known.size).astype(np.uint16)
        order = np.argsort(code, kind="stable")
        unknown_at = int(np.searchsorted(code[order], known.size))
        if unknown_at < n:  # unknown ids: group them by key too
            tail = order[unknown_at:]
            order[unknown_at:] = tail[np.argsort(key[tail], kind="stable")]
    else:
        order = np.argsort(key, kind="stable")
    sorted_keys = key[order]
    bounds = np.flatnonzero(sorted_keys[1:] != sorted_keys[:-1]) + 1
    starts = [0, *bounds.tolist()]
    ends = [*bounds.tolist(), n]
    return order, sorted_keys, starts, ends


@dataclass
class DecodeCounts:
    frames: int = 0
    decoded: int = 0
    per_message: dict[str, int] = field(default_factory=dict)


class Decoder:
    """Decodes chunks of frames with a DBC database.

    Parameters
    ----------
    db
        A cantools CAN database.
    messages, signals
        Glob patterns (``fnmatch``, case-sensitive) of the messages and
        signals to decode; a signal pattern may be ``Message.Signal``.
    choices
        Value-table names instead of numbers (see :class:`MessagePlan`).
    """

    def __init__(self, db: Any, messages: Sequence[str] | None = None,
                 signals: Sequence[str] | None = None, choices: bool = False) -> None:
        self.db = db
        self.plans: dict[int, MessagePlan] = {}
        self.known: dict[int, str] = {}
        self.fd_messages: set[int] = set()
        """Keys of the DBC's CAN FD messages (an FD frame of any other message is not that message)."""
        self.counts = DecodeCounts()
        for m in db.messages:
            key = int(m.frame_id) | (1 << 31 if m.is_extended_frame else 0)
            self.known[key] = m.name
            if getattr(m, "is_fd", False):
                self.fd_messages.add(key)
            if not _match(m.name, messages):
                continue
            selected = [s.name for s in m.signals if signals is None or _match(s.name, signals)
                        or _match(f"{m.name}.{s.name}", signals)]
            if not selected:
                continue
            self.plans[key] = MessagePlan(m, selected, choices)
        self._sorted_keys = np.array(sorted(self.known), dtype=np.uint32)

    def decode(self, chunk: FrameChunk, problems: Problems, file: str) -> list[DecodedBlock]:
        """The blocks of the messages in ``chunk`` (in DBC order)."""
        self.counts.frames += chunk.n
        special = chunk.is_error | chunk.is_remote
        kind = chunk.where_kind
        if special.any():
            for mask, pkind, what in ((chunk.is_error, pk.ERROR_FRAME, "error frame"),
                                      (chunk.is_remote, pk.REMOTE_FRAME, "remote frame")):
                where = chunk.where[mask]
                if where.size:
                    ids = chunk.arbitration_id[mask]
                    problems.add_many(pkind, file, _wheres(kind, where, problems.max_shown),
                                      partial(_special_message, what, ids), count=int(where.size))
        key = _key(chunk.arbitration_id, chunk.is_extended)
        order, sorted_keys, starts, ends = group_rows(key, self._sorted_keys)
        blocks = []
        for s, e in zip(starts, ends, strict=True):
            if s == e:
                continue
            k = int(sorted_keys[s])
            rows = order[s:e]
            rows = rows[~special[rows]]
            if rows.size == 0:
                continue
            plan = self.plans.get(k)
            if plan is None:
                if k not in self.known:
                    ident = k & 0x1FFFFFFF
                    label = f"0x{ident:08X}" if k >> 31 else f"0x{ident:03X}"
                    where = chunk.where[rows]
                    problems.add_many(pk.UNKNOWN_ID, file, _wheres(kind, where, problems.max_shown),
                                      partial(_unknown_message, label), detail=label,
                                      count=int(rows.size))
                continue
            if k not in self.fd_messages:
                fd = chunk.is_fd[rows]
                if fd.any():
                    # a classic controller never receives an FD frame: same id, another frame format
                    where = chunk.where[rows[fd]]
                    problems.add_many(pk.FD_CLASSIC, file, _wheres(kind, where, problems.max_shown),
                                      partial(_fd_message, plan, chunk.length[rows[fd]]), detail=plan.name,
                                      count=int(fd.sum()))
                    rows = rows[~fd]
                    if rows.size == 0:
                        continue
            long = chunk.length[rows] > plan.length
            if long.any():
                # decoded from its first bytes, as cantools does (allow_excess), but never silently
                where = chunk.where[rows[long]]
                problems.add_many(pk.LONG, file, _wheres(kind, where, problems.max_shown),
                                  partial(_long_message, plan, chunk.length[rows[long]]), detail=plan.name,
                                  count=int(long.sum()))
            short = chunk.length[rows] < plan.length
            if short.any():
                where = chunk.where[rows[short]]
                lens = chunk.length[rows[short]]
                problems.add_many(pk.SHORT, file, _wheres(kind, where, problems.max_shown),
                                  partial(_short_message, plan, lens), detail=plan.name,
                                  count=int(short.sum()))
                rows = rows[~short]
                if rows.size == 0:
                    continue
            payload = chunk.data[rows, : plan.length]
            columns, bad = plan.decode(payload)
            if bad.any():
                where = chunk.where[rows[bad]]
                problems.add_many(pk.MUX, file, _wheres(kind, where, problems.max_shown),
                                  partial(_mux_message, plan), detail=plan.name, count=int(bad.sum()))
                keep = ~bad
                rows = rows[keep]
                columns = {name: _keep(col, keep) for name, col in columns.items()}
            self.counts.decoded += int(rows.size)
            self.counts.per_message[plan.name] = self.counts.per_message.get(plan.name, 0) + int(rows.size)
            blocks.append(DecodedBlock(plan, chunk.timestamp[rows], columns, rows, chunk.where[rows]))
        return blocks


def _wheres(kind: str, where: np.ndarray, n: int) -> list[str]:
    return [f"{kind} {w}" for w in where[:n].tolist()]


def _special_message(what: str, ids: np.ndarray, i: int) -> str:
    return f"{what} (id 0x{int(ids[i]):X}); not decoded"


def _unknown_message(label: str, i: int) -> str:
    return f"id {label} is not in the DBC; frame not decoded"


def _short_message(plan: MessagePlan, lengths: np.ndarray, i: int) -> str:
    return (f"{plan.name} (0x{plan.frame_id:X}) has {int(lengths[i])} data bytes, "
            f"the DBC says {plan.length}; frame not decoded")


def _long_message(plan: MessagePlan, lengths: np.ndarray, i: int) -> str:
    return (f"{plan.name} (0x{plan.frame_id:X}) has {int(lengths[i])} data bytes, "
            f"the DBC says {plan.length}; decoded from its first {plan.length}")


def _fd_message(plan: MessagePlan, lengths: np.ndarray, i: int) -> str:
    return (f"CAN FD frame ({int(lengths[i])} bytes) with the id of {plan.name} (0x{plan.frame_id:X}), "
            "a classic CAN message in the DBC; frame not decoded")


def _mux_message(plan: MessagePlan, i: int) -> str:
    return f"{plan.name}: multiplexer value has no signals in the DBC; frame not decoded"


def _keep(col: Column, keep: np.ndarray) -> Column:
    out = Column(col.signal, col.values[keep], None if col.present is None else col.present[keep])
    if col._labels is not None:
        out._labels = col._labels[keep]
    return out


def value_list(col: Column, choices: bool) -> list[Any]:
    """The column as Python values (labels where ``choices`` and a name exists; ``None`` if absent)."""
    values = col.values.tolist()
    labels = col.labels() if choices else None
    if labels is not None:
        values = [lab if lab else v for v, lab in zip(values, labels.tolist(), strict=True)]
    if col.present is not None:
        values = [v if p else None for v, p in zip(values, col.present.tolist(), strict=True)]
    return values
