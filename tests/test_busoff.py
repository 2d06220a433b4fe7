"""Fault confinement of the simulated bus (ISO 11898-1, clause 12), measured exactly.

TEC +8 per error frame of the transmitter and -1 per good frame; error-passive above 127 with 8 bits
of suspend transmission; bus-off above 255; recovery after 128 occurrences of 11 consecutive
recessive bits, counted here independently of the bus model from the frames the log recorded.
"""

from __future__ import annotations

import random
from pathlib import Path

import pytest

from canhil.codec import Network
from canhil.errors import FaultSpecError
from canhil.faults import BusOff, ErrorFrames, FaultPlan, Window, parse_faults
from canhil.frames import ERROR_FRAME_BITS, INTERMISSION_BITS, frame_length_bits
from canhil.node import Frame, Node
from canhil.simbus import BUSOFF_RECOVERY_BITS, SUSPEND_BITS
from canhil.virtual import FrameRecorder, VirtualRuntime

BIT_NS = 2000  # 500 kbit/s
MS = 1_000_000
AT_BIT = 40
"""Where the stub generator puts every error (bits after the start of frame)."""


class FixedRng(random.Random):
    """Every error at bit :data:`AT_BIT`: error frames of a known length."""

    def randrange(self, start: int, stop: int | None = None, step: int = 1) -> int:
        return AT_BIT


class Sender(Node):
    """Sends a raw 8-byte frame of ``message``'s id every ``period_s`` from ``phase_s``; keeps what it receives."""

    def __init__(self, network: Network, name: str, message: str, period_s: float, phase_s: float = 0.0) -> None:
        super().__init__(network, name)
        self.frame_id = network[message].frame_id
        self.every(period_s, self._send, phase_s=phase_s)
        self.received: list[int] = []
        self.on_any(lambda t, f: self.received.append(t))

    def _send(self, t_ns: int) -> None:
        assert self._port is not None
        self._port.send(Frame(self.frame_id, bytes(8), sender=self.name))


def _runs_until_recovery(off_ns: int, frames: list[tuple[int, Frame]], sender: str) -> int:
    """The instant of the 128th run of 11 recessive bits after ``off_ns``, from the recorded frames alone.

    A data frame recorded at ``t`` (its end of frame) started ``bits - 3`` bits earlier and its recessive
    tail (ACK delimiter, end of frame) began 8 bits before ``t``; an error frame's delimiter began 8 bits
    before ``t``. Between a tail's start and the next start of frame the bus is recessive.
    """
    count = 0
    run_start = off_ns
    for t, f in frames:
        if t <= off_ns or f.sender == sender:
            continue
        assert not f.is_error, "the reference handles data frames of the other nodes only"
        sof = t - (frame_length_bits(f.arbitration_id, f.data) - INTERMISSION_BITS) * BIT_NS
        runs = (sof - run_start) // (11 * BIT_NS)
        if count + runs >= 128:
            break
        count += runs
        run_start = t - 8 * BIT_NS
    return run_start + (128 - count) * 11 * BIT_NS


def _bus_off_run(network: Network, others: list[Node], window_ms: tuple[float, float], seconds: float = 0.03,
                 ) -> tuple[VirtualRuntime, FrameRecorder, Sender]:
    victim = Sender(network, "PLANT", "ETC_Sensor", 0.001)
    plan = FaultPlan([ErrorFrames(frozenset({0x100}), 1.0,
                                  Window(round(window_ms[0] * MS), round(window_ms[1] * MS)))])
    rec = FrameRecorder()
    rt = VirtualRuntime([victim, *others], faults=plan, listeners=[rec], seed=3)
    rt.bus.rng = FixedRng()
    rt.run(seconds)
    return rt, rec, victim


def test_tec_passive_then_bus_off_then_recovery_after_128_times_11_bits_on_an_idle_bus(network: Network) -> None:
    listener = Sender(network, "ECU", "ECU_Status", 1.0, phase_s=0.5)  # one frame, at 0.5 s: an idle bus
    rt, rec, victim = _bus_off_run(network, [listener], (1.0, 6.0), seconds=0.03)
    bus = rt.bus
    errors = [t for t, f in rec.frames if f.is_error]
    # TEC +8 per error: error-passive at the 16th (128 > 127), bus-off at the 32nd (256 > 255)
    # (the counters change where the error is detected, the error flag and delimiter follow)
    assert bus.passive_log[0] == ("PLANT", errors[15] - ERROR_FRAME_BITS * BIT_NS)
    assert len(bus.busoff_log) == 1
    node, off, on = bus.busoff_log[0]
    assert node == "PLANT" and len([t for t in errors if t <= off + 8 * BIT_NS]) == 32
    # bus-off from the end of the 32nd error flag (its 8-bit delimiter follows)
    assert off == errors[31] - 8 * BIT_NS
    # recovery: 128 x 11 recessive bits on the idle bus, exactly 2.816 ms
    assert on - off == BUSOFF_RECOVERY_BITS * BIT_NS == 2_816_000
    assert bus.stats.busoff_recoveries == 1 and bus.tec["PLANT"] == 0 and bus.rec["PLANT"] == 0
    assert bus.error_state("PLANT") == "active"
    # error-passive: each retransmission waits intermission + 8 bits of suspend transmission
    attempt = (AT_BIT + ERROR_FRAME_BITS) * BIT_NS
    gaps = [b - a for a, b in zip(errors, errors[1:], strict=False)]
    assert gaps[:15] == [attempt + INTERMISSION_BITS * BIT_NS] * 15
    assert gaps[15:31] == [attempt + (INTERMISSION_BITS + SUSPEND_BITS) * BIT_NS] * 16
    # frames resume: the first ETC_Sensor handed to the controller after recovery goes out (the window
    # has closed by then), the ones handed to it while bus-off are lost
    data = [t for t, f in rec.frames if not f.is_error and f.arbitration_id == 0x100]
    after = [t for t in data if t > on]
    first_task = (on // MS + 1) * MS
    assert after[0] == first_task + (frame_length_bits(0x100, bytes(8)) - INTERMISSION_BITS) * BIT_NS
    assert not [t for t in data if off < t < on]
    assert bus.stats.lost_busoff >= 2


def test_bus_off_recovery_with_traffic_equals_the_standard_count_of_recessive_runs(network: Network) -> None:
    # the other node keeps sending every 0.5 ms (half the bus): each of its frames ends a recessive run and loses the
    # unfinished part of it, so recovery takes longer than 2.816 ms by exactly what the frames cost
    other = Sender(network, "ECU", "ECU_Status", 0.0005, phase_s=0.0001)
    rt, rec, victim = _bus_off_run(network, [other], (1.0, 10.0), seconds=0.03)
    node, off, on = rt.bus.busoff_log[0]
    expected = _runs_until_recovery(off, rec.frames, "PLANT")
    assert on == expected
    assert on - off > BUSOFF_RECOVERY_BITS * BIT_NS
    # the bus-off node received nothing while bus-off, and again after it rejoined
    assert not [t for t in victim.received if off < t < on]
    assert [t for t in victim.received if t > on]
    assert rt.bus.tec["PLANT"] == 0 and rt.bus.stats.busoff_recoveries == 1


def test_bus_off_fault_uses_the_standard_recovery_unless_a_duration_is_given(network: Network) -> None:
    for plan, duration in ((parse_faults("busoff:node=PLANT,at=0.0105"), BUSOFF_RECOVERY_BITS * BIT_NS),
                           (FaultPlan([BusOff("PLANT", 10_500_000, 5 * MS)]), 5 * MS)):
        rec = FrameRecorder()
        rt = VirtualRuntime([Sender(network, "PLANT", "ETC_Sensor", 0.001)], faults=plan, listeners=[rec])
        rt.run(0.03)
        node, off, on = rt.bus.busoff_log[0]
        assert (node, off, on - off) == ("PLANT", 10_500_000, duration)
        assert not [t for t, f in rec.frames if off < t < on]
        assert [t for t, f in rec.frames if t > on]


def test_receivers_count_errors_and_good_frames(network: Network) -> None:
    listener = Sender(network, "ECU", "ECU_Status", 0.010, phase_s=0.0001)
    rt, rec, _ = _bus_off_run(network, [listener], (1.0, 2.0), seconds=0.012)
    errors = len([1 for _, f in rec.frames if f.is_error])
    first = min(t for t, f in rec.frames if f.is_error)
    good_plant = len([1 for t, f in rec.frames if not f.is_error and f.sender == "PLANT" and t > first])
    # REC +1 per error frame the ECU saw, -1 per good frame it received (not below 0)
    assert 0 < errors < 16
    assert rt.bus.rec["ECU"] == max(0, errors - good_plant)
    assert rt.bus.tec["PLANT"] == 8 * errors - good_plant
    assert rt.bus.error_state("ECU") == "active"


@pytest.mark.parametrize("spec", ["busoff:node=PLANT,at=0.001,duration=0.002", "busoff:node=PLANT,at=0.001"])
def test_bus_off_replays_bit_for_bit(network: Network, spec: str) -> None:
    logs = []
    for _ in range(2):
        rec = FrameRecorder()
        VirtualRuntime([Sender(network, "PLANT", "ETC_Sensor", 0.001),
                        Sender(network, "ECU", "ECU_Status", 0.0003)],
                       faults=parse_faults(spec), listeners=[rec], seed=1).run(0.01)
        logs.append([(t, f.arbitration_id) for t, f in rec.frames])
    assert logs[0] == logs[1]


def test_closed_loop_bus_off_equals_the_reference_read_back_from_the_log(tmp_path: Path) -> None:
    """``etc_busoff_ecu``'s bus-offs as the bus model applied them and as the scenario's judge recomputes them
    from the log alone (TEC from the error frames, recovery from the recorded frames' lengths)."""
    from canhil.runner.scenario import RunConfig, load_scenarios
    from hil_tests.fault_scenarios import confinement

    scenario = load_scenarios()["etc_busoff_ecu"]
    config = scenario.config_for(RunConfig(controller="smc"))
    rec = FrameRecorder()
    plan = parse_faults(scenario.faults, config.net())
    with VirtualRuntime(scenario.build(config), faults=plan, log=tmp_path / "log.blf", listeners=[rec]) as rt:
        rt.run(scenario.duration_s)
    conf = confinement(tmp_path / "log.blf", config)
    t0 = rec.frames[0][0]  # log times count from the first frame
    simulated = [(node, off - t0, on - t0) for node, off, on in rt.bus.busoff_log]
    read_back = [(b.node, round(b.off_s * 1e9), round(b.rejoin_s * 1e9)) for b in conf.busoffs]
    assert len(simulated) >= 2 and conf.reference_ok
    assert read_back == simulated
    assert all(on - off > BUSOFF_RECOVERY_BITS * BIT_NS for _, off, on in simulated)  # the plant's traffic


def test_error_count_destroys_at_least_that_many_attempts_past_the_window(network: Network) -> None:
    """``count=17``: a window too short for 17 attempts still destroys 17 in a row (TEC 136, error-passive),
    then no more; without ``count`` the same window destroys fewer and the node stays error-active."""
    assert parse_faults("error:id=0x100,start=0.001,end=0.0011,count=17").faults[0] == ErrorFrames(
        frozenset({0x100}), 1.0, Window(1 * MS, 1_100_000), 17)
    for bad in ("count=-1", "count=2.5"):
        with pytest.raises(FaultSpecError, match="count"):
            parse_faults(f"error:id=0x100,start=0.001,{bad}")
    for count, errors in ((17, 17), (0, 1)):
        victim = Sender(network, "PLANT", "ETC_Sensor", 0.001)
        listener = Sender(network, "ECU", "ECU_Status", 1.0, phase_s=0.5)
        plan = FaultPlan([ErrorFrames(frozenset({0x100}), 1.0, Window(1 * MS, 1_100_000), count)])
        rec = FrameRecorder()
        rt = VirtualRuntime([victim, listener], faults=plan, listeners=[rec], seed=3)
        rt.bus.rng = FixedRng()
        rt.run(0.01)
        # without count only the first attempt (40 + 14 + 3 bits = 114 us) starts in the 100 us window
        assert len([f for _, f in rec.frames if f.is_error]) == errors
        passive = [n for n, _ in rt.bus.passive_log]
        assert passive == (["PLANT"] if count else [])
        assert not rt.bus.busoff_log
