"""Log statistics: periods, cycle-time checks, E2E errors and bus load.

:class:`LogStats` takes the chunks of a log (:mod:`tools.readers`) and keeps,
per DBC message:

* the count and the periods between consecutive frames (mean, p50, p99,
  max, jitter = standard deviation of the period);
* cycle-time violations, a period longer than ``violation_factor`` (1.5) ×
  the DBC ``GenMsgCycleTime``, as CANoe's cycle-time check, and timeouts, a
  period longer than ``timeout_factor`` (3) × the cycle time;
* the canhil E2E profile (:mod:`canhil.e2e`): DLC mismatches, CRC errors
  (CRC-8 SAE J1850 over the data id and the payload), and the alive counter
  checked between consecutive frames whose CRC is good, expecting one step
  per frame sent in between (so a corrupted frame costs one CRC error, not
  also a counter error). A step of 0 is a *repeated counter*; a larger step
  than expected means frames were *lost* (counted); after a timeout the
  counter only resynchronises, as :class:`canhil.codec.RxMonitor` does;
* *late frames*: cycle-time violations that lost frames do not explain (the
  counter stepped by one across the gap).

The bus load counts each frame's exact length on the wire, stuff bits
included (:func:`frame_lengths`, the same numbers as
:func:`canhil.frames.frame_length_bits`), at ``bitrate``: per window
``[t0 + k w, t0 + (k + 1) w)`` from the first frame's time ``t0``, the bits
of the frames stamped in it over ``w × bitrate`` (a last window the log ends
inside is marked partial and left out of the window mean and max), and over
the whole log, the bits over the time from the first to the last frame.
Everything is computed on whole columns, chunk by chunk, with the state of
each message carried from one chunk to the next.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from canhil.e2e import COUNTER_MODULO, CRC8_INIT, CRC8_TABLE, CRC8_XOR_OUT
from canhil.frames import CRC15_TABLE, ERROR_FRAME_BITS, INTERMISSION_BITS, STUFF_TABLE, TAIL_BITS
from tools.readers import FrameChunk
from tools.vdecode import MessagePlan

DEFAULT_BITRATE = 500_000
VIOLATION_FACTOR = 1.5
TIMEOUT_FACTOR = 3.0
DEFAULT_WINDOW_S = 1.0

# --- exact frame lengths, vectorized ------------------------------------------


_CRC15 = np.array(CRC15_TABLE, np.uint16)
_STUFF_NEXT = np.array([state for state, _ in STUFF_TABLE], np.uint8)
_STUFF_COUNT = np.array([count for _, count in STUFF_TABLE], np.uint8)



def _crc_bits(crc: np.ndarray, bits: np.ndarray) -> np.ndarray:
    nxt = (bits ^ (crc >> 14)) & 1
    return ((crc << 1) & 0x7FFF) ^ (nxt * 0x4599)


def _stuff_bits(state: np.ndarray, count: np.ndarray, bits: np.ndarray) -> None:
    """Advance the stuffing state by one bit per row (in place)."""
    rb = state >> 3
    rn = state & 7
    same = bits == rb
    rn = np.where(same, rn + 1, 1)
    hit = rn == 5
    count += hit
    rb = np.where(hit, 1 - bits, bits)
    rn = np.where(hit, 1, rn)
    state[:] = (rb << 3) | rn


def _lengths_group(arbitration_id: np.ndarray, extended: bool, remote: np.ndarray, dlc: np.ndarray,
                   data: np.ndarray, n_data: int) -> np.ndarray:
    """Stuffed lengths of frames of one format and data size (``data``: (n, >= n_data))."""
    n = arbitration_id.shape[0]
    ident = arbitration_id.astype(np.int64)
    rtr = remote.astype(np.int64)
    if extended:
        header = (ident >> 18) << 2 | 0b11
        header = (header << 18) | (ident & 0x3FFFF)
        header = (header << 3) | (rtr << 2)
        header = (header << 4) | dlc.astype(np.int64)
        nbits, lead = 39, 7
        head_bytes = [(header >> s) & 0xFF for s in (24, 16, 8, 0)]
    else:
        header = (ident << 3) | (rtr << 2)
        header = (header << 4) | dlc.astype(np.int64)
        nbits, lead = 19, 3
        head_bytes = [(header >> s) & 0xFF for s in (8, 0)]
    nbits += 8 * n_data
    crc = np.zeros(n, np.int64)
    state = np.full(n, 0b1000, np.int64)
    count = np.zeros(n, np.int64)
    for i in range(lead):
        bit = (header >> (nbits - 8 * n_data - 1 - i)) & 1
        crc = _crc_bits(crc, bit)
        _stuff_bits(state, count, bit)
    stream = head_bytes + [data[:, j].astype(np.int64) for j in range(n_data)]
    for byte in stream:
        crc = ((crc << 8) & 0x7FFF) ^ _CRC15[((crc >> 7) ^ byte) & 0xFF]
        index = state * 256 + byte
        count += _STUFF_COUNT[index]
        state = _STUFF_NEXT[index].astype(np.int64)
    # the 15 CRC bits: one byte through the table, then 7 bits
    top = crc >> 7
    index = state * 256 + top
    count += _STUFF_COUNT[index]
    state = _STUFF_NEXT[index].astype(np.int64)
    for i in range(7):
        _stuff_bits(state, count, (crc >> (6 - i)) & 1)
    return nbits + 15 + count + TAIL_BITS + INTERMISSION_BITS


def frame_lengths(chunk: FrameChunk) -> np.ndarray:
    """Length on the wire of every frame of ``chunk``, in bits, intermission included.

    Classic frames: exact, with their own stuff bits (the value of
    :func:`canhil.frames.frame_length_bits`). Error frames count the error
    flag and delimiter plus intermission (``ERROR_FRAME_BITS + 3``; where in
    the destroyed frame the error struck is not in a log). CAN FD frames are
    estimated without stuff bits at the arbitration bit rate.
    """
    n = chunk.n
    out = np.zeros(n, np.int64)
    classic = ~chunk.is_error & ~chunk.is_fd
    n_data = np.where(chunk.is_remote, 0, np.minimum(chunk.dlc, 8)).astype(np.int64)
    n_data = np.minimum(n_data, chunk.length.astype(np.int64))
    for ext in (False, True):
        sel_fmt = classic & (chunk.is_extended == ext)
        if not sel_fmt.any():
            continue
        for nd in np.unique(n_data[sel_fmt]).tolist():
            rows = np.flatnonzero(sel_fmt & (n_data == nd))
            out[rows] = _lengths_group(
                chunk.arbitration_id[rows], ext, chunk.is_remote[rows],
                np.minimum(chunk.dlc[rows], 15), chunk.data[rows], int(nd))
    err = chunk.is_error
    out[err] = ERROR_FRAME_BITS + INTERMISSION_BITS
    fd = chunk.is_fd & ~err
    if fd.any():
        header = np.where(chunk.is_extended[fd], 1 + 29 + 2 + 3 + 4 + 4, 1 + 11 + 1 + 3 + 4 + 4)
        nbytes = chunk.length[fd].astype(np.int64)
        crc = np.where(nbytes > 16, 21, 17) + 4
        out[fd] = header + 8 * nbytes + crc + TAIL_BITS + INTERMISSION_BITS
    return out


# --- E2E ------------------------------------------------------------------------

_CRC8 = np.array(CRC8_TABLE, np.uint8)


@dataclass
class E2EProfile:
    """Where a message keeps its E2E fields (the canhil profile)."""

    data_id: int
    crc_index: int
    counter: Any  # a SignalPlan

    def crc(self, payload: np.ndarray) -> np.ndarray:
        c = CRC8_TABLE[CRC8_INIT ^ (self.data_id & 0xFF)]
        c = CRC8_TABLE[c ^ ((self.data_id >> 8) & 0xFF)]
        crc = np.full(payload.shape[0], c, np.uint8)
        for i in range(payload.shape[1]):
            if i != self.crc_index:
                crc = _CRC8[crc ^ payload[:, i]]
        return crc ^ np.uint8(CRC8_XOR_OUT)


def e2e_profile(message: Any, plan: MessagePlan) -> E2EProfile | None:
    """The message's E2E fields, or ``None`` if it is not protected (as :class:`MessageCodec`)."""
    names = {s.name: s for s in plan.all_signals}
    crc, counter = names.get("CRC"), names.get("Counter")
    attrs = message.dbc.attributes if message.dbc is not None else {}
    data_id = attrs.get("E2E_DataID")
    if crc is None or counter is None or data_id is None:
        return None
    if crc.length != 8 or not crc.little_endian or crc.start % 8 or crc.start // 8 >= plan.length:
        return None
    return E2EProfile(int(data_id.value), crc.start // 8, counter)


# --- the statistics --------------------------------------------------------------


@dataclass
class _MessageState:
    plan: MessagePlan
    e2e: E2EProfile | None
    count: int = 0
    periods: list[np.ndarray] = field(default_factory=list)
    last_t: float | None = None
    dlc_mismatch: int = 0
    crc_errors: int = 0
    repeated: int = 0
    skipped: int = 0
    lost: int = 0
    late: int = 0
    violations: int = 0
    timeouts: int = 0
    last_good_counter: int | None = None
    last_good_index: int = 0
    timeout_since_good: bool = False
    first_where: dict[str, list[int]] = field(default_factory=dict)

    def note(self, kind: str, where: np.ndarray, limit: int = 5) -> None:
        got = self.first_where.setdefault(kind, [])
        if len(got) < limit:
            got.extend(where[: limit - len(got)].tolist())


class LogStats:
    """Accumulates the statistics of a log, chunk by chunk.

    Parameters
    ----------
    db
        The cantools database.
    bitrate
        Bus bit rate for the load, bit/s.
    window_s
        Bus load window, seconds.
    violation_factor, timeout_factor
        A period above ``factor`` × the DBC cycle time is a violation /
        timeout.
    messages
        Only these message names (default all).
    """

    def __init__(self, db: Any, bitrate: int = DEFAULT_BITRATE, window_s: float = DEFAULT_WINDOW_S,
                 violation_factor: float = VIOLATION_FACTOR, timeout_factor: float = TIMEOUT_FACTOR,
                 messages: Sequence[str] | None = None) -> None:
        if bitrate <= 0:
            raise ValueError(f"bitrate must be positive, got {bitrate}")
        if window_s <= 0:
            raise ValueError(f"window must be positive, got {window_s}")
        self.bitrate = bitrate
        self.window_s = window_s
        self.violation_factor = violation_factor
        self.timeout_factor = timeout_factor
        self.states: dict[int, _MessageState] = {}
        self.known: set[int] = set()
        self.classic: dict[int, str] = {}
        """Names of the DBC's classic CAN messages by key: an FD frame with their id is not them."""
        for m in db.messages:
            key = int(m.frame_id) | (1 << 31 if m.is_extended_frame else 0)
            self.known.add(key)
            if not getattr(m, "is_fd", False):
                self.classic[key] = m.name
            if messages is not None and m.name not in messages:
                continue
            plan = MessagePlan(m)
            self.states[key] = _MessageState(plan, e2e_profile(m, plan))
        self.frames = 0
        self.error_frames = 0
        self.remote_frames = 0
        self.unknown: dict[int, int] = {}
        self.fd_of_classic: dict[str, int] = {}
        """CAN FD frames with the id of a classic message, per message (left out of its statistics)."""
        self.first_t: float | None = None
        self.last_t: float | None = None
        self.total_bits = 0
        self.window_bits: dict[int, int] = {}
        self.where_kind = "line"

    # -- accumulation ---------------------------------------------------------------

    def add(self, chunk: FrameChunk) -> None:
        """Account for one chunk (chunks in log order)."""
        n = chunk.n
        if not n:
            return
        self.frames += n
        self.where_kind = chunk.where_kind
        ts = chunk.timestamp
        if self.first_t is None:
            self.first_t = float(ts[0])
        self.last_t = float(ts[-1]) if self.last_t is None else max(self.last_t, float(ts[-1]))
        bits = frame_lengths(chunk)
        self.total_bits += int(bits.sum())
        window = np.floor((ts - self.first_t) / self.window_s).astype(np.int64)
        lo = int(window.min())
        per = np.bincount(window - lo, weights=bits)
        for i in np.flatnonzero(per).tolist():
            self.window_bits[lo + i] = self.window_bits.get(lo + i, 0) + int(per[i])
        self.error_frames += int(chunk.is_error.sum())
        self.remote_frames += int((chunk.is_remote & ~chunk.is_error).sum())
        data_frames = ~chunk.is_error & ~chunk.is_remote
        key = (chunk.arbitration_id.astype(np.uint32)
               | (chunk.is_extended.astype(np.uint32) << np.uint32(31)))
        key = np.where(data_frames, key, np.uint32(0xFFFFFFFF))
        if chunk.is_fd.any():
            for i in np.flatnonzero(chunk.is_fd & data_frames).tolist():
                name = self.classic.get(int(key[i]))
                if name is not None:
                    self.fd_of_classic[name] = self.fd_of_classic.get(name, 0) + 1
                    key[i] = np.uint32(0xFFFFFFFF)
        order = np.argsort(key, kind="stable")
        sk = key[order]
        bounds = np.flatnonzero(np.diff(sk)) + 1
        starts = np.concatenate([[0], bounds]).tolist()
        ends = np.concatenate([bounds, [n]]).tolist()
        for s, e in zip(starts, ends, strict=True):
            k = int(sk[s])
            if k == 0xFFFFFFFF:
                continue
            state = self.states.get(k)
            if state is None:
                if k not in self.known:
                    self.unknown[k] = self.unknown.get(k, 0) + (e - s)
                continue
            self._message(state, chunk, order[s:e])

    def _message(self, st: _MessageState, chunk: FrameChunk, rows: np.ndarray) -> None:
        plan = st.plan
        ts = chunk.timestamp[rows]
        m = rows.shape[0]
        index0 = st.count
        st.count += m
        prev = np.empty(m)
        prev[0] = ts[0] if st.last_t is None else st.last_t
        prev[1:] = ts[:-1]
        periods = ts - prev
        if st.last_t is None:
            periods = periods[1:]
            first_has_period = False
        else:
            first_has_period = True
        st.last_t = float(ts[-1])
        st.periods.append(periods)
        # period flags aligned with frames (frame i closes the gap before it)
        violation = np.zeros(m, bool)
        timeout = np.zeros(m, bool)
        if plan.cycle_time_ms:
            cycle = plan.cycle_time_ms * 1e-3
            per_frame = np.concatenate([[0.0], periods]) if not first_has_period else periods
            violation = per_frame > self.violation_factor * cycle
            timeout = per_frame > self.timeout_factor * cycle
            st.violations += int(violation.sum())
            st.timeouts += int(timeout.sum())
            st.note("violation", chunk.where[rows[violation]])
            st.note("timeout", chunk.where[rows[timeout]])
        length_ok = chunk.length[rows] == plan.length
        st.dlc_mismatch += int((~length_ok).sum())
        st.note("dlc", chunk.where[rows[~length_ok]])
        e2e = st.e2e
        explained = np.zeros(m, bool)
        if e2e is not None:
            good = length_ok.copy()
            ok_rows = np.flatnonzero(length_ok)
            if ok_rows.size:
                payload = chunk.data[rows[ok_rows], : plan.length]
                crc_ok = e2e.crc(payload) == payload[:, e2e.crc_index]
                bad_crc = ok_rows[~crc_ok]
                good[bad_crc] = False
                st.crc_errors += int(bad_crc.size)
                st.note("crc", chunk.where[rows[bad_crc]])
                gidx = ok_rows[crc_ok]
                if gidx.size:
                    sp = e2e.counter
                    words: dict[str, np.ndarray] = {}
                    good_payload = payload[crc_ok]
                    if plan.length <= 8:
                        padded = np.zeros((gidx.size, 8), np.uint8)
                        padded[:, : plan.length] = good_payload
                        words = {"le": padded.view("<u8")[:, 0],
                                 "be": padded.view(">u8")[:, 0].astype(np.uint64)}
                    counters = sp.extract(good_payload, words).astype(np.int64)
                    self._counters(st, chunk, rows, gidx, counters, timeout, index0, explained)
            if m:
                # a timeout anywhere after the last good frame resyncs the counter
                last_good = np.flatnonzero(good)
                tail_from = int(last_good[-1]) + 1 if last_good.size else 0
                if last_good.size:
                    st.timeout_since_good = bool(timeout[tail_from:].any())
                else:
                    st.timeout_since_good = st.timeout_since_good or bool(timeout.any())
        late = violation & ~timeout & ~explained
        st.late += int(late.sum())
        st.note("late", chunk.where[rows[late]])

    def _counters(self, st: _MessageState, chunk: FrameChunk, rows: np.ndarray, gidx: np.ndarray,
                  counters: np.ndarray, timeout: np.ndarray, index0: int, explained: np.ndarray) -> None:
        modulo = COUNTER_MODULO
        pos = index0 + gidx  # frame number of each good frame within the message
        prev_counter = np.empty(gidx.size, np.int64)
        prev_pos = np.empty(gidx.size, np.int64)
        prev_counter[1:] = counters[:-1]
        prev_pos[1:] = pos[:-1]
        has_prev = np.ones(gidx.size, bool)
        if st.last_good_counter is None:
            has_prev[0] = False
            prev_counter[0] = 0
            prev_pos[0] = pos[0]
        else:
            prev_counter[0] = st.last_good_counter
            prev_pos[0] = st.last_good_index
        # a timeout between the previous good frame and this one: resynchronise only
        tcum = np.cumsum(timeout)
        tbefore = np.concatenate([[0], tcum])  # timeouts among frames [0, i)
        upto = tcum[gidx]  # timeouts among frames [0, gidx]
        prev_local = np.empty(gidx.size, np.int64)
        prev_local[1:] = gidx[:-1]
        prev_local[0] = -1
        since = upto - tbefore[prev_local + 1]
        resync = since > 0
        if st.timeout_since_good:
            resync[0] = True
        check = has_prev & ~resync
        expected = (pos - prev_pos) % modulo
        delta = (counters - prev_counter) % modulo
        repeated = check & (delta == 0) & (expected != 0)
        skipped = check & (delta != expected) & ~repeated
        st.repeated += int(repeated.sum())
        st.skipped += int(skipped.sum())
        st.lost += int(((delta - expected) % modulo)[skipped].sum())
        st.note("repeated", chunk.where[rows[gidx[repeated]]])
        st.note("lost", chunk.where[rows[gidx[skipped]]])
        # a gap explained by lost frames is not a late frame
        explained[gidx[skipped]] = True
        st.last_good_counter = int(counters[-1])
        st.last_good_index = int(pos[-1])

    # -- results ---------------------------------------------------------------------

    def result(self) -> dict[str, Any]:
        """Everything as a JSON-ready dict (times in milliseconds, loads as fractions)."""
        messages = []
        for st in self.states.values():
            if not st.count:
                continue
            plan = st.plan
            periods = np.concatenate(st.periods) if st.periods else np.zeros(0)
            entry: dict[str, Any] = {
                "message": plan.name, "id": plan.frame_id, "extended": plan.is_extended,
                "count": st.count, "cycle_ms": plan.cycle_time_ms,
            }
            if periods.size:
                ms = periods * 1e3
                entry.update({
                    "period_mean_ms": float(ms.mean()), "period_p50_ms": float(np.percentile(ms, 50)),
                    "period_p99_ms": float(np.percentile(ms, 99)), "period_max_ms": float(ms.max()),
                    "jitter_ms": float(ms.std()),
                })
            else:
                entry.update({k: None for k in ("period_mean_ms", "period_p50_ms", "period_p99_ms",
                                                "period_max_ms", "jitter_ms")})
            entry.update({
                "cycle_violations": st.violations, "timeouts": st.timeouts, "late_frames": st.late,
                "dlc_mismatches": st.dlc_mismatch, "e2e": st.e2e is not None,
                "crc_errors": st.crc_errors, "counter_repeated": st.repeated,
                "counter_jumps": st.skipped, "lost_frames": st.lost,
                "first": {k: v for k, v in st.first_where.items() if v},
            })
            messages.append(entry)
        duration = (self.last_t - self.first_t) if self.first_t is not None and self.last_t is not None \
            else 0.0
        windows = []
        if self.window_bits:
            last = max(self.window_bits)
            for w in range(min(self.window_bits), last + 1):
                bits = self.window_bits.get(w, 0)
                start = w * self.window_s
                partial = w == last and duration - start < self.window_s * (1 - 1e-9)
                windows.append({"start_s": start, "bits": bits,
                                "load": bits / (self.window_s * self.bitrate), "partial": partial})
        complete = [w["load"] for w in windows if not w["partial"]]
        full = complete if complete else [w["load"] for w in windows]
        return {
            "frames": self.frames, "error_frames": self.error_frames, "remote_frames": self.remote_frames,
            "fd_frames_of_classic_messages": dict(sorted(self.fd_of_classic.items())),
            "unknown_ids": {(f"0x{k & 0x1FFFFFFF:08X}" if k >> 31 else f"0x{k:03X}"): v
                            for k, v in sorted(self.unknown.items())},
            "start": self.first_t, "duration_s": duration,
            "bus": {
                "bitrate": self.bitrate, "window_s": self.window_s, "total_bits": self.total_bits,
                "load_mean": (self.total_bits / (duration * self.bitrate)) if duration > 0 else None,
                "load_window_mean": float(np.mean(full)) if full else None,
                "load_window_max": float(np.max(full)) if full else None,
                "windows": windows,
            },
            "messages": messages, "where_kind": self.where_kind,
            "violation_factor": self.violation_factor, "timeout_factor": self.timeout_factor,
        }


def _fmt(v: float | None, digits: int = 3) -> str:
    return "-" if v is None or (isinstance(v, float) and math.isnan(v)) else f"{v:.{digits}f}"


def format_report(res: dict[str, Any]) -> str:
    """The statistics as a readable table."""
    lines = []
    bus = res["bus"]
    lines.append(f"{res['frames']} frames over {res['duration_s']:.3f} s; "
                 f"{res['error_frames']} error frames, {res['remote_frames']} remote frames")
    load_mean = bus["load_mean"]
    lines.append(f"bus load at {bus['bitrate']} bit/s: mean {_fmt(None if load_mean is None else 100 * load_mean, 2)} %"
                 f", per {bus['window_s']:g} s window mean "
                 f"{_fmt(None if bus['load_window_mean'] is None else 100 * bus['load_window_mean'], 2)} %"
                 f", max {_fmt(None if bus['load_window_max'] is None else 100 * bus['load_window_max'], 2)} %")
    head = ("message", "id", "count", "cycle", "mean", "p50", "p99", "max", "jitter", "viol", "tmo",
            "late", "dlc", "crc", "rep", "lost")
    rows = [head]
    for m in res["messages"]:
        rows.append((
            m["message"], f"0x{m['id']:X}", str(m["count"]), _fmt(m["cycle_ms"], 0),
            _fmt(m["period_mean_ms"]), _fmt(m["period_p50_ms"]), _fmt(m["period_p99_ms"]),
            _fmt(m["period_max_ms"]), _fmt(m["jitter_ms"]), str(m["cycle_violations"]),
            str(m["timeouts"]), str(m["late_frames"]), str(m["dlc_mismatches"]),
            str(m["crc_errors"]) if m["e2e"] else "-", str(m["counter_repeated"]) if m["e2e"] else "-",
            str(m["lost_frames"]) if m["e2e"] else "-",
        ))
    widths = [max(len(r[i]) for r in rows) for i in range(len(head))]
    for r in rows:
        lines.append("  ".join(c.ljust(w) if i == 0 else c.rjust(w) for i, (c, w) in enumerate(
            zip(r, widths, strict=True))))
    lines.append("(periods and jitter in ms; viol: period > "
                 f"{res['violation_factor']:g} x cycle, tmo: > {res['timeout_factor']:g} x cycle, "
                 "late: violations not explained by lost frames, rep: repeated counters, "
                 "lost: frames missing by the counter)")
    names = {"violation": "cycle-time violation", "timeout": "timeout", "late": "late frame",
             "dlc": "DLC mismatch", "crc": "CRC error", "repeated": "repeated counter",
             "lost": "counter jump (frames lost)"}
    for m in res["messages"]:
        first = m.get("first") or {}
        found = [f"{names[k]} at {res.get('where_kind', 'line')} {', '.join(map(str, v))}"
                 for k, v in first.items() if k in names and v]
        if found:
            lines.append(f"{m['message']}: " + "; ".join(found))
    if res["fd_frames_of_classic_messages"]:
        lines.append("CAN FD frames with the id of a classic message (not counted as it): "
                     + ", ".join(f"{k} ({v})" for k, v in res["fd_frames_of_classic_messages"].items()))
    if res["unknown_ids"]:
        lines.append("unknown ids: " + ", ".join(f"{k} ({v})" for k, v in res["unknown_ids"].items()))
    return "\n".join(lines)
