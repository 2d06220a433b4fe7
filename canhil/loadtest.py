"""Load without loss: a sender of numbered frames, a logger, and the count of what the log lost.

``python -m canhil.loadtest send`` puts ``--rate`` frames per second on a
python-can bus for ``--seconds`` (8-byte standard frames: 4,500 per second is
about 100 % of a 500 kbit/s bus), each carrying its sequence number (bytes
0-3, little endian) and a run id (bytes 4-7). It sends in bursts of whatever is
due on the wall clock (a late wake-up is made up at once) and stops after
``--seconds`` of wall clock, due or not (a machine too slow for the rate shows as
a lower ``rate`` in its report), and a frame the bus
refuses for want of buffer space (``ENOBUFS``) is back-pressure: counted and sent
again, never dropped. ``python -m canhil.loadtest log`` logs the bus with the
real-time runtime (:class:`canhil.realtime.RealtimeRuntime`, no nodes: its
receive path and the log's flush policy) until told to stop. :func:`count`
reads the log back (``tools.readers``, which recovers truncated files frame by
frame) and counts the frames, the sequence numbers missing, repeated or out of
order. Each command prints a JSON report on stdout.
"""

from __future__ import annotations

import argparse
import json
import struct
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import can
import numpy as np

LOAD_ID = 0x7A0
"""The identifier of the numbered frames (no message of the project DBC uses it)."""
PAYLOAD = struct.Struct("<II")
FULL_LOAD_FPS = 4500
"""8-byte standard frames per second that fill a 500 kbit/s bus (about 111 bits each)."""
TICK_S = 0.001
RETRY_S = 0.0002


def send(bus: can.BusABC, rate: float, seconds: float, run_id: int = 0) -> dict[str, Any]:
    """Send ``rate`` numbered frames per second for ``seconds`` of wall clock (at most
    ``rate * seconds`` frames); returns the counts and the rate reached."""
    from canhil.realtime import is_backpressure, reduce_timer_slack

    reduce_timer_slack()
    total = round(rate * seconds)
    sent = backpressure = errors = 0
    burst_max = 0
    t0 = time.monotonic()
    end = t0 + seconds
    cpu0 = time.process_time()
    while sent < total and time.monotonic() < end:
        due = min(total, int((time.monotonic() - t0) * rate) + 1)
        burst = 0
        while sent < due and (burst % 64 or time.monotonic() < end):
            msg = can.Message(arbitration_id=LOAD_ID, data=PAYLOAD.pack(sent, run_id), is_extended_id=False)
            try:
                bus.send(msg)
            except can.CanError as exc:
                if is_backpressure(exc):
                    backpressure += 1
                    time.sleep(RETRY_S)
                    continue  # the same frame again: never dropped
                errors += 1
            sent += 1
            burst += 1
        burst_max = max(burst_max, burst)
        next_at = t0 + (sent + 1) / rate
        delay = max(min(next_at - time.monotonic(), TICK_S), 0.0)
        time.sleep(delay)
    wall = time.monotonic() - t0
    return {"sent": sent, "seconds": wall, "rate": sent / max(wall, 1e-9), "backpressure": backpressure,
            "errors": errors, "burst_max": burst_max, "cpu_s": time.process_time() - cpu0, "run_id": run_id}


def count(log_path: str | Path, run_id: int | None = None) -> dict[str, Any]:
    """The numbered frames in a log: how many, which sequence numbers are missing, repeated or out of
    order (between the first and the last one logged), and the problems the reader met (a
    truncated file is read up to where it ends)."""
    from tools.problems import Problems
    from tools.readers import read_all

    problems = Problems()
    chunk = read_all(log_path, problems)
    ids = np.asarray(chunk.arbitration_id)
    sel = ids == LOAD_ID
    data = np.asarray(chunk.data)[sel]
    if data.size == 0:
        return {"frames": 0, "first": None, "last": None, "missing": 0, "duplicates": 0, "out_of_order": 0,
                "problems": [str(p) for p in problems.shown]}
    raw = np.ascontiguousarray(data[:, :8]).view("<u4").reshape(-1, 2)
    seq, rid = raw[:, 0].astype(np.int64), raw[:, 1]
    if run_id is not None:
        seq = seq[rid == run_id]
    first, last = int(seq.min()), int(seq.max())
    unique = np.unique(seq)
    return {"frames": int(seq.size), "first": first, "last": last,
            "missing": int(last - first + 1 - unique.size), "duplicates": int(seq.size - unique.size),
            "out_of_order": int(np.count_nonzero(np.diff(seq) < 0)),
            "problems": [str(p) for p in problems.shown]}


def log(bus: can.BusABC, path: Path, seconds: float | None, ready: bool = True) -> dict[str, Any]:
    """Log ``bus`` to ``path`` with the real-time runtime for ``seconds`` (None: until SIGINT/SIGTERM)."""
    from canhil.realtime import RealtimeRuntime, enlarge_receive_buffer

    runtime = RealtimeRuntime([], bus, log=path)
    rcvbuf = enlarge_receive_buffer(bus)
    if ready:
        print("READY", flush=True)
    try:
        runtime.run(seconds)
    finally:
        log_ = runtime.log
        flushes = log_.flushes if log_ is not None else 0
        runtime.close()
    return {"rx_frames": runtime.rx_frames, "wall_s": runtime.wall_s, "cpu_s": runtime.cpu_s,
            "flushes": flushes, "rcvbuf": rcvbuf}


def main(argv: Sequence[str] | None = None) -> int:
    from canhil.cli.common import add_bus_arguments, bus_from_args

    parser = argparse.ArgumentParser(prog="python -m canhil.loadtest")
    sub = parser.add_subparsers(dest="cmd", required=True)
    p_send = sub.add_parser("send", help="send numbered frames")
    p_send.add_argument("--rate", type=float, default=FULL_LOAD_FPS)
    p_send.add_argument("--seconds", type=float, default=10.0)
    p_send.add_argument("--run-id", type=int, default=0)
    add_bus_arguments(p_send)
    p_log = sub.add_parser("log", help="log the bus until SIGINT/SIGTERM (or --seconds)")
    p_log.add_argument("--out", type=Path, required=True)
    p_log.add_argument("--seconds", type=float, default=None)
    add_bus_arguments(p_log)
    p_count = sub.add_parser("count", help="count the numbered frames of a log")
    p_count.add_argument("log", type=Path)
    p_count.add_argument("--run-id", type=int, default=None)
    args = parser.parse_args(argv)
    if args.cmd == "count":
        report = count(args.log, args.run_id)
    elif args.cmd == "send":
        bus = bus_from_args(args)
        try:
            report = send(bus, args.rate, args.seconds, args.run_id)
        finally:
            bus.shutdown()
    else:
        report = log(bus_from_args(args), args.out, args.seconds)
    print(json.dumps(report))
    return 0


if __name__ == "__main__":
    sys.exit(main())
