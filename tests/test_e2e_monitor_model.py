"""The E2E receive monitor against a reference model written from the README's profile text.

README, "The E2E profile", receiver: *a frame with a wrong DLC or CRC, or a
repeated counter, is rejected; a skipped counter is counted as lost frames but
the frame is used (AUTOSAR's "OK, some lost"); no good frame for 3 cycle times
is a timeout; after a bad frame or a timeout the message is valid again after 2
good frames.* and *a counter step larger than 3 (more than two frames lost within
the timeout) is a wrong sequence: the frame is rejected and the counter
resynchronises to it.* :class:`Reference` is that sentence as a state machine, with the
profile's CRC computed bit by bit and the values decoded by cantools; nothing of
``canhil.codec`` or ``canhil.e2e`` is used to judge a frame.

The system under test is the node API's input monitor: frames go through
:meth:`canhil.node.Node.deliver` (which picks the monitor by identifier and
frame format) and validity is read back with :meth:`~canhil.node.Node.valid`.
Hypothesis drives random sequences of time steps (around the timeout edge
too), counters (next, skipped, repeated, random), CRC damage, DLCs (short,
long, CAN FD lengths), the same identifier as an extended frame, other
identifiers, error and remote frames, and validity queries between frames.
"""

from __future__ import annotations

from typing import Any

from hypothesis import settings
from hypothesis import strategies as st
from hypothesis.stateful import RuleBasedStateMachine, initialize, invariant, precondition, rule

from canhil.codec import Network
from canhil.node import Frame, Node

NETWORK = Network()
TIMEOUT_CYCLES = 3
RECOVERY_FRAMES = 2
MAX_DELTA_COUNTER = 3
DLC = 8
"""Every message of the network is 8 bytes (README, "The network")."""


def profile_crc(data_id: int, payload: bytes) -> int:
    """CRC-8 SAE J1850 (0x1D, init 0xFF, xor 0xFF) over the data id (low byte first) and bytes 1..7."""
    crc = 0xFF
    for byte in [data_id & 0xFF, data_id >> 8, *payload[1:]]:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


class Reference:
    """The README's receiver, literally.

    ``last_counter`` is the counter of the last frame with the right DLC and CRC
    (a repeated one included); a timeout is noticed at the first observation
    (a frame or a validity query) more than 3 cycle times after the last good
    frame; the first frame, and the first after a timeout, set the counter
    without judging it.
    """

    def __init__(self, data_id: int, cycle_ns: int, db: Any, frame_id: int) -> None:
        self.data_id = data_id
        self.timeout_ns = TIMEOUT_CYCLES * cycle_ns
        self.db = db
        self.frame_id = frame_id
        self.last_counter: int | None = None
        self.last_good: int | None = None
        self.streak = 0
        self.timed_out = False
        self.counts = {"dlc": 0, "crc": 0, "counter_repeated": 0, "counter_skipped": 0, "counter_jump": 0}
        self.rejected = 0
        self.lost = 0
        self.timeouts = 0
        self.frames = 0
        self.values: dict[str, float] = {}

    def observe(self, t: int) -> None:
        if self.last_good is not None and not self.timed_out and t - self.last_good > self.timeout_ns:
            self.timed_out = True
            self.timeouts += 1
            self.streak = 0

    def receive(self, t: int, data: bytes) -> tuple[str | None, int]:
        self.frames += 1
        self.observe(t)
        error: str | None = None
        lost = 0
        if len(data) != DLC:
            error = "dlc"
        elif data[0] != profile_crc(self.data_id, data):
            error = "crc"
        else:
            counter = data[1] & 0x0F
            judged = self.last_counter is not None and not self.timed_out
            step = (counter - self.last_counter) % 16 if judged and self.last_counter is not None else 1
            self.last_counter = counter
            if step == 0:
                error = "counter_repeated"
            elif step > MAX_DELTA_COUNTER:
                error = "counter_jump"
            elif step > 1:
                self.counts["counter_skipped"] += 1
                lost = step - 1
        if error is not None:
            self.counts[error] += 1
            self.rejected += 1
            self.streak = 0
            return error, 0
        self.lost += lost
        self.streak += 1
        self.last_good = t
        self.timed_out = False
        decoded = self.db.decode_message(self.frame_id, data, decode_choices=False)
        self.values = {k: v for k, v in decoded.items() if k not in ("CRC", "Counter")}
        return None, lost

    def valid(self, t: int) -> bool:
        self.observe(t)
        if self.last_good is None or t - self.last_good > self.timeout_ns:
            return False
        return self.streak >= RECOVERY_FRAMES


class MonitorMachine(RuleBasedStateMachine):
    """Random frame sequences into a node's input monitor and into :class:`Reference`."""

    def __init__(self) -> None:
        super().__init__()
        self.t = 0
        self.sent_counter = 0
        self.receptions: list[tuple[str | None, int]] = []

    @initialize(name=st.sampled_from(sorted(n for n, c in NETWORK.messages.items() if c.protected)),
                start=st.integers(0, 10**9))
    def setup(self, name: str, start: int) -> None:
        self.codec = NETWORK[name]
        assert self.codec.cycle_time_ns is not None and self.codec.data_id is not None
        self.cycle = self.codec.cycle_time_ns
        self.node = Node(NETWORK, "RX")
        self.monitor = self.node.on(name, lambda t, r: self.receptions.append((r.error, r.lost)))
        self.ref = Reference(self.codec.data_id, self.cycle, NETWORK.db, self.codec.frame_id)
        self.t = start
        self.message = NETWORK.db.get_message_by_name(name)

    # -- time ---------------------------------------------------------------

    def _advance(self, data: st.DataObject) -> None:
        T = TIMEOUT_CYCLES * self.cycle
        dt = data.draw(st.one_of(
            st.integers(0, 2 * self.cycle),
            st.sampled_from([self.cycle, T - 1, T, T + 1]),
            st.integers(0, 5 * T),
        ), label="dt")
        self.t += dt

    def _payload(self, data: st.DataObject, counter: int) -> bytes:
        values = {}
        for sig in self.message.signals:
            if sig.name in ("CRC", "Counter"):
                continue
            lo = sig.minimum if sig.minimum is not None else 0
            hi = sig.maximum if sig.maximum is not None else 0
            values[sig.name] = data.draw(st.floats(lo, hi, allow_nan=False), label=sig.name)
        raw = bytearray(self.codec.encode(values, counter))
        assert raw[0] == profile_crc(self.codec.data_id or 0, bytes(raw))
        return bytes(raw)

    def _deliver(self, frame: Frame) -> None:
        n = len(self.receptions)
        self.node.deliver(self.t, frame)
        mine = (frame.arbitration_id == self.codec.frame_id and not frame.is_extended
                and not frame.is_error and not frame.is_remote)
        if not mine:
            assert len(self.receptions) == n, "a frame of another id or format reached the monitor"
            return
        assert len(self.receptions) == n + 1
        expected = self.ref.receive(self.t, frame.data)
        assert self.receptions[-1] == expected, (self.receptions[-1], expected)

    # -- frames -------------------------------------------------------------

    @rule(data=st.data(), kind=st.sampled_from(["next", "next", "next", "skip", "repeat", "random"]))
    def good_crc_frame(self, data: st.DataObject, kind: str) -> None:
        """A frame with the right DLC and CRC and a counter that is next, skipped, repeated or any."""
        self._advance(data)
        if kind == "next":
            self.sent_counter = (self.sent_counter + 1) % 16
        elif kind == "skip":
            self.sent_counter = (self.sent_counter + data.draw(st.integers(2, 15), label="skip")) % 16
        elif kind == "random":
            self.sent_counter = data.draw(st.integers(0, 15), label="counter")
        self._deliver(Frame(self.codec.frame_id, self._payload(data, self.sent_counter)))

    @rule(data=st.data(), where=st.integers(0, 7), bit=st.integers(0, 7))
    def damaged_frame(self, data: st.DataObject, where: int, bit: int) -> None:
        """One flipped bit anywhere (the CRC byte included): the CRC catches it."""
        self._advance(data)
        self.sent_counter = (self.sent_counter + 1) % 16
        raw = bytearray(self._payload(data, self.sent_counter))
        raw[where] ^= 1 << bit
        self._deliver(Frame(self.codec.frame_id, bytes(raw)))

    @rule(data=st.data(), length=st.sampled_from([0, 1, 4, 7, 9, 12, 16, 64]))
    def wrong_dlc_frame(self, data: st.DataObject, length: int) -> None:
        """A frame shorter or longer than the DBC's 8 bytes (CAN FD lengths too), right CRC in byte 0."""
        self._advance(data)
        self.sent_counter = (self.sent_counter + 1) % 16
        raw = self._payload(data, self.sent_counter)
        raw = raw[:length] if length < DLC else raw + bytes(length - DLC)
        self._deliver(Frame(self.codec.frame_id, raw))

    @rule(data=st.data(), kind=st.sampled_from(["extended", "other_id", "error", "remote"]))
    def foreign_frame(self, data: st.DataObject, kind: str) -> None:
        """The same id as an extended frame, another id, an error or remote frame: not this message."""
        self._advance(data)
        raw = self._payload(data, (self.sent_counter + 1) % 16)
        frame_id = self.codec.frame_id
        if kind == "other_id":
            frame_id = data.draw(st.integers(0, 0x7FF).filter(lambda i: i != self.codec.frame_id), label="id")
        self._deliver(Frame(frame_id, raw, is_extended=kind == "extended", is_error=kind == "error",
                            is_remote=kind == "remote"))

    @rule(data=st.data())
    def query(self, data: st.DataObject) -> None:
        """Validity read between frames (a receiver's task), which also notices timeouts."""
        self._advance(data)
        assert self.node.valid(self.codec.name, self.t) == self.ref.valid(self.t)

    # -- state --------------------------------------------------------------

    @precondition(lambda self: hasattr(self, "ref"))
    @invariant()
    def counts_agree(self) -> None:
        m, r = self.monitor, self.ref
        assert m.errors == r.counts
        assert m.rejected == r.rejected
        assert m.timeouts == r.timeouts
        assert m.frames == r.frames
        assert sum(lost for _, lost in self.receptions) == r.lost
        assert m.values == r.values
        assert self.monitor.is_valid(self.t) == self.ref.valid(self.t)


MonitorMachine.TestCase.settings = settings(max_examples=250, stateful_step_count=60, deadline=None)
TestMonitorAgainstReference = MonitorMachine.TestCase
