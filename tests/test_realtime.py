"""Real time: two OS processes exchange periodic frames on udp_multicast."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import pytest

from canhil.codec import Network
from canhil.probe import ProbeReceiver
from canhil.realtime import RealtimeRuntime

pytestmark = pytest.mark.realtime


def _group() -> str:
    return f"239.74.{163 + os.getpid() % 50}.{os.getpid() % 200 + 20}"


def test_two_processes_exchange_periodic_frames(network: Network) -> None:
    import can

    group = _group()
    sender = subprocess.Popen(
        [sys.executable, "-m", "canhil.probe", "send", "--message", "ETC_Cmd", "--message",
         "Spark_Cmd", "--duration", "2.0", "--interface", "udp_multicast", "--channel", group],
        stdout=subprocess.PIPE, text=True,
    )
    receiver = ProbeReceiver(network, ["ETC_Cmd", "Spark_Cmd"])
    bus = can.Bus(interface="udp_multicast", channel=group)
    runtime = RealtimeRuntime([receiver], bus)
    try:
        runtime.run(3.5, handle_signals=False)  # the sender needs ~1 s to start
    finally:
        runtime.close()
    out, _ = sender.communicate(timeout=20)
    assert sender.returncode == 0
    report = json.loads(out)
    summary = receiver.summary()
    assert receiver.errors == 0
    # ~2 s of a 1 ms and a 10 ms message (start-up may cost a few frames)
    assert 1500 <= summary["ETC_Cmd"]["frames"] <= 2005
    assert 150 <= summary["Spark_Cmd"]["frames"] <= 201
    # mean periods within 10 % of the DBC cycle times (shared, noisy machines; the
    # benchmark measures the real figures): absolute deadlines, no drift
    assert summary["ETC_Cmd"]["period_mean_us"] == pytest.approx(1000, rel=0.10)
    assert summary["Spark_Cmd"]["period_mean_us"] == pytest.approx(10000, rel=0.10)
    # the sender measured its own lateness for each task
    tasks = {t["task"]: t for t in report["lateness"]}
    assert tasks["ECU:ETC_Cmd"]["count"] >= 1500
    assert tasks["ECU:ETC_Cmd"]["p50_us"] < 1000


def test_time_scale_stretches_the_wall_clock(network: Network) -> None:
    """Slow motion x4: a 0.25 s run takes 1 s of wall clock; the nodes see 0.25 s and 10 ms periods."""
    import can

    from canhil.probe import ProbeSender

    group = _group()
    bus_a = can.Bus(interface="udp_multicast", channel=group, port=45000 + os.getpid() % 9000)
    sender = ProbeSender(network, ["Spark_Cmd"])
    runtime = RealtimeRuntime([sender], bus_a, time_scale=4.0)
    try:
        runtime.run(0.25, handle_signals=False)
    finally:
        runtime.close()
    assert runtime.wall_s == pytest.approx(1.0, abs=0.1)
    assert runtime.tx_frames == pytest.approx(25, abs=2)
    with pytest.raises(ValueError, match="time_scale"):
        RealtimeRuntime([], bus_a, time_scale=0.0)


def test_auto_time_scale_rule() -> None:
    from canhil.realtime import TimerProbe, auto_time_scale

    def probe(p99_us: float) -> TimerProbe:
        return TimerProbe(100, 500.0, p99_us / 2, p99_us, p99_us, None)

    assert auto_time_scale(0.001, probe(80.0)) == 1
    assert auto_time_scale(0.001, probe(400.0)) == 2
    assert auto_time_scale(0.001, probe(1200.0)) == 8
    assert auto_time_scale(0.010, probe(1200.0)) == 1
    assert auto_time_scale(0.001, probe(1e6)) == 16


def test_timer_probe_measures_something() -> None:
    from canhil.realtime import timer_overshoot_us

    probe = timer_overshoot_us(samples=50, wait_us=200.0)
    assert probe.samples == 50
    assert 0.0 <= probe.p50_us <= probe.p99_us <= probe.max_us


def test_log_keeps_the_receive_timestamp_of_a_frame_read_late(network: Network, tmp_path) -> None:
    """A frame that arrives while the process is busy is logged when it arrived, not when it was read."""
    import threading
    import time

    import can

    from canhil.node import Node

    channel = f"late-read-{os.getpid()}"
    busy = Node(network, "TESTER")
    busy.every(1.0, lambda t_ns: time.sleep(0.08), name="busy")  # time zero: 80 ms without reading the bus
    log = tmp_path / "log.blf"
    runtime = RealtimeRuntime([busy], can.Bus(interface="virtual", channel=channel), log=log)
    other = can.Bus(interface="virtual", channel=channel)
    sent: list[float] = []

    def send_soon() -> None:
        while runtime.t0_ns == 0:
            time.sleep(0.001)
        time.sleep(0.02)
        sent.append(time.time())
        other.send(can.Message(arbitration_id=0x123, data=bytes(8), is_extended_id=False))

    thread = threading.Thread(target=send_soon)
    thread.start()
    try:
        runtime.run(0.2, handle_signals=False)
    finally:
        runtime.close()
        thread.join()
        other.shutdown()
    frames = [m for m in can.LogReader(str(log)) if m.arbitration_id == 0x123]
    assert len(frames) == 1
    # about 20 ms after time zero, when it was sent; the read came at 80 ms
    assert frames[0].timestamp == pytest.approx(sent[0], abs=0.005)
    assert frames[0].timestamp - runtime.wall0 < 0.05


def test_kept_up_judges_skips_and_lateness() -> None:
    from canhil.rtrun import kept_up

    def timing(count: int, overruns: int, p99_us: float) -> dict[str, dict[str, object]]:
        return {"ECU": {"lateness": [{"task": "ECU:etc_loop", "count": count, "overruns": overruns,
                                      "p99_us": p99_us}]}}

    periods = {"ECU:etc_loop": 1_000_000}
    assert kept_up(timing(1000, 0, 100.0), periods)[0]
    assert not kept_up(timing(970, 30, 100.0), periods)[0]  # 3 % skipped
    ok, what = kept_up(timing(1000, 0, 700.0), periods)  # p99 70 % of the period late
    assert not ok and "ECU:etc_loop" in what
