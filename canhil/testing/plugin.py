"""The pytest plugin: the ``hil`` fixture and the ``--canhil-*`` options.

Registered as the ``pytest11`` entry point ``canhil`` (``pyproject.toml``), so any test of a project
that has canhil installed can ask for ``hil``::

    def test_throttle_holds(hil):
        bench = hil.bench("etc")
        step = bench.set("Driver_Cmd.ThrottleSetpoint", 40.0)
        bench.run(0.5)
        bench.expect("Plant_TruthThrottle.PlateAngle", within=(40.0, 0.5), after=0.15, since=step)

Every verdict a test's benches judge goes into the JUnit XML as a property
(``verdict:NAME`` = ``measured comparison limit unit PASS|FAIL``) and into ``report.json`` in the
test's output directory (``--canhil-out DIR``/``<test>``, else pytest's ``tmp_path``), beside the
log. A verdict that fails raises where it is judged; a :meth:`~canhil.testing.Bench.wait_until` that
timed out fails the test at its end.

``--canhil-clock real --canhil-dut ecu|plant``: the device under test is on the bus; each bench
leaves that side out, waits for its frames, adds its contract verdicts (failed ones fail the test at
its end) and reports what needs frames it does not send as ``not_judged:NAME`` properties
(:func:`canhil.testing.rtbench.run_real`).
"""

from __future__ import annotations

import re
from collections.abc import Callable, Iterator, Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

from canhil.runner.scenario import NotJudged, Verdict
from canhil.testing.bench import Bench, Clock, RealBus
from canhil.testing.replay import Override


def pytest_addoption(parser: pytest.Parser) -> None:
    group = parser.getgroup("canhil", "canhil HIL benches (the hil fixture)")
    group.addoption("--canhil-clock", choices=("virtual", "real"), default="virtual",
                    help="virtual time (default, deterministic) or real time on a python-can bus")
    group.addoption("--canhil-interface", default=None, help="python-can interface of a real-time bench")
    group.addoption("--canhil-channel", default=None, help="python-can channel of a real-time bench")
    group.addoption("--canhil-bitrate", type=int, default=None, help="bit rate of a real-time bench's bus")
    group.addoption("--canhil-bus-option", action="append", default=[], metavar="KEY=VALUE",
                    help="extra keyword argument for can.Bus (repeatable)")
    group.addoption("--canhil-time-scale", default="1", metavar="K|auto",
                    help="real time: slow motion K (wall seconds per test second), or auto (this machine's timer)")
    group.addoption("--canhil-seed", type=int, default=0, help="seed of every bench (default 0)")
    group.addoption("--canhil-out", type=Path, default=None, metavar="DIR",
                    help="write each test's log and report.json under DIR/<test> (default: pytest's tmp_path)")
    group.addoption("--canhil-dut", choices=("ecu", "plant"), default=None,
                    help="real time: the device under test is on the bus (a foreign ECU or plant): the bench "
                         "does not start it, waits for its frames and judges its contract too")
    group.addoption("--canhil-dut-wait", type=float, default=10.0, metavar="S",
                    help="how long a --canhil-dut bench waits for the DUT's frames (default 10 s)")


def pytest_configure(config: pytest.Config) -> None:
    scale = config.getoption("--canhil-time-scale", "1")
    dut = config.getoption("--canhil-dut", None)
    if dut:
        if config.getoption("--canhil-clock", "virtual") != "real":
            raise pytest.UsageError(f"--canhil-dut {dut}: a device under test runs on a real bus: add "
                                    "--canhil-clock real and the bus (--canhil-interface, --canhil-channel, "
                                    "--canhil-bus-option port=N)")
        if scale == "auto":
            raise pytest.UsageError(f"--canhil-dut {dut}: --canhil-time-scale auto cannot be used, the DUT keeps its "
                                    "own clock: give --canhil-time-scale K, the factor the DUT runs at (1: real time)")
        if not config.getoption("--canhil-dut-wait", 10.0) > 0:
            raise pytest.UsageError("--canhil-dut-wait S: a positive number of seconds")
    if scale != "auto":
        try:
            if not float(scale) >= 1.0:
                raise ValueError
        except ValueError:
            raise pytest.UsageError(f"--canhil-time-scale {scale!r}: a number >= 1 or auto") from None


@dataclass
class Hil:
    """What the ``hil`` fixture gives a test: :meth:`bench`, and every verdict its benches judged."""

    clock: Clock
    bus: RealBus
    seed: int
    out_dir: Path
    test: str
    record: Callable[[str, object], None]
    benches: list[Bench] = field(default_factory=list)

    def bench(self, loop: str, *, controller: str | None = None, params: Mapping[str, float] | None = None,
              vehicle: Mapping[str, float] | None = None, seed: int | None = None, name: str | None = None) -> Bench:
        """A bench of ``loop`` (``"etc"``, ``"pta"``) on the session's clock.

        ``controller`` (default: the loop's first), ``params`` (``--param`` overrides), ``vehicle``
        (``None``: the loop's stated default vehicle, ``{}``: nominal), ``seed`` (default
        ``--canhil-seed``). Several benches of one test run one after another, each in its own directory.
        """
        label = name or (loop if not any(b.name == loop for b in self.benches) else f"{loop}-{len(self.benches)}")
        bench = Bench(loop, self.out_dir / label if self.benches or name else self.out_dir, clock=self.clock,
                      seed=self.seed if seed is None else seed, controller=controller, params=dict(params or {}),
                      vehicle=vehicle, bus=self.bus, name=label, on_verdict=self._recorder(label),
                      on_not_judged=self._not_judged_recorder(label))
        self.benches.append(bench)
        if self.clock == "real":
            self.record("canhil_clock", "real")
        return bench

    def replay(self, log: str | Path, loop: str = "etc", *, duration: float | None = None,
               messages: Sequence[str] | None = None, overrides: Mapping[str, Override] | None = None,
               remap: Mapping[int, str] | None = None, **bench_options: Any) -> Bench:
        """A bench of ``loop`` that replays ``log`` (:meth:`~canhil.testing.Bench.replay`) and runs for
        ``duration`` (default: the replay's span plus 0.1 s); expect on it as on any bench."""
        bench = self.bench(loop, **bench_options)
        bench.replay(log, messages=messages, overrides=overrides, remap=remap)
        bench.run(duration if duration is not None else bench.metrics["replay_duration_s"] + 0.1)
        return bench

    def _recorder(self, label: str) -> Callable[[Verdict], None]:
        def record(v: Verdict) -> None:
            prefix = f"{label}:" if len(self.benches) > 1 else ""
            unit = f" {v.unit}" if v.unit else ""
            self.record(f"verdict:{prefix}{v.name}",
                        f"{v.measured:.6g} {v.comparison} {v.limit:.6g}{unit} {'PASS' if v.passed else 'FAIL'}")

        return record

    def _not_judged_recorder(self, label: str) -> Callable[[NotJudged], None]:
        def record(n: NotJudged) -> None:
            prefix = f"{label}:" if len(self.benches) > 1 else ""
            self.record(f"not_judged:{prefix}{n.name}", n.reason)

        return record

    @property
    def verdicts(self) -> list[Verdict]:
        return [v for b in self.benches for v in b.verdicts]

    def finish(self, run_pending: bool = True) -> list[Verdict]:
        """Run any bench whose plan has not run (unless ``run_pending`` is false: the test failed
        already), write ``report.json``; returns the failed verdicts."""
        from canhil.runner.report import write_json

        for b in self.benches:
            if run_pending:
                b.execute()
            for key in ("time_scale", "time_scale_first", "time_scale_runs", "schedule_held", "dut_wait_waited_s"):
                if key in b.metrics:
                    self.record(f"{key}[{b.name}]" if len(self.benches) > 1 else key, b.metrics[key])
        self.out_dir.mkdir(parents=True, exist_ok=True)
        results = [b.result(self.test if len(self.benches) == 1 else f"{self.test}[{b.name}]") for b in self.benches]
        write_json(results, self.out_dir / "report.json", {"test": self.test, "clock": self.clock,
                                                           **({"dut": self.bus.dut} if self.bus.dut else {})})
        return [v for v in self.verdicts if not v.passed]


CALL_FAILED = pytest.StashKey[bool]()
"""Set on a test item whose call phase failed (its benches are then not run at teardown)."""


@pytest.hookimpl(hookwrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo[None]) -> Iterator[None]:
    outcome = yield
    report = outcome.get_result()  # type: ignore[attr-defined]
    if report.when == "call" and report.failed:
        item.stash[CALL_FAILED] = True


def _test_dir(nodeid: str) -> str:
    return re.sub(r"[^A-Za-z0-9_.-]+", "_", nodeid).strip("_")[:150]


@pytest.fixture
def hil(request: pytest.FixtureRequest, record_property: Callable[[str, object], None],
        tmp_path: Path) -> Iterator[Hil]:
    """A :class:`Hil` for this test (clock, bus and seed from the ``--canhil-*`` options)."""
    opt = request.config.getoption
    out = opt("--canhil-out")
    scale: Any = opt("--canhil-time-scale")
    bus = RealBus(opt("--canhil-interface"), opt("--canhil-channel"), opt("--canhil-bitrate"),
                  tuple(opt("--canhil-bus-option")), "auto" if scale == "auto" else float(scale),
                  opt("--canhil-dut"), float(opt("--canhil-dut-wait")))
    h = Hil(opt("--canhil-clock"), bus, opt("--canhil-seed"),
            Path(out) / _test_dir(request.node.nodeid) if out is not None else tmp_path,
            request.node.nodeid, record_property)
    yield h
    failed_already = request.node.stash.get(CALL_FAILED, False)
    h.finish(run_pending=not failed_already)
    unraised = [v for b in h.benches for v in b.unraised_failures]
    if unraised and not failed_already:
        pytest.fail("failed verdicts: " + "; ".join(str(v) for v in unraised), pytrace=False)
