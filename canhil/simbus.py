"""A simulated classic CAN bus for the virtual-time runtime.

Each data frame occupies the bus for its exact length in bits, with the
stuff bits of its own content (:func:`canhil.frames.frame_length_fast`),
followed by 3 bits of intermission. When the bus goes idle, the frames
pending at the head of every node's transmit queue arbitrate: the lowest
arbitration field wins (standard before extended for the same base id, data
before remote). A frame is delivered to every other node, and to the log, at
its end of frame. Faults (:mod:`canhil.faults`) are applied with a seeded
generator, so the same seed gives the same bus.

Fault confinement (ISO 11898-1, clause 12)
------------------------------------------
Every node has a transmit and a receive error counter (:attr:`SimBus.tec`,
:attr:`SimBus.rec`). An error frame costs its transmitter 8 and every other
node 1; a frame sent without error gives its transmitter 1 back, a frame
received without error its receivers 1. A node is *error-active* while both
counters are <= 127, *error-passive* above (it then waits 8 bits of suspend
transmission after each of its own transmissions before it may start the
next one), and *bus-off* when its transmit counter exceeds 255. A bus-off
node neither sends nor receives; its queue is lost, frames handed to it are
lost. It recovers after monitoring 128 occurrences of 11 consecutive recessive
bits: the bus counts them as traffic goes by (the ACK delimiter, end of frame
and intermission of a frame are 11 recessive bits, an error delimiter and
intermission too, and every 11 bits of idle bus one more; a start of frame
ends a run and loses its unfinished part). Bus-off starts at the end of the
error flag that took the counter over 255 (its error delimiter is the first
recessive run); at recovery both counters are 0 and the node rejoins,
error-active. On an idle bus that is 128 x 11 = 1408 bit times (2.816 ms at
500 kbit/s); :attr:`SimBus.busoff_log` has every ``(node, off_ns, on_ns)``.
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
RECESSIVE_RUN_BITS: Final = 11
"""Bus-off recovery counts runs of this many recessive bits, :data:`BUSOFF_RECOVERY_RUNS` times."""
BUSOFF_RECOVERY_RUNS: Final = 128
TEC_BUSOFF: Final = 255
"""A transmit error counter above this is bus-off."""
ERROR_PASSIVE: Final = 127
"""An error counter above this is error-passive."""
SUSPEND_BITS: Final = 8
"""Suspend transmission of an error-passive transmitter after its frame (bits)."""
ERROR_FLAG_BITS: Final = 6
ERROR_DELIMITER_BITS: Final = 8
TAIL_RECESSIVE_BITS: Final = 8
"""ACK delimiter and end of frame: the recessive bits before a frame's end of frame (its delivery)."""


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
    frozen: int = 0
    babbled: int = 0
    busoff_events: int = 0
    busoff_recoveries: int = 0
    error_passive_events: int = 0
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
        self.rec: dict[str, int] = {}
        self.busoff_until: dict[str, int] = {}
        """Nodes bus-off for a fixed time (a :class:`~canhil.faults.BusOff` with ``recovery_ns``)."""
        self._off: dict[str, list[int]] = {}
        """Nodes bus-off under the standard rule: ``[runs counted, start of the current recessive run
        (-1 while a frame's dominant part is on the bus), bus-off since]``."""
        self.offline: set[str] = set()
        """Nodes bus-off now: they neither send nor receive (the runtime skips them on delivery)."""
        self.busoff_log: list[tuple[str, int, int]] = []
        """``(node, off_ns, on_ns)`` of every bus-off (``on_ns`` -1 until it recovers)."""
        self.passive: set[str] = set()
        """Nodes error-passive now."""
        self.passive_log: list[tuple[str, int]] = []
        """``(node, t_ns)`` each time a node became error-passive."""
        self._suspend: dict[str, int] = {}
        """Error-passive nodes that may not start a transmission before this time (suspend transmission)."""
        self._rec_any = False
        self._last_sender = ""
        plan = faults or FaultPlan()
        self.send_faults: SendFaults | None = SendFaults(plan, self.rng) if plan.send_side() else None
        self.babbles: list[Babble] = plan.of(Babble)
        self.errors: list[ErrorFrames] = plan.of(ErrorFrames)
        self._destroyed: list[int] = [0] * len(self.errors)
        """Transmissions each error fault has destroyed (for its ``at_least``)."""
        self.busoffs: list[BusOff] = plan.of(BusOff)

    @property
    def stats(self) -> BusStats:
        """Counters of the run so far (frames, busy bits, faults applied)."""
        st = self._stats
        if self.send_faults is not None:
            sf = self.send_faults
            st.dropped, st.delayed, st.corrupted, st.silenced = sf.dropped, sf.delayed, sf.corrupted, sf.silenced
            st.frozen = sf.frozen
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
                self._rejoin(frame.sender, until)
        if self._off:
            state = self._off.get(frame.sender)
            if state is not None and not self._recovered(frame.sender, state, t_ns):
                self._stats.lost_busoff += 1
                return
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
        elif isinstance(payload, str):
            # the end of a timed bus-off
            until = self.busoff_until.get(payload)
            if until is not None and until <= t_ns:
                del self.busoff_until[payload]
                self._rejoin(payload, until)

    def _go_busoff(self, t_ns: int, node: str, recovery_ns: int | None) -> None:
        """``node`` goes bus-off at ``t_ns``: for ``recovery_ns``, or (``None``) until it has seen
        128 runs of 11 recessive bits."""
        if node in self.offline:
            return
        if recovery_ns is not None:
            self.busoff_until[node] = t_ns + recovery_ns
            self._schedule(t_ns + recovery_ns, self.EV_ENQUEUE, node)
        else:
            # the bus is idle (or in an error delimiter) unless a frame is on it now
            self._off[node] = [0, -1 if self.busy and self._in_frame_until > t_ns else t_ns, t_ns]
        self.offline.add(node)
        self.busoff_log.append((node, t_ns, -1))
        self._stats.busoff_events += 1
        self._suspend.pop(node, None)
        queue = self.queues.get(node)
        if queue:
            self._stats.lost_busoff += len(queue)
            queue.clear()

    _in_frame_until = -1
    """End of the dominant part (up to the ACK slot / the error flag) of the frame on the bus."""

    def _recovered(self, node: str, state: list[int], t_ns: int) -> bool:
        """Whether bus-off ``node`` has seen its 128 runs by ``t_ns`` (then it rejoins)."""
        run_start = state[1]
        if run_start < 0:
            return False
        need = BUSOFF_RECOVERY_RUNS - state[0]
        at = run_start + self._ns(need * RECESSIVE_RUN_BITS)
        if at > t_ns:
            return False
        del self._off[node]
        self._rejoin(node, at)
        return True

    def _close_runs(self, t_ns: int) -> None:
        """A start of frame at ``t_ns`` ends the recessive run: count its complete 11-bit runs."""
        for node, state in list(self._off.items()):
            if self._recovered(node, state, t_ns):
                continue
            run_start = state[1]
            if run_start >= 0:
                state[0] += int((t_ns - run_start) // self._ns(RECESSIVE_RUN_BITS))
                state[1] = -1

    def _open_runs(self, t_ns: int) -> None:
        for state in self._off.values():
            state[1] = t_ns

    def _rejoin(self, node: str, t_ns: int) -> None:
        """Bus-off recovery: both error counters 0, error-active again."""
        self.offline.discard(node)
        self.passive.discard(node)
        self.tec[node] = 0
        self.rec[node] = 0
        self._stats.busoff_recoveries += 1
        for k in range(len(self.busoff_log) - 1, -1, -1):
            if self.busoff_log[k][0] == node and self.busoff_log[k][2] < 0:
                self.busoff_log[k] = (node, self.busoff_log[k][1], t_ns)
                break

    def error_state(self, node: str) -> str:
        """``"active"``, ``"passive"`` or ``"bus-off"`` (as of the last bus event)."""
        if node in self.offline:
            return "bus-off"
        return "passive" if node in self.passive else "active"

    def _count_error(self, node: str, delta: int, t_ns: int) -> int:
        tec = max(0, self.tec.get(node, 0) + delta)
        self.tec[node] = tec
        self._update_passive(node, t_ns)
        return tec

    def _update_passive(self, node: str, t_ns: int) -> None:
        is_passive = self.tec.get(node, 0) > ERROR_PASSIVE or self.rec.get(node, 0) > ERROR_PASSIVE
        if is_passive and node not in self.passive:
            self.passive.add(node)
            self.passive_log.append((node, t_ns))
            self._stats.error_passive_events += 1
        elif not is_passive and node in self.passive:
            self.passive.discard(node)

    def on_arbitrate(self, t_ns: int) -> None:
        if self.busy:
            return
        if t_ns < self.idle_at_ns:
            self._request_arbitration(t_ns)
            return
        best_key = None
        best_node = ""
        suspended = -1
        if self._suspend:
            suspend = self._suspend
            for node, queue in self.queues.items():
                if queue:
                    until = suspend.get(node, -1)
                    if until > t_ns:
                        suspended = until if suspended < 0 or until < suspended else suspended
                        continue
                    key = queue[0][0]
                    if best_key is None or key < best_key:
                        best_key = key
                        best_node = node
        else:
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
            if suspended >= 0:
                self._schedule(suspended, self.EV_ARBITRATE, None)
            return
        if self._off:
            self._close_runs(t_ns)
        if frame is None:
            # the winner leaves its queue: a frame queued during this
            # transmission must not take its place when it ends
            frame = heapq.heappop(self.queues[best_node])[2]
        bits = frame_length_fast(frame.arbitration_id, frame.data, frame.is_extended, frame.is_remote)
        if self.errors and best_node != "BABBLER":
            for k, e in enumerate(self.errors):
                if e.ids is not None and frame.arbitration_id not in e.ids:
                    continue
                owed = t_ns >= e.window.start_ns and self._destroyed[k] < e.at_least
                if owed or (e.window.active(t_ns) and (
                        e.probability >= 1.0 or self.rng.random() < e.probability)):
                    self._destroyed[k] += 1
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
        self._in_frame_until = end - TAIL_RECESSIVE_BITS * bit_ns if bit_ns else end - self._ns(TAIL_RECESSIVE_BITS)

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
        # the counters change where the error is detected; every other node saw it as a receiver
        detected = t_ns + self._ns(at_bit)
        for other in self.queues:
            if other != node and other not in self.offline:
                self.rec[other] = self.rec.get(other, 0) + 1
                self._update_passive(other, detected)
                self._rec_any = True
        tec = self._count_error(node, 8, detected)
        self.end_at = t_ns + self._ns(at_bit + ERROR_FRAME_BITS)
        self._in_frame_until = self.end_at - self._ns(ERROR_DELIMITER_BITS)
        if tec > TEC_BUSOFF:
            self._busoff_after = node
        else:
            self._busoff_after = ""

    _busoff_after = ""

    def _received_ok(self, sender: str, t_ns: int) -> None:
        """A frame came through: each receiver's REC goes down by 1."""
        nonzero = False
        for other, rec in self.rec.items():
            if rec and other != sender and other not in self.offline:
                self.rec[other] = rec - 1
                if other in self.passive:
                    self._update_passive(other, t_ns)
                nonzero = nonzero or rec > 1
        self._rec_any = nonzero

    def on_end(self, t_ns: int) -> None:
        assert self.current is not None
        node, frame = self.current
        self.current = None
        self.busy = False
        if self._off:
            # the error delimiter, or the ACK delimiter and end of frame, began a recessive run
            self._open_runs(t_ns - self._ns(ERROR_DELIMITER_BITS if frame.is_error else TAIL_RECESSIVE_BITS))
        if frame.is_error:
            self._deliver(t_ns, frame)
            if self._busoff_after:
                # bus-off from the end of the error flag: its delimiter is the first recessive run
                self._go_busoff(t_ns - self._ns(ERROR_DELIMITER_BITS), self._busoff_after, None)
                self._busoff_after = ""
        else:
            if node == "BABBLER":
                self._stats.babbled += 1
            else:
                tec = self.tec.get(node, 0)
                if tec:
                    self.tec[node] = tec - 1
                    if node in self.passive:
                        self._update_passive(node, t_ns)
                if self._rec_any:
                    self._received_ok(node, t_ns)
            per_id = self._per_id
            per_id[frame.arbitration_id] = per_id.get(frame.arbitration_id, 0) + 1
            self._deliver(t_ns, frame)
        if node in self.passive:
            # an error-passive transmitter suspends transmission for 8 bits after intermission
            self._suspend[node] = self.idle_at_ns + self._ns(SUSPEND_BITS)
        elif self._suspend:
            self._suspend.pop(node, None)
        if self.babbles:
            self._request_arbitration(t_ns)
            return
        for queue in self.queues.values():
            if queue:
                self.arbitrate_at = self.idle_at_ns
                return
