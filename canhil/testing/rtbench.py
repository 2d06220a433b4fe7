"""A bench in real time: the loop's plant and ECU as two processes, the tester in the test's own process.

The plant and the ECU run as ``python -m canhil.testing.rtbench --loop LOOP --role PLANT|ECU``
(each builds the loop from the loop registry and keeps its own node), on the python-can bus the
bench names. The tester that plays the test's plan runs in the test's process, so a
:meth:`~canhil.testing.Bench.wait_until` reacts to the frames it receives there; it also writes the
log. The three start together as :mod:`canhil.runner.rtrun`'s processes do (each says ``READY``, then all
get one time zero) and the run ends when the plan has ended (the role processes are then stopped).
The log's times count from that time zero, in test time (slow motion divides wall time by the
factor), so the same expectations judge it as a virtual-time log.
"""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

from canhil.errors import CanhilError, UserError

if TYPE_CHECKING:
    from canhil.testing.bench import Bench

ROLES = ("PLANT", "ECU")
BUS_LEVEL_FAULTS = ("babble", "error", "busoff")
"""Faults of the simulated bus (:mod:`canhil.simbus`), which no real-time process applies."""
STOP_GRACE_S = 30.0
"""How long a role process may take to stop and write its report once asked (SIGTERM)."""


def choose_scale(bench: Bench) -> tuple[float, str]:
    """The bench's time scale: its number, or for ``"auto"`` the smallest power of two at which this
    machine's timer keeps a quarter of the loop's fastest period and the loop's work
    (:data:`canhil.runner.rtrun.CPU_HEADROOM` x its virtual-time load) fits in the CPU the machine leaves
    (:func:`canhil.realtime.auto_time_scale`, as ``canhil run --realtime --time-scale auto``)."""
    from canhil.realtime import auto_time_scale, timer_overshoot_us
    from canhil.runner.rtrun import CPU_HEADROOM
    from canhil.testing.plan import BenchTester, Plan
    from canhil.virtual import VirtualRuntime

    scale = bench.bus.time_scale
    if scale != "auto":
        return float(scale), f"time scale {float(scale):g} (given)"
    nodes = [*bench.spec.build(bench.config()), BenchTester(bench.net, Plan(), bench.spec.stimulus)]
    periods = [t.period_ns for n in nodes for t in n.tasks]
    fastest = min(periods) * 1e-9 if periods else 0.01
    with VirtualRuntime(nodes, bitrate=bench.bitrate, seed=bench.seed) as rt:
        rt.run(0.05)  # pays the designs and caches of the first steps
        t0 = time.perf_counter()
        rt.run(0.2)
        load = CPU_HEADROOM * (time.perf_counter() - t0) / 0.2
    probe = timer_overshoot_us()
    k = auto_time_scale(fastest, probe, load_cpus=load, choices=(1, 2, 4, 8, 16, 32))
    return float(k), (f"{probe.describe()} (spare {probe.spare_cpus():.2f} CPU), virtual-time load "
                      f"{load / CPU_HEADROOM:.3f} CPU s per s: time scale {k} for the {fastest * 1e3:g} ms loop")


def run_real(bench: Bench, log_path: Path) -> tuple[float, dict[str, float]]:
    """Run ``bench``'s plan in real time; returns the POSIX time of test time 0 and timing metrics.

    At ``time_scale="auto"`` a run whose processes did not hold their schedule
    (:func:`canhil.runner.rtrun.kept_up`) runs again at twice the factor, up to x32, as ``canhil run
    --realtime`` does; the metrics say the factor, the first one and how many runs it took.
    """
    from canhil.runner.rtrun import MAX_TIME_SCALE, kept_up

    bus_level = sorted({f.partition(":")[0] for f in bench.faults} & set(BUS_LEVEL_FAULTS))
    if bus_level:
        raise UserError(f"{bench.name}: {', '.join(bus_level)} faults act on the simulated bus only "
                        f"(virtual time); a real-time bench has drop, delay, corrupt, silence and freeze")
    if bench.bus.dut is not None:
        return _run_dut(bench, log_path)
    scale, why = choose_scale(bench)
    periods = {t.name: t.period_ns for n in bench.nodes(bench.config()) for t in n.tasks}
    first, runs, notes = scale, 0, [why]
    while True:
        runs += 1
        origin, reports = _run_once(bench, log_path, scale)
        held, worst = kept_up(reports, periods)
        notes.append(f"x{scale:g}: {'held its schedule' if held else 'did not hold its schedule'} (worst: {worst})")
        if held or bench.bus.time_scale != "auto" or scale >= MAX_TIME_SCALE:
            break
        scale = min(2 * scale, float(MAX_TIME_SCALE))
    (log_path.parent / "realtime-time-scale.txt").write_text("\n".join(notes) + "\n")
    timing: dict[str, float] = {"time_scale": scale, "time_scale_first": first, "time_scale_runs": float(runs),
                                "schedule_held": 1.0 if held else 0.0}
    for report in reports.values():
        for task in report["lateness"]:
            timing[f"lateness_p99_us[{task['task']}]"] = float(task["p99_us"])
    return origin, timing


def _run_dut(bench: Bench, log_path: Path) -> tuple[float, dict[str, float]]:
    """Run ``bench``'s plan against the device under test ``bench.bus.dut`` on the bus as given.

    As ``canhil run --realtime --dut`` (:func:`canhil.runner.rtrun.run_realtime`): the bench's side of the
    loop and the tester run, the DUT is whatever speaks the DBC on the bus. The bench waits for the
    DUT's frames (:func:`canhil.dut.wait_for_dut`, up to ``bench.bus.dut_wait_s``), runs the plan
    (every wait to its timeout: the plan's bound) followed by the contract check
    (:func:`canhil.dut.contract_check`: the bench's side falls silent, then comes back), writes the
    plan's part of the log to ``log_path`` (the whole run is ``log-dut.blf``) and leaves the DUT's
    contract verdicts and what cannot be judged on the bench (:attr:`Bench.dut_verdicts`,
    :attr:`Bench.not_judged`, :attr:`Bench.dut_absent`).
    """
    from canhil.buses import resolve
    from canhil.cli.common import bus_kwargs
    from canhil.dut import contract_check, contract_of, wait_for_dut
    from canhil.dut.judge import absent_messages, contract_verdicts, faults_on_dut, read_frames
    from canhil.runner.rtrun import kept_up

    dut = bench.bus.dut
    assert dut is not None
    scale = bench.bus.time_scale
    if scale == "auto":
        raise UserError(f"{bench.name} with a DUT ({dut}): time scale auto cannot be used, the DUT keeps its own "
                        "clock: give the factor it runs at")
    contract = contract_of(dut, bench.spec.name)
    on_dut = faults_on_dut(";".join(bench.faults), contract, bench.net)
    if on_dut:
        raise UserError(f"{bench.name} with a DUT ({dut}): the bench cannot inject a fault into the DUT's own "
                        f"frames ({'; '.join(on_dut)}): faults are applied where a frame is sent")
    check = contract_check(contract, bench.duration_bound_s())
    interface, channel = resolve(bench.bus.interface, bench.bus.channel)
    seen = wait_for_dut(bench.net, contract.must_send, interface=interface, channel=channel,
                        bitrate=bench.bus.bitrate, bus_kwargs=bus_kwargs(bench.bus.bus_options),
                        timeout_s=bench.bus.dut_wait_s, what=f"the {dut.upper()} under test")
    full_log = log_path.parent / "log-dut.blf"
    roles = tuple(r for r in contract.bench_roles if r in ROLES)
    origin, reports = _run_once(bench, full_log, float(scale), roles=roles, extra_faults=(check.fault,),
                                until_s=check.duration_s)
    tester = bench.tester
    assert tester is not None
    plan_end_s = (tester.done_ns if tester.done_ns is not None else round(check.scenario_s * 1e9)) / 1e9
    _truncate(full_log, log_path, origin, plan_end_s)
    names = {*contract.must_send, *contract.may_send, *contract.receives} & set(bench.net.messages)
    frames, _ = read_frames(full_log, bench.net, names)
    verdicts, skipped, metrics = contract_verdicts(full_log, check, bench.net, frames)
    bench.dut_verdicts = verdicts
    bench.not_judged = list(skipped)
    bench.dut_absent = absent_messages(full_log, bench.net, contract, frames)
    periods = {t.name: t.period_ns for n in bench.spec.build(bench.config()) if n.name in roles for t in n.tasks}
    held, worst = kept_up(reports, periods)
    (log_path.parent / "realtime-time-scale.txt").write_text(
        f"time scale {float(scale):g} (given; the DUT runs at it too)\n"
        f"x{float(scale):g}: {'held its schedule' if held else 'did not hold its schedule'} (worst: {worst})\n")
    timing: dict[str, float] = {"time_scale": float(scale), "time_scale_first": float(scale), "time_scale_runs": 1.0,
                                "schedule_held": 1.0 if held else 0.0, "dut_plan_end_s": plan_end_s,
                                "dut_contract_check_start_s": check.start_s}
    timing.update({f"dut_wait_{k}": float(v) for k, v in seen.items()})
    timing.update(metrics)
    for report in reports.values():
        for task in report["lateness"]:
            timing[f"lateness_p99_us[{task['task']}]"] = float(task["p99_us"])
    return origin, timing


def _truncate(src: Path, dst: Path, origin: float, until_s: float) -> int:
    """Copy the frames of ``src`` up to ``until_s`` after the POSIX time ``origin`` into ``dst``."""
    import can

    n = 0
    with can.LogReader(str(src)) as reader, can.Logger(str(dst)) as writer:
        for msg in reader:
            if msg.timestamp - origin > until_s:
                break
            writer.on_message_received(msg)
            n += 1
    return n


def _run_once(bench: Bench, log_path: Path, scale: float, *, roles: tuple[str, ...] = ROLES,
              extra_faults: Sequence[str] = (), until_s: float | None = None) -> tuple[float, dict[str, Any]]:
    """One real-time run at ``scale``: the time zero (POSIX) and each process's timing report.

    ``roles``: the role processes to start (without a DUT's); ``extra_faults`` go to them only (the
    contract check's silence); ``until_s``: the run goes on to this test time after the plan's end.
    """
    from canhil.buses import open_bus, resolve
    from canhil.cli.common import bus_kwargs
    from canhil.realtime import RealtimeRuntime
    from canhil.runner.rtrun import READY_TIMEOUT_S, START_DELAY_S, private_port, vehicle_arg

    interface, channel = resolve(bench.bus.interface, bench.bus.channel)
    options = list(bench.bus.bus_options)
    dut = bench.bus.dut is not None
    if not dut and interface == "udp_multicast" and not any(o.partition("=")[0].strip() == "port" for o in options):
        options.append(f"port={private_port()}")
    bound = bench.duration_bound_s() if until_s is None else until_s
    config = bench.config()
    faults = ";".join([*bench.faults, *extra_faults])
    out = log_path.parent

    def command(role: str) -> list[str]:
        cmd = [sys.executable, "-m", "canhil.testing.rtbench", "--loop", bench.spec.name, "--role", role,
               "--seed", str(bench.seed), "--interface", interface, "--duration", repr(bound + 1.0),
               "--report", str(out / f"realtime-{role.lower()}.json"), "--time-scale", repr(scale),
               "--vehicle", vehicle_arg(config.vehicle or {})]
        if bench.controller:
            cmd += ["--controller", bench.controller]
        if channel is not None:
            cmd += ["--channel", str(channel)]
        if bench.bus.bitrate is not None:
            cmd += ["--bitrate", str(bench.bus.bitrate)]
        if faults:
            cmd += ["--faults", faults]
        for k, v in bench.params.items():
            cmd += ["--param", f"{k}={float(v)!r}"]
        for o in options:
            cmd += ["--bus-option", o]
        if dut:
            cmd += ["--drop-stale"]
        return cmd

    procs = [(role, subprocess.Popen(command(role), stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                     stderr=subprocess.PIPE, text=True)) for role in roles]
    try:
        extra = bus_kwargs(options)
        tester = bench.make_tester()
        holder: list[RealtimeRuntime] = []

        last_ns = None if until_s is None else round(until_s * 1e9)

        def stop_when_done(t_ns: int) -> None:
            tester.advance(t_ns)
            if tester.done_ns is not None and t_ns >= max(tester.done_ns, last_ns or 0):
                holder[0].stop()

        tester.every(0.001, stop_when_done, name="end")
        bus = open_bus(interface, channel, bench.bus.bitrate, **extra)
        runtime = RealtimeRuntime([tester], bus, log=log_path, faults=bench.fault_plan(), seed=bench.seed,
                                  time_scale=scale, drop_stale=dut)
        holder.append(runtime)
        deadline = time.monotonic() + READY_TIMEOUT_S
        for role, proc in procs:
            assert proc.stdout is not None
            line = proc.stdout.readline()
            if line.strip() != "READY":
                proc.wait(timeout=max(deadline - time.monotonic(), 1.0))
                err = proc.stderr.read() if proc.stderr else ""
                raise CanhilError(f"real-time bench: the {role} process did not get ready: {err.strip()[-2000:]}")
        start_at = time.time() + START_DELAY_S
        for _, proc in procs:
            assert proc.stdin is not None
            proc.stdin.write(f"{start_at!r}\n")
            proc.stdin.flush()
        try:
            runtime.run(bound + 0.5, start_at=start_at, handle_signals=False)
        finally:
            runtime.close()
        origin = runtime.wall0
        tester_report = {"lateness": [x.as_dict() for x in runtime.lateness()]}
    finally:
        for _, proc in procs:
            if proc.poll() is None:
                proc.send_signal(signal.SIGTERM)
        errors = []
        for role, proc in procs:
            try:
                _, err = proc.communicate(timeout=STOP_GRACE_S)
            except subprocess.TimeoutExpired:
                proc.kill()
                _, err = proc.communicate()
            if proc.returncode not in (0, -signal.SIGTERM):
                errors.append(f"{role} exited {proc.returncode}: {err.strip()[-1000:]}")
    if errors:
        raise CanhilError("real-time bench failed: " + "; ".join(errors))
    reports: dict[str, Any] = {role: json.loads((out / f"realtime-{role.lower()}.json").read_text())
                               for role in roles}
    reports["TESTER"] = tester_report
    return origin, reports


def main(argv: Sequence[str] | None = None) -> int:
    """One role process of a real-time bench (see the module docstring)."""
    from canhil.campaign.box import resolve_vehicle
    from canhil.cli.common import add_bus_arguments, bus_from_args, parse_params
    from canhil.faults import parse_faults
    from canhil.realtime import RealtimeRuntime
    from canhil.runner.scenario import RunConfig
    from canhil.testing.loops import get_loop

    parser = argparse.ArgumentParser(prog="python -m canhil.testing.rtbench")
    parser.add_argument("--loop", required=True)
    parser.add_argument("--role", choices=ROLES, required=True)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--controller", default=None)
    parser.add_argument("--param", action="append", default=[])
    parser.add_argument("--vehicle", default="default")
    parser.add_argument("--faults", default="")
    parser.add_argument("--duration", type=float, required=True)
    parser.add_argument("--time-scale", type=float, default=1.0)
    parser.add_argument("--report", type=Path, required=True)
    parser.add_argument("--drop-stale", action="store_true",
                        help="drain the bus until time zero (a DUT is sending before the run)")
    add_bus_arguments(parser)
    args = parser.parse_args(argv)
    try:
        loop = get_loop(args.loop)
        config = RunConfig(seed=args.seed, controller=args.controller, params=parse_params(args.param),
                           realtime=True, vehicle=resolve_vehicle(args.vehicle, loop.box, loop.vehicle))
        nodes = [n for n in loop.build(config) if n.name == args.role]
        runtime = RealtimeRuntime(nodes, bus_from_args(args), faults=parse_faults(args.faults, config.net()),
                                  seed=args.seed, time_scale=args.time_scale, drop_stale=args.drop_stale)
    except UserError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    from canhil.runner.rtrun import _read_start

    print("READY", flush=True)
    line = _read_start(runtime if args.drop_stale else None)
    try:
        start_at = float(line)
    except ValueError:
        runtime.close()
        print(f"error: expected a start time on stdin, got {line!r}", file=sys.stderr)
        return 2
    try:
        runtime.run(args.duration, start_at=start_at)
    finally:
        runtime.close()
    report: dict[str, Any] = {"role": args.role, "cpu_s": runtime.cpu_s, "wall_s": runtime.wall_s,
                              "lateness": [s.as_dict() for s in runtime.lateness()], "warnings": runtime.warnings}
    args.report.write_text(json.dumps(report, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
