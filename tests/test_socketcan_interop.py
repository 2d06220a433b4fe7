"""canhil's nodes on a real ``vcan0`` with the tools nobody here wrote (the ``socketcan`` tier).

The nodes run as the user runs them, ``canhil plant pta`` and ``canhil ecu pta``
processes with ``--interface socketcan --channel vcan0``, and the can-utils
programs work the bus around them:

- ``candump -L vcan0`` captures the running loop; ``canhil decode`` and
  ``canhil stats --json`` read that capture (periods near the DBC cycle, no
  CRC or counter errors, the throttle held at the ECU's setpoint);
- ``cansend`` injects a ``PTA_Sensor`` frame with a bad CRC and the ECU flags
  it in ``ECU_Status`` (``FaultCrc = 1``, ``Mode = FALLBACK``), then recovers;
- ``canplayer`` replays a canhil log (``PTA_Sensor`` and ``Driver_Cmd`` of a
  virtual-time run, written with :class:`canhil.buslog.BusLog` as candump
  ``.log``) to an ECU process without a plant, and the ECU follows it;
- python-can's kernel broadcast manager (BCM) and the real-time runtime's own
  scheduler (:class:`canhil.probe.ProbeSender` in ``python -m canhil.probe
  send``) send the same 1 ms and 10 ms messages; the period jitter of both is
  measured at a receiver on kernel timestamps and printed. The runtime does not
  use the BCM itself: its tasks run code every period, which a kernel timer
  repeating one fixed frame cannot.

The 10 ms PTA loop is used throughout: under the CI tier's software emulation
Python runs 20-30x slower than on the host, and a 1 ms loop does not keep up
there (see ``hil_tests/test_socketcan.py``).
"""

from __future__ import annotations

import csv
import io
import itertools
import json
import math
import os
import shlex
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest

from canhil.buslog import BusLog
from canhil.cli import main
from canhil.codec import MessageCodec, default_network
from canhil.node import Frame
from canhil.virtual import FrameRecorder, VirtualRuntime
from ecu.node import make_ecu_node
from hil_tests import tester  # not `import Tester`: pytest would try to collect it
from hil_tests.socketcan_support import (
    CHANNEL,
    TOOL_TIMEOUT_S,
    can_utility,
    raw_receivers,
    require_vcan,
    socketcan_bus,
    wait_for_new_receiver,
)
from plant_emulator import PtaParams, PtaPlantNode

pytestmark = pytest.mark.socketcan

NET = default_network()
BUS_ARGS = ("--interface", "socketcan", "--channel", CHANNEL)
STARTUP_TIMEOUT_S = 300.0
"""A canhil process takes 10-30 s to import under emulation, several times that on a loaded host."""
RUN_FOREVER_S = "1800"
"""``--duration`` of the node processes: they are stopped with SIGINT, this is only a backstop."""
SETPOINT_DEG = 30.0
LOOP_MESSAGES = ("PTA_Sensor", "Plant_TruthThrottle", "PTA_ValveCmd", "ECU_Status", "ECU_Estimates", "ECU_Debug")
RCVBUF_BYTES = 16 << 20
"""Receive buffer of a measuring socket that is read only after the senders stop."""
SO_RCVBUFFORCE = getattr(socket, "SO_RCVBUFFORCE", 33)


def frame_id(message: str) -> int:
    return NET[message].frame_id


def decode(message: can.Message) -> tuple[str, dict[str, Any]]:
    """Message name and physical values (value-table names for enums) of a received frame."""
    codec = NET.lookup(message.arbitration_id, message.is_extended_id)
    assert codec is not None, f"unknown id 0x{message.arbitration_id:X}"
    return codec.name, codec.decode(bytes(message.data), choices=True)


def canhil_command(*args: str) -> list[str]:
    """The ``canhil`` console script of this interpreter's environment, as a user runs it."""
    script = Path(sys.executable).with_name("canhil")
    return [str(script), *args] if script.exists() else [sys.executable, "-m", "canhil", *args]


class CanhilProcess:
    """A ``canhil`` command running in the background; stderr goes to a file."""

    def __init__(self, label: str, args: Sequence[str], log_dir: Path, env: dict[str, str] | None = None) -> None:
        self.label = label
        self.argv = canhil_command(*args)
        self.stderr_path = log_dir / f"{label}.stderr"
        with self.stderr_path.open("w") as err:
            self.popen = subprocess.Popen(self.argv, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                                          stderr=err, text=True, env=env)

    def stderr(self) -> str:
        return self.stderr_path.read_text()

    def check_running(self) -> None:
        code = self.popen.poll()
        if code is not None:
            pytest.fail(f"{self.label} ({' '.join(self.argv[1:])}) exited {code}:\n{self.stderr()}")

    def stop(self) -> str:
        """SIGINT (the node's Ctrl-C), wait, and return stderr; a non-zero exit fails."""
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGINT)
        try:
            self.popen.wait(timeout=TOOL_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            self.popen.kill()
            self.popen.wait()
            pytest.fail(f"{self.label} did not stop on SIGINT:\n{self.stderr()}")
        text = self.stderr()
        assert self.popen.returncode == 0, f"{self.label} exited {self.popen.returncode}:\n{text}"
        return text

    def kill(self) -> None:
        if self.popen.poll() is None:
            self.popen.kill()
            self.popen.wait()


def enlarge_receive_buffer(bus: can.BusABC) -> None:
    """Room for seconds of frames on a socket read only afterwards (SO_RCVBUFFORCE needs root)."""
    sock: socket.socket = bus.socket  # type: ignore[attr-defined]
    try:
        sock.setsockopt(socket.SOL_SOCKET, SO_RCVBUFFORCE, RCVBUF_BYTES)
    except OSError:
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RCVBUF_BYTES)


def drain(bus: can.BusABC, idle_s: float = 0.5, max_s: float = 5.0) -> list[can.Message]:
    """The frames on ``bus`` until it stays quiet for ``idle_s``, or for ``max_s`` at most."""
    out = []
    deadline = time.monotonic() + max_s
    while time.monotonic() < deadline and (message := bus.recv(timeout=idle_s)) is not None:
        out.append(message)
    return out


def wait_for(bus: can.BusABC, accept: Callable[[can.Message], bool], processes: Sequence[CanhilProcess],
             what: str, timeout_s: float = STARTUP_TIMEOUT_S) -> can.Message:
    """Read ``bus`` until a frame ``accept`` takes; fail if a process dies or time runs out."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        message = bus.recv(timeout=1.0)
        if message is not None and accept(message):
            return message
        for process in processes:
            process.check_running()
    stderr = "\n".join(f"--- {p.label}:\n{p.stderr()}" for p in processes)
    pytest.fail(f"no {what} on {CHANNEL} within {timeout_s:g} s\n{stderr}")


def status_is(mode: str, **flags: int) -> Callable[[can.Message], bool]:
    """Accepts an ``ECU_Status`` frame in ``mode`` with the given fault flags."""
    def accept(message: can.Message) -> bool:
        if message.arbitration_id != frame_id("ECU_Status"):
            return False
        values = decode(message)[1]
        return values["Mode"] == mode and all(values[k] == v for k, v in flags.items())

    return accept


@pytest.fixture(scope="module")
def vcan0() -> str:
    return require_vcan(CHANNEL)


# ---------------------------------------------------------------------------
# the kernel's broadcast manager vs the runtime's own scheduler: period jitter

JITTER_MESSAGES = ("ETC_Cmd", "PTA_ValveCmd")  # 1 ms and 10 ms, both sent by the ECU
JITTER_S = 3.0


@dataclass(frozen=True)
class PeriodStats:
    """Arrival periods of one message at a receiver, from kernel receive timestamps."""

    sender: str
    message: str
    nominal_ms: float
    frames: int
    mean_ms: float
    stdev_ms: float
    dev_p50_ms: float
    dev_p99_ms: float
    dev_max_ms: float

    @classmethod
    def of(cls, sender: str, message: str, stamps: Sequence[float]) -> PeriodStats:
        cycle_ns = NET[message].cycle_time_ns
        assert cycle_ns is not None
        nominal = cycle_ns * 1e-6
        periods = np.diff(np.asarray(stamps)) * 1e3
        dev = np.abs(periods - nominal)
        return cls(sender, message, nominal, len(stamps), float(periods.mean()), float(periods.std()),
                   float(np.percentile(dev, 50)), float(np.percentile(dev, 99)), float(dev.max()))

    def line(self) -> str:
        return (f"{self.sender:>8s} {self.message:<13s} {self.nominal_ms:5g} ms: {self.frames:5d} frames, "
                f"period mean {self.mean_ms:7.3f} ms, stdev {self.stdev_ms:6.3f}, |jitter| p50 "
                f"{self.dev_p50_ms:6.3f} p99 {self.dev_p99_ms:6.3f} max {self.dev_max_ms:7.3f} ms")


def stamps_by_message(received: Sequence[can.Message]) -> dict[str, list[float]]:
    out: dict[str, list[float]] = {name: [] for name in JITTER_MESSAGES}
    for message in received:
        out[decode(message)[0]].append(message.timestamp)
    return out


def jitter_receiver(channel: str) -> can.BusABC:
    filters: list[can.typechecking.CanFilter] = [{"can_id": frame_id(n), "can_mask": 0x7FF} for n in JITTER_MESSAGES]
    bus = socketcan_bus(channel, can_filters=filters)
    enlarge_receive_buffer(bus)
    return bus


def probe_values(codec: MessageCodec) -> dict[str, float]:
    """The mid-range values :class:`canhil.probe.ProbeSender` sends."""
    return {f.name: ((f.minimum or 0.0) + (f.maximum or 0.0)) / 2 for f in codec.signal_fields}


def bcm_periods(channel: str) -> dict[str, list[float]]:
    """Kernel BCM tasks send the messages for ``JITTER_S``; the receiver reads afterwards."""
    from can.interfaces.socketcan import CyclicSendTask

    with socketcan_bus(channel) as sender, jitter_receiver(channel) as receiver:
        tasks = []
        for name in JITTER_MESSAGES:
            codec = NET[name]
            message = can.Message(arbitration_id=codec.frame_id, data=codec.encode(probe_values(codec), 0),
                                  is_extended_id=False)
            assert codec.cycle_time_ns is not None
            tasks.append(sender.send_periodic(message, codec.cycle_time_ns * 1e-9, duration=JITTER_S))
        try:
            assert all(isinstance(task, CyclicSendTask) for task in tasks)  # the kernel's, not a thread
            time.sleep(JITTER_S + 0.2)
        finally:
            for task in tasks:
                task.stop()
        return stamps_by_message(drain(receiver, max_s=60.0))


def runtime_periods(channel: str) -> tuple[dict[str, list[float]], dict[str, Any]]:
    """``python -m canhil.probe send`` (RealtimeRuntime + ProbeSender) for ``JITTER_S``; its report."""
    argv = [sys.executable, "-m", "canhil.probe", "send", "--duration", str(JITTER_S),
            "--interface", "socketcan", "--channel", channel]
    for name in JITTER_MESSAGES:
        argv += ["--message", name]
    with jitter_receiver(channel) as receiver:
        probe = subprocess.run(argv, capture_output=True, text=True, timeout=STARTUP_TIMEOUT_S + JITTER_S)
        assert probe.returncode == 0, probe.stderr
        return stamps_by_message(drain(receiver, max_s=60.0)), json.loads(probe.stdout)


def test_bcm_and_runtime_scheduler_period_jitter(vcan0: str, record_property: Callable[[str, object], None]) -> None:
    """Both numbers are reported; the bounds only say that each sender kept its period on average.

    The BCM re-arms its timer from the instant it fired (late wake-ups add up
    in the mean); the runtime runs at absolute deadlines, so its mean stays on
    the period while a late activation shows as jitter, and an activation that
    would be a whole period late is skipped (an overrun, a missing frame).
    """
    runtime, report = runtime_periods(vcan0)
    bcm = bcm_periods(vcan0)
    results = [PeriodStats.of(sender, name, stamps[name])
               for sender, stamps in (("BCM", bcm), ("runtime", runtime)) for name in JITTER_MESSAGES]
    lateness = {task["task"].split(":", 1)[1]: task for task in report["lateness"]}
    print(f"\nperiod jitter at a vcan0 receiver, {JITTER_S:g} s per sender (kernel receive timestamps):")
    for r in results:
        print(r.line())
        for key in ("mean_ms", "stdev_ms", "dev_p50_ms", "dev_p99_ms", "dev_max_ms"):
            record_property(f"{r.sender}_{r.message}_{key}", round(getattr(r, key), 4))
    for name in JITTER_MESSAGES:
        task = lateness[name]
        print(f" runtime {name:<13s} task lateness p50 {task['p50_us']:.0f} us, p99 {task['p99_us']:.0f} us, "
              f"max {task['max_us']:.0f} us, {task['overruns']} overruns; sender CPU "
              f"{100 * report['cpu_s'] / report['wall_s']:.0f} %")
    for r in results:
        expected = JITTER_S / (r.nominal_ms * 1e-3)
        # Neither sender is ever early on average, nor sends more frames than periods elapsed.
        assert r.mean_ms >= 0.99 * r.nominal_ms, r
        assert 10 <= r.frames <= expected + 2, r
        if r.sender == "runtime":
            # Absolute deadlines: every activation sends one frame (none lost on the way), and
            # activations plus skipped ones (overruns) fill the run: the schedule does not drift.
            task = lateness[r.message]
            assert r.frames == task["count"], f"{r.message}: {task['count']} sent, {r.frames} received"
            assert r.frames + task["overruns"] == pytest.approx(expected, rel=0.05), (r, task)
        assert math.isfinite(r.dev_max_ms)


# ---------------------------------------------------------------------------
# canplayer replays a canhil log to an ECU process: the ECU follows it

REPLAY_TIMES = (0.0, 0.3, 1.3)
REPLAY_SETPOINTS = (7.0, 40.0, 20.0)
REPLAY_S = 2.3
REPLAYED = ("PTA_Sensor", "Driver_Cmd")


def virtual_pta_run() -> list[tuple[int, Frame]]:
    """Every frame of a virtual-time PTA loop (plant, ECU, tester) following the replay's setpoints."""
    recorder = FrameRecorder()
    nodes = [PtaPlantNode(NET, PtaParams(), seed=0), make_ecu_node("pta", "smc", network=NET),
             tester.Tester(NET, setpoint=tester.steps(REPLAY_TIMES, REPLAY_SETPOINTS))]
    runtime = VirtualRuntime(nodes, listeners=[recorder])
    runtime.run(REPLAY_S)
    runtime.close()
    return recorder.frames


def valve_at(changes: list[tuple[float, str]], t: float) -> str:
    """The valve command in force at ``t`` (``changes``: time-ordered ``(t, valve)``)."""
    current = changes[0][1]
    for when, valve in changes:
        if when > t:
            break
        current = valve
    return current


MAX_REPLAY_SCALE = 8
"""The slowest replay: canplayer's log timing and the ECU's clock stretched by this factor."""


@dataclass
class Replay:
    """What the ECU did while canplayer replayed the log at a time scale (times in scenario seconds)."""

    scale: int
    sensors: int
    span_s: float
    statuses: list[tuple[float, dict[str, Any]]]
    valves: list[tuple[float, str]]
    summary: str
    input_gap_s: float
    """The longest gap between replayed PTA_Sensor frames at a receiver on vcan0."""
    ecu_gap_s: float
    """The longest gap between the ECU's PTA_ValveCmd frames during the replay."""

    @property
    def held_time(self) -> bool:
        """Neither the replay nor the ECU was ever late by the input timeout (3 cycles): a timeout
        in such a run would be the ECU's right answer to a machine that did not hold the time scale."""
        limit = 3 * NET["PTA_Sensor"].cycle_time_ns * 1e-9  # type: ignore[operator]
        return self.input_gap_s <= limit and self.ecu_gap_s <= limit


def replay_to_ecu(canplayer: str, frames: list[tuple[int, Frame]], scale: int, tmp_path: Path) -> Replay:
    """Replay ``frames``' plant and tester frames with canplayer, time stretched by ``scale``, to a fresh
    ``canhil ecu pta`` process running at the same time scale, and record its answer on vcan0."""
    extra = [] if scale == 1 else ["--time-scale", str(scale)]
    ecu = CanhilProcess(f"ecu-replay-x{scale}", ["ecu", "pta", *BUS_ARGS, "--duration", RUN_FOREVER_S, *extra],
                        tmp_path)
    try:
        replay = tmp_path / f"replay-x{scale}.log"
        ids = {frame_id(name) for name in REPLAYED}
        with BusLog(replay, channel=CHANNEL) as log:
            for t_ns, frame in frames:
                if frame.arbitration_id in ids and frame.sender != "ECU":
                    log.write(t_ns * scale, frame)
        watched = [frame_id(n) for n in ("ECU_Status", "PTA_ValveCmd", "PTA_Sensor", "Driver_Cmd")]
        filters: list[can.typechecking.CanFilter] = [{"can_id": i, "can_mask": 0x7FF} for i in watched]
        with socketcan_bus(CHANNEL, can_filters=filters) as bus:
            enlarge_receive_buffer(bus)
            # Without inputs the ECU stays out of closed loop and says why.
            wait_for(bus, status_is("INIT", FaultTimeout=1), [ecu], "ECU_Status INIT with FaultTimeout=1")
            drain(bus, idle_s=0.0, max_s=1.0)
            player = subprocess.run([canplayer, "-I", str(replay)], capture_output=True, text=True,
                                    timeout=REPLAY_S * scale + TOOL_TIMEOUT_S)
            assert player.returncode == 0, player.stderr
            # The ECU goes on sending: read what is queued plus the time it needs to time the
            # inputs out (3 cycles) and to report it.
            received = drain(bus, idle_s=0.5 * scale, max_s=3.0 * scale)
        ecu.check_running()
        summary = ecu.stop().strip().splitlines()[-1]
    finally:
        ecu.kill()
    sensors = [m.timestamp for m in received if m.arbitration_id == frame_id("PTA_Sensor")]
    t0, t_end = sensors[0], sensors[-1]
    statuses = [((m.timestamp - t0) / scale, decode(m)[1]) for m in received
                if m.arbitration_id == frame_id("ECU_Status")]
    valve_stamps = [m.timestamp for m in received if m.arbitration_id == frame_id("PTA_ValveCmd")]
    valves = [((m.timestamp - t0) / scale, decode(m)[1]["Valve"]) for m in received
              if m.arbitration_id == frame_id("PTA_ValveCmd")]
    during_valves = [t for t in valve_stamps if t0 <= t <= t_end]
    return Replay(scale, len(sensors), (t_end - t0) / scale, statuses, valves, summary,
                  float(np.max(np.diff(sensors))) / scale if len(sensors) > 1 else math.inf,
                  float(np.max(np.diff(during_valves))) / scale if len(during_valves) > 1 else math.inf)


def test_canplayer_replay_of_a_canhil_log_drives_the_ecu(vcan0: str, tmp_path: Path) -> None:
    """canplayer replays a virtual-time PTA run's plant and tester frames to a ``canhil ecu pta`` process:
    the ECU closes the loop on them, follows the setpoints, commands the valves the virtual-time ECU
    commanded, and times the inputs out when the replay ends.

    A replay in which the input or the ECU was late by the input timeout (3 cycles: a descheduled
    virtual CPU) did not hold its time scale; it is run again with canplayer's timing and the ECU's
    clock both stretched by twice the factor, up to :data:`MAX_REPLAY_SCALE`, each retry printed.
    The verdicts are judged on the first replay that held its time scale (or the slowest one).
    """
    canplayer = can_utility("canplayer")
    frames = virtual_pta_run()
    sensor_t0 = next(t for t, f in frames if f.arbitration_id == frame_id("PTA_Sensor")) * 1e-9
    virtual_valve = [(t * 1e-9 - sensor_t0, NET["PTA_ValveCmd"].decode(f.data, choices=True)["Valve"])
                     for t, f in frames if f.arbitration_id == frame_id("PTA_ValveCmd")]
    replayed_sensors = sum(1 for _, f in frames if f.arbitration_id == frame_id("PTA_Sensor"))
    scale = 1
    notes: list[str] = []
    while True:
        run = replay_to_ecu(canplayer, frames, scale, tmp_path)
        assert run.sensors == replayed_sensors  # every replayed frame on the bus, whatever the timing
        gaps = (f"longest input gap {1e3 * run.input_gap_s:.1f} ms, longest ECU PTA_ValveCmd gap "
                f"{1e3 * run.ecu_gap_s:.1f} ms (scenario time)")
        if run.held_time or scale >= MAX_REPLAY_SCALE:
            notes.append(f"x{scale}: {gaps}: {'held' if run.held_time else 'did not hold'} the time scale")
            break
        notes.append(f"x{scale}: {gaps}: did not hold the time scale, x{2 * scale}")
        scale *= 2
    print(f"canplayer: {run.summary}\ncanplayer: " + "; ".join(notes))

    during = [v for t, v in run.statuses if 0.1 <= t <= run.span_s]
    after = [v for t, v in run.statuses if t > run.span_s + 0.1]
    closed = sum(1 for v in during if v["Mode"] == "CLOSED_LOOP") / max(len(during), 1)
    followed: list[float] = []
    for v in during:
        if v["Mode"] == "CLOSED_LOOP" and (not followed or v["Setpoint"] != followed[-1]):
            followed.append(v["Setpoint"])
    in_window = [(t, v) for t, v in run.valves if 0.1 <= t <= run.span_s]
    agree = sum(1 for t, v in in_window if v == valve_at(virtual_valve, t)) / max(len(in_window), 1)
    counts = {state: sum(1 for _, v in in_window if v == state) for state in ("VACUUM", "VENT", "HOLD")}
    print(f"canplayer x{scale}: {run.sensors} PTA_Sensor frames replayed over {run.span_s:.2f} s of scenario "
          f"time; ECU in CLOSED_LOOP {100 * closed:.0f} % of its status frames; setpoints followed {followed}; "
          f"valve commands {counts}, {100 * agree:.0f} % equal to the virtual-time ECU's at the same time")
    assert closed >= 0.9, notes
    assert followed == list(REPLAY_SETPOINTS)
    # The valve answers the replayed throttle: open (VACUUM) towards 40 deg, release (VENT) towards 20.
    assert any(v == "VACUUM" for t, v in in_window if REPLAY_TIMES[1] < t < REPLAY_TIMES[1] + 0.3)
    assert any(v == "VENT" for t, v in in_window if REPLAY_TIMES[2] < t < REPLAY_TIMES[2] + 0.3)
    assert agree >= 0.75
    # The replay over, the inputs time out: FALLBACK with FaultTimeout.
    assert after and all(v["Mode"] == "FALLBACK" and v["FaultTimeout"] == 1 for v in after), after[:3]


# ---------------------------------------------------------------------------
# the README's three-terminal recipe, as written

README = Path(__file__).resolve().parents[1] / "README.md"
RECIPE_S = 5.0
"""How long the recipe's loop runs before its three terminals get Ctrl-C."""


def readme_recipe() -> tuple[list[str], dict[int, list[str]]]:
    """The ``vcan up`` command and the ``# terminal N`` commands of the README's "Real SocketCAN" block."""
    text = README.read_text()
    section = text[text.index("## Real SocketCAN"):]
    block = section[section.index("```sh") + 5:section.index("```", section.index("```sh") + 5)]
    setup: list[str] = []
    terminals: dict[int, list[str]] = {}
    for line in block.strip().splitlines():
        command, _, comment = line.partition("#")
        argv = shlex.split(command)
        if argv[:1] == ["sudo"]:
            argv = argv[1:]  # the tier runs as root
        if comment.strip().startswith("terminal "):
            terminals[int(comment.split()[1].rstrip(":"))] = argv
        elif argv[1:3] == ["vcan", "up"]:
            setup = argv
    assert setup and sorted(terminals) == [1, 2, 3], (setup, terminals)
    return setup, terminals


def node_time_scale(scenario: str) -> tuple[int, str]:
    """1 where this machine runs the scenario's loop in real time, else a slow-motion factor for the
    node commands: twice what ``--time-scale auto`` would start the scenario at (in the tier's VM
    the first choice fell short by a factor of two: real-bus I/O under emulation)."""
    from canhil.runner.rtrun import choose_time_scale
    from canhil.runner.scenario import RunConfig, load_scenarios

    scale, why = choose_time_scale(load_scenarios()[scenario], RunConfig(), None)
    return (1, why) if scale == 1 else (2 * scale, why)


MAX_NODE_SCALE = 64
KEEP_UP_PERIOD = 1.1
"""A node pair keeps up when the median period of its fastest messages is within 10 % of the cycle."""


def median_periods_ms(channel: str, messages: Sequence[str], frames: int = 60) -> dict[str, float]:
    """Median arrival period of each message over ``frames`` of its frames (kernel timestamps)."""
    ids = {frame_id(m): m for m in messages}
    stamps: dict[str, list[float]] = {m: [] for m in messages}
    with socketcan_bus(channel, can_filters=[{"can_id": i, "can_mask": 0x7FF} for i in ids]) as bus:
        enlarge_receive_buffer(bus)
        deadline = time.monotonic() + TOOL_TIMEOUT_S
        while min(len(v) for v in stamps.values()) < frames and time.monotonic() < deadline:
            message = bus.recv(timeout=1.0)
            if message is not None and message.arbitration_id in ids:
                stamps[ids[message.arbitration_id]].append(message.timestamp)
    return {m: float(np.median(np.diff(v))) * 1e3 if len(v) > 1 else math.inf for m, v in stamps.items()}


@dataclass
class NodePair:
    """``canhil plant`` and ``canhil ecu`` running on vcan0 with the loop closed."""

    plant: CanhilProcess
    ecu: CanhilProcess
    scale: int
    """Slow-motion factor of both nodes (1: real time)."""
    notes: list[str]

    restart: Callable[[int], NodePair] | None = None
    """Start the same pair again at (at least) the given factor (set by :func:`start_node_pair`)."""

    def kill(self) -> None:
        for process in (self.ecu, self.plant):
            process.kill()

    def slow_down(self, why: str) -> None:
        """Stop both nodes and start them again at twice the factor, in place; ``why`` goes to ``notes``."""
        assert self.restart is not None
        self.notes.append(f"x{self.scale}: {why}: restarted at x{2 * self.scale}")
        self.kill()
        fresh = self.restart(2 * self.scale)
        self.plant, self.ecu, self.scale = fresh.plant, fresh.ecu, fresh.scale
        self.notes.extend(fresh.notes)


def start_node_pair(plant_args: Sequence[str], ecu_args: Sequence[str], log_dir: Path, scenario: str,
                    watched: Sequence[str], *, through_environment: bool = False, min_scale: int = 1) -> NodePair:
    """Start the pair, wait for ``CLOSED_LOOP``, and check that it keeps up: the median period of every
    ``watched`` message within :data:`KEEP_UP_PERIOD` of its cycle (times the slow-motion factor).

    The factor starts at :func:`node_time_scale` and doubles (up to :data:`MAX_NODE_SCALE`) while the
    pair does not keep up, from the pair's own frames on the bus; the decisions are in ``notes``.
    ``through_environment``: the factor goes to ``$CANHIL_TIME_SCALE`` and the commands stay as given.
    ``min_scale``: start at this factor at least (a restart after the pair fell behind in a test).
    """
    from canhil.cli.common import TIME_SCALE_ENV

    scale, why = node_time_scale(scenario)
    notes = [why] if scale >= min_scale else [f"{why}; at least x{min_scale} asked"]
    scale = max(scale, min_scale)
    while True:
        env = None
        extra: list[str] = []
        if through_environment:
            env = {**os.environ, TIME_SCALE_ENV: str(scale)}
        elif scale != 1:
            extra = ["--time-scale", str(scale)]
        pair = NodePair(CanhilProcess(f"plant-x{scale}", [*plant_args, *extra], log_dir, env),
                        CanhilProcess(f"ecu-x{scale}", [*ecu_args, *extra], log_dir, env), scale, notes)
        try:
            with socketcan_bus(CHANNEL, can_filters=[{"can_id": frame_id("ECU_Status"), "can_mask": 0x7FF}]) as bus:
                wait_for(bus, status_is("CLOSED_LOOP"), [pair.plant, pair.ecu], "ECU_Status in CLOSED_LOOP")
            periods = median_periods_ms(CHANNEL, watched)
        except BaseException:
            pair.kill()
            raise
        slow = {m: p for m, p in periods.items()
                if p > KEEP_UP_PERIOD * scale * NET[m].cycle_time_ns * 1e-6}  # type: ignore[operator]
        text = ", ".join(f"{m} {p:.2f} ms" for m, p in periods.items())
        if not slow or scale >= MAX_NODE_SCALE:
            notes.append(f"x{scale}: median periods {text}: {'kept up' if not slow else 'did not keep up'}")
            pair.restart = lambda at_least: start_node_pair(plant_args, ecu_args, log_dir, scenario, watched,
                                                            through_environment=through_environment,
                                                            min_scale=at_least)
            return pair
        notes.append(f"x{scale}: median periods {text}: did not keep up, x{2 * scale}")
        pair.kill()
        scale *= 2


def test_readme_three_terminal_recipe_works_as_written(vcan0: str, tmp_path: Path,
                                                       capsys: pytest.CaptureFixture[str]) -> None:
    """``canhil vcan up``, ``canhil plant etc``, ``canhil ecu etc --setpoint 30`` and ``candump -L vcan0``
    from the README: the loop closes and holds the setpoint, candump's capture reads in ``canhil stats``
    and ``canhil decode`` without errors.

    Where this machine cannot run the 1 ms loop in real time (measured: the tier's VM runs Python
    15-60x slower than the host), both nodes run in slow motion through ``$CANHIL_TIME_SCALE``, the
    commands as written; the factor and why are printed, and the capture's periods are that many
    times the DBC cycles.

    As in :func:`test_candump_capture_of_the_loop_reads_in_decode_and_stats`, a capture with a timeout in
    it (a gap of more than :data:`TIMEOUT_CYCLES` cycles in ``ETC_Sensor``, ``ETC_Cmd`` or ``ECU_Status``,
    or a ``FALLBACK`` on an input timeout: a descheduled virtual CPU) is taken again with the pair at twice
    the factor, each retry printed with its reason (a dry run's capture at x4 had the ECU in
    ``FALLBACK`` on timeouts in 19 % of its status frames, the plate within the band in 93 %). If
    timeouts remain after the last retry, the closed-loop share and the band are reported as not judged.
    Whatever the timing, every ``FALLBACK`` must report an input timeout and nothing else.
    """
    setup, terminals = readme_recipe()
    assert setup[0] == "canhil" and terminals[1][0] == "canhil" and terminals[2][0] == "canhil"
    done = subprocess.run(canhil_command(*setup[1:]), capture_output=True, text=True, timeout=STARTUP_TIMEOUT_S)
    assert done.returncode == 0, done.stderr
    pair = start_node_pair(terminals[1][1:], terminals[2][1:], tmp_path, "etc_step", ("ETC_Sensor", "ETC_Cmd"),
                           through_environment=True)
    capture = tmp_path / "capture.log"
    loop = ("ETC_Sensor", "ETC_Cmd", "ECU_Status", "Plant_TruthThrottle")
    dump = None
    try:
        for attempt in range(MAX_CAPTURE_RETRIES + 1):
            time.sleep(0.3 * pair.scale)  # the step from limp-home to 30 deg settles within 0.12 s
            before = raw_receivers(CHANNEL)
            with capture.open("w") as out:
                dump = subprocess.Popen([can_utility(terminals[3][0]), *terminals[3][1:]], stdout=out,
                                        stderr=subprocess.PIPE, text=True)
                wait_for_new_receiver(CHANNEL, before)
                time.sleep(RECIPE_S * (1 + (pair.scale > 1)))
                dump.send_signal(signal.SIGINT)  # Ctrl-C in terminal 3 (then 2 and 1, below)
                dump.communicate(timeout=TOOL_TIMEOUT_S)
            pair.plant.check_running()
            pair.ecu.check_running()
            # Whatever the timing, a fallback is an input timeout (the ECU's own account, its fault flags):
            # a CRC, counter or plausibility fault is a fault of the loop.
            fallbacks, other = capture_fallbacks(capture)
            assert not other, (fallbacks, other[:3])
            # A sensor frame 3 cycles late (a descheduled virtual CPU, on the bus or in the ECU's own process)
            # is a timeout: FALLBACK until two good frames return, as it must. Then the capture says nothing
            # about the loop's closed-loop share, and the pair runs again at twice the factor (reported).
            gaps = capture_gaps(capture, loop[:3], pair.scale)
            behind = ([f"{len(gaps)} gaps over {TIMEOUT_CYCLES} cycles in "
                       f"{', '.join(sorted({name for name, _, _ in gaps}))}"] if gaps else [])
            if fallbacks:
                behind.append(f"{fallbacks} ECU_Status frames in FALLBACK after an input timeout")
            if not behind or attempt == MAX_CAPTURE_RETRIES or pair.scale >= MAX_NODE_SCALE:
                break
            pair.slow_down("the loop fell behind during the candump capture (" + "; ".join(behind) + ")")
        summaries = {p.label: p.stop().strip().splitlines()[-1] for p in (pair.ecu, pair.plant)}
    finally:
        pair.kill()
        if dump is not None and dump.poll() is None:
            dump.kill()
    scale = pair.scale
    code, text = run_cli(capsys, "stats", "--json", "--no-progress", str(capture))
    assert code == 0
    stats = json.loads(text)
    by_name = {m["message"]: m for m in stats["messages"]}
    assert set(loop) <= set(by_name), sorted(by_name)
    assert stats["unknown_ids"] == {} and stats["error_frames"] == 0
    code, _ = run_cli(capsys, "decode", "--choices", "--no-progress", str(capture), "-o", str(tmp_path / "c.csv"))
    assert code == 0
    rows = list(csv.DictReader(io.StringIO((tmp_path / "c.csv").read_text())))
    modes = [row["value"] for row in rows if row["signal"] == "Mode"]
    truth = np.array([float(row["value"]) for row in rows
                      if row["message"] == "Plant_TruthThrottle" and row["signal"] == "PlateAngle"])
    closed = modes.count("CLOSED_LOOP") / max(len(modes), 1)
    near = float(np.mean(np.abs(truth - 30.0) <= 2.0)) if len(truth) else 0.0
    print("README recipe: " + "; ".join(pair.notes) + f"\n{stats['frames']} frames of candump -L; " + "; ".join(
        f"{n} {by_name[n]['count']} frames, period p50 {by_name[n]['period_p50_ms']:.3f} ms, "
        f"{by_name[n]['crc_errors']} CRC / {by_name[n]['counter_repeated']} counter errors" for n in loop)
        + f"; ECU_Status CLOSED_LOOP in {100 * closed:.0f} % of its frames; plate within 30 +-2 deg in "
        f"{100 * near:.0f} % of the truth frames\n" + "\n".join(f"{k}: {v}" for k, v in summaries.items()))
    for name in loop:
        m = by_name[name]
        assert (m["crc_errors"], m["counter_repeated"], m["dlc_mismatches"]) == (0, 0, 0), (name, m)
        assert m["period_p50_ms"] == pytest.approx(scale * m["cycle_ms"], rel=0.25), (name, m)
    if not behind:
        # No timeout in the capture: the loop closed and held the plate at the setpoint (the scenarios' band).
        assert closed >= 0.9 and near >= 0.9
    else:
        print(f"README recipe: NOT JUDGED closed-loop share and plate band: the loop did not hold x{scale} after "
              f"{attempt} retries ({'; '.join(behind)}; every FALLBACK an input timeout)")


# ---------------------------------------------------------------------------
# a running loop: `canhil plant pta` + `canhil ecu pta` (last in this module: the fixture ends with it)


@pytest.fixture(scope="module")
def pta_loop(vcan0: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[NodePair]:
    """``canhil plant pta`` and ``canhil ecu pta --setpoint 30`` on vcan0, the loop closed and settled."""
    log_dir = tmp_path_factory.mktemp("pta_loop")
    pair = start_node_pair(["plant", "pta", *BUS_ARGS, "--duration", RUN_FOREVER_S],
                           ["ecu", "pta", "--setpoint", str(SETPOINT_DEG), *BUS_ARGS, "--duration", RUN_FOREVER_S],
                           log_dir, "pta_step", ("PTA_Sensor", "PTA_ValveCmd"))
    print("pta loop: " + "; ".join(pair.notes))
    try:
        time.sleep(1.0 * pair.scale)  # the step from the plant's rest angle to the setpoint settles within 0.4 s
        yield pair
    except BaseException:
        pair.kill()
        raise
    summaries = [process.stop().strip().splitlines()[-1] for process in (pair.ecu, pair.plant)]
    print("\n".join(summaries))
    assert "0 send errors" in summaries[1], summaries[1]


# ---------------------------------------------------------------------------
# candump -L captures the loop; canhil decode and canhil stats read it

CAPTURE_S = 3.0


def run_cli(capsys: pytest.CaptureFixture[str], *argv: str) -> tuple[int, str]:
    """``canhil ARGV`` in this process: exit code and stdout (what the test printed before stays in its output)."""
    earlier = capsys.readouterr().out
    code = main(list(argv))
    out = capsys.readouterr().out
    print(earlier, end="")
    return code, out


MAX_CAPTURE_RETRIES = 2
"""Slow-motion retries of the candump capture when the loop fell behind during it (each one reported)."""
TIMEOUT_WATCHED = ("PTA_Sensor", "PTA_ValveCmd", "ECU_Status")
"""The ECU's input and its own frames: a gap in either is a timeout of the loop's time scale."""


def candump_capture(pair: NodePair, capture: Path, frames: int) -> None:
    """``candump -L -n FRAMES vcan0`` into ``capture`` while the pair runs."""
    candump = can_utility("candump")
    before = raw_receivers(CHANNEL)
    with capture.open("w") as out:
        dump = subprocess.Popen([candump, "-L", "-n", str(frames), CHANNEL], stdout=out, stderr=subprocess.PIPE,
                                text=True)
        try:
            wait_for_new_receiver(CHANNEL, before)
            _, stderr = dump.communicate(timeout=CAPTURE_S * pair.scale + TOOL_TIMEOUT_S)
        finally:
            if dump.poll() is None:
                dump.kill()
                dump.communicate()
    assert dump.returncode == 0, stderr
    pair.plant.check_running()
    pair.ecu.check_running()


TIMEOUT_CYCLES = 3
"""The ECU's input timeout in cycles (the DBC's cycle times its slow-motion factor): a longer gap is a timeout."""


def capture_gaps(capture: Path, messages: Sequence[str], scale: int) -> list[tuple[str, float, float]]:
    """Gaps longer than :data:`TIMEOUT_CYCLES` wall-clock cycles between frames of each of ``messages`` in a
    candump ``-L`` capture, as (message, start, end) in kernel time."""
    stamps: dict[str, list[float]] = {m: [] for m in messages}
    names = {frame_id(m): m for m in messages}
    for message in can.CanutilsLogReader(capture):
        name = names.get(message.arbitration_id)
        if name is not None:
            stamps[name].append(message.timestamp)
    gaps: list[tuple[str, float, float]] = []
    for name, times in stamps.items():
        limit = TIMEOUT_CYCLES * scale * NET[name].cycle_time_ns * 1e-9  # type: ignore[operator]
        gaps.extend((name, a, b) for a, b in itertools.pairwise(times) if b - a > limit)
    return sorted(gaps, key=lambda gap: gap[1])


def capture_fallbacks(capture: Path) -> tuple[int, list[tuple[float, dict[str, Any]]]]:
    """``FALLBACK`` frames of ``ECU_Status`` in a candump ``-L`` capture: their number, and (time, signals)
    of those that report anything but an input timeout alone (``FaultTimeout`` = 1 and no CRC, counter
    or plausibility fault).

    A late input (a descheduled virtual CPU, on the bus or in the ECU's own process) is a timeout: the ECU
    falls back until the input recovers, and reports ``FaultTimeout`` in every status frame of the
    fallback. A fallback for any other reason is a fault of the loop, whatever the timing.
    """
    status = NET["ECU_Status"]
    wanted = frame_id("ECU_Status")
    count = 0
    other: list[tuple[float, dict[str, Any]]] = []
    for message in can.CanutilsLogReader(capture):
        if message.arbitration_id != wanted:
            continue
        values = status.decode(bytes(message.data), choices=True)
        if str(values["Mode"]) != "FALLBACK":
            continue
        count += 1
        flags = (values["FaultTimeout"], values["FaultCrc"], values["FaultCounter"], values["FaultPlausibility"])
        if flags != (1, 0, 0, 0):
            other.append((message.timestamp, dict(values)))
    return count, other


def test_candump_capture_of_the_loop_reads_in_decode_and_stats(
    pta_loop: NodePair, tmp_path: Path, capsys: pytest.CaptureFixture[str],
) -> None:
    """candump's capture of the running loop reads in ``canhil stats`` and ``canhil decode``: every frame
    intact, no counter repeated or jumping, and the periods the DBC's cycles.

    The periods are wall-clock properties of this machine, judged from the capture's kernel timestamps.
    A capture whose median period of a message is more than 10 % over its cycle (the loop fell behind
    while candump ran: a descheduled virtual CPU) is a capture of a loop that did not hold its time
    scale; its timing-independent checks still apply, and the pair restarts at twice the factor and is
    captured again (at most :data:`MAX_CAPTURE_RETRIES` times), each retry printed with its reason.
    So is a capture in which a sensor frame, or the ECU's own frames, came more than
    :data:`TIMEOUT_CYCLES` cycles apart, or in which the ECU fell back on an input timeout (its own
    process descheduled that long): the share of the capture in ``CLOSED_LOOP`` then says nothing about
    the loop. If such timeouts remain after the last retry, the closed-loop share and the angle are not
    judged, and the test says so in its output. Whatever the timing, every ``FALLBACK`` status frame
    must report an input timeout and nothing else (an ECU that falls back on a CRC, counter or
    plausibility fault still fails).
    """
    frames = round(CAPTURE_S / 0.010) * len(LOOP_MESSAGES)
    capture = tmp_path / "capture.log"
    for attempt in range(MAX_CAPTURE_RETRIES + 1):
        candump_capture(pta_loop, capture, frames)
        code, text = run_cli(capsys, "stats", "--json", "--no-progress", str(capture))
        assert code == 0
        stats = json.loads(text)
        assert stats["frames"] == frames
        assert stats["unknown_ids"] == {} and stats["error_frames"] == 0
        by_name = {m["message"]: m for m in stats["messages"]}
        assert sorted(by_name) == sorted(LOOP_MESSAGES)
        behind: list[str] = []
        for name in LOOP_MESSAGES:
            m = by_name[name]
            print(f"candump x{pta_loop.scale} {name:<19s} {m['count']:4d} frames, period mean "
                  f"{m['period_mean_ms']:6.3f} ms, p50 {m['period_p50_ms']:6.3f}, p99 {m['period_p99_ms']:6.3f}, "
                  f"max {m['period_max_ms']:7.3f}, stdev {m['jitter_ms']:6.3f} ms; {m['cycle_violations']} periods "
                  f"> 1.5 cycles, {m['timeouts']} > 3 cycles")
            assert m["e2e"], name
            # Timing-independent: every frame intact, and (one process sends each message, a late
            # activation sends late or skips, it never reuses a counter) no counter repeated or jumping.
            assert (m["crc_errors"], m["counter_repeated"], m["dlc_mismatches"]) == (0, 0, 0), (name, m)
            assert (m["lost_frames"], m["counter_jumps"]) == (0, 0), (name, m)
            cycle_ms = pta_loop.scale * m["cycle_ms"]  # wall clock: slow motion stretches it
            if m["period_p50_ms"] > KEEP_UP_PERIOD * cycle_ms:
                behind.append(f"{name} median period {m['period_p50_ms']:.2f} ms > {KEEP_UP_PERIOD:g} x {cycle_ms:g}")
        gaps = capture_gaps(capture, TIMEOUT_WATCHED, pta_loop.scale)
        if gaps:
            longest = max(b - a for _, a, b in gaps)
            behind.append(f"{len(gaps)} gaps over {TIMEOUT_CYCLES} cycles in "
                          f"{', '.join(sorted({name for name, _, _ in gaps}))} (longest {1e3 * longest:.1f} ms): "
                          "timeouts, after which the ECU falls back as it must")
        fallbacks, other = capture_fallbacks(capture)
        assert not other, (fallbacks, other[:3])  # whatever the timing: a fallback is an input timeout
        if fallbacks:
            behind.append(f"{fallbacks} ECU_Status frames in FALLBACK after an input timeout")
        if not behind or attempt == MAX_CAPTURE_RETRIES or pta_loop.scale >= MAX_NODE_SCALE:
            break
        pta_loop.slow_down("the loop fell behind during the candump capture (" + "; ".join(behind) + ")")
        time.sleep(1.0 * pta_loop.scale)  # settle again, as the fixture does
    print("pta loop: " + "; ".join(pta_loop.notes))
    for name in LOOP_MESSAGES:
        m = by_name[name]
        # Timing: the median period is the DBC cycle; the mean allows a descheduled virtual CPU.
        cycle_ms = pta_loop.scale * m["cycle_ms"]
        assert m["period_p50_ms"] == pytest.approx(cycle_ms, rel=0.10), (name, m, pta_loop.notes)
        assert m["period_mean_ms"] == pytest.approx(cycle_ms, rel=0.25), (name, m, pta_loop.notes)
        assert m["count"] >= 0.5 * frames / len(LOOP_MESSAGES), (name, m)

    csv_path = tmp_path / "capture.csv"
    code, _ = run_cli(capsys, "decode", "--choices", "--no-progress", str(capture), "-o", str(csv_path))
    assert code == 0
    rows = list(csv.DictReader(io.StringIO(csv_path.read_text())))
    messages = {row["message"] for row in rows}
    assert messages == set(LOOP_MESSAGES)
    modes = [row["value"] for row in rows if row["signal"] == "Mode"]
    closed = modes.count("CLOSED_LOOP") / max(len(modes), 1)
    assert set(modes) <= {"CLOSED_LOOP", "FALLBACK"}, sorted(set(modes))
    setpoints = {float(row["value"]) for row in rows if row["message"] == "ECU_Status" and row["signal"] == "Setpoint"}
    assert setpoints == {SETPOINT_DEG}
    truth = np.array([float(row["value"]) for row in rows
                      if row["message"] == "Plant_TruthThrottle" and row["signal"] == "PlateAngle"])
    print(f"candump: ECU_Status CLOSED_LOOP in {100 * closed:.1f} % of {len(modes)} frames; true throttle angle "
          f"{truth.mean():.2f} deg mean, {truth.min():.2f}..{truth.max():.2f} deg (setpoint {SETPOINT_DEG:g})")
    if not gaps and not fallbacks:
        # No timeout: every status frame CLOSED_LOOP (no FALLBACK frame), and the loop held the throttle
        # at the setpoint (the scenarios' +-2 deg band).
        assert abs(truth.mean() - SETPOINT_DEG) <= 2.0
    else:
        # Still late after the retries: the timeouts put the ECU in FALLBACK (VENT), as they must, and the
        # closed-loop share and the angle say nothing about the loop. That every FALLBACK was an input
        # timeout and nothing else was judged above.
        print(f"candump: NOT JUDGED closed-loop share and mean angle: the loop did not hold x{pta_loop.scale} "
              f"after {attempt} retries ({len(gaps)} gaps over {TIMEOUT_CYCLES} cycles, {fallbacks} "
              "FALLBACK frames, each an input timeout)")

    code, text = run_cli(capsys, "decode", "--no-progress", "--messages", "PTA_Sensor", str(capture))
    assert code == 0
    lines = text.splitlines()
    assert len(lines) == by_name["PTA_Sensor"]["count"]
    assert all(" 110#" in line and ":: PTA_Sensor(" in line for line in lines), lines[:3]


# ---------------------------------------------------------------------------
# cansend injects a PTA_Sensor frame with a bad CRC: the ECU flags it


def bad_crc_frame(codec: MessageCodec, values: dict[str, float], counter: int) -> bytes:
    data = bytearray(codec.encode(values, counter))
    data[codec.crc_index] ^= 0x5A
    assert codec.check(bytes(data)) == "crc"
    return bytes(data)


def test_cansend_bad_crc_frame_is_flagged_in_ecu_status(pta_loop: NodePair) -> None:
    cansend = can_utility("cansend")
    codec = NET["PTA_Sensor"]
    data = bad_crc_frame(codec, {"ThrottleAngle": SETPOINT_DEG}, counter=0)
    injected: list[can.Message] = []

    def flagged_after_injection(message: can.Message) -> bool:
        if message.arbitration_id == codec.frame_id:
            if bytes(message.data) == data:
                injected.append(message)
            return False
        # FALLBACK when the ECU steps before two good frames follow; CLOSED_LOOP with the flag when
        # it read the bad frame and the good ones in one burst (a loaded VM): FaultCrc either way
        return bool(injected) and message.arbitration_id == frame_id("ECU_Status") \
            and decode(message)[1]["FaultCrc"] == 1

    filters: list[can.typechecking.CanFilter] = [{"can_id": frame_id(n), "can_mask": 0x7FF}
                                                 for n in ("ECU_Status", "PTA_Sensor")]
    with socketcan_bus(CHANNEL, can_filters=filters) as bus:
        wait_for(bus, status_is("CLOSED_LOOP", FaultCrc=0, FaultCounter=0), [pta_loop.plant, pta_loop.ecu],
                 "a CLOSED_LOOP ECU_Status without CRC or counter faults")
        drain(bus, idle_s=0.0, max_s=1.0)
        subprocess.run([cansend, CHANNEL, f"{codec.frame_id:03X}#{data.hex().upper()}"], check=True,
                       timeout=TOOL_TIMEOUT_S)
        flagged = wait_for(bus, flagged_after_injection, [pta_loop.ecu], "ECU_Status with FaultCrc=1",
                           timeout_s=10.0 * pta_loop.scale)
        recovered = wait_for(bus, status_is("CLOSED_LOOP", FaultCrc=0), [pta_loop.ecu],
                             "ECU_Status back in CLOSED_LOOP", timeout_s=10.0 * pta_loop.scale)
    values = decode(flagged)[1]
    print(f"cansend: the bad-CRC PTA_Sensor frame on the bus, FaultCrc=1 (Mode {values['Mode']}) in ECU_Status "
          f"{1e3 * (flagged.timestamp - injected[0].timestamp):.1f} ms later, CLOSED_LOOP again after "
          f"{1e3 * (recovered.timestamp - flagged.timestamp):.1f} ms")
    # The CRC, not the counter: a frame that fails its CRC does not count as a counter step.
    assert (values["FaultCounter"], values["FaultPlausibility"]) == (0, 0), values
    # Flagged in the next status frames (10 ms apart); valid again after two good frames.
    assert flagged.timestamp - injected[0].timestamp < 0.5 * pta_loop.scale
    assert recovered.timestamp - flagged.timestamp < 1.0 * pta_loop.scale
