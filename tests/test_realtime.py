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
