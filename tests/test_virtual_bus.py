"""The simulated bus and the virtual-time runtime: timing, arbitration, faults, determinism."""

from __future__ import annotations

import hashlib
from collections.abc import Callable
from pathlib import Path
from typing import Any

import can
import pytest

from canhil.codec import Network
from canhil.faults import (
    Babble,
    BusOff,
    Corrupt,
    Delay,
    Drop,
    ErrorFrames,
    FaultPlan,
    Silence,
    Window,
    parse_faults,
)
from canhil.frames import frame_length_bits
from canhil.node import Frame, Node
from canhil.virtual import FrameRecorder, VirtualRuntime

BIT_NS = 2000  # at 500 kbit/s


class Burst(Node):
    """Sends one raw frame at t = 0 (and optionally more later)."""

    def __init__(self, network: Network, name: str, frames: list[Frame]) -> None:
        super().__init__(network, name)
        self.frames = frames
        self.every(1.0, self._fire)
        self.received: list[tuple[int, int]] = []
        self.on_any(lambda t, f: self.received.append((t, f.arbitration_id)))

    def _fire(self, t_ns: int) -> None:
        if t_ns == 0:
            for f in self.frames:
                assert self._port is not None
                self._port.send(f)


def test_three_nodes_at_once_arbitrate_by_id(network: Network) -> None:
    a = Burst(network, "A", [Frame(0x300, bytes(8), sender="A")])
    b = Burst(network, "B", [Frame(0x100, b"\x55" * 8, sender="B")])
    c = Burst(network, "C", [Frame(0x200, b"\xff" * 8, sender="C")])
    rec = FrameRecorder()
    rt = VirtualRuntime([a, b, c], listeners=[rec])
    rt.run(0.01)
    ids = [f.arbitration_id for _, f in rec.frames]
    assert ids == [0x100, 0x200, 0x300]
    lengths = [frame_length_bits(f.arbitration_id, f.data) for _, f in rec.frames]
    t = [t for t, _ in rec.frames]
    # first frame ends after its length minus intermission; each next one a full length later
    assert t[0] == (lengths[0] - 3) * BIT_NS
    assert t[1] - t[0] == lengths[1] * BIT_NS
    assert t[2] - t[1] == lengths[2] * BIT_NS
    # delivery to every other node, not the sender
    assert [i for _, i in a.received] == [0x100, 0x200]
    assert [i for _, i in b.received] == [0x200, 0x300]
    assert [i for _, i in c.received] == [0x100, 0x300]


def test_one_node_queue_sends_its_lowest_id_first(network: Network) -> None:
    a = Burst(network, "A", [Frame(0x300, bytes(8), sender="A"), Frame(0x010, bytes(8), sender="A")])
    rec = FrameRecorder()
    VirtualRuntime([a, Burst(network, "B", [])], listeners=[rec]).run(0.01)
    assert [f.arbitration_id for _, f in rec.frames] == [0x010, 0x300]


def test_standard_beats_extended_with_the_same_base_id(network: Network) -> None:
    a = Burst(network, "A", [Frame(0x123 << 18, bytes(8), is_extended=True, sender="A")])
    b = Burst(network, "B", [Frame(0x123, bytes(8), sender="B")])
    rec = FrameRecorder()
    VirtualRuntime([a, b], listeners=[rec]).run(0.01)
    assert [f.is_extended for _, f in rec.frames] == [False, True]


class Clock(Node):
    """Records its tasks' activations and its receptions in the order they happen."""

    def __init__(self, network: Network, name: str, log: list[tuple[int, str]], phases_ns: list[int]) -> None:
        super().__init__(network, name)
        for k, phase in enumerate(phases_ns):
            self.every(0.001, self._recorder(log, f"{name}{k}"), phase_s=phase * 1e-9)
        self.on_any(lambda t, f: log.append((t, f"{name}<-{f.arbitration_id:x}")))

    @staticmethod
    def _recorder(log: list[tuple[int, str]], label: str) -> Callable[[int], None]:
        return lambda t: log.append((t, label))


def test_events_of_one_instant_run_in_their_fixed_order(network: Network) -> None:
    """A frame's end (delivery) first, then the tasks in declaration order (by node, then by task),
    over many periods (the scheduler keys tasks by time and declaration index)."""
    frame = Frame(0x100, bytes(8), sender="S")
    end_ns = (frame_length_bits(0x100, bytes(8)) - 3) * BIT_NS
    log: list[tuple[int, str]] = []
    nodes = [Burst(network, "S", [frame]), Clock(network, "B", log, [end_ns, 0]),
             Clock(network, "C", log, [0, end_ns])]
    VirtualRuntime(nodes).run(0.0105)
    expected: list[tuple[int, str]] = []
    for k in range(11):
        t = k * 1_000_000
        expected += [(t, "B1"), (t, "C0")]
        if k == 0:
            expected += [(end_ns, "B<-100"), (end_ns, "C<-100")]
        if t + end_ns < 10_500_000:
            expected += [(t + end_ns, "B0"), (t + end_ns, "C1")]
    assert log == expected


def test_delayed_frames_keep_their_order_among_the_bus_events(network: Network) -> None:
    """Frames delayed to the same instant enter their queue in the order they were sent (the
    queue is first in, first out for one id), and only then does the bus arbitrate."""
    frames = [Frame(0x200, bytes([k]) * 8, sender="A") for k in range(3)]
    rec = FrameRecorder()
    rt = VirtualRuntime([Burst(network, "A", frames), Burst(network, "B", [])],
                        faults=FaultPlan([Delay(2_000_000)]), listeners=[rec])
    rt.run(0.01)
    assert [f.data[0] for _, f in rec.frames] == [0, 1, 2]
    assert rec.frames[0][0] == 2_000_000 + (frame_length_bits(0x200, bytes(8)) - 3) * BIT_NS


class Talker(Node):
    def __init__(self, network: Network) -> None:
        super().__init__(network, "PLANT")
        self.k = 0
        self.transmit("ETC_Sensor", self._sensor)

    def _sensor(self, t_ns: int) -> dict[str, float]:
        self.k += 1
        return {"ThrottlePosition": (self.k * 0.37) % 90, "ThrottleSensor2": 2.0, "MotorCurrent": 0.1}


class Listener(Node):
    def __init__(self, network: Network) -> None:
        super().__init__(network, "ECU")
        self.monitor = self.on("ETC_Sensor")
        self.validity: list[tuple[int, bool]] = []
        self.every(0.001, lambda t: self.validity.append((t, self.valid("ETC_Sensor", t))), phase_s=0.0005)


def _run(network: Network, path: Path, faults: FaultPlan | None, seed: int, seconds: float = 0.5) -> bytes:
    with VirtualRuntime([Talker(network), Listener(network)], faults=faults, seed=seed, log=path) as rt:
        rt.run(seconds)
    return path.read_bytes()


@pytest.mark.parametrize("suffix", [".blf", ".asc", ".log"])
def test_same_seed_same_log_bytes(network: Network, tmp_path: Path, suffix: str) -> None:
    plan = parse_faults("drop:id=ETC_Sensor,p=0.2;corrupt:id=ETC_Sensor,p=0.05", network)
    one = _run(network, tmp_path / f"a{suffix}", plan, seed=11)
    two = _run(network, tmp_path / f"b{suffix}", plan, seed=11)
    other = _run(network, tmp_path / f"c{suffix}", plan, seed=12)
    assert hashlib.sha256(one).digest() == hashlib.sha256(two).digest()
    assert one != other


def test_logs_read_back_with_python_can_and_cantools(network: Network, tmp_path: Path) -> None:
    for suffix in (".blf", ".asc", ".log"):
        path = tmp_path / f"x{suffix}"
        _run(network, path, None, 0, 0.05)
        frames = list(can.LogReader(str(path)))
        assert len(frames) == 50
        # ASC stores times relative to its header date (python-can reads them relative)
        epoch = 0.0 if suffix == ".asc" else 1767225600.0
        assert frames[0].timestamp == pytest.approx(epoch, abs=0.01)
        periods = [b.timestamp - a.timestamp for a, b in zip(frames, frames[1:], strict=False)]
        # end-of-frame times move with each frame's stuffing (a few bits of 2 us)
        assert all(abs(p - 0.001) < 60e-6 for p in periods)
        assert sum(periods) / len(periods) == pytest.approx(0.001, abs=2e-6)
        decoded: Any = network.db.decode_message(frames[-1].arbitration_id, bytes(frames[-1].data))
        assert decoded["ThrottlePosition"] == pytest.approx((50 * 0.37) % 90, abs=0.005)


def test_silenced_sender_times_out_after_three_cycles_and_recovers(network: Network) -> None:
    ms = 1_000_000
    plan = FaultPlan([Silence("PLANT", Window(100 * ms, 200 * ms))])
    listener = Listener(network)
    VirtualRuntime([Talker(network), listener], faults=plan).run(0.3)
    invalid = [t for t, ok in listener.validity if not ok and t > 10 * ms]
    # last frame before the silence ends at ~99.2 ms; invalid from 3 cycles later
    assert invalid[0] == pytest.approx(102.5 * ms, abs=0.6 * ms)
    # frames resume at 200 ms; valid again after the second good frame (201.2 ms)
    assert invalid[-1] == pytest.approx(200.5 * ms, abs=0.1 * ms)
    assert all(ok for t, ok in listener.validity if t > 201.3 * ms)
    assert listener.monitor.timeouts == 1


def test_drop_window_and_corruption_are_caught_by_e2e(network: Network) -> None:
    ms = 1_000_000
    plan = FaultPlan([
        Drop(frozenset({0x100}), 1.0, Window(50 * ms, 51 * ms)),
        Corrupt(frozenset({0x100}), 1.0, 1, Window(80 * ms, 85 * ms)),
    ])
    listener = Listener(network)
    rt = VirtualRuntime([Talker(network), listener], faults=plan)
    rt.run(0.2)
    assert rt.bus.stats.dropped == 1
    assert rt.bus.stats.corrupted == 5
    # one lost frame: the next counter skips one value
    assert listener.monitor.errors["counter_skipped"] == 1
    # five corrupted frames: five CRC errors, and 6 ms without a good frame is a
    # timeout, after which the counter resynchronises instead of counting a skip
    assert listener.monitor.errors["crc"] == 5
    assert listener.monitor.timeouts == 1
    assert listener.monitor.frames == 199


def test_babbling_node_starves_lower_priority_traffic(network: Network) -> None:
    ms = 1_000_000
    plan = FaultPlan([Babble(0x001, bytes(8), Window(50 * ms, 60 * ms))])
    listener = Listener(network)
    rec = FrameRecorder()
    rt = VirtualRuntime([Talker(network), listener], faults=plan, listeners=[rec])
    rt.run(0.1)
    during = [f.arbitration_id for t, f in rec.frames if 51 * ms < t < 60 * ms]
    assert set(during) == {0x001}
    assert rt.bus.stats.babbled == pytest.approx(10 * ms / (frame_length_bits(1, bytes(8)) * BIT_NS), abs=1)
    assert listener.monitor.timeouts == 1  # 10 ms without ETC_Sensor


def test_error_frames_retransmit_and_lead_to_bus_off(network: Network) -> None:
    ms = 1_000_000
    plan = FaultPlan([ErrorFrames(frozenset({0x100}), 1.0, Window(10 * ms, 12 * ms))])
    rec = FrameRecorder()
    rt = VirtualRuntime([Talker(network), Listener(network)], faults=plan, listeners=[rec], seed=5)
    rt.run(0.05)
    errors = [t for t, f in rec.frames if f.is_error]
    # every attempt in the window fails and is retried at once: TEC grows by 8 each time, too few
    # times in 2 ms to pass 255; the frame goes through when the window closes, nothing is lost
    assert rt.bus.stats.error_frames == len(errors) >= 8
    assert rt.bus.stats.busoff_events == 0
    assert min(errors) >= 10 * ms and max(errors) < 12.3 * ms
    assert rt.bus.tec["PLANT"] == 8 * len(errors) - len([t for t, f in rec.frames
                                                          if not f.is_error and t > 12 * ms])
    assert rt.bus.stats.per_id[0x100] == 50

    # errors for 20 ms: bus-off after the 32nd error (TEC 256 > 255), recovery after 128 x 11
    # recessive bits (the bus is idle: the other node sends nothing), TEC 0, then the same again
    plan = FaultPlan([ErrorFrames(frozenset({0x100}), 1.0, Window(10 * ms, 30 * ms))])
    rec = FrameRecorder()
    rt = VirtualRuntime([Talker(network), Listener(network)], faults=plan, listeners=[rec], seed=5)
    rt.run(0.05)
    errors = [t for t, f in rec.frames if f.is_error]
    offs = rt.bus.busoff_log
    assert len(offs) >= 2 and rt.bus.stats.busoff_events == len(offs)
    since = 0
    for node, off, on in offs:
        assert node == "PLANT"
        assert len([t for t in errors if since < t <= off + 8 * BIT_NS]) == 32
        assert on - off == 128 * 11 * BIT_NS
        assert not [t for t, f in rec.frames if off + 8 * BIT_NS < t < on]  # after its error delimiter
        since = on
    assert rt.bus.stats.busoff_recoveries == len(offs)
    # TEC counted from 0 again at the last recovery
    assert rt.bus.tec["PLANT"] == 8 * len([t for t in errors if t > since]) - len(
        [t for t, f in rec.frames if not f.is_error and t > min(t for t in errors if t > since)])
    # frames resume after the window: the backlog of the last error phase, then one per ms; the ones
    # handed over while bus-off are lost, every other one is sent
    data = [t for t, f in rec.frames if not f.is_error]
    assert len([t for t in data if t > 35 * ms]) == 15
    assert rt.bus.stats.per_id[0x100] + rt.bus.stats.lost_busoff == 50


def test_persistent_errors_take_the_transmitter_bus_off(network: Network) -> None:
    ms = 1_000_000
    plan = FaultPlan([ErrorFrames(frozenset({0x100}), 1.0, Window(10 * ms, 30 * ms))])
    rec = FrameRecorder()
    listener = Listener(network)
    rt = VirtualRuntime([Talker(network), listener], faults=plan, listeners=[rec], seed=5)
    rt.run(0.05)
    errors = [t for t, f in rec.frames if f.is_error]
    assert rt.bus.stats.busoff_events >= 1
    assert len(errors) >= 32
    # bus-off lasts 128 * 11 bits = 2.816 ms: frames queued in that time are lost
    data_times = [t for t, f in rec.frames if not f.is_error and f.arbitration_id == 0x100]
    gap = max(b - a for a, b in zip(data_times, data_times[1:], strict=False))
    assert gap > 3 * ms
    # the listener's monitor times out while the transmitter is bus-off
    assert any(not ok for t, ok in listener.validity if 10 * ms < t)


def test_bus_off_fault_silences_a_node_for_its_recovery_time(network: Network) -> None:
    ms = 1_000_000
    plan = FaultPlan([BusOff("PLANT", 20 * ms, 5 * ms)])
    rec = FrameRecorder()
    rt = VirtualRuntime([Talker(network), Listener(network)], faults=plan, listeners=[rec])
    rt.run(0.05)
    times = [t for t, f in rec.frames]
    assert not [t for t in times if 20 * ms < t < 25 * ms]
    assert rt.bus.stats.lost_busoff == 5


def test_bus_load_matches_frame_lengths(network: Network) -> None:
    rec = FrameRecorder()
    rt = VirtualRuntime([Talker(network), Listener(network)], listeners=[rec])
    rt.run(1.0)
    bits = sum(frame_length_bits(f.arbitration_id, f.data) for _, f in rec.frames)
    assert rt.bus.stats.busy_bits == bits
    assert 0.2 < bits / 500_000 < 0.27  # one 8-byte frame per ms: ~25 % load


def test_fault_spec_errors_are_clear(network: Network) -> None:
    from canhil.errors import FaultSpecError

    with pytest.raises(FaultSpecError, match="unknown fault 'explode'"):
        parse_faults("explode:p=1")
    with pytest.raises(FaultSpecError, match="'NoSuchMsg' is neither"):
        parse_faults("drop:id=NoSuchMsg", network)
    with pytest.raises(FaultSpecError, match="p=2.0 not in"):
        parse_faults("drop:p=2")
    plan = parse_faults("drop:id=0x100|ETC_Cmd,p=0.5,start=1,end=2; silence:node=ECU", network)
    assert plan.faults[0] == Drop(frozenset({0x100, 0x080}), 0.5, Window(10**9, 2 * 10**9))


class LateQueuer(Node):
    """Queues a high-id frame, then a low-id one while the first is on the bus."""

    def __init__(self, network: Network) -> None:
        super().__init__(network, "A")
        self.every(1.0, self._first)
        self.every(1.0, self._second, phase_s=100e-6)

    def _first(self, t_ns: int) -> None:
        assert self._port is not None
        self._port.send(Frame(0x300, bytes(8), sender="A"))

    def _second(self, t_ns: int) -> None:
        assert self._port is not None
        self._port.send(Frame(0x010, bytes(8), sender="A"))


def test_frame_on_the_bus_is_committed_when_a_higher_priority_one_is_queued(network: Network) -> None:
    rec = FrameRecorder()
    VirtualRuntime([LateQueuer(network), Burst(network, "B", [])], listeners=[rec]).run(0.01)
    # 0x300 started at t = 0 and ends after ~250 us; 0x010 queued at 100 us waits for it
    assert [f.arbitration_id for _, f in rec.frames] == [0x300, 0x010]


def test_freeze_repeats_the_last_payload_only_the_counter_check_sees_it(network: Network) -> None:
    ms = 1_000_000
    plan = parse_faults("freeze:id=ETC_Sensor,start=0.010,end=0.015", network)
    rec = FrameRecorder()
    listener = Listener(network)
    rt = VirtualRuntime([Talker(network), listener], faults=plan, listeners=[rec])
    rt.run(0.03)
    sensor = [(t, f.data) for t, f in rec.frames if f.arbitration_id == 0x100]
    frozen = [d for t, d in sensor if 10 * ms <= t < 15 * ms]  # sent 10-14 ms, delivered a frame later
    before = [d for t, d in sensor if t < 10 * ms][-1]
    assert frozen and all(d == before for d in frozen)  # the stale frame, CRC and counter included
    assert rt.bus.stats.frozen == len(frozen)
    errors = listener.monitor.errors
    # every stale frame is a repeated counter, but the first one after the 3-cycle timeout, which only
    # resynchronises the counter (one good frame: still not valid)
    assert errors["crc"] == 0 and errors["counter_repeated"] == len(frozen) - 1
    # invalid while frozen, valid again two fresh frames later
    assert not [ok for t, ok in listener.validity if 10.5 * ms < t < 15 * ms and ok]
    assert all(ok for t, ok in listener.validity if t > 18 * ms)
