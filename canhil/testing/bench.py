"""The bench of one loop: a test's stimulus, its run under either clock, and its expectations.

A test reads like its specification::

    bench = hil.bench("etc")
    step = bench.set("Driver_Cmd.ThrottleSetpoint", 40.0)
    bench.run(0.5)
    bench.expect("Plant_TruthThrottle.PlateAngle", within=(40.0, 0.5), after=0.15, for_s=0.3, since=step)

The stimulus calls (:meth:`Bench.set`, :meth:`Bench.profile`, :meth:`Bench.steps`, :meth:`Bench.ramp`,
:meth:`Bench.from_csv`, :meth:`Bench.from_log`, :meth:`Bench.replay`, :meth:`Bench.fault`,
:meth:`Bench.run`, :meth:`Bench.wait_until`) build a :class:`~canhil.testing.plan.Plan`; each returns a
:class:`Mark`, the instant its step ended. The first look at the results (:meth:`Bench.expect`,
:meth:`Bench.check`, :attr:`Bench.log`, :meth:`Bench.signal`, a mark's :attr:`Mark.t`) runs the plan
once, in virtual time (deterministic: the same seed gives the same log, byte for byte) or in real
time on a python-can bus (:mod:`canhil.testing.rtbench`), and every later call judges that run's log.
Each expectation is a named :class:`~canhil.runner.scenario.Verdict` (measured value, comparison, limit).
"""

from __future__ import annotations

import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from canhil.codec import Network
from canhil.errors import UserError
from canhil.faults import FaultPlan, parse_faults
from canhil.logdata import LogData, load_log
from canhil.node import Node
from canhil.runner.scenario import Comparison, NotJudged, RunConfig, RunResult, Verdict
from canhil.testing import profiles
from canhil.testing.expect import band_of, band_verdict, samples
from canhil.testing.loops import Loop, get_loop
from canhil.testing.plan import NS, BenchTester, Plan, Run, SetSignal, StartReplay, Wait
from canhil.testing.replay import Override, load_replay

Clock = Literal["virtual", "real"]
FAULT_KINDS = ("drop", "delay", "corrupt", "silence", "freeze", "babble", "error", "busoff")
"""The fault kinds of :func:`canhil.faults.parse_faults` (the ``--faults`` language)."""
WAIT_STEP_NS = 1_000_000
"""Virtual time: a plan with waits runs in steps of this length until its last step has ended."""


class VerdictFailed(AssertionError):
    """An expectation of a bench did not hold (its :class:`~canhil.runner.scenario.Verdict` says by how much)."""

    def __init__(self, verdict: Verdict, note: str = "") -> None:
        self.verdict = verdict
        super().__init__(f"FAIL {verdict}{(': ' + note) if note else ''}")


@dataclass(frozen=True)
class RealBus:
    """Where a real-time bench runs: python-can's interface, channel and options."""

    interface: str | None = None
    channel: str | None = None
    bitrate: int | None = None
    bus_options: tuple[str, ...] = ()
    time_scale: float | str = 1.0
    """Slow motion (>= 1), or ``"auto"``: the machine's timer and load decide (:mod:`canhil.testing.rtbench`)."""
    dut: str | None = None
    """``"ecu"`` / ``"plant"``: that side is a device under test already on the bus (:mod:`canhil.dut`);
    the bench does not start it, uses the bus exactly as given and judges its contract too."""
    dut_wait_s: float = 10.0
    """How long the bench waits for the DUT's frames before it starts (:func:`canhil.dut.wait_for_dut`)."""


@dataclass
class Mark:
    """The instant a step of the plan ended (:attr:`t`, seconds of test time; runs the plan if needed)."""

    bench: Bench
    index: int
    label: str
    fixed_s: float | None = None
    """A mark whose time was known when it was made (a fault's start)."""

    @property
    def t(self) -> float:
        self.bench.execute()
        if self.fixed_s is not None:
            return self.fixed_s
        if self.index < 0:
            return 0.0
        tester = self.bench.tester
        assert tester is not None
        end = tester.ends_ns[self.index]
        return math.nan if end is None else end / NS

    @property
    def timed_out(self) -> bool:
        """A :meth:`Bench.wait_until` whose condition did not come within its timeout."""
        self.bench.execute()
        assert self.bench.tester is not None
        return self.index >= 0 and self.bench.tester.timed_out[self.index]


@dataclass
class Bench:
    """One loop (plant and ECU from the loop registry), its tester's plan, one run and its verdicts.

    Parameters
    ----------
    loop
        The loop's name (:func:`canhil.testing.loops.get_loop`) or the :class:`~canhil.testing.loops.Loop`.
    out_dir
        Where the log (``log.blf``) goes.
    clock
        ``"virtual"`` (default) or ``"real"`` (then ``bus`` says where).
    seed, controller, params, vehicle, bitrate
        As :class:`~canhil.runner.scenario.RunConfig`: ``vehicle=None`` is the loop's stated default
        vehicle, ``{}`` the nominal one.
    on_verdict
        Called with every verdict as it is judged (the pytest plugin records it).
    """

    loop: str | Loop
    out_dir: Path
    clock: Clock = "virtual"
    seed: int = 0
    controller: str | None = None
    params: Mapping[str, float] = field(default_factory=dict)
    vehicle: Mapping[str, float] | None = None
    bitrate: int = 500_000
    bus: RealBus = field(default_factory=RealBus)
    name: str = "bench"
    on_verdict: Callable[[Verdict], None] | None = None
    on_not_judged: Callable[[NotJudged], None] | None = None
    network: Network | None = None

    def __post_init__(self) -> None:
        self.spec: Loop = get_loop(self.loop) if isinstance(self.loop, str) else self.loop
        self.net: Network = self.network if self.network is not None else RunConfig().net()
        self.plan = Plan()
        self.faults: list[str] = []
        self.verdicts: list[Verdict] = []
        self.unraised_failures: list[Verdict] = []
        """Failed verdicts nothing raised for (the waits): the plugin fails the test with them at its end."""
        self.metrics: dict[str, float] = {}
        self.tester: BenchTester | None = None
        self.log_path: Path | None = None
        self.origin_s = 0.0
        """POSIX time of test time 0 in the log."""
        self.wall_s = 0.0
        self._log: LogData | None = None
        self.dut_verdicts: list[Verdict] = []
        """With a device under test (``bus.dut``): its contract verdicts (:mod:`canhil.dut.judge`)."""
        self.not_judged: list[NotJudged] = []
        """What could not be judged and why (frames the DUT does not send): never passed, never failed."""
        self.dut_absent: set[str] = set()
        """The optional messages of the DUT that are not in the log (expectations on them are not judged)."""
        self._static_ns: int | None = 0
        """The plan's current end while no wait decides it (faults need it)."""

    # -- the configuration ----------------------------------------------------------

    def config(self) -> RunConfig:
        """The run's :class:`~canhil.runner.scenario.RunConfig` (the loop's default vehicle where none is given)."""
        vehicle = dict(self.spec.vehicle) if self.vehicle is None else dict(self.vehicle)
        return RunConfig(seed=self.seed, controller=self.controller, params=dict(self.params), bitrate=self.bitrate,
                         network=self.net, realtime=self.clock == "real", vehicle=vehicle)

    def fault_plan(self) -> FaultPlan:
        """The faults of :meth:`fault`, for the runtime."""
        return parse_faults(";".join(self.faults), self.net)

    def nodes(self, config: RunConfig | None = None) -> list[Node]:
        """The loop's plant and ECU and the tester that plays the plan (fresh nodes, for one run)."""
        config = config or self.config()
        return [*self.spec.build(config), self.make_tester()]

    def make_tester(self) -> BenchTester:
        """A fresh tester node for the plan (the bench keeps it: the marks read it after the run)."""
        self.tester = BenchTester(self.net, self.plan, self.spec.stimulus)
        return self.tester

    @property
    def executed(self) -> bool:
        return self.log_path is not None

    # -- the stimulus ---------------------------------------------------------------

    def _add(self, step: Any) -> Mark:
        if self.executed:
            raise UserError(f"{self.name}: the plan already ran (at the first expect/log read); "
                            f"put every stimulus before the expectations")
        self.plan.steps.append(step)
        if isinstance(step, Run) and self._static_ns is not None:
            self._static_ns += step.duration_ns
        elif isinstance(step, Wait):
            self._static_ns = None
        return Mark(self, len(self.plan.steps) - 1, step.label)

    def _signal(self, signal: str) -> tuple[str, str]:
        message, name = profiles.split_signal(signal, self.net)
        if "TESTER" not in self.net[message].senders:
            raise UserError(f"{signal}: {message} is sent by {', '.join(self.net[message].senders)}, "
                            f"not by the tester: a test sets only the tester's signals")
        if message in self.plan.replayed():
            raise UserError(f"{signal}: {message} is replayed; change it with replay(..., overrides=...)")
        return message, name

    def _value(self, message: str, signal: str, value: float | str | None) -> float | None:
        """A number, or a DBC value name of ``message.signal`` (``"FALLBACK"``) as its number."""
        if not isinstance(value, str):
            return value
        field_ = next(f for f in self.net[message].signal_fields if f.name == signal)
        names = {label: raw for raw, label in (field_.choices or {}).items()}
        if value not in names:
            raise UserError(f"{message}.{signal}: no value named {value!r} in the DBC "
                            f"(values: {', '.join(names) or 'none, it is a number'})")
        return float(field_.raw_to_physical(names[value]))

    @property
    def now(self) -> float:
        """The plan's time so far (s), while no :meth:`wait_until` decides it."""
        if self._static_ns is None:
            raise UserError(f"{self.name}: after wait_until the plan's time is known only once it ran "
                            f"(a fault there needs at=SECONDS)")
        return self._static_ns / NS

    def profile(self, signal: str, profile: profiles.Profile, *, label: str | None = None) -> Mark:
        """From now on ``signal`` (``Message.Signal`` of a tester message) follows ``profile``
        (a function of the seconds since now)."""
        message, name = self._signal(signal)
        return self._add(SetSignal(message, name, profile, label or f"{signal} profile"))

    def set(self, signal: str, value: float) -> Mark:
        """From now on ``signal`` holds ``value``."""
        return self.profile(signal, profiles.constant(value), label=f"set {signal}={value:g}")

    def steps(self, signal: str, times: Sequence[float], values: Sequence[float]) -> Mark:
        """From now on ``signal`` steps to ``values[k]`` at ``times[k]`` seconds from now."""
        return self.profile(signal, profiles.steps(times, values), label=f"{signal} steps")

    def ramp(self, signal: str, start: float, end: float, duration_s: float) -> Mark:
        """From now on ``signal`` ramps from ``start`` to ``end`` over ``duration_s``, then holds ``end``."""
        return self.profile(signal, profiles.ramp(start, end, duration_s),
                            label=f"{signal} ramp {start:g} -> {end:g}")

    def from_csv(self, signal: str, path: str | Path, time_column: int | str = 0, value_column: int | str = 1,
                 *, hold: bool = False) -> Mark:
        """From now on ``signal`` plays two columns of a CSV file (:func:`canhil.testing.profiles.from_csv`)."""
        return self.profile(signal, profiles.from_csv(path, time_column, value_column, hold=hold),
                            label=f"{signal} from {Path(path).name}")

    def from_log(self, signal: str, path: str | Path, source: str | None = None) -> Mark:
        """From now on ``signal`` plays a recorded signal (``source``, default the same name) of a bus log."""
        return self.profile(signal, profiles.from_log(path, source or signal, self.net),
                            label=f"{signal} from {Path(path).name}")

    def replay(self, log: str | Path, *, messages: Sequence[str] | None = None,
               overrides: Mapping[str, Override] | None = None, remap: Mapping[int, str] | None = None) -> Mark:
        """From now on send the tester-side frames of a recorded log again, fresh counters and CRCs
        (:mod:`canhil.testing.replay`); ``overrides`` replace signals (``{"Driver_Cmd.ThrottleSetpoint":
        20.0}``, or a function of the seconds since the replay started), ``remap`` maps recorded ids
        onto DBC messages. The mark is the replay's start; :meth:`run` for its length."""
        replay = load_replay(log, self.net, messages=messages, overrides=overrides, remap=remap)
        clash = {s.message for s in self.plan.steps if isinstance(s, SetSignal)} & set(replay.messages)
        if clash:
            raise UserError(f"replay {log}: {', '.join(sorted(clash))} is already set by the test; "
                            f"use overrides= instead")
        self.metrics["replay_frames"] = self.metrics.get("replay_frames", 0.0) + len(replay.frames)
        self.metrics["replay_duration_s"] = replay.duration_s
        return self._add(StartReplay(replay, f"replay {Path(log).name}"))

    def run(self, duration_s: float) -> Mark:
        """Let ``duration_s`` of test time pass."""
        if not duration_s >= 0:
            raise ValueError(f"run: duration {duration_s!r} s must be >= 0")
        return self._add(Run(round(duration_s * NS), f"run {duration_s:g} s"))

    def wait_until(self, signal: str, *, timeout: float, within: tuple[float, float] | None = None,
                   between: tuple[float, float] | None = None, above: float | None = None,
                   below: float | None = None, equals: float | str | None = None, name: str | None = None) -> Mark:
        """Wait until a received frame carries ``signal`` in the band (one of ``within=(target, tol)``,
        ``between=(lo, hi)``, ``above=``, ``below=``, ``equals=`` a number or a DBC value name such as
        ``"FALLBACK"``), at most ``timeout`` seconds.

        The test continues at that frame (or at the timeout). Judged as the verdict ``name``
        (default ``wait until SIGNAL BAND``): the time it took, at most ``timeout``.
        """
        message, sig = profiles.split_signal(signal, self.net)
        band = band_of(within=within, between=between, above=above, below=below,
                       equals=self._value(message, sig, equals))
        if not timeout > 0:
            raise ValueError(f"wait_until: timeout {timeout!r} s must be positive")
        label = name or f"wait until {signal} {band.describe()}"
        return self._add(Wait(message, sig, band, round(timeout * NS), label))

    def fault(self, kind: str, *, duration: float | None = None, at: float | None = None, **keys: Any) -> Mark:
        """Inject one of the existing faults (:mod:`canhil.faults`) from now (or ``at``) for ``duration``.

        ``kind`` is a ``--faults`` kind (``drop``, ``delay``, ``corrupt``, ``silence``, ``freeze``,
        ``babble``, ``error``, ``busoff``); ``keys`` are its keys (``id="ETC_Sensor"``, ``p=0.3``,
        ``node="ECU"``, ``by=0.005``, ``bits=2``). ``busoff`` happens at the start; ``duration`` is then
        its length (default: the ISO 11898-1 recovery). Faults are fixed before the run, so a fault after
        :meth:`wait_until` needs ``at``.
        """
        if kind not in FAULT_KINDS:
            raise UserError(f"fault {kind!r}: one of {', '.join(FAULT_KINDS)}")
        if at is None:
            at = self.now
        items = {k: ("|".join(v) if isinstance(v, list | tuple) else v) for k, v in keys.items()}
        if kind == "busoff":
            items["at"] = f"{at:g}"
            if duration is not None:
                items["duration"] = f"{duration:g}"
        else:
            items["start"] = f"{at:g}"
            if duration is not None:
                items["end"] = f"{round((at + duration) * NS) / NS:g}"
        spec = f"{kind}:" + ",".join(f"{k}={v}" for k, v in items.items())
        parse_faults(spec, self.net)  # a mistake shows here, naming the fault
        self.faults.append(spec)
        return Mark(self, -1, f"fault {spec}", fixed_s=at)

    # -- the run --------------------------------------------------------------------

    def duration_bound_s(self) -> float:
        """The longest the plan can take (every wait to its timeout)."""
        end = self.plan.static_end_ns(waits_take_timeout=True)
        assert end is not None
        return end / NS

    def execute(self) -> None:
        """Run the plan once (nothing if it ran already); then judge the waits."""
        if self.executed:
            return
        self.out_dir.mkdir(parents=True, exist_ok=True)
        log_path = self.out_dir / "log.blf"
        t0 = time.perf_counter()
        if self.clock == "virtual":
            self._run_virtual(log_path)
        else:
            from canhil.testing.rtbench import run_real

            self.origin_s, timing = run_real(self, log_path)
            self.metrics.update(timing)
        self.wall_s = time.perf_counter() - t0
        self.log_path = log_path
        self._judge_waits()
        for v in self.dut_verdicts:
            self._record(v, raise_=False)

    def _run_virtual(self, log_path: Path) -> None:
        from canhil.buslog import VIRTUAL_EPOCH
        from canhil.virtual import VirtualRuntime

        nodes = self.nodes()
        tester = self.tester
        assert tester is not None
        end = self.plan.static_end_ns()
        with VirtualRuntime(nodes, bitrate=self.bitrate, faults=self.fault_plan(), seed=self.seed,
                            log=log_path) as rt:
            if end is not None:
                rt.run(until_ns=end)
            else:
                bound = round(self.duration_bound_s() * NS)
                while tester.done_ns is None and rt.now_ns < bound:
                    rt.run(until_ns=min(rt.now_ns + WAIT_STEP_NS, bound))
                    tester.advance(rt.now_ns)
                done = tester.done_ns if tester.done_ns is not None else bound
                if done > rt.now_ns:
                    rt.run(until_ns=done)
        self.origin_s = VIRTUAL_EPOCH

    def _judge_waits(self) -> None:
        tester = self.tester
        assert tester is not None
        start = 0
        for k, step in enumerate(self.plan.steps):
            end = tester.ends_ns[k]
            if isinstance(step, Wait) and step.message in self.dut_absent:
                self._not_judged(step.label, step.message)
            elif isinstance(step, Wait):
                took = math.inf if tester.timed_out[k] or end is None else (end - start) / NS
                self._record(Verdict(step.label, took, "<=", step.timeout_ns / NS, "s"), raise_=False)
            if end is not None:
                start = end

    # -- results --------------------------------------------------------------------

    @property
    def log(self) -> LogData:
        """The run's decoded log (:class:`canhil.logdata.LogData`): ``log["ETC_Sensor"].t`` (s of test
        time), ``log["ETC_Sensor"]["ThrottlePosition"]``; runs the plan if it has not run."""
        self.execute()
        if self._log is None:
            assert self.log_path is not None
            self._log = load_log(self.log_path, self.net, t0=self.origin_s)
        return self._log

    def signal(self, signal: str) -> tuple[np.ndarray, np.ndarray]:
        """Times (s) and values of ``Message.Signal`` in the log (good frames only)."""
        message, name = profiles.split_signal(signal, self.net)
        m = self.log[message]
        return m.t, (m[name] if m.t.size else m.t)

    def value_at(self, signal: str, t: float) -> float:
        """``signal``'s value at ``t`` (the last good frame at or before it; NaN before the first)."""
        message, name = profiles.split_signal(signal, self.net)
        return float(self.log.sample(message, name, np.asarray([t]))[0])

    def _record(self, verdict: Verdict, note: str = "", *, raise_: bool = True) -> Verdict:
        self.verdicts.append(verdict)
        if self.on_verdict is not None:
            self.on_verdict(verdict)
        if not verdict.passed:
            if raise_:
                raise VerdictFailed(verdict, note)
            self.unraised_failures.append(verdict)
        return verdict

    def _not_judged(self, name: str, message: str) -> NotJudged:
        who = (self.bus.dut or "DUT").upper()
        entry = NotJudged(name, f"needs {message}, which the {who} under test does not send")
        self.not_judged.append(entry)
        if self.on_not_judged is not None:
            self.on_not_judged(entry)
        return entry

    def check(self, name: str, measured: float, comparison: Comparison, limit: float, unit: str = "", *,
              soft: bool = False) -> Verdict:
        """Record a verdict of the test's own (a number computed from :attr:`log`); raises
        :class:`VerdictFailed` when it does not hold (``soft``: only records it)."""
        self.execute()
        return self._record(Verdict(name, float(measured), comparison, float(limit), unit), raise_=not soft)

    def expect(self, signal: str, *, within: tuple[float, float] | None = None,
               between: tuple[float, float] | None = None, above: float | None = None,
               below: float | None = None, equals: float | str | None = None, after: float = 0.0,
               for_s: float | None = None, since: Mark | float | None = None,
               name: str | None = None) -> Verdict | NotJudged:
        """``signal`` stays in the band from ``after`` seconds past ``since`` (a :class:`Mark`, a time
        in s, or the test's start) for ``for_s`` seconds (default: to the end of the run).

        The band is one of ``within=(target, tolerance)``, ``between=(lo, hi)``, ``above=x``,
        ``below=x``, ``equals=x`` (a number or a DBC value name); every good frame in the window
        counts. The verdict (name: ``name`` or one made of the signal, band and window) carries the
        sample that decides (:func:`band_verdict`); a window without a frame fails. Raises
        :class:`VerdictFailed` when it does not hold. With a device under test that does not send
        the signal's message, the expectation is not judged: the :class:`~canhil.runner.scenario.NotJudged`
        (with the reason) is returned and reported, never passed.
        """
        message, sig = profiles.split_signal(signal, self.net)
        band = band_of(within=within, between=between, above=above, below=below,
                       equals=self._value(message, sig, equals))
        ref = since.t if isinstance(since, Mark) else float(since or 0.0)
        ref_label = since.label if isinstance(since, Mark) else f"t={ref:g} s"
        start = ref + after
        end = start + for_s if for_s is not None else math.inf
        window = f"for {for_s:g} s" if for_s is not None else "to the end"
        label = name or f"{signal} {band.describe()} from {after:g} s after {ref_label} {window}"
        self.execute()
        if message in self.dut_absent:
            return self._not_judged(label, message)
        _, y = samples(self.log, message, sig, start, end)
        unit = next((f.unit for f in self.net[message].signal_fields if f.name == sig), "") or ""
        note = "" if y.size else (f"no {message} frame between {start:g} and {min(end, self.log.duration):g} s "
                                  f"(the log ends at {self.log.duration:g} s)")
        return self._record(band_verdict(label, y, band, unit), note)

    def result(self, test: str = "") -> RunResult:
        """The verdicts so far as a :class:`~canhil.runner.scenario.RunResult` (for ``report.json``)."""
        metrics = dict(self.metrics)
        return RunResult(test or self.name, self.controller or self.spec.controllers[0], list(self.verdicts), metrics,
                         self.log_path or self.out_dir / "log.blf", self.log.duration if self.executed else 0.0,
                         self.wall_s, not_judged=list(self.not_judged))
