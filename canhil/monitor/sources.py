"""Where the monitor's frames come from: a python-can bus, or a log file replayed.

Both run a thread that only collects frames; :meth:`drain` hands what came since the last call to the
monitor as batches (:class:`tools.readers.FrameChunk`), so the decoding and the statistics run on whole
columns. A :data:`RESET` in the batches means "forget everything" (a replay that seeked).
"""

from __future__ import annotations

import math
import queue
import threading
import time
from collections import deque
from pathlib import Path
from typing import Any

import numpy as np

RESET = "reset"
"""Marker among the batches: the replay jumped; the monitor starts afresh."""
BUS_QUEUE_FRAMES = 200_000
"""Frames a bus source holds at most between two drains (about 44 s of a full 500 kbit/s bus); beyond it
the oldest are dropped (at the next drain) and counted."""


class BusSource:
    """Receives from a python-can bus in a thread (``bus.recv``) until :meth:`close`."""

    kind = "bus"

    def __init__(self, bus: Any, name: str | None = None) -> None:
        from canhil.realtime import enlarge_receive_buffer

        self.bus = bus
        self.rcvbuf = enlarge_receive_buffer(bus)
        """The socket receive buffer granted (4 MiB asked: a descheduled monitor loses nothing), if any."""
        self.name = name or str(getattr(bus, "channel_info", "bus"))
        self._frames: deque[Any] = deque()
        self._stop = threading.Event()
        self.dropped = 0
        self.received = 0
        self._thread = threading.Thread(target=self._run, name="canhil-monitor-rx", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        recv = self.bus.recv
        append = self._frames.append  # deque.append and popleft are thread-safe: no lock per frame
        while not self._stop.is_set():
            try:
                msg = recv(0.1)
            except Exception:  # a bus that went away: stop receiving, keep the page up
                if self._stop.is_set():
                    return
                time.sleep(0.1)
                continue
            if msg is None:
                continue
            append(msg)
            self.received += 1

    def drain(self) -> list[Any]:
        from canhil.monitor.core import chunk_from_messages

        frames = self._frames
        n = len(frames)
        if n > BUS_QUEUE_FRAMES:
            self.dropped += n - BUS_QUEUE_FRAMES
            for _ in range(n - BUS_QUEUE_FRAMES):
                frames.popleft()
            n = BUS_QUEUE_FRAMES
        pop = frames.popleft
        msgs = [pop() for _ in range(n)]
        return [chunk_from_messages(msgs)] if msgs else []

    def status(self) -> dict[str, Any]:
        return {"kind": self.kind, "name": self.name, "received": self.received, "dropped": self.dropped}

    def command(self, cmd: dict[str, Any]) -> None:
        """A bus cannot pause or seek (the page pauses its plots itself)."""

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2.0)
        self.bus.shutdown()


class LogSource:
    """Replays a log file at ``speed`` times its own pace (``math.inf``: as fast as the monitor takes it),
    with pause and seek. The log is read twice at the start: once for its length (the seek bar), then for
    the frames; a seek reads it again from the start, skipping to the time."""

    kind = "log"

    def __init__(self, path: str | Path, speed: float = 1.0, fmt: str | None = None,
                 chunk_frames: int = 1 << 14) -> None:
        from canhil.errors import UserError
        from tools.problems import Problems
        from tools.readers import read_log

        if not speed > 0:
            raise UserError(f"--speed must be positive, got {speed}")
        self.path = Path(path)
        self.name = str(path)
        self.fmt = fmt
        self.chunk_frames = chunk_frames
        self.first: float | None = None
        last: float | None = None
        frames = 0
        for chunk in read_log(self.path, Problems(max_shown=0), fmt=fmt):
            if chunk.n:
                self.first = float(chunk.timestamp[0]) if self.first is None else self.first
                last = float(chunk.timestamp[-1]) if last is None else max(last, float(chunk.timestamp[-1]))
                frames += chunk.n
        if self.first is None or last is None:
            raise UserError(f"{path}: no CAN frame in the log")
        self.duration = last - self.first
        self.frames = frames
        self.speed = speed
        self.paused = False
        self.position = 0.0
        """Log time replayed so far, seconds from the first frame."""
        self.ended = False
        self._seek: float | None = None
        self._wake = threading.Event()
        self._stop = threading.Event()
        self._out: queue.Queue[Any] = queue.Queue(maxsize=8)
        self._thread = threading.Thread(target=self._run, name="canhil-monitor-replay", daemon=True)
        self._started = False

    # -- control (any thread) ------------------------------------------------------

    def command(self, cmd: dict[str, Any]) -> None:
        """``{"cmd": "pause"|"play"|"toggle"}``, ``{"cmd": "speed", "value": 10}`` (``"max"``),
        ``{"cmd": "seek", "t": seconds}``."""
        what = cmd.get("cmd")
        if what in ("pause", "play", "toggle"):
            self.paused = (not self.paused) if what == "toggle" else what == "pause"
        elif what == "speed":
            value = cmd.get("value")
            self.speed = math.inf if value in ("max", None) else max(float(value), 1e-3)
        elif what == "seek":
            self._seek = min(max(float(cmd.get("t", 0.0)), 0.0), self.duration)
        self._wake.set()

    def status(self) -> dict[str, Any]:
        return {"kind": self.kind, "name": self.name, "duration": self.duration, "position": self.position,
                "paused": self.paused, "speed": "max" if math.isinf(self.speed) else self.speed,
                "ended": self.ended, "frames": self.frames}

    def drain(self) -> list[Any]:
        """The batches replayed since the last call; the first call starts the replay."""
        if not self._started:
            self._started = True
            self._thread.start()
        out = []
        while True:
            try:
                out.append(self._out.get_nowait())
            except queue.Empty:
                return out

    def close(self) -> None:
        self._stop.set()
        self._wake.set()
        if self._started:
            self.drain()
            self._thread.join(timeout=2.0)

    # -- the replay thread ---------------------------------------------------------

    def _put(self, item: Any) -> bool:
        while not self._stop.is_set():
            try:
                self._out.put(item, timeout=0.1)
                return True
            except queue.Full:
                if self._seek is not None:
                    return False
        return False

    def _run(self) -> None:
        start = 0.0
        while not self._stop.is_set():
            restart = self._replay(start)
            if restart is None:
                return
            start = restart

    def _replay(self, start: float) -> float | None:
        """Replay from ``start`` (seconds from the first frame); the time to start again from after a seek,
        ``None`` when stopped."""
        from tools.problems import Problems
        from tools.readers import read_log

        assert self.first is not None
        if start > 0 or self.position > 0:
            self._put(RESET)
        self.position = start
        self.ended = False
        anchor_wall, anchor_log, anchor_speed = time.monotonic(), start, self.speed
        for chunk in read_log(self.path, Problems(max_shown=0), fmt=self.fmt, chunk_frames=self.chunk_frames):
            rel = chunk.timestamp - self.first
            i = int(np.searchsorted(rel, start, side="left")) if start > 0 else 0
            while i < chunk.n:
                if self._stop.is_set():
                    return None
                if self._seek is not None:
                    target, self._seek = self._seek, None
                    return target
                if self.paused:
                    self._wake.wait(0.05)
                    self._wake.clear()
                    anchor_wall, anchor_log = time.monotonic(), self.position
                    continue
                if self.speed != anchor_speed:
                    anchor_wall, anchor_log, anchor_speed = time.monotonic(), self.position, self.speed
                if math.isinf(self.speed):
                    j = chunk.n
                else:
                    now_log = anchor_log + (time.monotonic() - anchor_wall) * self.speed
                    j = int(np.searchsorted(rel, now_log, side="right"))
                    if j <= i:
                        wait = (float(rel[i]) - now_log) / self.speed
                        self._wake.wait(min(max(wait, 0.001), 0.05))
                        self._wake.clear()
                        continue
                if not self._put(chunk.take(np.arange(i, j))):
                    continue
                self.position = float(rel[j - 1])
                i = j
        self.position = self.duration
        self.ended = True
        while not self._stop.is_set():  # at the end: wait for a seek
            if self._seek is not None:
                target, self._seek = self._seek, None
                return target
            self._wake.wait(0.1)
            self._wake.clear()
        return None
