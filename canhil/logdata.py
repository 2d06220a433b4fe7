"""A bus log as arrays, for verdicts: every frame of every message, decoded and checked.

Verdicts are computed from the log file a run wrote (never from the node
objects), so a virtual-time run and a real-time run are judged the same way.
The HIL scenarios (``hil_tests``) and the test vocabulary (:mod:`canhil.testing`)
read logs through :func:`load_log`.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from canhil.codec import Network, RxMonitor
from canhil.frames import frame_length_fast


@dataclass
class MessageLog:
    """All frames of one message: times (s from the first frame of the log) and signals."""

    name: str
    t: np.ndarray
    signals: dict[str, np.ndarray]
    crc_errors: int = 0
    counter_errors: int = 0
    dlc_errors: int = 0
    lost_frames: int = 0
    """Frames missing between good frames, from the alive-counter gaps (a timeout resynchronises)."""
    error_t: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """Times of the frames that failed the E2E check (CRC, DLC, repeated counter)."""
    lost_before: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int))
    """Per good frame (aligned with ``t``): the frames missing just before it, from its alive-counter step."""

    def __getitem__(self, signal: str) -> np.ndarray:
        return self.signals[signal]

    @property
    def periods(self) -> np.ndarray:
        return np.diff(self.t)


@dataclass
class LogData:
    """A decoded log."""

    path: Path
    messages: dict[str, MessageLog]
    t0: float
    duration: float
    bus_bits: int
    unknown_frames: int
    error_frames: int
    frames: int
    cycle_s: dict[str, float] = field(default_factory=dict)

    def __getitem__(self, name: str) -> MessageLog:
        if name not in self.messages:
            return MessageLog(name, np.zeros(0), {})
        return self.messages[name]

    def bus_load(self, bitrate: int = 500_000) -> float:
        return self.bus_bits / (self.duration * bitrate) if self.duration > 0 else 0.0

    def cycle_violations(self, name: str, factor: float = 1.5) -> int:
        """Frames of ``name`` later than ``factor`` × its DBC cycle after the previous one."""
        m = self[name]
        cycle = self.cycle_s.get(name)
        if cycle is None or m.t.size < 2:
            return 0
        return int(np.sum(m.periods > factor * cycle))

    def sample(self, name: str, signal: str, t: np.ndarray) -> np.ndarray:
        """Zero-order hold of a signal at times ``t`` (NaN before its first frame)."""
        m = self[name]
        if m.t.size == 0:
            return np.full(np.shape(t), np.nan)
        idx = np.searchsorted(m.t, t, side="right") - 1
        out = m[signal][np.clip(idx, 0, None)].astype(float)
        out[idx < 0] = np.nan
        return out


def load_log(path: str | Path, network: Network, *, t0: float | None = None) -> LogData:
    """Read a log (any format the log tools read) and decode every known frame.

    Times count from ``t0`` (a POSIX time, e.g. the run's time zero), by default from the log's
    first frame.
    """
    from tools.problems import Problems
    from tools.readers import read_all

    path = Path(path)
    chunk = read_all(path, Problems(max_shown=0))
    n = chunk.n
    if t0 is None:
        t0 = float(chunk.timestamp[0]) if n else 0.0
    duration = float(chunk.timestamp[-1]) - t0 if n else 0.0
    data_rows = ~chunk.is_error
    bits = 0
    rows: dict[str, list[tuple[float, bytes]]] = {}
    unknown = 0
    ids = chunk.arbitration_id.tolist()
    ext = chunk.is_extended.tolist()
    remote = chunk.is_remote.tolist()
    ts = (chunk.timestamp - t0).tolist()
    ok = data_rows.tolist()
    for i in range(n):
        if not ok[i]:
            continue
        payload = chunk.payload(i)
        bits += frame_length_fast(ids[i], payload, ext[i], remote[i])
        codec = network.lookup(ids[i], ext[i])
        if codec is None or remote[i]:
            unknown += 1
            continue
        rows.setdefault(codec.name, []).append((ts[i], payload))
    messages: dict[str, MessageLog] = {}
    for name, items in rows.items():
        codec = network[name]
        monitor = RxMonitor(codec)
        ts_list: list[float] = []
        bad_t: list[float] = []
        lost = 0
        lost_list: list[int] = []
        values: dict[str, list[float]] = {s: [] for s in codec.signal_names}
        for t, payload in items:
            rx = monitor.receive(round(t * 1e9), payload)
            if rx.error is not None:
                bad_t.append(t)
                continue
            lost += rx.lost
            lost_list.append(rx.lost)
            ts_list.append(t)
            for s in codec.signal_names:
                values[s].append(float(rx.values[s]))
        messages[name] = MessageLog(
            name, np.asarray(ts_list), {k: np.asarray(v) for k, v in values.items()},
            crc_errors=monitor.errors["crc"],
            counter_errors=monitor.errors["counter_repeated"] + monitor.errors["counter_skipped"]
            + monitor.errors["counter_jump"],
            dlc_errors=monitor.errors["dlc"],
            lost_frames=lost, error_t=np.asarray(bad_t), lost_before=np.asarray(lost_list, dtype=int),
        )
    cycles = {name: c.cycle_time_ns / 1e9 for name, c in network.messages.items() if c.cycle_time_ns}
    errors = int(np.count_nonzero(chunk.is_error))
    return LogData(path, messages, t0, duration, bits, unknown, errors, n, cycles)
