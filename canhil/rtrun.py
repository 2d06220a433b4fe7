"""Real-time scenario runs: plant, ECU and tester as three OS processes on one bus.

``canhil run --realtime`` starts ``python -m canhil.rtrun`` once per role. Each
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
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from canhil.buses import resolve
from canhil.errors import CanhilError, UserError
from canhil.realtime import auto_time_scale, timer_overshoot_us
from canhil.scenario import RunConfig, RunResult, Scenario, Verdict

ROLES = ("PLANT", "ECU", "TESTER")
READY = "READY"
READY_TIMEOUT_S = 120.0
"""How long the processes may take to start Python, build their nodes and open the bus."""
START_DELAY_S = 0.5
"""Time zero, from the moment the last process said it was ready: the time to read it and sleep."""
LATE_START_LIMIT_S = 0.001
"""A process that reaches time zero later than this runs on a shifted clock: its frames are not
where the scenario puts them, and the run says so (a verdict)."""


def private_port() -> int:
    """A UDP port for one run's three processes (from this process's id; python-can's default is 43113)."""
    return 44000 + os.getpid() % 20000


def _start_together(procs: list[tuple[str, subprocess.Popen[str]]]) -> None:
    """Wait until every process has built its nodes and opened the bus (it prints ``READY``), then
    hand all of them the same time zero, :data:`START_DELAY_S` ahead."""
    deadline = time.monotonic() + READY_TIMEOUT_S
    for role, proc in procs:
        assert proc.stdout is not None
        while True:
            ready, _, _ = select.select([proc.stdout], [], [], max(deadline - time.monotonic(), 0.0))
            line = proc.stdout.readline() if ready else ""
            if line.strip() == READY:
                break
            if not ready or line == "":
                for _, other in procs:
                    other.kill()
                err = proc.communicate()[1] if proc.poll() is not None else ""
                raise CanhilError(f"real-time run: the {role} process did not get ready"
                                  + (f": {err.strip()[-2000:]}" if err else f" within {READY_TIMEOUT_S:g} s"))
    start_at = time.time() + START_DELAY_S
    for _, proc in procs:
        assert proc.stdin is not None
        proc.stdin.write(f"{start_at!r}\n")
        proc.stdin.flush()  # communicate() closes it


KEEP_UP_SKIPPED = 0.02
"""A run kept up when no task skipped more than this share of its activations ..."""
KEEP_UP_LATENESS = 0.5
"""... and no task's p99 lateness exceeded this share of its period."""
MAX_TIME_SCALE = 32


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
    machine's timer within a quarter of the fastest period (:func:`canhil.realtime.auto_time_scale`)
    and the nodes' work below ``1 / CPU_HEADROOM`` of one CPU (:func:`virtual_load`)."""
    probe = timer_overshoot_us(priority=priority)
    scale = auto_time_scale(fastest_period_s(scenario, config, periods_ns), probe)
    load = CPU_HEADROOM * virtual_load(scenario, config)
    while scale < load and scale < MAX_TIME_SCALE:
        scale *= 2
    return scale, (f"timer p99 {probe.p99_us:.0f} us late, virtual-time load {load / CPU_HEADROOM:.3f} "
                   f"CPU s per s: time scale {scale}")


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
        for task in report["lateness"]:
            total = task["count"] + task["overruns"]
            skipped = task["overruns"] / max(total, 1)
            late = task["p99_us"] * 1e3 / periods_ns.get(task["task"], 1 << 62)
            score = max(skipped / KEEP_UP_SKIPPED, late / KEEP_UP_LATENESS)
            if score >= worst:
                worst = score
                what = (f"{role} {task['task']}: {task['overruns']} of {total} activations skipped, "
                        f"p99 lateness {task['p99_us']:.0f} us")
    return worst, what


def run_realtime_auto(
    scenario: Scenario, config: RunConfig, out_dir: Path, *, priority: int | None = None, **kwargs: Any,
) -> tuple[RunResult, dict[str, Any], list[str]]:
    """:func:`run_realtime` at ``--time-scale auto``: the factor of :func:`choose_time_scale`, doubled
    (up to :data:`MAX_TIME_SCALE`; quadrupled when :data:`FAR_BEHIND`) while a run fails and its own
    timing reports say it did not keep up.

    A run that passed is the result, and so is one that kept up and failed a verdict: only a
    failure with the schedule not held is retried slower. The decisions are also written to
    ``out_dir/realtime-time-scale.json``. Returns
    the result, its timing report and one line per decision.
    """
    periods = task_periods_ns(scenario, config)
    scale, why = choose_time_scale(scenario, config, priority, periods)
    notes = [why]
    while True:
        result, timing = run_realtime(scenario, config, out_dir, priority=priority, time_scale=scale, **kwargs)
        behind, what = _behind(timing, periods)
        ok = behind <= 1.0
        if result.passed or ok or scale >= MAX_TIME_SCALE:
            verdict = "passed" if result.passed else "failed"
            notes.append(f"x{scale}: {verdict}, {'kept up' if ok else 'did not keep up'} (worst: {what})")
            break
        step = 4 if behind > FAR_BEHIND else 2
        notes.append(f"x{scale}: failed, did not keep up ({what}): time scale {min(scale * step, MAX_TIME_SCALE)}")
        scale = min(scale * step, MAX_TIME_SCALE)
    timing["time_scale_auto"] = notes
    (out_dir / "realtime-time-scale.json").write_text(json.dumps({"time_scale": scale, "decisions": notes}, indent=1))
    return result, timing, notes


def _role_of(node_name: str) -> str:
    return node_name if node_name in ("PLANT", "ECU") else "TESTER"


def run_realtime(
    scenario: Scenario, config: RunConfig, out_dir: Path, *, interface: str | None, channel: str | None,
    bitrate: int | None = None, faults: str = "", params: Sequence[str] = (), priority: int | None = None,
    bus_options: Sequence[str] = (), time_scale: float = 1.0,
) -> tuple[RunResult, dict[str, Any]]:
    """Run ``scenario`` in real time; returns the judged result and the timing report.

    ``bus_options`` are ``KEY=VALUE`` keyword arguments for ``can.Bus`` in every
    process. On ``udp_multicast`` without a ``port=`` option the run gets a port
    of its own (:func:`private_port`): Linux delivers a multicast datagram to
    every socket bound to its port, whatever group it joined, so two runs on one
    host would otherwise see each other's frames.

    ``time_scale`` above 1 runs in slow motion (see
    :class:`canhil.realtime.RealtimeRuntime`): the wall clock takes
    ``time_scale`` seconds per scenario second; the log and the verdicts are in
    scenario time, the timing report says the factor.
    """
    interface, channel = resolve(interface, channel)
    if interface == "udp_multicast" and not any(o.partition("=")[0].strip() == "port" for o in bus_options):
        bus_options = [*bus_options, f"port={private_port()}"]
    out_dir.mkdir(parents=True, exist_ok=True)
    log_path = out_dir / "log.blf"
    procs = []
    for role in ROLES:
        cmd = [sys.executable, "-m", "canhil.rtrun", "--scenario", scenario.name, "--role", role,
               "--seed", str(config.seed), "--controller", config.controller or scenario.controllers[0],
               "--interface", interface, "--report", str(out_dir / f"realtime-{role.lower()}.json")]
        if channel is not None:
            cmd += ["--channel", str(channel)]
        if bitrate is not None:
            cmd += ["--bitrate", str(bitrate)]
        if faults:
            cmd += ["--faults", faults]
        for p in params:
            cmd += ["--param", p]
        for option in bus_options:
            cmd += ["--bus-option", option]
        if priority is not None:
            cmd += ["--rt-priority", str(priority)]
        if time_scale != 1.0:
            cmd += ["--time-scale", repr(float(time_scale))]
        if role == "TESTER":
            cmd += ["--log", str(log_path)]
        procs.append((role, subprocess.Popen(cmd, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                             stderr=subprocess.PIPE, text=True)))
    _start_together(procs)
    errors = []
    for role, proc in procs:
        try:
            _, err = proc.communicate(timeout=START_DELAY_S + scenario.duration_s * time_scale + 60)
        except subprocess.TimeoutExpired:
            proc.kill()
            _, err = proc.communicate()
            errors.append(f"{role}: did not finish")
            continue
        if proc.returncode != 0:
            errors.append(f"{role} process exited {proc.returncode}: {err.strip()[-2000:]}")
    if errors:
        raise CanhilError("real-time run failed: " + "; ".join(errors))
    timing: dict[str, Any] = {}
    for role in ROLES:
        timing[role] = json.loads((out_dir / f"realtime-{role.lower()}.json").read_text())
    config.realtime = True
    verdicts, metrics = scenario.judge(log_path, config)
    late = max(float(rep.get("late_start_s", 0.0)) for rep in timing.values()) / time_scale
    verdicts.append(Verdict("real-time processes' late start (worst)", late, "<=", LATE_START_LIMIT_S, "s"))
    for role, rep in timing.items():
        for task in rep["lateness"]:
            metrics[f"lateness_p99_us[{task['task']}]"] = task["p99_us"]
            metrics[f"lateness_max_us[{task['task']}]"] = task["max_us"]
        metrics[f"cpu_pct[{role}]"] = 100 * rep["cpu_s"] / max(rep["wall_s"], 1e-9)
    metrics["time_scale"] = time_scale
    plots = scenario.plot(log_path, config, out_dir) if scenario.plot is not None else []
    result = RunResult(scenario.name, config.controller or scenario.controllers[0], verdicts, metrics, log_path,
                       scenario.duration_s, scenario.duration_s * time_scale, plots)
    return result, timing


def main(argv: Sequence[str] | None = None) -> int:
    from canhil.cli.common import add_bus_arguments, bus_from_args, parse_params
    from canhil.faults import parse_faults
    from canhil.realtime import RealtimeRuntime
    from canhil.scenario import select

    parser = argparse.ArgumentParser(prog="python -m canhil.rtrun")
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
    add_bus_arguments(parser)
    args = parser.parse_args(argv)
    try:
        scenario = select([args.scenario])[0]
        config = RunConfig(seed=args.seed, controller=args.controller, params=parse_params(args.param),
                           realtime=True)
        plan = parse_faults(scenario.faults, config.net()).extend(parse_faults(args.faults, config.net()))
        nodes = [n for n in scenario.build(config) if _role_of(n.name) == args.role]
        runtime = RealtimeRuntime(nodes, bus_from_args(args), log=args.log, faults=plan, seed=args.seed,
                                  priority=args.rt_priority, time_scale=args.time_scale)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    if args.start_at is None:
        print(READY, flush=True)
        line = sys.stdin.readline()
        try:
            args.start_at = float(line)
        except ValueError:
            runtime.close()
            print(f"error: expected a start time on stdin, got {line!r}", file=sys.stderr)
            return 2
    late_start = max(0.0, time.time() - args.start_at)
    try:
        runtime.run(scenario.duration_s, start_at=args.start_at)
    finally:
        runtime.close()
    report = {"role": args.role, "time_scale": args.time_scale,
              "late_start_s": late_start, "cpu_s": runtime.cpu_s, "wall_s": runtime.wall_s,
              "tx_frames": runtime.tx_frames, "rx_frames": runtime.rx_frames, "tx_errors": runtime.tx_errors,
              "lateness": [s.as_dict() for s in runtime.lateness()], "warnings": runtime.warnings}
    args.report.write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
