"""Bus logs in standard formats, through python-can's writers.

The format follows the file suffix (``.blf``, ``.asc``, ``.log`` for candump,
``.trc``, ``.csv``; a ``.gz`` suffix compresses text formats). Virtual time
is mapped onto a fixed epoch (:data:`VIRTUAL_EPOCH`, 2026-01-01 00:00:00 UTC)
so that a virtual-time run writes the same bytes every time.

Flush policy. A virtual-time log is written in 64 KiB batches and 128 KiB BLF
containers and is complete once closed. A real-time log
(:class:`canhil.realtime.RealtimeRuntime`) is flushed to the operating system
every :data:`REALTIME_FLUSH_S` of wall-clock time (:meth:`BusLog.maybe_flush`:
the BLF writer closes its current container, a text writer flushes its file):
a logging process killed with SIGKILL leaves a file that reads up to its last
flush, so it loses at most the frames of the last :data:`REALTIME_FLUSH_S`
(plus those still in its socket's receive buffer). Page-cache data survives a
killed process; only a crash of the machine needs ``fsync``, which this does
not do. ``tests/test_process_faults.py`` kills a logger and counts the loss.
"""

from __future__ import annotations

import time
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import can
from can.io import blf as _blf
from can.io.asc import ASCWriter

from canhil.errors import UserError
from canhil.logsink import BlfSink, BlfWrite
from canhil.node import Frame

VIRTUAL_EPOCH = 1767225600.0
"""POSIX time that virtual time 0 maps to in log files (2026-01-01T00:00:00Z)."""

REALTIME_FLUSH_S = 0.1
"""A real-time log reaches the operating system at least this often (wall clock) while frames come."""

LOG_SUFFIXES = (".blf", ".asc", ".log", ".trc", ".csv", ".mf4", ".txt")


class _FixedDateASCWriter(ASCWriter):
    """python-can's ASC writer with the header date of the first frame, not of the wall clock."""

    def __init__(self, file: Any, start: float, **kwargs: Any) -> None:
        self._fixed: datetime | None = datetime.fromtimestamp(start, tz=timezone.utc)
        super().__init__(file, **kwargs)

    def _format_header_datetime(self, dt: datetime) -> str:
        if self._fixed is not None:
            dt, self._fixed = self._fixed.replace(tzinfo=None), None
        return super()._format_header_datetime(dt)


class VirtualTimeBLFWriter(_blf.BLFWriter):
    """python-can's BLF writer with a fast path for virtual-time frames.

    The file's start time is the virtual epoch (a whole second), so a frame's
    object timestamp is its virtual time in nanoseconds, exactly. Data frames
    go through :class:`canhil.logsink.BlfSink`, which packs the objects
    :meth:`on_message_received` would write; error frames take python-can's
    own path.
    """

    def __init__(self, file: Any, epoch: float, channel: int = 1, **kwargs: Any) -> None:
        super().__init__(file, channel=channel, **kwargs)
        self.epoch = epoch
        self.sink = BlfSink(self, epoch, channel)

    def write_frame(self, t_ns: int, frame: Frame) -> None:
        if frame.is_error:
            self.sink.flush()
            self.on_message_received(to_message(self.epoch + t_ns * 1e-9, frame))
            return
        self.sink(t_ns, frame)

    def stop(self) -> None:
        self.sink.flush()
        super().stop()


def open_writer(path: str | Path, epoch: float = VIRTUAL_EPOCH) -> can.Listener:
    """A python-can writer for ``path``, chosen by suffix."""
    path = Path(path)
    suffixes = [s.lower() for s in path.suffixes]
    base = suffixes[-2] if suffixes and suffixes[-1] == ".gz" and len(suffixes) > 1 else (
        suffixes[-1] if suffixes else ""
    )
    if base not in LOG_SUFFIXES:
        raise UserError(f"{path}: unknown log format {base or '(no suffix)'!r}; use one of {', '.join(LOG_SUFFIXES)}")
    path.parent.mkdir(parents=True, exist_ok=True)
    if base == ".asc" and suffixes[-1] == ".asc":
        return _FixedDateASCWriter(str(path), start=epoch)
    if base == ".blf" and suffixes[-1] == ".blf":
        return VirtualTimeBLFWriter(str(path), epoch=epoch)
    try:
        return can.Logger(str(path))
    except Exception as exc:
        raise UserError(f"{path}: cannot open log for writing: {exc}") from exc


def to_message(t_s: float, frame: Frame, channel: int | str = 0) -> can.Message:
    """A python-can message for a frame at POSIX time ``t_s``."""
    return can.Message(
        timestamp=t_s,
        arbitration_id=frame.arbitration_id,
        is_extended_id=frame.is_extended,
        is_remote_frame=frame.is_remote,
        is_error_frame=frame.is_error,
        dlc=len(frame.data),
        data=frame.data,
        channel=channel,
        check=False,
    )


class BusLog:
    """Streams every frame of a run to a log file.

    Parameters
    ----------
    path
        Output file; the format follows the suffix.
    epoch
        POSIX time of virtual time zero (real-time runs pass 0 and real
        POSIX timestamps in seconds... see :meth:`write_posix`).
    channel
        Channel number written with every frame (``0`` = first channel).
    """

    def __init__(self, path: str | Path, epoch: float = VIRTUAL_EPOCH, channel: int | str = 0,
                 flush_s: float | None = None) -> None:
        self.path = Path(path)
        self.epoch = epoch
        self.channel = channel
        self.flush_s = flush_s
        self._writer = open_writer(self.path, epoch)
        self._frames = 0
        self._unflushed = 0
        self.flushes = 0
        self._flush_due = 0.0
        self._blf: BlfWrite | None = None
        if isinstance(self._writer, VirtualTimeBLFWriter):
            # the compiled listener: the runtime calls it for every frame
            self._blf = BlfWrite(self._writer.sink, self._writer.write_frame)
            self.write = self._blf  # type: ignore[method-assign]

    @property
    def frames(self) -> int:
        """Frames logged so far."""
        return self._frames + (self._blf.frames if self._blf is not None else 0)

    def write(self, t_ns: int, frame: Frame) -> None:
        """Log a frame at virtual time ``t_ns``."""
        self._writer.on_message_received(to_message(self.epoch + t_ns * 1e-9, frame, self.channel))
        self._frames += 1

    def write_message(self, msg: can.Message) -> None:
        """Log a python-can message as it is (real-time runs)."""
        self._writer.on_message_received(msg)
        self._frames += 1
        if self.flush_s is not None:
            if not self._unflushed:
                self._flush_due = time.monotonic() + self.flush_s
            self._unflushed += 1

    @property
    def flush_due(self) -> float | None:
        """Monotonic time of the next flush, or None (nothing waiting, or no flush policy)."""
        return self._flush_due if self._unflushed else None

    def maybe_flush(self, now: float | None = None) -> bool:
        """Flush if frames have waited :attr:`flush_s` (see the module's flush policy)."""
        if not self._unflushed or (now if now is not None else time.monotonic()) < self._flush_due:
            return False
        self.flush()
        return True

    def flush(self) -> None:
        """Hand everything logged so far to the operating system: a reader then sees it, even if this
        process is killed. A BLF log closes its current container (a smaller one)."""
        w = self._writer
        if isinstance(w, VirtualTimeBLFWriter):
            w.sink.flush()
        if isinstance(w, _blf.BLFWriter):
            w._flush()
        file = getattr(w, "file", None)
        if file is not None and not file.closed:
            file.flush()
        self._unflushed = 0
        self.flushes += 1

    def close(self) -> None:
        self._writer.stop()

    def __enter__(self) -> BusLog:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
