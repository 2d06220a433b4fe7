"""Real-time runtime: the same nodes on a python-can bus, on the monotonic clock.

Tasks run at absolute deadlines ``start + phase + k·period`` (no drift: a late
activation does not shift the next one), waiting in ``bus.recv`` until the
next deadline so frames are handled as they arrive. The lateness of every
activation is measured. Several nodes may share one process: frames between
them are delivered locally as well as sent on the bus, and the echo of a
frame this process sent (``udp_multicast`` loops its own frames back) is
dropped by identifier, since on a CAN network one node sends each id.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import errno
import heapq
import os
import random
import select
import signal
import time
from array import array
from collections import deque
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import can
import numpy as np
from can.exceptions import CanOperationError

from canhil.buslog import REALTIME_FLUSH_S, BusLog
from canhil.buslog import to_message as _to_message
from canhil.faults import FaultPlan, SendFaults
from canhil.node import Frame, Node, Task

PR_SET_TIMERSLACK = 29
MAX_LATENESS_SAMPLES = 2_000_000
TX_RETRY_US = 200
"""A frame the bus refused for want of buffer space (``ENOBUFS``, a full queue) is sent again this
long later (wall clock), in order, before newer frames of this process."""
TX_QUEUE_MAX = 10_000
"""Frames waiting for a retry at most; beyond, the oldest is dropped and counted (``tx_dropped``)."""
SO_RCVBUFFORCE = 33
"""Linux's ``SO_RCVBUFFORCE`` (not in every Python's ``socket`` module)."""
BACKPRESSURE_ERRNOS = frozenset({errno.ENOBUFS, errno.EAGAIN})


def set_realtime_priority(priority: int) -> str | None:
    """Run this process under ``SCHED_FIFO`` at ``priority`` (1..99); returns an error text or None."""
    try:
        os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(priority))
    except (AttributeError, OSError, ValueError) as exc:
        return f"cannot set SCHED_FIFO priority {priority}: {exc}"
    return None


def reduce_timer_slack(ns: int = 1000) -> bool:
    """Ask Linux for a small timer slack so ``select`` timeouts wake up on time."""
    try:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        return int(libc.prctl(PR_SET_TIMERSLACK, ns, 0, 0, 0)) == 0
    except (OSError, AttributeError):
        return False


@dataclass
class TimerProbe:
    """How late this machine wakes a process from a timed wait, in microseconds."""

    samples: int
    wait_us: float
    p50_us: float
    p99_us: float
    max_us: float
    priority: int | None
    busy_cpus: float | None = None
    """CPUs the rest of the machine kept busy during the probe (``/proc/stat``: user, system, steal...
    of every CPU, less this process's own CPU time); ``None`` where unknown."""
    cpus: int = 1

    def as_dict(self) -> dict[str, float | int | None]:
        return dict(self.__dict__)

    def spare_cpus(self) -> float:
        """CPUs the run's processes can count on: the idle ones, but at least a fair share when every CPU
        is busy (a process that wakes gets its turn among the runnable ones), at most one."""
        if self.busy_cpus is None:
            return 1.0
        idle = self.cpus - self.busy_cpus
        fair = self.cpus / (self.busy_cpus + 1.0)
        return max(min(1.0, max(idle, fair)), 0.05)

    def describe(self) -> str:
        busy = "" if self.busy_cpus is None else f", {self.busy_cpus:.2f} of {self.cpus} CPUs busy elsewhere"
        return f"timer p99 {self.p99_us:.0f} us late{busy}"


def _cpu_ticks() -> tuple[int, int] | None:
    """(busy, total) clock ticks of all CPUs from ``/proc/stat``, or None."""
    try:
        with open("/proc/stat") as f:
            fields = f.readline().split()
    except OSError:
        return None
    if not fields or fields[0] != "cpu":
        return None
    ticks = [int(x) for x in fields[1:9]]
    idle = ticks[3] + ticks[4]  # idle, iowait
    return sum(ticks) - idle, sum(ticks)


def timer_overshoot_us(samples: int = 600, wait_us: float = 500.0, priority: int | None = None) -> TimerProbe:
    """Measure how late timed waits (``select``, as the runtime's) return on this machine.

    Runs ``samples`` waits of ``wait_us`` (about 0.3 s by default), under
    ``SCHED_FIFO`` ``priority`` when given and granted (the scheduler is
    restored afterwards). On a virtual machine whose host steals CPU the p99
    can exceed a millisecond even when idle: 1 ms deadlines cannot be held.
    """
    old = os.sched_getscheduler(0), os.sched_getparam(0)
    if priority is not None:
        set_realtime_priority(priority)
    reduce_timer_slack()
    late = np.empty(samples)
    ticks0, cpu0, wall0 = _cpu_ticks(), time.process_time(), time.monotonic()
    try:
        for k in range(samples):
            t0 = time.monotonic_ns()
            select.select([], [], [], wait_us * 1e-6)
            late[k] = (time.monotonic_ns() - t0) / 1000.0 - wait_us
    finally:
        if priority is not None:
            try:
                os.sched_setscheduler(0, old[0], old[1])
            except OSError:
                pass
    ticks1, cpu1, wall1 = _cpu_ticks(), time.process_time(), time.monotonic()
    cpus = os.cpu_count() or 1
    busy: float | None = None
    if ticks0 is not None and ticks1 is not None and ticks1[1] > ticks0[1]:
        share = (ticks1[0] - ticks0[0]) / (ticks1[1] - ticks0[1])
        own = (cpu1 - cpu0) / max(wall1 - wall0, 1e-9)
        busy = max(0.0, share * cpus - own)
    p50, p99 = np.percentile(late, [50, 99])
    return TimerProbe(samples, wait_us, float(p50), float(p99), float(late.max()), priority, busy, cpus)


def auto_time_scale(period_s: float, probe: TimerProbe, budget: float = 0.25,
                    choices: Sequence[int] = (1, 2, 4, 8, 16), load_cpus: float = 0.0) -> int:
    """The smallest slow-motion factor at which the probe's p99 wake-up delay stays within
    ``budget`` of the fastest task period ``period_s`` (in the nodes' time) and ``load_cpus`` (CPU
    seconds per second of the nodes' time the run needs) fits in the probe's
    :meth:`TimerProbe.spare_cpus`."""
    spare = probe.spare_cpus()
    for k in choices:
        if probe.p99_us * 1e-6 / k <= budget * period_s and load_cpus / k <= spare:
            return k
    return choices[-1]


def enlarge_receive_buffer(bus: can.BusABC, size: int = 4 << 20) -> int | None:
    """Ask for a ``size``-byte kernel receive buffer on ``bus``'s socket (``udp_multicast``,
    ``socketcan``): frames that arrive while the process is descheduled wait there instead of being
    dropped. Root (``CAP_NET_ADMIN``) gets it whole (``SO_RCVBUFFORCE``), others up to
    ``net.core.rmem_max``. Returns the size granted (as the kernel reports it), or None for a bus
    without a socket."""
    import socket

    sock = getattr(bus, "socket", None)
    if sock is None:
        sock = getattr(getattr(bus, "_multicast", None), "_socket", None)
    if not isinstance(sock, socket.socket):
        return None
    try:
        try:
            sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, size)
        except OSError:
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, size)
        return int(sock.getsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF))
    except OSError:
        return None


def is_backpressure(exc: can.CanError) -> bool:
    """Whether a send failed for want of buffer space: ``ENOBUFS`` (a full SocketCAN transmit queue),
    ``EAGAIN``, or python-can's "Transmit buffer full" (the socket not writable)."""
    if isinstance(exc, CanOperationError) and exc.error_code in BACKPRESSURE_ERRNOS:
        return True
    cause = exc.__cause__
    if isinstance(cause, OSError) and cause.errno in BACKPRESSURE_ERRNOS:
        return True
    return "buffer full" in str(exc).lower()


@dataclass
class LatenessSummary:
    """Lateness of a task's activations, in microseconds of the nodes' time (wall / time scale)."""

    task: str
    count: int
    p50_us: float
    p99_us: float
    max_us: float
    overruns: int

    def as_dict(self) -> dict[str, float | int | str]:
        return dict(self.__dict__)


class _Port:
    def __init__(self, runtime: RealtimeRuntime, node: Node) -> None:
        self.runtime = runtime
        self.node = node

    def send(self, frame: Frame) -> None:
        self.runtime._send(frame, self.node)


START_PREPARE_S = 0.05
"""A run with ``start_at`` wakes this long before it to set priority and timer slack and drain the socket."""
START_SPIN_S = 0.002
"""... and spins through the last stretch to time zero (a sleep at normal priority wakes ms late)."""


class RealtimeRuntime:
    """Runs nodes in real time on a python-can bus.

    Parameters
    ----------
    nodes
        The nodes of this process.
    bus
        An open python-can bus (see :func:`canhil.buses.open_bus`).
    log
        Optional log file of every frame sent and received (format by suffix).
    spin_us
        Busy-wait this long before each deadline instead of sleeping (0: never).
        Trades CPU for lateness.
    priority
        ``SCHED_FIFO`` priority for the run (needs root or ``CAP_SYS_NICE``);
        ``None`` keeps the normal scheduler. A refusal is kept in ``warnings``.
    faults, seed
        Send-side faults of this process's nodes (silence, drop, corrupt,
        delay; see :class:`canhil.faults.SendFaults`) and their seed. Bus-level
        faults (error frames, babble, bus-off) need the simulated bus.
    time_scale
        Wall-clock seconds per second of the nodes' time (1: real time). Above 1
        the run is slow motion, like CANoe's animation factor: every period,
        timeout and delay stretches by this factor on the wall clock, the nodes
        and the log see unscaled time. For a machine that cannot hold 1 ms
        deadlines (see :func:`timer_overshoot_us`).

    drop_stale
        Discard the frames waiting in the bus at time zero (``stale_dropped``): a device under
        test that was on the bus before the run started (:mod:`canhil.dut`) does not put a burst
        of old frames into the log and the nodes.

    Received frames are logged at the bus's receive timestamp (the kernel's,
    on ``socketcan`` and ``udp_multicast``) when it has one, as ``candump``
    does, so a late wake-up of the logging process does not move them. The log
    is flushed every ``log_flush_s`` of wall clock (:mod:`canhil.buslog`, flush
    policy). A frame the bus refuses for want of buffer space (``ENOBUFS`` of a
    full SocketCAN transmit queue) is back-pressure: counted in
    ``tx_backpressure``, kept in order and sent again :data:`TX_RETRY_US` later
    (``tx_retried``; beyond :data:`TX_QUEUE_MAX` waiting, ``tx_dropped``).
    """

    def __init__(
        self, nodes: Sequence[Node], bus: can.BusABC, *, log: str | Path | None = None,
        spin_us: float = 0.0, priority: int | None = None, faults: FaultPlan | None = None, seed: int = 0,
        time_scale: float = 1.0, log_flush_s: float = REALTIME_FLUSH_S, drop_stale: bool = False,
    ) -> None:
        if not time_scale > 0:
            raise ValueError(f"time_scale must be positive, got {time_scale}")
        self.time_scale = float(time_scale)
        plan = faults or FaultPlan()
        self.send_faults = SendFaults(plan, random.Random(seed)) if plan.send_side() else None
        self._delayed: list[tuple[int, int, Frame]] = []
        self._delay_seq = 0
        self.priority = priority
        self.warnings: list[str] = []
        self.nodes = list(nodes)
        self.bus = bus
        self.log = BusLog(log, epoch=0.0, flush_s=log_flush_s) if log is not None else None
        self.spin_ns = int(spin_us * 1000)
        self._tasks: list[tuple[Node, Task]] = [(n, t) for n in self.nodes for t in n.tasks]
        self._lateness = [array("q") for _ in self._tasks]
        self._overruns = [0] * len(self._tasks)
        self._own_ids: set[tuple[int, bool]] = set()
        self._stop = False
        self.t0_ns = 0
        self.wall0 = 0.0
        self._t_logged = 0
        self.tx_errors = 0
        self.tx_backpressure = 0
        """Sends the bus refused for want of buffer space (each retried, see :data:`TX_RETRY_US`)."""
        self.tx_retried = 0
        self.tx_dropped = 0
        self.tx_queue_peak = 0
        self._tx_queue: deque[can.Message] = deque()
        self._retry_at_ns = 0
        self.joined_at_ns = 0
        self.woke_late_s = 0.0
        """How late after ``start_at`` the schedule began (its first activations are that late; the
        schedule itself keeps the agreed time zero)."""
        self.rx_frames = 0
        self.tx_frames = 0
        self.cpu_s = 0.0
        self.wall_s = 0.0
        self.drop_stale = drop_stale
        self.stale_dropped = 0
        """Frames discarded at the start (``drop_stale``): received before time zero."""
        self.rcvbuf = enlarge_receive_buffer(bus)
        """The socket receive buffer granted (bytes), where the bus has a socket."""
        for node in self.nodes:
            node.attach(_Port(self, node))

    def now_ns(self) -> int:
        """The nodes' time: wall-clock nanoseconds since time zero, divided by ``time_scale``."""
        if self.time_scale == 1.0:
            return time.monotonic_ns() - self.t0_ns
        return int((time.monotonic_ns() - self.t0_ns) / self.time_scale)

    def stop(self, *_: object) -> None:
        """Ask the loop to end (safe from a signal handler)."""
        self._stop = True

    def _send(self, frame: Frame, sender: Node | None) -> None:
        t = self.now_ns()
        if self.send_faults is not None and sender is not None:
            out, delay = self.send_faults.apply(t, frame)
            if out is None:
                return
            if delay:
                self._delay_seq += 1
                heapq.heappush(self._delayed, (t + delay, self._delay_seq, out))
                return
            frame = out
        self._own_ids.add((frame.arbitration_id, frame.is_extended))
        for node in self.nodes:
            if node is not sender and node.name != frame.sender:
                node.deliver(t, frame)
        msg = _to_message(self.wall0 + t * 1e-9, frame)
        if self._tx_queue:  # behind the frames that wait for buffer space: in order
            self._enqueue(msg)
        elif not self._transmit(msg, t):
            self._enqueue(msg)
            self._retry_at_ns = time.monotonic_ns() + TX_RETRY_US * 1000

    def _transmit(self, msg: can.Message, t: int) -> bool:
        """Send one frame; False when the bus refused it for want of buffer space (back-pressure:
        counted in ``tx_backpressure``, the caller retries). Other errors count in ``tx_errors``."""
        try:
            self.bus.send(msg)
        except can.CanError as exc:
            if is_backpressure(exc):
                self.tx_backpressure += 1
                return False
            self.tx_errors += 1
            return True
        self.tx_frames += 1
        if self.log is not None:
            self._t_logged = t
            self.log.write_message(msg)
        return True

    def _enqueue(self, msg: can.Message) -> None:
        if len(self._tx_queue) >= TX_QUEUE_MAX:
            self._tx_queue.popleft()
            self.tx_dropped += 1
        self._tx_queue.append(msg)
        self.tx_queue_peak = max(self.tx_queue_peak, len(self._tx_queue))

    def _retry_queued(self) -> None:
        """Send the frames that wait for buffer space, oldest first, until the bus refuses one.
        A frame sent late is logged (and stamped) when it went out."""
        queue = self._tx_queue
        while queue:
            t = self.now_ns()
            msg = queue[0]
            msg.timestamp = self.wall0 + t * 1e-9
            if not self._transmit(msg, t):
                self._retry_at_ns = time.monotonic_ns() + TX_RETRY_US * 1000
                return
            queue.popleft()
            self.tx_retried += 1

    def _receive(self, msg: can.Message) -> None:
        key = (msg.arbitration_id, msg.is_extended_id)
        if key in self._own_ids:
            return
        t = self.now_ns()
        self.rx_frames += 1
        frame = Frame(msg.arbitration_id, bytes(msg.data), msg.is_extended_id,
                      msg.is_remote_frame, msg.is_error_frame, "")
        if self.log is not None:
            # the receive timestamp, when the bus gives a plausible one (not before the last
            # logged frame, not after now), else the time the frame was read
            t_rx = (msg.timestamp - self.wall0) * 1e9 / self.time_scale
            t_log = int(t_rx) if self._t_logged <= t_rx <= t else t
            self._t_logged = t_log
            self.log.write_message(_to_message(self.wall0 + t_log * 1e-9, frame))
        for node in self.nodes:
            node.deliver(t, frame)

    def run(self, duration_s: float | None = None, *, handle_signals: bool = True,
            start_at: float | None = None, time_zero: float | None = None) -> None:
        """Run until ``duration_s`` (of the nodes' time, from time zero) elapsed, :meth:`stop` is
        called, or SIGINT/SIGTERM.

        ``start_at`` (POSIX time) delays time zero, so that several processes
        start their schedules together. ``time_zero`` (POSIX time, in the past)
        joins a run that is already going, as a restarted process does: the
        nodes' clock counts from that time zero (``joined_at_ns`` is where it
        stood at the start) and every task starts at its first deadline
        ``phase + k·period`` not yet passed, in step with the other processes.
        """
        if start_at is not None:  # the set-up below is done before time zero, at the priority it asks for
            delay = start_at - time.time() - START_PREPARE_S
            if delay > 0:
                time.sleep(delay)
        reduce_timer_slack()
        if self.priority is not None:
            problem = set_realtime_priority(self.priority)
            if problem:
                self.warnings.append(problem)
        if handle_signals:
            old_int = signal.signal(signal.SIGINT, self.stop)
            old_term = signal.signal(signal.SIGTERM, self.stop)
        if self.drop_stale:
            while self.bus.recv(timeout=0.0) is not None:
                self.stale_dropped += 1
        if start_at is not None:
            rest = start_at - time.time()
            if rest > START_SPIN_S:
                time.sleep(rest - START_SPIN_S)
            while time.time() < start_at:  # the last stretch spins: a sleep's wake-up is late by up to ms
                pass
        cpu0 = time.process_time()
        self.t0_ns = time.monotonic_ns()
        self.wall0 = time.time()
        # time zero is the agreed instant, not the moment this process got going after its sleep (a wake-up
        # some ms late, a slow priority change or a full socket to drain would shift this process's whole
        # schedule against the others': its frames then keep an arbitrary phase to theirs for the run)
        anchor = time_zero if time_zero is not None else start_at
        if anchor is not None:
            self.woke_late_s = max(0.0, self.wall0 - (start_at if start_at is not None else anchor))
            self.t0_ns -= round((self.wall0 - anchor) * 1e9)
            self.wall0 = anchor
        end_ns = None if duration_s is None else round(duration_s * 1e9)
        joined = self.joined_at_ns = max(self.now_ns(), 0) if time_zero is not None else 0
        deadlines = []
        for _, task in self._tasks:
            due = task.phase_ns
            if due < joined:
                due += -(-(joined - due) // task.period_ns) * task.period_ns
            deadlines.append(due)
        for node in self.nodes:
            node.now_ns = joined
            node.start(joined)
        recv = self.bus.recv
        spin = self.spin_ns
        scale = self.time_scale
        try:
            while not self._stop:
                now = self.now_ns()
                if end_ns is not None and now >= end_ns:
                    break
                if self._tx_queue and time.monotonic_ns() >= self._retry_at_ns:
                    self._retry_queued()
                delayed = self._delayed
                while delayed and delayed[0][0] <= now:
                    self._send(heapq.heappop(delayed)[2], None)
                if deadlines:
                    i = min(range(len(deadlines)), key=deadlines.__getitem__)
                    due = deadlines[i]
                else:
                    i, due = -1, (end_ns if end_ns is not None else now + 100_000_000)
                if i >= 0 and due <= now:
                    node, task = self._tasks[i]
                    samples = self._lateness[i]
                    if len(samples) < MAX_LATENESS_SAMPLES:
                        samples.append(now - due)
                    node.now_ns = now
                    task.run(now)
                    nxt = due + task.period_ns
                    after = self.now_ns()
                    if nxt <= after:
                        skipped = (after - nxt) // task.period_ns + 1
                        self._overruns[i] += skipped
                        nxt += skipped * task.period_ns
                    deadlines[i] = nxt
                    continue
                wait = due - now
                if delayed:
                    wait = min(wait, delayed[0][0] - now)
                if end_ns is not None:
                    wait = min(wait, end_ns - now)
                if self._tx_queue:
                    wait = min(wait, int(max(self._retry_at_ns - time.monotonic_ns(), 0) / scale))
                log = self.log
                if log is not None:
                    log.maybe_flush()
                    due_flush = log.flush_due
                    if due_flush is not None:
                        wait = min(wait, max(int((due_flush - time.monotonic()) * 1e9 / scale), 0))
                if spin and wait * scale <= spin:
                    msg = recv(0.0)
                else:
                    msg = recv(max(wait * scale - spin, 0) * 1e-9)
                while msg is not None:
                    self._receive(msg)
                    msg = recv(0.0)
        finally:
            if handle_signals:
                signal.signal(signal.SIGINT, old_int)
                signal.signal(signal.SIGTERM, old_term)
            self.wall_s = (time.monotonic_ns() - self.t0_ns) * 1e-9
            self.cpu_s = time.process_time() - cpu0
            for node in self.nodes:
                node.stop(self.now_ns())

    def lateness(self) -> list[LatenessSummary]:
        """Per task: lateness percentiles of its activations."""
        out = []
        for (_, task), samples, overruns in zip(self._tasks, self._lateness, self._overruns,
                                                  strict=True):
            arr = np.frombuffer(samples, dtype=np.int64) / 1000.0 if len(samples) else np.zeros(1)
            out.append(LatenessSummary(
                task.name, len(samples), float(np.percentile(arr, 50)),
                float(np.percentile(arr, 99)), float(arr.max()), overruns,
            ))
        return out

    def close(self) -> None:
        """Close the log and shut the bus down."""
        if self.log is not None:
            self.log.close()
            self.log = None
        self.bus.shutdown()
