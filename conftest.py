"""Project-wide pytest fixtures and hooks.

Real-time tests (marked ``realtime``) are not rerun behind the reader's back: a
test that ran in slow motion or needed a slower retry says so. Each records the
time scale it ran at (``time_scale``), how many runs ``--time-scale auto``
needed (``time_scale_runs``), whether the last one held its schedule and the
decisions, through :func:`record_realtime` (JUnit XML properties, since they are
``user_properties``), and the terminal report ends with a line such as
``real time: 5 passed (3 at x1, 2 in slow motion), 0 failed, 1 skipped; 1
needed a slower retry; 0 reruns`` followed by one line per test (reruns: those of a
rerun plugin such as pytest-rerunfailures, if the user runs one, the project installs none, plus
the reruns a test made itself and recorded, e.g. a good device under test run once more after a
failed verdict, ``tests/dut_support.py``).
"""

from __future__ import annotations

from collections.abc import Callable, Iterable, Sequence
from typing import Any

import pytest

from canhil.codec import Network


@pytest.fixture(scope="session")
def network() -> Network:
    """The project DBC."""
    return Network()


RecordRealtime = Callable[..., None]


@pytest.fixture
def record_realtime(record_property: Callable[[str, object], None]) -> RecordRealtime:
    """``record_realtime(time_scale, runs=1, held=True, notes=(), reruns=0)``: what a real-time test ran at;
    ``reruns``: runs the test itself repeated at the same scale after a failed verdict (counted in the summary)."""

    def record(time_scale: float, runs: int = 1, held: bool = True, notes: Sequence[str] = (),
               reruns: int = 0) -> None:
        record_property("time_scale", float(time_scale))
        record_property("time_scale_runs", int(runs))
        record_property("schedule_held", bool(held))
        record_property("reruns", int(reruns))
        if notes:
            record_property("time_scale_decisions", " | ".join(notes))

    return record


def _props(report: pytest.TestReport) -> dict[str, Any]:
    return dict(report.user_properties)


def _realtime_reports(reports: Iterable[pytest.TestReport]) -> list[pytest.TestReport]:
    out = []
    for rep in reports:
        if "realtime" not in rep.keywords:
            continue
        if rep.when == "call" or (rep.skipped and rep.when == "setup") or (rep.failed and rep.when != "call"):
            out.append(rep)
    return out


def realtime_summary(reports: Sequence[pytest.TestReport], reruns: int) -> list[str]:
    """The real-time summary lines: counts (x1 apart from slow motion), retries, reruns (``reruns`` of a rerun
    plugin plus those the tests made themselves), one line per test."""
    passed = [r for r in reports if r.passed]
    failed = [r for r in reports if r.failed]
    skipped = [r for r in reports if r.skipped]
    at_x1 = [r for r in passed if _props(r).get("time_scale") == 1.0]
    untimed = [r for r in passed if _props(r).get("time_scale") is None]
    slow = len(passed) - len(at_x1) - len(untimed)
    retried = [r for r in reports if int(_props(r).get("time_scale_runs", 1)) > 1]
    untimed_note = f", {len(untimed)} without a recorded time scale" if untimed else ""
    reruns += sum(int(_props(r).get("reruns", 0)) for r in reports)
    lines = [f"real time: {len(passed)} passed ({len(at_x1)} at x1, {slow} in slow motion{untimed_note}), "
             f"{len(failed)} failed, {len(skipped)} skipped; {len(retried)} needed a slower retry; {reruns} reruns"]
    for r in reports:
        p = _props(r)
        outcome = "skipped" if r.skipped else r.outcome
        scale = p.get("time_scale")
        where = f"x{float(scale):g}" if scale is not None else "time scale not recorded"
        extra = []
        if int(p.get("time_scale_runs", 1)) > 1:
            extra.append(f"{p['time_scale_runs']} runs")
        if p.get("schedule_held") is False:
            extra.append("schedule not held")
        if int(p.get("reruns", 0)):
            extra.append(f"{p['reruns']} rerun after a failed verdict")
        if r.skipped and isinstance(r.longrepr, tuple):
            extra.append(str(r.longrepr[2]))
        lines.append(f"  {outcome:7s} {where:6s} {r.nodeid}" + (f" ({'; '.join(extra)})" if extra else ""))
        if p.get("time_scale_decisions") and (r.failed or int(p.get("time_scale_runs", 1)) > 1
                                              or int(p.get("reruns", 0))):
            lines.append(f"          {p['time_scale_decisions']}")
    return lines


def pytest_terminal_summary(terminalreporter: Any, exitstatus: int, config: pytest.Config) -> None:
    stats = terminalreporter.stats
    reports = _realtime_reports(r for key in ("passed", "failed", "skipped", "error") for r in stats.get(key, [])
                                if isinstance(r, pytest.TestReport))
    if not reports:
        return
    reruns = len([r for r in stats.get("rerun", []) if "realtime" in getattr(r, "keywords", {})])
    terminalreporter.section("real time")
    for line in realtime_summary(reports, reruns):
        terminalreporter.write_line(line)
