"""The monitor's state: live statistics, ring buffers of signals and bus load, the ECU's state.

:class:`MonitorCore` is fed batches of frames (:class:`tools.readers.FrameChunk`; :func:`chunk_from_messages`
turns received ``can.Message`` objects into one) and never grows without bound:

* every plotted signal keeps its last :data:`SIGNAL_POINTS` samples in a :class:`Ring` (two float64
  columns: 32,768 x 16 bytes = 512 KiB a signal, about 33 s of a 1 ms message, 5.5 min of a 10 ms one);
* the bus load is kept per :data:`LOAD_BIN_S` bin of bus time, the last :data:`LOAD_POINTS` bins
  (5 minutes);
* the message table is :class:`tools.stats.LogStats` (the code of ``canhil stats``: count, period and
  jitter, cycle-time violations, timeouts, CRC and counter errors, lost frames), whose period history is cut
  to the last :data:`PERIOD_HISTORY` periods of each message (so p50/p99/jitter are over those) and whose
  load windows to the last :data:`LOAD_POINTS`;
* the ECU's state is the last ``ECU_Status`` frame decoded, plus the last :data:`EVENT_HISTORY` changes of
  its mode, controller and fault flags; DTCs come from the ReadDTCInformation responses seen on the bus
  (the monitor listens, it never sends), reassembled from the last :data:`DIAG_FRAMES` diagnostic frames.

The batch work is whole-column numpy (decode, statistics, frame lengths); only the per-batch bookkeeping
is Python.
"""

from __future__ import annotations

import fnmatch
import math
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

SIGNAL_POINTS = 1 << 15
"""Samples kept per plotted signal."""
LOAD_BIN_S = 0.1
"""Bus load bin, seconds of bus time."""
LOAD_POINTS = 3000
"""Bus load bins kept (5 minutes at 0.1 s)."""
PERIOD_HISTORY = 2000
"""Periods per message kept for the table's p50, p99 and jitter."""
EVENT_HISTORY = 200
"""ECU state changes kept."""
DIAG_FRAMES = 2000
"""Diagnostic frames kept for reassembling the UDS messages."""
PUSH_POINTS_PER_S = 250.0
"""A signal streams to the page at most this many points per second of bus time (every k-th sample)."""

ECU_STATUS = "ECU_Status"
ECU_FLAGS = ("FaultTimeout", "FaultCrc", "FaultCounter", "FaultPlausibility")
ECU_FIELDS = ("Mode", "Controller", *ECU_FLAGS, "LoopOverruns")

DEFAULT_PANELS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("ETC: setpoint vs throttle angle", ("Driver_Cmd.ThrottleSetpoint", "ETC_Sensor.ThrottlePosition")),
    ("ETC: motor voltage", ("ETC_Cmd.MotorVoltage",)),
    ("PTA: setpoint vs throttle angle", ("Driver_Cmd.ThrottleSetpoint", "PTA_Sensor.ThrottleAngle")),
    ("PTA: valve state", ("PTA_ValveCmd.Valve",)),
    ("Traction: tire force vs TireForceMax", ("Plant_Truth.TireForce", "Plant_Truth.TireForceMax",
                                              "ECU_Estimates.TireForceEstimate")),
    ("Traction: spark torque multiplier", ("Spark_Cmd.SparkTorqueMultiplier",)),
)
"""The panels of the page without ``--signals``: one loop each; a panel shows once its anchor
(:data:`DEFAULT_ANCHORS`) has frames."""
DEFAULT_ANCHORS = {
    "ETC: setpoint vs throttle angle": "ETC_Sensor.ThrottlePosition",
    "PTA: setpoint vs throttle angle": "PTA_Sensor.ThrottleAngle",
    "Traction: tire force vs TireForceMax": "Plant_Truth.TireForceMax",
}
"""A panel whose signals other loops send too (the setpoint, the ECU's estimates) shows only once this
signal, the loop's own, has frames; any other panel once any of its signals has."""


class Ring:
    """The last ``capacity`` ``(t, value)`` samples, appended in batches."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self.t = np.full(capacity, np.nan)  # written now: the memory is taken at the start, not as it fills
        self.v = np.full(capacity, np.nan)
        self.written = 0
        """Samples appended in all (the ring holds the last ``min(written, capacity)``)."""

    def __len__(self) -> int:
        return min(self.written, self.capacity)

    def extend(self, t: np.ndarray, v: np.ndarray) -> None:
        n = t.shape[0]
        if n > self.capacity:
            t, v = t[-self.capacity:], v[-self.capacity:]
            self.written += n - self.capacity
            n = self.capacity
        if n:
            idx0 = self.written % self.capacity
            end = idx0 + n
            if end <= self.capacity:
                self.t[idx0:end], self.v[idx0:end] = t, v
            else:
                k = self.capacity - idx0
                self.t[idx0:], self.v[idx0:] = t[:k], v[:k]
                self.t[: n - k], self.v[: n - k] = t[k:], v[k:]
        self.written += n

    def since(self, written: int) -> tuple[np.ndarray, np.ndarray]:
        """The samples appended after the ring had ``written`` samples (those still held), oldest first."""
        n = min(self.written - written, len(self))
        if n <= 0:
            return np.zeros(0), np.zeros(0)
        idx = (self.written - n + np.arange(n)) % self.capacity
        return self.t[idx], self.v[idx]

    def clear(self) -> None:
        self.written = 0


def chunk_from_messages(msgs: Sequence[Any]) -> Any:
    """One :class:`tools.readers.FrameChunk` of received ``can.Message`` objects (classic CAN; FD payloads
    cut to 8 bytes are still marked FD, so the statistics leave them out of their classic message)."""
    from tools.readers import empty_chunk

    n = len(msgs)
    out = empty_chunk(n, 8, "frame")
    if not n:
        return out
    out.timestamp[:] = [m.timestamp for m in msgs]
    out.arbitration_id[:] = [m.arbitration_id for m in msgs]
    out.is_extended[:] = [m.is_extended_id for m in msgs]
    out.is_error[:] = [m.is_error_frame for m in msgs]
    out.is_remote[:] = [m.is_remote_frame for m in msgs]
    out.is_fd[:] = [m.is_fd for m in msgs]
    datas = [bytes(m.data) for m in msgs]
    out.length[:] = [min(len(d), 8) for d in datas]
    out.dlc[:] = [min(m.dlc, 255) for m in msgs]
    flat = b"".join(d[:8].ljust(8, b"\0") for d in datas)
    out.data[:] = np.frombuffer(flat, np.uint8).reshape(n, 8)
    out.where[:] = np.arange(n)
    return out


@dataclass
class SignalSpec:
    key: str
    """``Message.Signal``."""
    message: str
    signal: str
    unit: str
    choices: dict[int, str] | None


def parse_panels(text: str | None) -> tuple[tuple[str, tuple[str, ...]], ...]:
    """``--signals``: panels separated by ``,``, the signals of one panel joined by ``+``
    (``ETC_Sensor.ThrottlePosition+Driver_Cmd.ThrottleSetpoint,ETC_Cmd.MotorVoltage``); ``None``: the
    defaults."""
    if text is None:
        return DEFAULT_PANELS
    panels = []
    for item in text.split(","):
        sigs = tuple(s.strip() for s in item.split("+") if s.strip())
        if sigs:
            panels.append((" vs ".join(sigs), sigs))
    return tuple(panels)


def resolve_panels(db: Any, panels: Sequence[tuple[str, Sequence[str]]]) -> tuple[
        list[tuple[str, list[str]]], dict[str, SignalSpec]]:
    """The panels with every signal checked against the DBC (``Message.Signal``; a bare ``Signal`` or a glob
    where it names exactly one or several signals). Raises :class:`canhil.errors.UserError` naming an unknown
    signal."""
    from canhil.errors import UserError

    everything = [(m, s) for m in db.messages for s in m.signals]
    specs: dict[str, SignalSpec] = {}
    out = []
    for title, names in panels:
        keys = []
        for name in names:
            found = [(m, s) for m, s in everything
                     if fnmatch.fnmatchcase(f"{m.name}.{s.name}", name) or fnmatch.fnmatchcase(s.name, name)]
            if not found:
                raise UserError(f"--signals: no signal of the DBC matches {name!r} (use Message.Signal)")
            for m, s in found:
                key = f"{m.name}.{s.name}"
                keys.append(key)
                if key not in specs:
                    choices = {int(k): str(v) for k, v in s.choices.items()} if s.choices else None
                    specs[key] = SignalSpec(key, m.name, s.name, s.unit or "", choices)
        out.append((title, list(dict.fromkeys(keys))))
    return out, specs


class LiveStats:
    """:class:`tools.stats.LogStats` with its history bounded (:data:`PERIOD_HISTORY`, :data:`LOAD_POINTS`)."""

    def __init__(self, db: Any, bitrate: int, window_s: float) -> None:
        from tools.stats import LogStats

        self.stats = LogStats(db, bitrate, window_s)

    def add(self, chunk: Any) -> None:
        s = self.stats
        s.add(chunk)
        for st in s.states.values():
            if len(st.periods) > 1 or (st.periods and st.periods[0].shape[0] > PERIOD_HISTORY):
                joined = np.concatenate(st.periods)
                st.periods = [joined[-PERIOD_HISTORY:]]
            for k in st.first_where:
                st.first_where[k] = st.first_where[k][:5]
        if len(s.window_bits) > LOAD_POINTS + 10:
            for w in sorted(s.window_bits)[:-LOAD_POINTS]:
                del s.window_bits[w]

    def result(self) -> dict[str, Any]:
        return self.stats.result()


class MonitorCore:
    """Everything the page shows, fed batch by batch.

    Parameters
    ----------
    db
        The cantools database.
    panels
        ``(title, ["Message.Signal", ...])`` pairs (:func:`parse_panels`).
    bitrate
        Bus bit rate for the load, bit/s.
    time_scale
        The nodes' slow motion (``--time-scale K`` of ``canhil plant``/``ecu``/``run``): frame times are
        divided by it from the first frame on, so periods, cycle-time checks, plots and the load are in the
        nodes' time (a 1 ms message at x4 shows a 1 ms period).
    """

    def __init__(self, db: Any, panels: Sequence[tuple[str, Sequence[str]]] = DEFAULT_PANELS,
                 bitrate: int = 500_000, time_scale: float = 1.0) -> None:
        from tools.problems import Problems
        from tools.vdecode import Decoder

        self.db = db
        self.bitrate = bitrate
        self.time_scale = float(time_scale)
        self.panels, self.specs = resolve_panels(db, panels)
        self.decoder = Decoder(db)
        self.problems = Problems(max_shown=0)
        self.rings = {k: Ring(SIGNAL_POINTS) for k in self.specs}
        self._by_message: dict[str, list[SignalSpec]] = {}
        for spec in self.specs.values():
            self._by_message.setdefault(spec.message, []).append(spec)
        self.load = Ring(LOAD_POINTS)
        self._load_bin: int | None = None
        self.reset()

    def reset(self) -> None:
        """Forget every frame (a log replay seeking)."""
        self.stats = LiveStats(self.db, self.bitrate, LOAD_BIN_S)
        for ring in self.rings.values():
            ring.clear()
        self.load.clear()
        self._load_bin = None
        self.t0: float | None = None
        self.t_last: float | None = None
        self.frames = 0
        self.last_values: dict[str, dict[str, Any]] = {}
        self.ecu: dict[str, Any] = {}
        self.events: deque[dict[str, Any]] = deque(maxlen=EVENT_HISTORY)
        self.diag: deque[tuple[float, int, bytes]] = deque(maxlen=DIAG_FRAMES)
        self._diag_dirty = False
        self.dtcs: dict[str, Any] = {}
        self.generation = getattr(self, "generation", -1) + 1
        """Bumped by each reset: a page seeing a new generation drops what it had."""

    # -- feeding ------------------------------------------------------------------

    def add(self, chunk: Any) -> None:
        """Account for one batch of frames (in time order)."""
        n = chunk.n
        if not n:
            return
        if self.t0 is None:
            self.t0 = float(chunk.timestamp[0])
        if self.time_scale != 1.0:
            from dataclasses import replace

            chunk = replace(chunk, timestamp=self.t0 + (chunk.timestamp - self.t0) / self.time_scale)
        self.frames += n
        self.t_last = float(chunk.timestamp[-1])
        self.stats.add(chunk)
        self._load()
        for block in self.decoder.decode(chunk, self.problems, "bus"):
            self._block(block)
        self._diag_frames(chunk)

    def _load(self) -> None:
        """Bus load per :data:`LOAD_BIN_S` bin, from the statistics' load windows (the same bins: each frame's
        exact stuffed length, counted once); a bin goes to the ring once a later frame closes it."""
        bits = self.stats.stats.window_bits
        if not bits:
            return
        newest = max(bits)
        start = self._load_bin if self._load_bin is not None else min(bits)
        if newest <= start:
            return
        ks = np.arange(start, newest)
        values = np.array([bits.get(int(k), 0) for k in ks], np.float64)
        self.load.extend((ks + 1) * LOAD_BIN_S, values / (LOAD_BIN_S * self.bitrate))
        self._load_bin = newest

    def _block(self, block: Any) -> None:
        name = block.plan.name
        assert self.t0 is not None
        cols = block.columns
        self.last_values[name] = {k: _py(c.values[-1]) for k, c in cols.items()
                                  if c.present is None or bool(c.present[-1])}
        specs = self._by_message.get(name)
        if specs:
            t = block.timestamp - self.t0
            for spec in specs:
                col = cols.get(spec.signal)
                if col is None:
                    continue
                values = col.values.astype(np.float64)
                if col.present is not None:
                    self.rings[spec.key].extend(t[col.present], values[col.present])
                else:
                    self.rings[spec.key].extend(t, values)
        if name == ECU_STATUS:
            self._ecu(block)

    def _ecu(self, block: Any) -> None:
        assert self.t0 is not None
        cols = block.columns
        fields = [f for f in ECU_FIELDS[:-1] if f in cols]
        if fields:
            stack = np.stack([cols[f].values.astype(np.int64) for f in fields])
            prev = [self.ecu.get(f) for f in fields]
            first = np.array([p if p is not None else -1 for p in prev], np.int64)
            changed = np.flatnonzero((stack != np.concatenate([first[:, None], stack[:, :-1]], axis=1)).any(0))
            for i in changed[-EVENT_HISTORY:].tolist():
                ev: dict[str, Any] = {"t": float(block.timestamp[i] - self.t0)}
                for k, f in enumerate(fields):
                    ev[f] = self._label(f, int(stack[k, i]))
                self.events.append(ev)
        last = self.last_values.get(ECU_STATUS, {})
        self.ecu = {f: int(last[f]) for f in ECU_FIELDS if f in last}
        self.ecu["t"] = float(block.timestamp[-1] - self.t0)

    def _label(self, signal: str, value: int) -> str | int:
        msg = self.db.get_message_by_name(ECU_STATUS)
        sig = msg.get_signal_by_name(signal)
        if sig.choices and value in sig.choices:
            return str(sig.choices[value])
        return value

    def _diag_frames(self, chunk: Any) -> None:
        ids = chunk.arbitration_id
        sel = (ids >= 0x7DF) & (ids <= 0x7EF) & ~chunk.is_extended & ~chunk.is_error & ~chunk.is_remote
        if not sel.any():
            return
        for i in np.flatnonzero(sel).tolist():
            self.diag.append((float(chunk.timestamp[i]), int(ids[i]), chunk.payload(i)))
        self._diag_dirty = True

    # -- views ----------------------------------------------------------------------

    def ecu_state(self) -> dict[str, Any]:
        """Mode, controller, fault flags and overruns (labels from the DBC), the recent changes and DTCs."""
        state: dict[str, Any] = {}
        for f in ECU_FIELDS:
            if f in self.ecu:
                state[f] = self._label(f, self.ecu[f]) if f in ("Mode", "Controller") else self.ecu[f]
        if "t" in self.ecu:
            state["t"] = self.ecu["t"]
        return {"status": state, "events": list(self.events)[-20:], "diagnostics": self.diagnostics()}

    def diagnostics(self) -> dict[str, Any]:
        """The DTCs of the last ReadDTCInformation response on the bus and the last UDS messages."""
        if self._diag_dirty:
            self._diag_dirty = False
            from tools.uds import describe, uds_messages

            assert self.t0 is not None
            messages = uds_messages(list(self.diag)).messages
            recent = [{"t": m.t - self.t0, "id": f"0x{m.arbitration_id:03X}",
                       "text": describe(m.payload, m.is_request, m.functional)} for m in messages[-10:]]
            dtcs = None
            for m in reversed(messages):
                p = m.payload
                if not m.is_request and len(p) >= 3 and p[0] == 0x59 and p[1] in (0x02, 0x0A):
                    dtcs = {"t": m.t - self.t0, "text": describe(p, False)}
                    break
            self.dtcs = {"messages": recent, "dtcs": dtcs}
        return self.dtcs

    def table(self) -> dict[str, Any]:
        """The ``canhil stats`` result (bounded history) with each message's last decoded values."""
        res = self.stats.result()
        for m in res["messages"]:
            m["last"] = self.last_values.get(m["message"], {})
        res.pop("bus", None)
        load = self.load.since(max(self.load.written - 10, 0))[1]
        res["load_now"] = float(load.mean()) if load.size else None
        res["monitor_frames"] = self.frames
        return res

    def span(self) -> float:
        return 0.0 if self.t0 is None or self.t_last is None else self.t_last - self.t0


def decimate(t: np.ndarray, v: np.ndarray, points_per_s: float = PUSH_POINTS_PER_S) -> tuple[list[float], list[Any]]:
    """Every k-th sample so that the stream stays under ``points_per_s`` per second of bus time (the last
    sample always kept); NaN becomes ``None`` (JSON)."""
    n = t.shape[0]
    if n > 2:
        span = float(t[-1] - t[0])
        allowed = max(int(span * points_per_s), 1)
        if n > allowed:
            k = math.ceil(n / allowed)
            keep = np.arange(n - 1, -1, -k)[::-1]
            t, v = t[keep], v[keep]
    vl = [None if x != x else x for x in v.tolist()]
    return t.tolist(), vl


def _py(x: Any) -> Any:
    if isinstance(x, np.generic):
        return x.item()
    return x
