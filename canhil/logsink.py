"""The hot path of virtual-time BLF logging (compiled with the bench core).

:class:`BlfSink` packs each frame into the ``CAN_MESSAGE`` object python-can's
BLF writer would write (object header v1 with nanosecond time, then the CAN
message body) and hands the packed bytes to that writer in batches, so the
file layout, containers and compression stay python-can's.
"""

from __future__ import annotations

import struct
from collections.abc import Callable
from typing import Any, Final

from canhil.node import Frame

BLF_CAN_OBJECT: Final = struct.Struct("<4sHHLLLHHQHBBL8s")
"""Object header (base + v1) and CAN_MESSAGE body, 48 bytes."""
CAN_MESSAGE: Final = 1
TIME_ONE_NANS: Final = 0x00000002
CAN_MSG_EXT: Final = 0x80000000
REMOTE_FLAG: Final = 0x80
BATCH_BYTES: Final = 1 << 16


class BlfSink:
    """Appends virtual-time frames to a python-can ``BLFWriter``.

    Parameters
    ----------
    writer
        The python-can BLF writer (its ``start_timestamp`` is set here).
    epoch
        POSIX time of virtual time zero; the file starts there, so object
        timestamps are the virtual nanoseconds, exactly.
    channel
        BLF channel number (python-can writes ``channel + 1``; 1 is the first).
    """

    def __init__(self, writer: Any, epoch: float, channel: int = 1) -> None:
        self.writer = writer
        self.epoch = epoch
        self.channel = channel
        start = int(epoch * 1000) / 1000
        writer.start_timestamp = start
        self.offset_ns = round((epoch - start) * 1e9)
        self.parts: list[bytes] = []
        self.size = 0
        self.count = 0
        self.last_ns = 0

    def __call__(self, t_ns: int, frame: Frame) -> None:
        arb_id = frame.arbitration_id | CAN_MSG_EXT if frame.is_extended else frame.arbitration_id
        self.parts.append(BLF_CAN_OBJECT.pack(
            b"LOBJ", 32, 1, 48, CAN_MESSAGE, TIME_ONE_NANS, 0, 0, t_ns + self.offset_ns,
            self.channel, REMOTE_FLAG if frame.is_remote else 0, len(frame.data), arb_id, frame.data,
        ))
        self.size += 48
        self.count += 1
        self.last_ns = t_ns
        if self.size >= BATCH_BYTES:
            self.flush()

    def flush(self) -> None:
        """Hand the batch to the writer (which compresses and writes full containers)."""
        if not self.parts:
            return
        w = self.writer
        w._buffer.append(b"".join(self.parts))
        w._buffer_size += self.size
        w.object_count += self.count
        w.stop_timestamp = self.epoch + self.last_ns * 1e-9
        self.parts = []
        self.size = 0
        self.count = 0
        if w._buffer_size >= w.max_container_size:
            w._flush()


class BlfWrite:
    """The per-frame listener of a BLF log: data frames to a :class:`BlfSink`, error frames to
    python-can's own path (``write_error``), and a count of both.

    Parameters
    ----------
    sink
        The sink of the data frames.
    write_error
        ``write_error(t_ns, frame)`` logs an error frame.
    """

    def __init__(self, sink: BlfSink, write_error: Callable[[int, Frame], None]) -> None:
        self.sink = sink
        self.write_error = write_error
        self.frames = 0

    def __call__(self, t_ns: int, frame: Frame) -> None:
        if frame.is_error:
            self.write_error(t_ns, frame)
        else:
            self.sink(t_ns, frame)
        self.frames += 1
