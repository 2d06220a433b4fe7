"""The real-time closed loop on a real ``vcan0`` (the ``socketcan`` tier).

``canhil run SCENARIO --realtime --interface socketcan --channel vcan0
--time-scale auto``, plant, ECU and tester as three processes, judged with the
scenario's real-time verdicts, for the 1 ms electronic throttle (``etc_step``)
and the 10 ms pneumatic throttle (``pta_step``).

``--time-scale auto`` runs at real time where the machine holds the schedule
and in slow motion where it cannot (see :func:`canhil.runner.rtrun.run_realtime_auto`).
Under the CI tier's software emulation Python runs 20-30x slower than on the
host and every frame sent or received costs 0.5-1 ms: at real time the three
processes saturate the VM's two CPUs and the ECU ran 213-383 of its 1000
``etc_step`` activations (measured in ``.ci/vm-tier.sh``'s VM on an idle 2-CPU
host). The factor chosen, why, and every process's lateness, overruns and CPU
go to the CI log (``-rP``).

Issue 14's behaviours over vcan0: a SIGKILLed and restarted ECU and plant
process (as ``tests/test_process_faults.py`` on ``udp_multicast``), a logger at
the highest load the VM sustains without losing a frame (from 4,500 frames/s
down), and a full transmit queue (``txqueuelen 1``, ``pfifo limit 1``, a
minimal socket send buffer) as counted, retried back-pressure.
"""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import pytest

from canhil.cli import main
from canhil.runner.rtrun import MAX_TIME_SCALE
from hil_tests.socketcan_support import require_vcan, socketcan_bus

CHANNEL = "vcan0"
ROLES = ("plant", "ecu", "tester")


@pytest.fixture(scope="module")
def vcan0() -> str:
    return require_vcan(CHANNEL)


def timing_lines(label: str, reports: dict[str, dict[str, Any]]) -> list[str]:
    """Per process: late start, CPU, frames; per task: activations, overruns, lateness."""
    lines = []
    for role, report in reports.items():
        cpu = 100 * report["cpu_s"] / max(report["wall_s"], 1e-9)
        lines.append(f"{label} {role}: time scale {report.get('time_scale', 1.0):g}, late start "
                     f"{1e3 * report['late_start_s']:.1f} ms, CPU {cpu:.0f} %, {report['tx_frames']} frames sent, "
                     f"{report['rx_frames']} received")
        for task in report["lateness"]:
            lines.append(f"    {task['task']:<26s} {task['count']:5d} activations + {task['overruns']:4d} skipped, "
                         f"lateness p50 {task['p50_us'] / 1e3:6.2f} ms, p99 {task['p99_us'] / 1e3:6.2f} ms, "
                         f"max {task['max_us'] / 1e3:6.2f} ms (scenario time)")
    return lines


def run_three_processes(scenario: str, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                        record_realtime: Callable[..., None] | None = None) -> None:
    """``canhil run SCENARIO --realtime --interface socketcan --channel vcan0 --controller smc
    --time-scale auto``; the verdict table, the time-scale decisions and the timing go to the log.
    A run that held its schedule and still failed a verdict is run once more (the ECU's phase and the
    guest's jitter are whatever they are in real time, as ``run_realtime_auto(rerun_failed=True)`` does
    on udp_multicast); the rerun is the result and is counted in the real-time summary."""
    reruns = 0
    while True:
        out = tmp_path / ("rerun" if reruns else "first")
        capsys.readouterr()
        code = main(["run", scenario, "--realtime", "--interface", "socketcan", "--channel", CHANNEL,
                     "--controller", "smc", "--time-scale", "auto", "--out", str(out)])
        captured = capsys.readouterr()
        reports = {role: json.loads((out / scenario / f"realtime-{role}.json").read_text()) for role in ROLES}
        decisions = [line for line in captured.err.splitlines() if line.startswith(f"{scenario} (")]
        text = "\n".join([captured.out, *decisions, *timing_lines(f"{scenario} smc", reports)])
        print(text)
        metrics = json.loads((out / scenario / "report.json").read_text())["runs"][0]["metrics"]
        held = metrics.get("schedule_held", 1.0) == 1.0
        if code != 0 and held and not reruns:
            print(f"{scenario}: failed a verdict on a held schedule at x{metrics['time_scale']:g}: rerun once")
            reruns += 1
            continue
        break
    if record_realtime is not None:
        record_realtime(metrics["time_scale"], int(metrics.get("time_scale_runs", 1)), held, decisions,
                        reruns=reruns)
    if code != 0 and not held and metrics["time_scale"] >= MAX_TIME_SCALE:
        # the machine, not the loop: even the slowest motion did not hold the schedule (as the process
        # fault tests below do)
        pytest.skip(f"{scenario}: schedule not held even at x{metrics['time_scale']:g} in this VM; "
                    f"failed on it: {'; '.join(decisions[-1:]) or 'see the log'}")
    assert code == 0, text


@pytest.mark.socketcan
@pytest.mark.realtime
def test_etc_step_three_processes_on_vcan0(vcan0: str, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                           record_realtime: Callable[..., None]) -> None:
    """The 1 ms electronic throttle loop passes its real-time verdicts over vcan0."""
    run_three_processes("etc_step", tmp_path, capsys, record_realtime)


@pytest.mark.socketcan
@pytest.mark.realtime
def test_pta_step_three_processes_on_vcan0(vcan0: str, tmp_path: Path, capsys: pytest.CaptureFixture[str],
                                           record_realtime: Callable[..., None]) -> None:
    """The 10 ms pneumatic throttle loop passes its real-time verdicts over vcan0."""
    run_three_processes("pta_step", tmp_path, capsys, record_realtime)


# -- process faults, load and back-pressure on vcan0 (issue 14) -----------------------------

def _process_fault_on_vcan0(loop_name: str, role: str, tmp_path: Path,
                            record_realtime: Callable[..., None]) -> None:
    """A SIGKILLed and restarted ECU or plant process over vcan0, judged as on udp_multicast
    (:mod:`hil_tests.process_faults`), at the time scale ``auto`` measures in the VM."""
    from canhil.runner.report import failures, verdict_table
    from canhil.runner.rtrun import MAX_TIME_SCALE, run_realtime_auto
    from canhil.runner.scenario import RunConfig, load_scenarios
    from hil_tests import process_faults as pf

    loop = pf.LOOPS[loop_name]
    scenario = load_scenarios()[loop.scenario]
    result, timing, notes = run_realtime_auto(
        scenario, RunConfig(controller="smc"), tmp_path, interface="socketcan", channel=CHANNEL,
        scenario_faults=False, process_faults=[pf.process_fault(loop, role)], judge=pf.JUDGES[role](scenario, loop))
    scale = result.metrics["time_scale"]
    held = result.metrics["schedule_held"] == 1.0
    record_realtime(scale, int(result.metrics["time_scale_runs"]), held, notes)
    text = "\n".join([*notes, verdict_table([[result]]), failures([[result]]),
                      *timing_lines(f"{loop.scenario} {role} killed", {r.lower(): timing[r] for r in
                                                                      ("PLANT", "ECU", "TESTER")}),
                      json.dumps(timing["process_faults"])])
    print(text)
    if not held:
        assert scale == MAX_TIME_SCALE
        pytest.skip(f"schedule not held even at x{scale:g}: {notes[-1]}")
    assert result.passed, text


@pytest.mark.socketcan
@pytest.mark.realtime
def test_ecu_sigkilled_and_restarted_on_vcan0(vcan0: str, tmp_path: Path,
                                              record_realtime: Callable[..., None]) -> None:
    """pta_timeout with its ECU process SIGKILLed at 1.0 s, a fresh one from 1.6 s, over vcan0."""
    _process_fault_on_vcan0("pta", "ECU", tmp_path, record_realtime)


@pytest.mark.socketcan
@pytest.mark.realtime
def test_plant_sigkilled_and_restarted_on_vcan0(vcan0: str, tmp_path: Path,
                                                record_realtime: Callable[..., None]) -> None:
    """The pneumatic throttle's plant process SIGKILLed at 1.0 s, a fresh one from 1.6 s, over vcan0."""
    _process_fault_on_vcan0("pta", "PLANT", tmp_path, record_realtime)


LOAD_RATES = (4500, 1000, 250)
"""Frames per second asked of the sender on vcan0, from 100 % of a 500 kbit/s bus down: the rate it
reached in the first run logged without a lost frame is the load the VM sustains (Python under
emulation is 15-60x slower than on the host: the sender itself reached 130-300 frames/s there)."""
LOAD_SECONDS = 4.0


def _loadtest(*args: str, **kwargs: Any) -> subprocess.Popen[str]:
    return subprocess.Popen([sys.executable, "-m", "canhil.loadtest", *args, "--interface", "socketcan",
                             "--channel", CHANNEL], stdout=subprocess.PIPE, text=True, **kwargs)


def _logged_run(rate: float, seconds: float, path: Path, run_id: int) -> tuple[dict[str, Any], dict[str, Any]]:
    from canhil.loadtest import count

    logger = _loadtest("log", "--out", str(path))
    assert logger.stdout is not None
    assert logger.stdout.readline().strip() == "READY"
    sender = _loadtest("send", "--rate", str(rate), "--seconds", str(seconds), "--run-id", str(run_id))
    out, _ = sender.communicate(timeout=seconds * 20 + 120)
    assert sender.returncode == 0, "the sender crashed"
    time.sleep(1.0)
    logger.send_signal(signal.SIGINT)
    logger.communicate(timeout=120)
    return json.loads(out), count(path, run_id=run_id)


@pytest.mark.socketcan
@pytest.mark.realtime
def test_logger_on_vcan0_at_the_highest_load_the_vm_sustains(vcan0: str, tmp_path: Path,
                                                             record_realtime: Callable[..., None]) -> None:
    """From 4,500 frames/s down: the rate the sender reaches in the first run the logger takes without a
    lost frame (sequence numbers) is the VM's sustained load, stated in the log; the test fails when
    not even :data:`LOAD_RATES`' lowest gets through whole."""
    record_realtime(1.0)
    lines = []
    sustained = None
    for k, rate in enumerate(LOAD_RATES):
        sent, got = _logged_run(rate, LOAD_SECONDS, tmp_path / f"load-{rate}.blf", 20 + k)
        lost = sent["sent"] - got["frames"] + got["duplicates"]
        lines.append(f"vcan0 load {rate} frames/s for {LOAD_SECONDS:g} s: sent {sent['sent']} at "
                     f"{sent['rate']:.0f}/s (back-pressure {sent['backpressure']}), logged {got['frames']}, "
                     f"missing {got['missing']}, lost {lost}")
        if lost == 0 and got["missing"] == 0 and got["frames"] == sent["sent"]:
            sustained = sent["rate"]
            break
    lines.append(f"vcan0: the VM sustains {sustained:.0f} frames/s without loss" if sustained else
                 "vcan0: no rate tried was logged without loss")
    print("\n".join(lines))
    assert sustained is not None, "\n".join(lines)


@pytest.mark.socketcan
@pytest.mark.realtime
def test_full_transmit_queue_on_vcan0_is_backpressure_not_a_crash(vcan0: str, tmp_path: Path,
                                                                  record_realtime: Callable[..., None]) -> None:
    """vcan0 behind a token-bucket qdisc (64 kbit/s, a 64-byte queue: about 500 frames/s) and two senders
    of bursts: the queue overflows, ``can_send`` returns ENOBUFS; the runtime counts each refusal and
    sends the frame again, in order; no process crashes and the logger sees every frame."""
    import shutil

    from canhil.loadtest import count

    record_realtime(1.0)
    ip, tc = shutil.which("ip"), shutil.which("tc")
    assert ip is not None
    assert tc is not None, "tc (iproute2) not found"
    subprocess.run([ip, "link", "set", "dev", CHANNEL, "txqueuelen", "1"], check=True)
    shaped = subprocess.run([tc, "qdisc", "replace", "dev", CHANNEL, "root", "tbf", "rate", "64kbit", "burst",
                             "256", "limit", "64"], capture_output=True, text=True)
    assert shaped.returncode == 0, f"tc qdisc tbf on {CHANNEL}: {shaped.stderr}"
    try:
        from canhil.codec import default_network
        from canhil.loadtest import LOAD_ID, PAYLOAD
        from canhil.node import Frame, Node
        from canhil.realtime import RealtimeRuntime

        class Burst(Node):
            def __init__(self) -> None:
                super().__init__(default_network(), "TESTER")
                self.seq = 0
                self.every(0.02, self.burst, name="burst")

            def burst(self, t_ns: int) -> None:
                port = self._port
                assert port is not None
                for _ in range(50):
                    port.send(Frame(LOAD_ID, PAYLOAD.pack(self.seq, 5), sender=self.name))
                    self.seq += 1

        import socket

        logger = _loadtest("log", "--out", str(tmp_path / "bp.blf"))
        assert logger.stdout is not None and logger.stdout.readline().strip() == "READY"
        other = _loadtest("send", "--rate", "4500", "--seconds", "4", "--run-id", "6")
        bus = socketcan_bus(CHANNEL)
        sock: socket.socket = bus.socket  # type: ignore[attr-defined]
        sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 0)  # the kernel's minimum
        node = Burst()
        runtime = RealtimeRuntime([node], bus)
        # The kernel loops a vcan frame back to the other sockets through the backlog of the CPU that
        # sent it (can_send -> netif_rx); a sender that migrates between the VM's two CPUs can have two of
        # its frames delivered in the other order (seen once in CI: 1 swap in 2,020). The runtime's order is
        # what this test checks, so its process stays on one CPU while it sends.
        affinity = os.sched_getaffinity(0)
        os.sched_setaffinity(0, {min(affinity)})
        try:
            runtime.run(4.0, handle_signals=False)
        finally:
            os.sched_setaffinity(0, affinity)
            runtime.close()
        out, _ = other.communicate(timeout=300)
        assert other.returncode == 0, "the other sender crashed"
        time.sleep(1.0)
        logger.send_signal(signal.SIGINT)
        logger.communicate(timeout=120)
    finally:
        if tc is not None:
            subprocess.run([tc, "qdisc", "del", "dev", CHANNEL, "root"], capture_output=True)
        subprocess.run([ip, "link", "set", "dev", CHANNEL, "txqueuelen", "10"], check=False)
    got = count(tmp_path / "bp.blf", run_id=5)
    other_sent = json.loads(out)
    print(f"back-pressure on vcan0 (tbf 64 kbit/s, 64-byte queue): runtime {runtime.tx_backpressure} refusals, "
          f"{runtime.tx_retried} retried, {runtime.tx_frames} sent of {node.seq}, {len(runtime._tx_queue)} "
          f"waiting at the end, {runtime.tx_dropped} dropped, queue peak {runtime.tx_queue_peak}; other "
          f"sender {other_sent['backpressure']} refusals; logger: {got}")
    assert runtime.tx_errors == 0 and runtime.tx_dropped == 0
    assert runtime.tx_backpressure + other_sent["backpressure"] > 0, "the kernel never refused a frame"
    assert runtime.tx_frames + len(runtime._tx_queue) == node.seq
    assert got["first"] == 0 and got["frames"] == runtime.tx_frames and got["missing"] == 0
    assert got["out_of_order"] == 0
