"""Real-time scenario runs: plant, ECU and tester as three OS processes on one bus.

``canhil run --realtime`` starts ``python -m canhil.runner.rtrun`` once per role. Each
process builds the scenario's nodes, keeps the ones of
their role (DBC node ``PLANT``, ``ECU``; everything else runs with
``TESTER``), opens the configured python-can bus and says ``READY``; once all
three are ready they get a common time zero and run. The tester process
writes the log; each process reports its task lateness and CPU time. The run
is then judged from the log exactly as a virtual-time run is.
"""

from __future__ import annotations

import argparse
import json
import os
import select
import signal
import subprocess
import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from canhil.buses import resolve
from canhil.errors import CanhilError, UserError
from canhil.realtime import auto_time_scale, timer_overshoot_us
from canhil.runner.scenario import NotJudged, RunConfig, RunResult, Scenario, Verdict

Judge = Callable[[Path, RunConfig], tuple[list[Verdict], dict[str, float]]]

ROLES = ("PLANT", "ECU", "TESTER")
READY = "READY"
READY_TIMEOUT_S = 300.0
"""How long the processes may take to start Python, build their nodes and open the bus (four or five
processes starting at once in the VM tier's emulated guest, on a busy host, took over 120 s)."""
START_DELAY_S = 0.5
"""Time zero, from the moment the last process said it was ready: the time to read it and sleep."""
LATE_START_LIMIT_S = 0.001
"""A process that reaches time zero later than this runs on a shifted clock: its frames are not
where the scenario puts them, and the run says so (a verdict)."""


@dataclass(frozen=True)
class ProcessFault:
    """SIGKILL one role's process at ``kill_at_s`` (scenario time) and, unless ``restart_at_s`` is None,
    start a fresh process of that role at ``restart_at_s``.

    The replacement is a new OS process with new nodes (fresh controller, counters from 0, plant
    at its initial state). It is started with the others, so that Python's start-up (1-3 s here,
    minutes in an emulated VM) does not decide the outage: it builds its nodes, says ``READY`` and
    waits; it gets the run's time zero when the old one is killed, opens the bus then (no frame of
    the old process's time waits in its socket) and joins the schedule at ``restart_at_s``
    (:meth:`canhil.realtime.RealtimeRuntime.run`, ``time_zero``).
    """

    role: str
    kill_at_s: float
    restart_at_s: float | None = None

    def __post_init__(self) -> None:
        if self.role not in ("PLANT", "ECU"):
            raise ValueError(f"process faults kill PLANT or ECU (the TESTER writes the log), not {self.role!r}")
        if self.restart_at_s is not None and not self.restart_at_s > self.kill_at_s:
            raise ValueError("restart_at_s must come after kill_at_s")


KILL_SPIN_S = 0.0005
"""The parent busy-waits this long before a kill, so that it happens on time (longer would take a CPU
from the processes of the run on a 2-CPU machine)."""


def _wait_until(t_wall: float) -> None:
    delay = t_wall - time.time() - KILL_SPIN_S
    if delay > 0:
        time.sleep(delay)
    while time.time() < t_wall:
        pass


def private_port() -> int:
    """A UDP port for one run's three processes (from this process's id; python-can's default is 43113)."""
    return 44000 + os.getpid() % 20000


def _start_together(procs: list[tuple[str, subprocess.Popen[str]]],
                    standby: Sequence[tuple[str, subprocess.Popen[str]]] = ()) -> float:
    """Wait until every process has built its nodes and opened the bus (it prints ``READY``), then
    hand all of them the same time zero, :data:`START_DELAY_S` ahead; returns it. The ``standby``
    processes (restarts of :class:`ProcessFault`) must be ready too, but get their time zero later."""
    deadline = time.monotonic() + READY_TIMEOUT_S
    for role, proc in [*procs, *standby]:
        assert proc.stdout is not None
        while True:
            ready, _, _ = select.select([proc.stdout], [], [], max(deadline - time.monotonic(), 0.0))
            line = proc.stdout.readline() if ready else ""
            if line.strip() == READY:
                break
            if not ready or line == "":
                for _, other in [*procs, *standby]:
                    other.kill()
                err = proc.communicate()[1] if proc.poll() is not None else ""
                raise CanhilError(f"real-time run: the {role} process did not get ready"
                                  + (f": {err.strip()[-2000:]}" if err else f" within {READY_TIMEOUT_S:g} s"))
    start_at = time.time() + START_DELAY_S
    for _, proc in procs:
        _tell(proc, start_at)
    return start_at


def _tell(proc: subprocess.Popen[str], time_zero: float) -> None:
    assert proc.stdin is not None
    proc.stdin.write(f"{time_zero!r}\n")
    proc.stdin.flush()  # communicate() closes it


KEEP_UP_SKIPPED = 0.01
"""A run kept up when no task skipped more than this share of its activations ..."""
KEEP_UP_LATENESS = 0.25
"""... and no task's p99 lateness exceeded this share of its period (the budget the timer probe
is held to, :func:`canhil.realtime.auto_time_scale`). At 0.5 a run on a machine busy with another
CPU-bound process "kept up" at x1 and failed ``etc_tracking``'s plate-speed estimate (0.2747 > 0.25)."""
PROCESS_FAULT_LATE_S = 0.02
"""A run kept up only when each process fault's kill, and its replacement's joining of the schedule,
came within this much scenario time of when the fault asked (the parent that sends SIGKILL, or the
fresh process, may wake late on a busy machine: seen 23 ms late at x1 under a load of 10 on 2 CPUs)."""
MAX_TIME_SCALE = 32
DUT_WAIT_S = 10.0
"""How long ``--dut`` waits for the DUT's frames by default (``--dut-wait S``)."""


def task_periods_ns(scenario: Scenario, config: RunConfig) -> dict[str, int]:
    """Every task of the scenario's nodes by name, with its period."""
    return {task.name: task.period_ns for node in scenario.build(config) for task in node.tasks}


def fastest_period_s(scenario: Scenario, config: RunConfig, periods_ns: dict[str, int] | None = None) -> float:
    """The shortest task period among the scenario's nodes (``periods_ns``: their :func:`task_periods_ns`)."""
    periods = task_periods_ns(scenario, config) if periods_ns is None else periods_ns
    return min(periods.values()) * 1e-9 if periods else 1.0


CPU_HEADROOM = 4.0
"""Real buses cost more per frame than the simulated one (a system call per frame sent and per frame
received in every process): the slow-motion factor starts at this multiple of the virtual-time load."""


def virtual_load(scenario: Scenario, config: RunConfig, sim_s: float = 0.2, warm_up_s: float = 0.05) -> float:
    """Wall seconds per simulated second of all the scenario's nodes in one process, in virtual time
    (``sim_s`` of the scenario after ``warm_up_s``, which pays the start-up designs and caches):
    what the three processes must do together in real time."""
    from canhil.virtual import VirtualRuntime

    nodes = scenario.build(config)
    warm_up_s = min(warm_up_s, scenario.duration_s / 2)
    sim_s = min(sim_s, scenario.duration_s - warm_up_s)
    with VirtualRuntime(nodes, bitrate=config.bitrate, seed=config.seed) as runtime:
        runtime.run(warm_up_s)
        t0 = time.perf_counter()
        runtime.run(sim_s)  # advances by sim_s
        return (time.perf_counter() - t0) / sim_s


def choose_time_scale(scenario: Scenario, config: RunConfig, priority: int | None,
                      periods_ns: dict[str, int] | None = None) -> tuple[int, str]:
    """``--time-scale auto``: the smallest power of two that keeps the p99 wake-up delay of this
    machine's timer within a quarter of the fastest period and the nodes' work (``CPU_HEADROOM`` x
    :func:`virtual_load`) within the CPU the rest of the machine leaves (both measured now, see
    :func:`canhil.realtime.auto_time_scale` and :meth:`canhil.realtime.TimerProbe.spare_cpus`)."""
    probe = timer_overshoot_us(priority=priority)
    load = CPU_HEADROOM * virtual_load(scenario, config)
    scale = auto_time_scale(fastest_period_s(scenario, config, periods_ns), probe, load_cpus=load,
                            choices=tuple(2 ** k for k in range(MAX_TIME_SCALE.bit_length())))
    return scale, (f"{probe.describe()} (spare {probe.spare_cpus():.2f} CPU), virtual-time load "
                   f"{load / CPU_HEADROOM:.3f} CPU s per s: time scale {scale}")


_HELD: dict[int, int] = {}
"""The time scale that last held its schedule in this process, by fastest task period (ns): a measurement
of the machine a moment ago. :func:`run_realtime_auto` starts no lower than half of it (saves a run on a
busy machine; a machine that got quieter shows as a first run that holds)."""

FAR_BEHIND = 10.0
"""A run this many times over the keep-up limits (e.g. 20 % of activations skipped) retries at 4x, not 2x."""


def kept_up(timing: dict[str, Any], periods_ns: dict[str, int]) -> tuple[bool, str]:
    """Whether every process held its schedule, and the worst task (for the report)."""
    score, what = _behind(timing, periods_ns)
    return score <= 1.0, what


def _behind(timing: dict[str, Any], periods_ns: dict[str, int]) -> tuple[float, str]:
    """How far over the keep-up limits the worst task is (<= 1: kept up), and which task."""
    worst, what = 0.0, "none"
    for role, report in timing.items():
        if role not in ROLES:
            continue
        for task in report["lateness"]:
            total = task["count"] + task["overruns"]
            skipped = task["overruns"] / max(total, 1)
            late = task["p99_us"] * 1e3 / periods_ns.get(task["task"], 1 << 62)
            score = max(skipped / KEEP_UP_SKIPPED, late / KEEP_UP_LATENESS)
            if score >= worst:
                worst = score
                what = (f"{role} {task['task']}: {task['overruns']} of {total} activations skipped, "
                        f"p99 lateness {task['p99_us']:.0f} us")
    for fault in timing.get("process_faults", []):
        late = [("SIGKILL of the " + fault["role"], fault["killed_at_s"] - fault["kill_at_s"])]
        joined = timing.get(fault["role"], {}).get("joined_at_s")
        if fault.get("restart_at_s") is not None and joined is not None:
            late.append((f"the restarted {fault['role']} joining", joined - fault["restart_at_s"]))
        for name, lateness in late:
            score = abs(lateness) / PROCESS_FAULT_LATE_S
            if score >= worst:
                worst = score
                what = f"{name}: {1e3 * lateness:+.1f} ms from when the fault asked"
    return worst, what


def run_realtime_auto(
    scenario: Scenario, config: RunConfig, out_dir: Path, *, priority: int | None = None,
    rerun_failed: bool = False, **kwargs: Any,
) -> tuple[RunResult, dict[str, Any], list[str]]:
    """:func:`run_realtime` at ``--time-scale auto``: the factor of :func:`choose_time_scale`, doubled
    (up to :data:`MAX_TIME_SCALE`; quadrupled when :data:`FAR_BEHIND`) while a run's own timing
    reports say it did not keep up (:func:`kept_up`), whether it passed or not.

    A run that kept up is the result, passed or failed: a verdict failed on a held schedule is the
    ECU's, and is not retried at a slower scale. With ``rerun_failed`` such a run is run once more at
    the same scale, and the rerun is the result (a real-time run's ECU phase and jitter are whatever
    they are; the rerun is reported, ``reruns`` in the metrics, never silent; the CLI never reruns).
    A result is only ever one run's (never a mix of tries); every try is kept in the result's metrics
    (``time_scale``, ``time_scale_first``, ``time_scale_runs``, ``schedule_held``, ``reruns``), in
    ``timing["time_scale_auto"]`` and in ``out_dir/realtime-time-scale.json``. Returns the result,
    its timing report and one line per decision.
    """
    periods = task_periods_ns(scenario, config)
    scale, why = choose_time_scale(scenario, config, priority, periods)
    key = min(periods.values()) if periods else 0
    recent = _HELD.get(key)
    if recent is not None and recent // 2 > scale:
        scale = recent // 2
        why += f"; x{recent} held the schedule in this process's last run with this fastest period: x{scale}"
    first = scale
    notes = [why]
    tries: list[dict[str, Any]] = []
    reruns = 0
    while True:
        result, timing = run_realtime(scenario, config, out_dir, priority=priority, time_scale=scale, **kwargs)
        behind, what = _behind(timing, periods)
        ok = behind <= 1.0
        verdict = "passed" if result.passed else "failed"
        tries.append({"time_scale": scale, "passed": result.passed, "kept_up": ok, "worst": what,
                      "rerun": reruns > 0})
        if ok and not result.passed and rerun_failed and not reruns:
            failed = "; ".join(str(v) for v in result.verdicts if not v.passed)
            notes.append(f"x{scale}: failed, kept up (worst: {what}; failed: {failed}): rerun once at x{scale}")
            reruns += 1
            continue
        if ok or scale >= MAX_TIME_SCALE:
            notes.append(f"x{scale}: {verdict}, {'kept up' if ok else 'did not keep up'} (worst: {what})"
                         + (" (the rerun)" if reruns else ""))
            break
        step = 4 if behind > FAR_BEHIND else 2
        notes.append(f"x{scale}: {verdict}, did not keep up ({what}): time scale "
                     f"{min(scale * step, MAX_TIME_SCALE)}")
        scale = min(scale * step, MAX_TIME_SCALE)
    if tries[-1]["kept_up"]:
        _HELD[key] = scale
    result.metrics["time_scale_first"] = float(first)
    result.metrics["time_scale_runs"] = float(len(tries) - reruns)
    result.metrics["schedule_held"] = 1.0 if tries[-1]["kept_up"] else 0.0
    result.metrics["reruns"] = float(reruns)
    timing["time_scale_auto"] = notes
    (out_dir / "realtime-time-scale.json").write_text(json.dumps(
        {"time_scale": scale, "first": first, "tries": tries, "reruns": reruns, "decisions": notes}, indent=1))
    return result, timing, notes


def vehicle_arg(vehicle: Mapping[str, float]) -> str:
    """``--vehicle`` of the role processes: exact factors (``repr``), ``nominal`` when empty."""
    return ",".join(f"{k}={float(v)!r}" for k, v in vehicle.items()) or "nominal"


def _role_of(node_name: str) -> str:
    return node_name if node_name in ("PLANT", "ECU") else "TESTER"


def run_realtime(
    scenario: Scenario, config: RunConfig, out_dir: Path, *, interface: str | None, channel: str | None,
    bitrate: int | None = None, faults: str = "", params: Sequence[str] = (), priority: int | None = None,
    bus_options: Sequence[str] = (), time_scale: float = 1.0, duration_s: float | None = None,
    scenario_faults: bool = True, process_faults: Sequence[ProcessFault] = (), judge: Judge | None = None,
    dut: str | None = None, dut_wait_s: float = DUT_WAIT_S, plot: bool = True,
) -> tuple[RunResult, dict[str, Any]]:
    """Run ``scenario`` in real time; returns the judged result and the timing report.

    ``duration_s`` replaces the scenario's duration; ``scenario_faults=False`` leaves out the
    scenario's own injected faults (the process faults take their place); ``process_faults``
    kill and restart processes (:class:`ProcessFault`); ``judge`` replaces the scenario's; ``plot=False``
    leaves out the scenario's plots.

    ``bus_options`` are ``KEY=VALUE`` keyword arguments for ``can.Bus`` in every
    process. On ``udp_multicast`` without a ``port=`` option the run gets a port
    of its own (:func:`private_port`): Linux delivers a multicast datagram to
    every socket bound to its port, whatever group it joined, so two runs on one
    host would otherwise see each other's frames.

    ``time_scale`` above 1 runs in slow motion (see
    :class:`canhil.realtime.RealtimeRuntime`): the wall clock takes
    ``time_scale`` seconds per scenario second; the log and the verdicts are in
    scenario time, the timing report says the factor.

    ``dut`` (``"ecu"`` / ``"plant"``): that side is a device under test already on the bus, not a
    process of the bench (:mod:`canhil.dut`). The bus is used exactly as given (no private port);
    the bench waits up to ``dut_wait_s`` for the DUT's frames (:func:`canhil.dut.wait_for_dut`),
    runs the other side and the tester for the scenario plus the contract check
    (:func:`canhil.dut.contract_check`), judges the scenario on the log up to its end
    (``log.blf``; the whole run is ``log-dut.blf``) and the contract on the whole log; verdicts
    that need frames the DUT does not send are ``not_judged``. The DUT's clock is its own: it must
    run at the same ``time_scale``.
    """
    interface, channel = resolve(interface, channel)
    if dut is None and interface == "udp_multicast" and not any(
            o.partition("=")[0].strip() == "port" for o in bus_options):
        bus_options = [*bus_options, f"port={private_port()}"]
    out_dir.mkdir(parents=True, exist_ok=True)
    log_path = out_dir / "log.blf"
    config = scenario.config_for(config)  # the vehicle the roles build and the judge knows
    duration = scenario.duration_s if duration_s is None else duration_s
    roles: tuple[str, ...] = ROLES
    check = None
    dut_seen: dict[str, Any] = {}
    if dut is not None:
        from canhil.cli.common import bus_kwargs
        from canhil.dut import contract_check, contract_of, loop_of_messages, wait_for_dut

        if process_faults:
            raise UserError("--dut: process faults kill the bench's own processes; the DUT is not one")
        sent = {t.name.partition(":")[2] for node in scenario.build(config) for t in node.tasks}
        contract = contract_of(dut, loop_of_messages(sent))
        from canhil.dut.judge import faults_on_dut

        on_dut = faults_on_dut(";".join(x for x in (scenario.faults if scenario_faults else "", faults) if x),
                               contract, config.net())
        if on_dut:
            raise UserError(f"{scenario.name} with --dut {dut}: the bench cannot inject a fault into the DUT's own "
                            f"frames ({'; '.join(on_dut)}): faults are applied where a frame is sent")
        check = contract_check(contract, duration)
        roles = contract.bench_roles
        faults = f"{faults};{check.fault}" if faults else check.fault
        dut_seen = wait_for_dut(config.net(), contract.must_send, interface=interface, channel=channel,
                                bitrate=bitrate, bus_kwargs=bus_kwargs(bus_options), timeout_s=dut_wait_s,
                                what=f"the {dut.upper()} under test")
        duration_s = duration = check.duration_s
        full_log = out_dir / "log-dut.blf"

    def command(role: str, join_at_s: float | None = None) -> list[str]:
        cmd = [sys.executable, "-m", "canhil.runner.rtrun", "--scenario", scenario.name, "--role", role,
               "--seed", str(config.seed), "--controller", config.controller or scenario.controllers[0],
               "--interface", interface, "--report", str(out_dir / f"realtime-{role.lower()}.json"),
               "--vehicle", vehicle_arg(config.vehicle or {})]
        if channel is not None:
            cmd += ["--channel", str(channel)]
        if bitrate is not None:
            cmd += ["--bitrate", str(bitrate)]
        if faults:
            cmd += ["--faults", faults]
        if not scenario_faults:
            cmd += ["--no-scenario-faults"]
        if duration_s is not None:
            cmd += ["--duration", repr(float(duration_s))]
        if join_at_s is not None:
            cmd += ["--join-at", repr(float(join_at_s))]
        for p in params:
            cmd += ["--param", p]
        for option in bus_options:
            cmd += ["--bus-option", option]
        if priority is not None:
            cmd += ["--rt-priority", str(priority)]
        if time_scale != 1.0:
            cmd += ["--time-scale", repr(float(time_scale))]
        if role == "TESTER":
            cmd += ["--log", str(log_path if check is None else full_log)]
        if check is not None:
            cmd += ["--drop-stale"]
        return cmd

    def start(cmd: list[str]) -> subprocess.Popen[str]:
        return subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                                text=True)

    procs = [(role, start(command(role))) for role in roles]
    standby = [(f.role, start(command(f.role, f.restart_at_s))) for f in process_faults
               if f.restart_at_s is not None]
    time_zero = _start_together(procs, standby)
    killed: set[int] = set()
    events = sorted(process_faults, key=lambda f: f.kill_at_s)
    kill_log: list[dict[str, Any]] = []
    by_role = dict(procs)
    waiting = {id(f): p for f, (_, p) in zip([f for f in process_faults if f.restart_at_s is not None],
                                             standby, strict=True)}
    for fault in events:
        victim = by_role[fault.role]
        _wait_until(time_zero + fault.kill_at_s * time_scale)
        victim.send_signal(signal.SIGKILL)
        t_kill = (time.time() - time_zero) / time_scale
        killed.add(victim.pid)
        entry: dict[str, Any] = {"role": fault.role, "kill_at_s": fault.kill_at_s, "killed_at_s": t_kill}
        replacement = waiting.get(id(fault))
        if replacement is not None:
            _tell(replacement, time_zero)  # it opens the bus now and joins at restart_at_s
            entry["restart_at_s"] = fault.restart_at_s
            by_role[fault.role] = replacement
        kill_log.append(entry)
    errors = []
    for role, proc in [*procs, *standby]:
        try:
            _, err = proc.communicate(timeout=START_DELAY_S + duration * time_scale + 60)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
            errors.append(f"{role}: did not finish")
            continue
        if proc.pid in killed:
            if proc.returncode != -signal.SIGKILL:
                errors.append(f"{role} process was killed but exited {proc.returncode}")
            continue
        if proc.returncode != 0:
            text = err.strip()
            # the exception's own line first: a one-line summary (pytest's -ra) cut at the terminal width
            # still shows it; the whole stderr is kept beside the logs
            last = text.splitlines()[-1] if text else "nothing on stderr"
            saved = out_dir / f"realtime-{role.lower()}-{proc.pid}.stderr"
            try:
                saved.write_text(err)
                where = f"; its stderr: {saved}"
            except OSError as exc:
                where = f"; its stderr could not be saved: {exc}"
            errors.append(f"{role} process exited {proc.returncode} ({last}{where}): {text[-2000:]}")
    if errors:
        raise CanhilError("real-time run failed: " + "; ".join(errors))
    timing: dict[str, Any] = {}
    for role in roles:
        timing[role] = json.loads((out_dir / f"realtime-{role.lower()}.json").read_text())
    if kill_log:
        timing["process_faults"] = kill_log
        (out_dir / "realtime-process-faults.json").write_text(json.dumps(kill_log, indent=1))
    config.realtime = True
    not_judged: list[NotJudged] = []
    if check is None:
        # judged on the vehicle the processes ran (the scenario's default where the config names none)
        verdicts, metrics = (judge or scenario.judge)(log_path, scenario.config_for(config))
    else:
        from canhil.dut.judge import judge_dut

        verdicts, not_judged, metrics = judge_dut(scenario, config, check, full_log, log_path, judge)
        metrics.update({f"dut_wait_{k}": float(v) for k, v in dut_seen.items()})
        timing["dut"] = {"dut": dut, "loop": check.contract.loop.name, "wait": dut_seen,
                         "contract_check": {"silent_node": check.silent_node, "start_s": check.start_s,
                                            "end_s": check.end_s}}
        duration = check.scenario_s
    late = max(float(rep.get("late_start_s", 0.0)) for rep in timing.values()
               if isinstance(rep, dict) and "role" in rep) / time_scale
    verdicts.append(Verdict("real-time processes' late start (worst)", late, "<=", LATE_START_LIMIT_S, "s"))
    for role, rep in timing.items():
        if role not in ROLES:
            continue
        for task in rep["lateness"]:
            metrics[f"lateness_p99_us[{task['task']}]"] = task["p99_us"]
            metrics[f"lateness_max_us[{task['task']}]"] = task["max_us"]
        metrics[f"cpu_pct[{role}]"] = 100 * rep["cpu_s"] / max(rep["wall_s"], 1e-9)
    metrics["time_scale"] = time_scale
    try:
        plots = scenario.plot(log_path, config, out_dir) if plot and scenario.plot is not None else []
    except (KeyError, ValueError, IndexError) as exc:
        if check is None:
            raise
        plots = []  # a plot of frames the DUT does not send
        print(f"{scenario.name}: no plot ({type(exc).__name__}: {exc})", file=sys.stderr)
    for entry in kill_log:
        metrics[f"killed_at_s[{entry['role']}]"] = entry["killed_at_s"]
    controller = config.controller or scenario.controllers[0]
    result = RunResult(scenario.name, f"dut:{dut}" if dut else controller, verdicts, metrics,
                       log_path, duration, duration * time_scale, plots, not_judged)
    return result, timing


def _read_start(runtime: Any) -> str:
    """The start time line from stdin; with a ``runtime`` whose bus a DUT is already sending on, its
    frames are drained meanwhile (``stale_dropped``), so that no backlog of them waits at time zero
    (the other processes may take minutes to get ready in an emulated VM)."""
    if runtime is None:
        return sys.stdin.readline()
    while True:
        ready, _, _ = select.select([sys.stdin], [], [], 0.05)
        if ready:
            return sys.stdin.readline()
        while runtime.bus.recv(timeout=0.0) is not None:
            runtime.stale_dropped += 1


def main(argv: Sequence[str] | None = None) -> int:
    from canhil.cli.common import add_bus_arguments, bus_from_args, parse_params
    from canhil.faults import parse_faults
    from canhil.realtime import RealtimeRuntime
    from canhil.runner.scenario import select

    parser = argparse.ArgumentParser(prog="python -m canhil.runner.rtrun")
    parser.add_argument("--scenario", required=True)
    parser.add_argument("--role", choices=ROLES, required=True)
    parser.add_argument("--start-at", type=float, default=None,
                        help="time zero (POSIX); default: print READY once set up, then read it from stdin")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--controller", default=None)
    parser.add_argument("--param", action="append", default=[])
    parser.add_argument("--faults", default="")
    parser.add_argument("--log", type=Path, default=None)
    parser.add_argument("--report", type=Path, required=True)
    parser.add_argument("--rt-priority", type=int, default=None)
    parser.add_argument("--time-scale", type=float, default=1.0)
    parser.add_argument("--duration", type=float, default=None, help="instead of the scenario's duration")
    parser.add_argument("--no-scenario-faults", action="store_true", help="leave out the scenario's faults")
    parser.add_argument("--join-at", type=float, default=None, metavar="S",
                        help="a restarted process: read the run's time zero from stdin after READY, "
                             "then open the bus and join the schedule at S seconds of scenario time")
    parser.add_argument("--vehicle", default="default", help="default, nominal or NAME=FACTOR,... (exact)")
    parser.add_argument("--drop-stale", action="store_true",
                        help="discard frames received before time zero (a DUT was sending before the run)")
    add_bus_arguments(parser)
    args = parser.parse_args(argv)
    try:
        scenario = select([args.scenario])[0]
        from canhil.campaign.box import resolve_vehicle

        config = RunConfig(seed=args.seed, controller=args.controller, params=parse_params(args.param),
                           realtime=True, vehicle=resolve_vehicle(args.vehicle, scenario.box, scenario.vehicle))
        plan = parse_faults("" if args.no_scenario_faults else scenario.faults, config.net()).extend(
            parse_faults(args.faults, config.net()))
        nodes = [n for n in scenario.build(config) if _role_of(n.name) == args.role]
        duration = scenario.duration_s if args.duration is None else args.duration
        if args.join_at is None:
            runtime = RealtimeRuntime(nodes, bus_from_args(args), log=args.log, faults=plan, seed=args.seed,
                                      priority=args.rt_priority, time_scale=args.time_scale,
                                      drop_stale=args.drop_stale)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    time_zero: float | None = None
    if args.start_at is None:
        print(READY, flush=True)
        line = _read_start(runtime if args.drop_stale and args.join_at is None else None)
        try:
            args.start_at = float(line)
        except ValueError:
            if args.join_at is None:
                runtime.close()
            print(f"error: expected a start time on stdin, got {line!r}", file=sys.stderr)
            return 2
    if args.join_at is not None:
        # a restart: the bus opens now, so that no frame of the old process's time waits in the socket
        time_zero = args.start_at
        args.start_at = time_zero + args.join_at * args.time_scale
        runtime = RealtimeRuntime(nodes, bus_from_args(args), log=args.log, faults=plan, seed=args.seed,
                                  priority=args.rt_priority, time_scale=args.time_scale,
                                  drop_stale=args.drop_stale)
    late_start = max(0.0, time.time() - args.start_at)
    try:
        runtime.run(duration, start_at=args.start_at, time_zero=time_zero)
    finally:
        runtime.close()
    report = {"role": args.role, "time_scale": args.time_scale,
              "late_start_s": late_start, "woke_late_s": runtime.woke_late_s,
              "cpu_s": runtime.cpu_s, "wall_s": runtime.wall_s,
              "tx_frames": runtime.tx_frames, "rx_frames": runtime.rx_frames, "tx_errors": runtime.tx_errors,
              "tx_backpressure": runtime.tx_backpressure, "tx_retried": runtime.tx_retried,
              "tx_dropped": runtime.tx_dropped, "tx_queue_peak": runtime.tx_queue_peak,
              "joined_at_s": runtime.joined_at_ns * 1e-9, "stale_dropped": runtime.stale_dropped,
              "lateness": [s.as_dict() for s in runtime.lateness()], "warnings": runtime.warnings}
    args.report.write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
