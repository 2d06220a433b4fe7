"""A bus log as arrays, for verdicts: every frame of every message, decoded and checked.

Verdicts are computed from the log file a run wrote (never from the node
objects), so a virtual-time run and a real-time run are judged the same way.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import can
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


def load_log(path: str | Path, network: Network) -> LogData:
    """Read a log python-can understands and decode every known frame."""
    path = Path(path)
    rows: dict[str, list[tuple[float, bytes]]] = {}
    unknown = errors = frames = 0
    bits = 0
    first = last = None
    with can.LogReader(str(path)) as reader:
        for msg in reader:
            frames += 1
            ts = float(msg.timestamp)
            first = ts if first is None else first
            last = ts
            if msg.is_error_frame:
                errors += 1
                continue
            bits += frame_length_fast(msg.arbitration_id, bytes(msg.data), msg.is_extended_id, msg.is_remote_frame)
            codec = network.lookup(msg.arbitration_id, msg.is_extended_id)
            if codec is None or msg.is_remote_frame:
                unknown += 1
                continue
            rows.setdefault(codec.name, []).append((ts, bytes(msg.data)))
    t0 = first or 0.0
    messages: dict[str, MessageLog] = {}
    for name, items in rows.items():
        codec = network[name]
        monitor = RxMonitor(codec)
        ts_list: list[float] = []
        values: dict[str, list[float]] = {s: [] for s in codec.signal_names}
        for ts, data in items:
            rx = monitor.receive(round((ts - t0) * 1e9), data)
            if rx.error is not None:
                continue
            ts_list.append(ts - t0)
            for s in codec.signal_names:
                values[s].append(float(rx.values[s]))
        messages[name] = MessageLog(
            name, np.asarray(ts_list), {k: np.asarray(v) for k, v in values.items()},
            crc_errors=monitor.errors["crc"],
            counter_errors=monitor.errors["counter_repeated"] + monitor.errors["counter_skipped"],
            dlc_errors=monitor.errors["dlc"],
        )
    cycles = {n: c.cycle_time_ns / 1e9 for n, c in network.messages.items() if c.cycle_time_ns}
    return LogData(path, messages, t0, (last or 0.0) - t0, bits, unknown, errors, frames, cycles)
