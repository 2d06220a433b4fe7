"""A simulated classic CAN bus for the virtual-time runtime.

Each data frame occupies the bus for its exact length in bits, with the
stuff bits of its own content (:func:`canhil.frames.frame_length_fast`),
followed by 3 bits of intermission. When the bus goes idle, the frames
pending at the head of every node's transmit queue arbitrate: the lowest
arbitration field wins (standard before extended for the same base id, data
before remote). A frame is delivered to every other node, and to the log, at
its end of frame. Faults (:mod:`canhil.faults`) are applied with a seeded
generator, so the same seed gives the same bus.
"""

from __future__ import annotations

import heapq
import random
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import ClassVar, Final

from canhil.faults import Babble, BusOff, ErrorFrames, FaultPlan, SendFaults
from canhil.frames import ERROR_FRAME_BITS, INTERMISSION_BITS, frame_length_fast
from canhil.node import Frame

EV_END: Final = 0
"""Event kinds, in their order at one instant (a frame ends, a task runs, a delayed frame is
queued, a wake-up); a frame's end is :attr:`SimBus.end_at`, the others go on the runtime's queue."""
EV_ENQUEUE: Final = 2
EV_ARBITRATE: Final = 3
BUSOFF_RECOVERY_BITS: Final = 128 * 11
TEC_BUSOFF: Final = 255


def arbitration_key(frame: Frame) -> int:
    """Sort key of the arbitration field: a smaller key wins (dominant 0 bits).

    The bits in wire order: 11 base id bits, RTR (standard) or SRR (extended,
    recessive), IDE, 18 extension bits, RTR (extended).
    """
    i = frame.arbitration_id
    if frame.is_extended:
        return (i >> 18) << 21 | 1 << 20 | 1 << 19 | (i & 0x3FFFF) << 1 | (1 if frame.is_remote else 0)
    return i << 21 | (1 << 20 if frame.is_remote else 0)


@dataclass
class BusStats:
    """What happened on the bus during a run."""

    frames: int = 0
    busy_bits: int = 0
    error_frames: int = 0
    dropped: int = 0
    delayed: int = 0
    corrupted: int = 0
    silenced: int = 0
    babbled: int = 0
    busoff_events: int = 0
    lost_busoff: int = 0
    per_id: dict[int, int] = field(default_factory=dict)


class SimBus:  # noqa: PLR0904
    """The bus model. The runtime calls :meth:`submit` and the event handlers.

    Parameters
    ----------
    schedule
        ``schedule(t_ns, kind, payload)`` puts an event (``EV_ENQUEUE``, ``EV_ARBITRATE``)
        on the runtime's queue.
    deliver
        ``deliver(t_ns, frame)`` hands a finished frame to every node but its
        sender, and to the log.
    bitrate
        Bits per second (default 500 kbit/s).
    faults, seed
        Fault plan and the seed of its random generator.
    """

    EV_END: ClassVar[int] = EV_END
    EV_ENQUEUE: ClassVar[int] = EV_ENQUEUE
    EV_ARBITRATE: ClassVar[int] = EV_ARBITRATE

    def __init__(
        self,
        schedule: Callable[[int, int, object], None],
        deliver: Callable[[int, Frame], None],
        bitrate: int = 500_000,
        faults: FaultPlan | None = None,
        seed: int = 0,
    ) -> None:
        if bitrate <= 0:
            raise ValueError(f"bitrate must be positive, got {bitrate}")
        self.bitrate = bitrate
        self.bit_ns = 1_000_000_000 / bitrate
        # exact integer bit time where the bit rate divides 1 s (500k: 2000 ns)
        self._bit_ns_int = 1_000_000_000 // bitrate if 1_000_000_000 % bitrate == 0 else 0
        self._schedule = schedule
        self._deliver = deliver
        self.rng = random.Random(seed)
        self.queues: dict[str, list[tuple[int, int, Frame]]] = {}
        self._seq = 0
        self.idle_at_ns = 0
        self.busy = False
        self.arbitrate_at = -1
        """Time of the next arbitration (-1: none); the runtime runs it after every event at that time."""
        self.end_at = -1
        """End of the frame (or error frame) on the bus (-1: idle): the runtime calls :meth:`on_end`
        then, before any other event of that instant (at most one is ever pending, so it is kept
        here rather than on the runtime's queue)."""
        self.current: tuple[str, Frame] | None = None
        self._stats = BusStats()
        self._per_id: dict[int, int] = {}
        self.busy_bits = 0
        self.tec: dict[str, int] = {}
        self.busoff_until: dict[str, int] = {}
        plan = faults or FaultPlan()
        self.send_faults: SendFaults | None = SendFaults(plan, self.rng) if plan.send_side() else None
        self.babbles: list[Babble] = plan.of(Babble)
        self.errors: list[ErrorFrames] = plan.of(ErrorFrames)
        self.busoffs: list[BusOff] = plan.of(BusOff)

    @property
    def stats(self) -> BusStats:
        """Counters of the run so far (frames, busy bits, faults applied)."""
        st = self._stats
        if self.send_faults is not None:
            sf = self.send_faults
            st.dropped, st.delayed, st.corrupted, st.silenced = sf.dropped, sf.delayed, sf.corrupted, sf.silenced
        st.per_id = dict(sorted(self._per_id.items()))
        st.frames = sum(self._per_id.values())
        st.busy_bits = self.busy_bits
        return st

    def start(self) -> None:
        """Schedule the time-driven faults (babble windows, bus-off)."""
        for b in self.babbles:
            self._schedule(b.window.start_ns, self.EV_ARBITRATE, None)
        for bo in self.busoffs:
            self._schedule(bo.at_ns, self.EV_ENQUEUE, bo)

    def _ns(self, bits: int) -> int:
        if self._bit_ns_int:
            return bits * self._bit_ns_int
        return round(bits * self.bit_ns)

    # -- transmit side --------------------------------------------------------

    def submit(self, t_ns: int, frame: Frame) -> None:
        """A node hands a frame to its CAN controller at ``t_ns``."""
        if self.send_faults is not None:
            out, delay_ns = self.send_faults.apply(t_ns, frame)
            if out is None:
                return
            if delay_ns:
                self._schedule(t_ns + delay_ns, self.EV_ENQUEUE, out)
                return
            frame = out
        self._enqueue(t_ns, frame)

    def _enqueue(self, t_ns: int, frame: Frame) -> None:
        if self.busoff_until:
            until = self.busoff_until.get(frame.sender)
            if until is not None:
                if t_ns < until:
                    self._stats.lost_busoff += 1
                    return
                del self.busoff_until[frame.sender]
        queue = self.queues.get(frame.sender)
        if queue is None:
            queue = self.queues[frame.sender] = []
        self._seq += 1
        i = frame.arbitration_id
        if frame.is_extended or frame.is_remote:
            key = arbitration_key(frame)
        else:
            key = i << 21
        heapq.heappush(queue, (key, self._seq, frame))
        if not self.busy and self.arbitrate_at < 0:
            idle = self.idle_at_ns
            self.arbitrate_at = t_ns if t_ns > idle else idle

    def _request_arbitration(self, t_ns: int) -> None:
        if not self.busy:
            at = max(t_ns, self.idle_at_ns)
            if self.arbitrate_at < 0 or at < self.arbitrate_at:
                self.arbitrate_at = at

    def on_wake(self, t_ns: int) -> None:
        """A time-driven fault (a babble window) starts: arbitrate if the bus is free."""
        self._request_arbitration(t_ns)

    # -- event handlers -------------------------------------------------------

    def on_enqueue(self, t_ns: int, payload: object) -> None:
        if isinstance(payload, BusOff):
            self._go_busoff(t_ns, payload.node, payload.recovery_ns)
        elif isinstance(payload, Frame):
            self._enqueue(t_ns, payload)

    def _go_busoff(self, t_ns: int, node: str, recovery_ns: int | None) -> None:
        duration = recovery_ns if recovery_ns is not None else self._ns(BUSOFF_RECOVERY_BITS)
        self.busoff_until[node] = t_ns + duration
        self._stats.busoff_events += 1
        self.tec[node] = 0
        queue = self.queues.get(node)
        if queue:
            self._stats.lost_busoff += len(queue)
            queue.clear()

    def on_arbitrate(self, t_ns: int) -> None:
        if self.busy:
            return
        if t_ns < self.idle_at_ns:
            self._request_arbitration(t_ns)
            return
        best_key = None
        best_node = ""
        for node, queue in self.queues.items():
            if queue:
                key = queue[0][0]
                if best_key is None or key < best_key:
                    best_key = key
                    best_node = node
        frame: Frame | None = None
        if self.babbles:
            for b in self.babbles:
                if b.window.active(t_ns):
                    cand = Frame(b.arbitration_id, b.data, sender="BABBLER")
                    key = arbitration_key(cand)
                    if best_key is None or key < best_key:
                        best_key, best_node, frame = key, "BABBLER", cand
                    break
        if best_key is None:
            return
        if frame is None:
            # the winner leaves its queue: a frame queued during this
            # transmission must not take its place when it ends
            frame = heapq.heappop(self.queues[best_node])[2]
        bits = frame_length_fast(frame.arbitration_id, frame.data, frame.is_extended, frame.is_remote)
        if self.errors and best_node != "BABBLER":
            for e in self.errors:
                if e.window.active(t_ns) and (e.ids is None or frame.arbitration_id in e.ids) and (
                    e.probability >= 1.0 or self.rng.random() < e.probability
                ):
                    self._error_frame(t_ns, best_node, frame, bits)
                    # retransmitted: back at the head of its queue
                    self._seq += 1
                    heapq.heappush(self.queues[best_node], (best_key, -self._seq, frame))
                    return
        self.busy = True
        self.current = (best_node, frame)
        bit_ns = self._bit_ns_int
        if bit_ns:
            end = t_ns + (bits - INTERMISSION_BITS) * bit_ns
            self.idle_at_ns = t_ns + bits * bit_ns
        else:
            end = t_ns + self._ns(bits - INTERMISSION_BITS)
            self.idle_at_ns = t_ns + self._ns(bits)
        self.busy_bits += bits
        self.end_at = end

    def _error_frame(self, t_ns: int, node: str, frame: Frame, bits: int) -> None:
        # the error is detected somewhere in the frame; an error flag and
        # delimiter follow, then intermission and a retransmission attempt
        at_bit = self.rng.randrange(1, bits - INTERMISSION_BITS)
        occupied = at_bit + ERROR_FRAME_BITS + INTERMISSION_BITS
        self.busy = True
        self.current = (node, Frame(frame.arbitration_id, b"", frame.is_extended, False, True, node))
        self.idle_at_ns = t_ns + self._ns(occupied)
        self.busy_bits += occupied
        self._stats.error_frames += 1
        tec = self.tec.get(node, 0) + 8
        self.tec[node] = tec
        self.end_at = t_ns + self._ns(at_bit + ERROR_FRAME_BITS)
        if tec > TEC_BUSOFF:
            self._busoff_after = node
        else:
            self._busoff_after = ""

    _busoff_after = ""

    def on_end(self, t_ns: int) -> None:
        assert self.current is not None
        node, frame = self.current
        self.current = None
        self.busy = False
        if frame.is_error:
            self._deliver(t_ns, frame)
            if self._busoff_after:
                self._go_busoff(t_ns, self._busoff_after, None)
                self._busoff_after = ""
        else:
            if node == "BABBLER":
                self._stats.babbled += 1
            else:
                tec = self.tec.get(node, 0)
                if tec:
                    self.tec[node] = tec - 1
            per_id = self._per_id
            per_id[frame.arbitration_id] = per_id.get(frame.arbitration_id, 0) + 1
            self._deliver(t_ns, frame)
        if self.babbles:
            self._request_arbitration(t_ns)
            return
        for queue in self.queues.values():
            if queue:
                self.arbitrate_at = self.idle_at_ns
                return
