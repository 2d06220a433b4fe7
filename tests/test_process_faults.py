"""Process faults in real time on ``udp_multicast``: SIGKILL the ECU, the plant, the logger.

The same behaviours on SocketCAN ``vcan0`` are in ``hil_tests/test_socketcan.py``
(the VM tier). The judges are :mod:`hil_tests.process_faults`; the time scale is
``auto`` (measured, escalated only when the processes' own reports say the
schedule was not held) and recorded for the "real time" summary.
"""

from __future__ import annotations

import errno
import json
import os
import signal
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from pathlib import Path

import can
import pytest

from canhil.buslog import REALTIME_FLUSH_S, BusLog
from canhil.loadtest import LOAD_ID, PAYLOAD, count
from canhil.realtime import RealtimeRuntime
from canhil.runner.report import failures, verdict_table
from canhil.runner.rtrun import MAX_TIME_SCALE, PROCESS_FAULT_LATE_S, ProcessFault, run_realtime_auto
from canhil.runner.scenario import RunConfig, load_scenarios
from hil_tests import process_faults as pf

SCENARIOS = load_scenarios()
PRIORITY = 50


def _bus(offset: int) -> tuple[str, list[str]]:
    pid = os.getpid()
    return f"239.74.{130 + (pid + offset) % 40}.{pid % 200 + 20}", [f"port={41000 + (pid * 7 + offset) % 20000}"]


def _run_process_fault(loop: pf.Loop, role: str, tmp_path: Path, record_realtime: Callable[..., None],
                       offset: int) -> None:
    scenario = SCENARIOS[loop.scenario]
    channel, options = _bus(offset)
    result, timing, notes = run_realtime_auto(
        scenario, RunConfig(controller="smc"), tmp_path, interface="udp_multicast", channel=channel,
        bus_options=options, priority=PRIORITY, scenario_faults=False,
        process_faults=[pf.process_fault(loop, role)], judge=pf.JUDGES[role](scenario, loop))
    scale = result.metrics["time_scale"]
    held = result.metrics["schedule_held"] == 1.0
    record_realtime(scale, int(result.metrics["time_scale_runs"]), held, notes)
    kills = timing["process_faults"]
    assert [k["role"] for k in kills] == [role]
    if not held:  # a late kill or join counts as not keeping up too: retried slower, up to the last scale
        assert scale == MAX_TIME_SCALE
        pytest.skip(f"schedule not held even at x{scale:g}: {notes[-1]}")
    # the kill came when asked (scenario time; the parent may wake a little late on a busy machine)
    assert kills[0]["killed_at_s"] == pytest.approx(loop.kill_at_s, abs=PROCESS_FAULT_LATE_S)
    # the restarted process joined the schedule where the old one left it, at the restart time
    assert timing[role]["joined_at_s"] == pytest.approx(loop.restart_at_s, abs=PROCESS_FAULT_LATE_S)
    assert result.passed, "\n".join([*notes, verdict_table([[result]]), failures([[result]])])


@pytest.mark.realtime
def test_ecu_sigkilled_then_restarted_plant_vents_and_loop_recovers(
        tmp_path: Path, record_realtime: Callable[..., None]) -> None:
    """pta_timeout with its ECU process SIGKILLed at 1.0 s and a fresh one from 1.6 s: the plant VENTs
    within 3 cycles, the throttle closes in the plant's own time, the new ECU's counters are accepted,
    CLOSED_LOOP again and the throttle settles (the scenario's own verdicts)."""
    _run_process_fault(pf.PTA, "ECU", tmp_path, record_realtime, 0)


@pytest.mark.realtime
@pytest.mark.parametrize("loop", ["etc", "pta"])
def test_plant_sigkilled_then_restarted_ecu_falls_back_and_recovers(
        loop: str, tmp_path: Path, record_realtime: Callable[..., None]) -> None:
    """etc: the electronic throttle holding 30 deg, its plant process SIGKILLed at 0.3 s and a fresh one
    from 0.7 s; pta: the pneumatic throttle holding 50 deg, 1.0-1.6 s. The ECU reports FaultTimeout and
    commands its safe output (0 V; VENT) within its timeout + a cycle and holds it, then resynchronises
    on the new plant's counters, reports CLOSED_LOOP and settles the plate."""
    _run_process_fault(pf.LOOPS[loop], "PLANT", tmp_path, record_realtime, 1 if loop == "etc" else 4)


def test_process_fault_rules() -> None:
    with pytest.raises(ValueError, match="TESTER"):
        ProcessFault("TESTER", 0.3)
    with pytest.raises(ValueError, match="after"):
        ProcessFault("ECU", 0.5, 0.4)
    scenario = SCENARIOS["pta_timeout"]
    # a fresh PTA ECU needs 2 good frames of its 10 ms inputs before it acts
    assert pf.startup_s(scenario, RunConfig(controller="smc")) == pytest.approx(0.020)
    assert pf.sensor_timeout_s(SCENARIOS["etc_cmd_timeout"], RunConfig(controller="smc"),
                               "ETC_Sensor") == pytest.approx(0.003)


# -- the logging process ------------------------------------------------------------

class _Sender(threading.Thread):
    """Numbered frames at ``rate`` per second on the bus until stopped; ``sent`` counts them."""

    def __init__(self, bus: can.BusABC, rate: float) -> None:
        super().__init__(daemon=True)
        self.bus, self.rate = bus, rate
        self.sent = 0
        self.halt = threading.Event()

    def run(self) -> None:
        t0 = time.monotonic()
        while not self.halt.is_set():
            due = int((time.monotonic() - t0) * self.rate) + 1
            while self.sent < due:
                self.bus.send(can.Message(arbitration_id=LOAD_ID, data=PAYLOAD.pack(self.sent, 7),
                                          is_extended_id=False))
                self.sent += 1
            time.sleep(0.001)


def _logger(path: Path, channel: str, options: list[str]) -> subprocess.Popen[str]:
    cmd = [sys.executable, "-m", "canhil.loadtest", "log", "--out", str(path), "--interface", "udp_multicast",
           "--channel", channel, *[a for o in options for a in ("--bus-option", o)]]
    proc = subprocess.Popen(cmd, stdout=subprocess.PIPE, text=True)
    assert proc.stdout is not None
    assert proc.stdout.readline().strip() == "READY"
    return proc


LOGGER_LAG_S = 0.1
"""What a logging process on a busy machine may not have read yet when killed (its socket's backlog)."""
KILL_LOSS_S = REALTIME_FLUSH_S + LOGGER_LAG_S
"""The stated loss of a SIGKILLed logger: the frames of the last flush interval and its read backlog."""


@pytest.mark.realtime
def test_logger_sigkilled_keeps_its_log_up_to_the_last_flush(tmp_path: Path,
                                                             record_realtime: Callable[..., None]) -> None:
    """A logger SIGKILLed after 1.5 s of 2000 frames/s: its BLF (never closed) reads back every frame
    from the first up to at most :data:`KILL_LOSS_S` before the kill, with no gap; cut anywhere, the
    file still gives a gap-free prefix, frame by frame."""
    record_realtime(1.0)
    channel, options = _bus(2)
    path = tmp_path / "killed.blf"
    logger = _logger(path, channel, options)
    bus = can.Bus(interface="udp_multicast", channel=channel, port=int(options[0].split("=")[1]))
    rate = 2000.0
    sender = _Sender(bus, rate)
    sender.start()
    try:
        time.sleep(1.5)
        logger.send_signal(signal.SIGKILL)
        sent_at_kill = sender.sent
        logger.wait(timeout=10)
        time.sleep(0.2)
    finally:
        sender.halt.set()
        sender.join()
        bus.shutdown()
    assert logger.returncode == -signal.SIGKILL
    got = count(path, run_id=7)
    # readable, from the first frame, without a gap
    assert got["first"] == 0 and got["missing"] == 0 and got["duplicates"] == 0
    lost = sent_at_kill - (got["last"] + 1)
    print(f"logger SIGKILLed with {sent_at_kill} frames sent: {got['frames']} in its log, "
          f"{lost} lost ({lost / rate * 1e3:.0f} ms of frames; stated bound {KILL_LOSS_S * 1e3:.0f} ms)")
    assert -rate * 0.01 <= lost <= rate * KILL_LOSS_S
    # a truncated BLF: every cut gives a gap-free prefix, never fewer frames for more bytes
    raw = path.read_bytes()
    recovered = []
    for frac in (0.25, 0.5, 0.75, 0.9, 0.999):
        cut = tmp_path / f"cut-{frac}.blf"
        cut.write_bytes(raw[: int(len(raw) * frac)])
        c = count(cut, run_id=7)
        assert c["frames"] == 0 or (c["first"] == 0 and c["missing"] == 0)
        recovered.append(c["frames"])
    assert recovered == sorted(recovered) and recovered[-1] > 0
    assert recovered[-1] <= got["frames"]


def test_buslog_flush_makes_the_frames_readable_before_close(tmp_path: Path) -> None:
    """A flushed BLF log reads back while its writer is still open (as after a SIGKILL)."""
    path = tmp_path / "open.blf"
    log = BusLog(path, epoch=0.0, flush_s=0.05)
    t = time.time()
    for k in range(300):
        log.write_message(can.Message(timestamp=t + k * 1e-3, arbitration_id=LOAD_ID,
                                      data=PAYLOAD.pack(k, 1), is_extended_id=False))
    assert not log.maybe_flush(time.monotonic())  # not due yet
    assert log.flush_due is not None
    assert log.maybe_flush(time.monotonic() + 1.0)
    assert log.flush_due is None and log.flushes == 1
    got = count(path, run_id=1)
    assert (got["frames"], got["first"], got["last"], got["missing"]) == (300, 0, 299, 0)
    log.close()


# -- transmit back-pressure -------------------------------------------------------------

class _FullQueueBus(can.BusABC):
    """A virtual bus whose transmit queue is full (``ENOBUFS``) for every other send attempt."""

    def __init__(self, channel: str) -> None:
        self.inner = can.Bus(interface="virtual", channel=channel)
        self.attempts = 0
        super().__init__(channel=channel)

    def send(self, msg: can.Message, timeout: float | None = None) -> None:
        self.attempts += 1
        if self.attempts % 2 == 0:
            raise can.CanOperationError("Failed to transmit: No buffer space available", errno.ENOBUFS)
        self.inner.send(msg, timeout)

    def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
        return self.inner.recv(timeout), False

    def shutdown(self) -> None:
        self.inner.shutdown()
        super().shutdown()


def test_enobufs_is_backpressure_counted_and_retried(network: object, tmp_path: Path) -> None:
    """Every other send refused with ENOBUFS: no crash, every frame goes out once, in order, and the
    refusals are counted (the SocketCAN version, with a shrunk txqueuelen, is in the VM tier)."""
    from canhil.node import Frame, Node

    class Burst(Node):
        """Three numbered raw frames every millisecond."""

        def __init__(self) -> None:
            super().__init__(network, "TESTER")  # type: ignore[arg-type]
            self.seq = 0
            self.every(0.001, self.burst, name="burst")

        def burst(self, t_ns: int) -> None:
            port = self._port
            assert port is not None
            for _ in range(3):
                port.send(Frame(LOAD_ID, PAYLOAD.pack(self.seq, 3), sender=self.name))
                self.seq += 1

    channel = f"enobufs-{os.getpid()}"
    listener = can.Bus(interface="virtual", channel=channel)
    node = Burst()
    bus = _FullQueueBus(channel)
    runtime = RealtimeRuntime([node], bus, log=tmp_path / "tx.blf")
    try:
        runtime.run(0.2, handle_signals=False)
    finally:
        runtime.close()
    got = []
    while (msg := listener.recv(0.0)) is not None:
        got.append(PAYLOAD.unpack(bytes(msg.data))[0])
    listener.shutdown()
    assert runtime.tx_backpressure > 0 and runtime.tx_errors == 0 and runtime.tx_dropped == 0
    assert runtime.tx_retried > 0
    assert got == list(range(len(got))) and len(got) == runtime.tx_frames
    # every frame the node made went out or still waits for buffer space at the end: none lost
    assert node.seq >= 100 and len(got) + len(runtime._tx_queue) == node.seq
    logged = count(tmp_path / "tx.blf", run_id=3)
    assert logged["frames"] == len(got) and logged["missing"] == 0


# -- load without loss (short; the 60 s figure is bench/bench_logger_load.py) -------------

LOAD_TEST_S = 3.0


@pytest.mark.realtime
def test_logger_at_full_bus_load_loses_no_frame(tmp_path: Path, record_realtime: Callable[..., None]) -> None:
    """4,500 frames/s (100 % of 500 kbit/s) for 3 s from another process: the logger logs every one."""
    record_realtime(1.0)
    channel, options = _bus(3)
    path = tmp_path / "load.blf"
    logger = _logger(path, channel, options)
    sender = subprocess.run(
        [sys.executable, "-m", "canhil.loadtest", "send", "--rate", "4500", "--seconds", str(LOAD_TEST_S),
         "--run-id", "11", "--interface", "udp_multicast", "--channel", channel,
         *[a for o in options for a in ("--bus-option", o)]],
        capture_output=True, text=True, timeout=120, check=True)
    time.sleep(0.5)
    logger.send_signal(signal.SIGINT)
    out, _ = logger.communicate(timeout=30)
    sent = json.loads(sender.stdout)
    logged = json.loads(out)
    got = count(path, run_id=11)
    print(f"sent {sent['sent']} at {sent['rate']:.0f} frames/s; logged {got['frames']}, "
          f"missing {got['missing']}, logger CPU {100 * logged['cpu_s'] / logged['wall_s']:.0f} %")
    assert sent["errors"] == 0
    assert sent["rate"] >= 4400 and sent["sent"] >= 4400 * LOAD_TEST_S  # it did load the bus fully
    assert (got["frames"], got["first"], got["last"]) == (sent["sent"], 0, sent["sent"] - 1)
    assert got["missing"] == 0 and got["duplicates"] == 0 and got["out_of_order"] == 0
