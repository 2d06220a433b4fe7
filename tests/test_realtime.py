"""Real time: two OS processes exchange periodic frames on udp_multicast."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from collections.abc import Callable
from typing import Any

import pytest

from canhil.codec import Network
from canhil.probe import ProbeReceiver
from canhil.realtime import RealtimeRuntime


def _group() -> str:
    return f"239.74.{163 + os.getpid() % 50}.{os.getpid() % 200 + 20}"


X1_PERIOD_S = 0.001
"""The fastest period the x1 test holds: ``ETC_Cmd``, 1 ms."""


def require_x1(period_s: float = X1_PERIOD_S) -> None:
    """Skip, with the measured reason, where this machine cannot hold ``period_s`` at x1 now (the rule of
    ``--time-scale auto``: timer p99 within a quarter period, a spare CPU for the load)."""
    from canhil.realtime import auto_time_scale, timer_overshoot_us

    probe = timer_overshoot_us()
    if auto_time_scale(period_s, probe, load_cpus=0.1) != 1:
        pytest.skip(f"cannot hold {period_s * 1e3:g} ms deadlines at x1 now: {probe.describe()} "
                    f"(spare {probe.spare_cpus():.2f} CPU)")


@pytest.mark.realtime
def test_two_processes_exchange_periodic_frames(network: Network, record_realtime: Callable[..., None]) -> None:
    """At x1: a 1 ms and a 10 ms message from another process arrive at their periods."""
    import can

    record_realtime(1.0)
    require_x1()

    group = _group()
    port = 46000 + os.getpid() % 9000  # its own port: other udp_multicast runs on the host stay out
    sender = subprocess.Popen(
        [sys.executable, "-m", "canhil.probe", "send", "--message", "ETC_Cmd", "--message",
         "Spark_Cmd", "--duration", "2.0", "--interface", "udp_multicast", "--channel", group,
         "--bus-option", f"port={port}"],
        stdout=subprocess.PIPE, text=True,
    )
    receiver = ProbeReceiver(network, ["ETC_Cmd", "Spark_Cmd"])
    bus = can.Bus(interface="udp_multicast", channel=group, port=port)
    runtime = RealtimeRuntime([receiver], bus)
    try:
        runtime.run(3.5, handle_signals=False)  # the sender needs ~1 s to start
    finally:
        runtime.close()
    out, _ = sender.communicate(timeout=20)
    assert sender.returncode == 0
    report = json.loads(out)
    tasks = {t["task"]: t for t in report["lateness"]}
    etc = tasks["ECU:ETC_Cmd"]
    if etc["overruns"] > 0.01 * (etc["count"] + etc["overruns"]) or etc["p99_us"] > 250:
        pytest.skip(f"x1 schedule not held by the sender (the machine got busier after the probe): "
                    f"{etc['overruns']} of {etc['count'] + etc['overruns']} activations skipped, "
                    f"p99 lateness {etc['p99_us']:.0f} us")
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
    assert tasks["ECU:ETC_Cmd"]["count"] >= 1500
    assert tasks["ECU:ETC_Cmd"]["p50_us"] < 1000


@pytest.mark.realtime
def test_time_scale_stretches_the_wall_clock(network: Network, record_realtime: Callable[..., None]) -> None:
    """Slow motion x4: a 0.25 s run takes 1 s of wall clock; the nodes see 0.25 s and 10 ms periods."""
    import can

    record_realtime(4.0)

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

    def probe(p99_us: float, busy: float | None = None) -> TimerProbe:
        return TimerProbe(100, 500.0, p99_us / 2, p99_us, p99_us, None, busy, 2)

    assert auto_time_scale(0.001, probe(80.0)) == 1
    assert auto_time_scale(0.001, probe(400.0)) == 2
    assert auto_time_scale(0.001, probe(1200.0)) == 8
    assert auto_time_scale(0.010, probe(1200.0)) == 1
    assert auto_time_scale(0.001, probe(1e6)) == 16
    # the CPU the rest of the machine leaves: idle 2-CPU machine 1 (at most), one busy CPU 1,
    # 7 busy processes' worth on 2 CPUs: the fair share 2 / 8
    assert probe(80.0, 0.0).spare_cpus() == 1.0
    assert probe(80.0, 1.0).spare_cpus() == 1.0
    assert probe(80.0, 7.0).spare_cpus() == pytest.approx(0.25)
    assert auto_time_scale(0.001, probe(80.0, 7.0), load_cpus=0.2) == 1
    assert auto_time_scale(0.001, probe(80.0, 7.0), load_cpus=0.9) == 4


def test_kept_up_holds_the_probe_budget() -> None:
    """The schedule is held when at most 1 % of activations were skipped and the p99 lateness is within a
    quarter period: the budget the timer probe is held to (a 0.5 budget let a run 'keep up' at x1 and
    fail etc_tracking's plate-speed estimate on a busy machine)."""
    from canhil.runner.rtrun import KEEP_UP_LATENESS, KEEP_UP_SKIPPED, kept_up

    assert KEEP_UP_LATENESS == 0.25 and KEEP_UP_SKIPPED == 0.01

    def timing(p99_us: float, overruns: int = 0) -> dict[str, dict[str, object]]:
        return {"ECU": {"lateness": [{"task": "ECU:etc_loop", "count": 1000, "overruns": overruns,
                                      "p99_us": p99_us}]}, "process_faults": {}}

    periods = {"ECU:etc_loop": 1_000_000}
    assert kept_up(timing(240.0), periods)[0]
    assert not kept_up(timing(260.0), periods)[0]
    assert not kept_up(timing(100.0, 20), periods)[0]


def test_verdict_table_states_the_time_scale(tmp_path) -> None:
    """Every real-time result says its time scale (x1 too), its retries and a schedule not held; the JUnit
    XML carries them as properties."""
    from canhil.runner.report import verdict_table, write_junit
    from canhil.runner.scenario import RunResult, Verdict

    def result(**metrics: float) -> RunResult:
        return RunResult("etc_step", "smc", [Verdict("x", 1.0, "<=", 2.0)], dict(metrics), tmp_path, 1.0, 1.0)

    assert "PASS (x1 real time)" in verdict_table([[result(time_scale=1.0)]])
    table = verdict_table([[result(time_scale=4.0, time_scale_first=2.0, time_scale_runs=2.0, schedule_held=0.0)]])
    assert "PASS (x4 slow, 2 runs from x2, schedule not held)" in table
    assert verdict_table([[result()]]).splitlines()[2].split()[1] == "PASS"  # virtual time: no note
    write_junit([[result(time_scale=4.0, time_scale_runs=2.0)]], tmp_path / "j.xml")
    text = (tmp_path / "j.xml").read_text()
    assert 'name="time_scale" value="4"' in text and 'name="time_scale_runs" value="2"' in text


def test_realtime_summary_counts_x1_apart_from_slow_motion() -> None:
    from types import SimpleNamespace

    from conftest import realtime_summary

    def rep(outcome: str, scale: float | None, runs: int = 1, reruns: int = 0) -> object:
        props = [] if scale is None else [("time_scale", scale), ("time_scale_runs", runs), ("reruns", reruns)]
        return SimpleNamespace(passed=outcome == "passed", failed=outcome == "failed",
                               skipped=outcome == "skipped", outcome=outcome, user_properties=props,
                               nodeid=f"t{scale}", longrepr=("f", 1, "Skipped: busy"))

    reports: Any = [rep("passed", 1.0), rep("passed", 1.0), rep("passed", 4.0, 2), rep("failed", 2.0),
                    rep("skipped", None)]
    lines = realtime_summary(reports, reruns=1)
    assert lines[0] == ("real time: 3 passed (2 at x1, 1 in slow motion), 1 failed, 1 skipped; "
                        "1 needed a slower retry; 1 reruns")
    assert any("x4" in line and "2 runs" in line for line in lines[1:])
    # a rerun a test made itself (a good DUT run again after a failed verdict) counts with the plugin's
    more: Any = [*reports, rep("passed", 1.0, reruns=1)]
    lines = realtime_summary(more, reruns=1)
    assert lines[0].endswith("1 needed a slower retry; 2 reruns")
    assert any("1 rerun after a failed verdict" in line for line in lines[1:])


@pytest.mark.realtime
def test_timer_probe_measures_something(record_realtime: Callable[..., None]) -> None:
    from canhil.realtime import timer_overshoot_us

    record_realtime(1.0)
    probe = timer_overshoot_us(samples=50, wait_us=200.0)
    assert probe.samples == 50
    assert 0.0 <= probe.p50_us <= probe.p99_us <= probe.max_us
    assert probe.busy_cpus is not None and 0.0 <= probe.busy_cpus <= probe.cpus


@pytest.mark.realtime
def test_log_keeps_the_receive_timestamp_of_a_frame_read_late(network: Network, tmp_path,
                                                              record_realtime: Callable[..., None]) -> None:
    """A frame that arrives while the process is busy is logged when it arrived, not when it was read."""
    record_realtime(1.0)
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
    from canhil.runner.rtrun import kept_up

    def timing(count: int, overruns: int, p99_us: float) -> dict[str, dict[str, object]]:
        return {"ECU": {"lateness": [{"task": "ECU:etc_loop", "count": count, "overruns": overruns,
                                      "p99_us": p99_us}]}}

    periods = {"ECU:etc_loop": 1_000_000}
    assert kept_up(timing(1000, 0, 100.0), periods)[0]
    assert not kept_up(timing(970, 30, 100.0), periods)[0]  # 3 % skipped
    ok, what = kept_up(timing(1000, 0, 700.0), periods)  # p99 70 % of the period late
    assert not ok and "ECU:etc_loop" in what


def test_kept_up_judges_when_a_process_fault_came() -> None:
    """A SIGKILL sent late (the parent woke late on a busy machine: 23 ms seen at x1), or a restarted
    process that joined late, did not keep the scenario's schedule: the run is retried slower."""
    from canhil.runner.rtrun import PROCESS_FAULT_LATE_S, kept_up

    def timing(killed_at: float, joined_at: float) -> dict[str, object]:
        return {"ECU": {"lateness": [], "joined_at_s": joined_at},
                "process_faults": [{"role": "ECU", "kill_at_s": 1.0, "killed_at_s": killed_at, "restart_at_s": 1.6}]}

    assert kept_up(timing(1.0 + 0.5 * PROCESS_FAULT_LATE_S, 1.6), {})[0]
    ok, what = kept_up(timing(1.0234, 1.6), {})
    assert not ok and "SIGKILL of the ECU: +23.4 ms" in what
    ok, what = kept_up(timing(1.0, 1.6 + 2 * PROCESS_FAULT_LATE_S), {})
    assert not ok and "restarted ECU joining" in what


def test_schedule_keeps_the_agreed_time_zero_when_the_process_starts_late(network: Network,
                                                                       record_realtime: Callable[..., None]) -> None:
    """Processes handed the same ``start_at`` stay on one time grid even when one gets going late.

    A set-up that takes 4.5 ms (here: draining a socket full of stale frames) used to start this
    process's clock when it finished, so its frames kept a 4.5 ms phase to every other process's for the
    whole run (seen as ``etc_tracking``'s speed estimate paired with truth frames 4 ms away). The clock
    counts from ``start_at``; the lateness shows as ``woke_late_s`` and as the first activations' lateness.
    (Checked on the clocks, not on frame arrival times: those move with the machine's load.)
    """
    record_realtime(1.0)
    import time

    import can

    from canhil.probe import ProbeSender

    channel = f"late-start-{os.getpid()}"

    class SlowBus(can.BusABC):  # a real virtual bus whose first reads cost time
        def __init__(self) -> None:
            self.inner = can.Bus(interface="virtual", channel=channel)
            self.stale = 3
            super().__init__(channel=channel)

        def _recv_internal(self, timeout: float | None) -> tuple[can.Message | None, bool]:
            if self.stale:
                self.stale -= 1
                time.sleep(0.0015)
                return can.Message(arbitration_id=0x7FF, data=b""), False
            return self.inner.recv(timeout), False

        def send(self, msg: can.Message, timeout: float | None = None) -> None:
            self.inner.send(msg, timeout)

        def shutdown(self) -> None:
            self.inner.shutdown()
            super().shutdown()

    runtime = RealtimeRuntime([ProbeSender(network, ["Spark_Cmd"])], SlowBus(), drop_stale=True)
    start_at = time.time() + 0.003  # less than the set-up takes: it ends after time zero
    try:
        runtime.run(0.05, handle_signals=False, start_at=start_at)
    finally:
        runtime.close()
    # the monotonic instant the clock counts from is the wall instant start_at (two clock reads apart:
    # microseconds, unless this process is preempted between them), not the end of the 4.5 ms set-up
    zero_at = time.monotonic_ns() - (time.time() - start_at) * 1e9
    assert runtime.stale_dropped == 3
    assert runtime.wall0 == start_at
    # the three stale reads sleep 4.5 ms after start_at was taken 3 ms ahead: at least 1.5 ms late, whatever
    # else the set-up costs (a bound of 4 ms counted on the rest of the set-up and failed at 3.65 ms)
    assert runtime.woke_late_s >= 3 * 0.0015 - 0.003
    assert abs(runtime.t0_ns - zero_at) < 1e6, (runtime.t0_ns - zero_at) / 1e6


@pytest.mark.realtime
def test_auto_reruns_a_held_failure_once_at_the_same_scale_and_says_so(tmp_path,
                                                                        record_realtime: Callable[..., None]) -> None:
    """``run_realtime_auto(rerun_failed=True)``: a run that held its schedule and failed a verdict is run
    once more at the same scale, the rerun is the result and is counted (``reruns``), the slower retries
    are not; without it the held failure is the result. The judge adds a verdict that always fails."""
    from canhil.runner.rtrun import MAX_TIME_SCALE, run_realtime_auto
    from canhil.runner.scenario import RunConfig, Verdict, load_scenarios

    scenario = load_scenarios()["pta_timeout"]

    def judge(log: Any, config: RunConfig) -> tuple[list[Verdict], dict[str, float]]:
        verdicts, metrics = scenario.judge(log, config)
        return [*verdicts, Verdict("a verdict that always fails", 1.0, "<=", 0.0)], metrics

    group = f"239.74.{100 + os.getpid() % 40}.{os.getpid() % 200 + 21}"
    port = 41200 + os.getpid() % 20000
    result, _, notes = run_realtime_auto(scenario, RunConfig(controller="smc"), tmp_path, interface="udp_multicast",
                                         channel=group, bus_options=[f"port={port}"], judge=judge,
                                         rerun_failed=True, duration_s=1.0, plot=False)
    scale = result.metrics["time_scale"]
    record_realtime(scale, int(result.metrics["time_scale_runs"]), result.metrics["schedule_held"] == 1.0, notes,
                    reruns=int(result.metrics["reruns"]))
    if result.metrics["schedule_held"] != 1.0:
        assert scale == MAX_TIME_SCALE and result.metrics["reruns"] == 0.0
        pytest.skip(f"schedule not held even at x{scale:g}: {notes[-1]}")
    tries = json.loads((tmp_path / "realtime-time-scale.json").read_text())["tries"]
    assert result.metrics["reruns"] == 1.0 and not result.passed
    assert [t["rerun"] for t in tries][-2:] == [False, True]
    assert tries[-1]["time_scale"] == tries[-2]["time_scale"] == scale and tries[-2]["kept_up"]
    assert result.metrics["time_scale_runs"] == len(tries) - 1  # the rerun is not a slower retry
    assert f"rerun once at x{scale:g}" in notes[-2] and "a verdict that always fails" in notes[-2]
    assert notes[-1].endswith("(the rerun)")
