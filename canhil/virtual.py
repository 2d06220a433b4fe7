"""Virtual-time runtime: a discrete-event scheduler in integer nanoseconds.

Events at the same instant run in a fixed order: frames finishing on the bus
are delivered first, then delayed frames enter their queues, then node tasks
(in the order the nodes and their tasks were declared), then the bus
arbitrates among everything that is pending. Nothing depends on the wall
clock, dictionaries' hash order or the process, so the same nodes, faults and
seed give the same log, byte for byte.
"""

from __future__ import annotations

import heapq
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Final

from canhil.buslog import BusLog
from canhil.faults import FaultPlan
from canhil.node import NS_PER_S, Frame, Node, Task
from canhil.simbus import EV_ARBITRATE, SimBus

EV_TASK: Final = 1
"""The event kinds order the events of one instant: a frame's end (``EV_END``, held by the bus
as :attr:`SimBus.end_at`), then the node tasks (in declaration order), then the delayed frames
(``EV_ENQUEUE``) and wake-ups (``EV_ARBITRATE``) in the order they were scheduled."""

FrameListener = Callable[[int, Frame], None]


class _Port:
    __slots__ = ("_runtime",)

    def __init__(self, runtime: VirtualRuntime) -> None:
        self._runtime = runtime

    def send(self, frame: Frame) -> None:
        rt = self._runtime
        rt.bus.submit(rt.now_ns, frame)


@dataclass
class FrameRecorder:
    """Keeps every frame of a run in memory: ``(t_ns, frame)`` pairs."""

    frames: list[tuple[int, Frame]] = field(default_factory=list)

    def __call__(self, t_ns: int, frame: Frame) -> None:
        self.frames.append((t_ns, frame))


class VirtualRuntime:
    """Runs nodes on a simulated bus in virtual time.

    Parameters
    ----------
    nodes
        The nodes; every frame a node sends reaches all the others.
    bitrate
        Bus bit rate in bit/s.
    faults, seed
        Fault plan and seed (the only source of randomness on the bus).
    log
        Optional path of a log file (format by suffix).
    listeners
        Extra callables ``(t_ns, frame)`` called for every frame on the bus.
    """

    def __init__(
        self,
        nodes: Sequence[Node],
        *,
        bitrate: int = 500_000,
        faults: FaultPlan | None = None,
        seed: int = 0,
        log: str | Path | None = None,
        listeners: Iterable[FrameListener] = (),
    ) -> None:
        self.nodes = list(nodes)
        self.now_ns = 0
        self._heap: list[int] = []
        """Task activations as integers ``t_ns << _task_bits | index`` (``index`` into ``_tasks``):
        small integers compare faster than tuples, in the order of ``(t_ns, index)``."""
        self._task_bits = 1
        self._bus_events: list[tuple[int, int, int, object]] = []
        """The bus's own events ``(t_ns, kind, seq, payload)`` (faults: delayed frames, wake-ups)."""
        self._seq = 0
        self.bus = SimBus(self._schedule, self._deliver, bitrate=bitrate, faults=faults, seed=seed)
        self.listeners: list[FrameListener] = list(listeners)
        self.log = BusLog(log) if log is not None else None
        if self.log is not None:
            self.listeners.append(self.log.write)
        self._tasks: list[tuple[Node, Task]] = []
        port = _Port(self)
        for node in self.nodes:
            node.attach(port)
            for task in node.tasks:
                if task.period_ns <= 0:
                    raise ValueError(f"task {task.name}: period must be positive")
                self._tasks.append((node, task))
        self._started = False
        self.events = 0
        self._receivers: dict[str, dict[int, list[Node]]] = {}
        """Receivers of a frame by its sender and arbitration id (the first frame decides)."""

    def _schedule(self, t_ns: int, kind: int, payload: object) -> None:
        self._seq += 1
        heapq.heappush(self._bus_events, (t_ns, kind, self._seq, payload))

    def _bind_schedule(self) -> Callable[[int, int, object], None]:
        return self._schedule

    def _deliver(self, t_ns: int, frame: Frame) -> None:
        by_id = self._receivers.get(frame.sender)
        if by_id is None:
            by_id = self._receivers[frame.sender] = {}
        receivers = by_id.get(frame.arbitration_id)
        if receivers is None:
            receivers = by_id[frame.arbitration_id] = [
                n for n in self.nodes if n.name != frame.sender and n.wants(frame.arbitration_id, frame.is_extended)
            ]
        offline = self.bus.offline
        for node in receivers:
            if offline and node.name in offline:
                continue  # bus-off: its controller receives nothing
            node.deliver(t_ns, frame)
        for listener in self.listeners:
            listener(t_ns, frame)

    def _start(self) -> None:
        self._started = True
        for node in self.nodes:
            node.now_ns = 0
            node.start(0)
        self._task_bits = bits = max(1, len(self._tasks).bit_length())
        for index, (_, task) in enumerate(self._tasks):
            # tasks use their index as the tie-breaker: declaration order
            heapq.heappush(self._heap, task.phase_ns << bits | index)
        self.bus.start()

    def run(self, duration_s: float | None = None, *, until_ns: int | None = None) -> None:
        """Advance virtual time by ``duration_s`` (or to ``until_ns``)."""
        if not self._started:
            self._start()
        if until_ns is None:
            if duration_s is None:
                raise ValueError("give duration_s or until_ns")
            until_ns = self.now_ns + round(duration_s * NS_PER_S)
        heap = self._heap
        bus_events = self._bus_events
        tasks = self._tasks
        bits = self._task_bits
        mask = (1 << bits) - 1
        periods = [task.period_ns << bits for _, task in tasks]
        bus = self.bus
        pop = heapq.heappop
        push = heapq.heappush
        events = 0
        never = until_ns + 1
        while True:
            top = (heap[0] >> bits) if heap else never
            ev = bus_events[0][0] if bus_events else never
            # a task comes before the bus's own events of its instant (EV_TASK < EV_ENQUEUE)
            nxt = top if top <= ev else ev
            end = bus.end_at
            arb = bus.arbitrate_at
            if arb >= 0 and nxt > arb and (end < 0 or end > arb):
                # every event at this instant has run: the bus arbitrates
                if arb >= until_ns:
                    break
                bus.arbitrate_at = -1
                self.now_ns = arb
                bus.on_arbitrate(arb)
                continue
            if 0 <= end <= nxt:
                # a frame's end (EV_END) comes first at its instant
                if end >= until_ns:
                    break
                bus.end_at = -1
                self.now_ns = end
                events += 1
                bus.on_end(end)
                continue
            if nxt >= until_ns:
                break
            self.now_ns = nxt
            events += 1
            if top <= ev:
                key = pop(heap)
                index = key & mask
                node, task = tasks[index]
                node.now_ns = nxt
                task.run(nxt)
                push(heap, key + periods[index])
            else:
                _, kind, _, payload = pop(bus_events)
                if kind == EV_ARBITRATE:
                    bus.on_wake(nxt)
                else:
                    bus.on_enqueue(nxt, payload)
        self.now_ns = until_ns
        self.events += events

    def close(self) -> None:
        """Stop the nodes and close the log."""
        for node in self.nodes:
            node.stop(self.now_ns)
        if self.log is not None:
            self.log.close()
            self.log = None

    def __enter__(self) -> VirtualRuntime:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
