"""Run a robustness campaign: vehicle instances of each scenario's box through the sweep machinery.

:func:`plan` draws ``n`` instances per scenario from :attr:`Scenario.box`
(:meth:`~canhil.campaign.box.ToleranceBox.sample`: corners, then a scrambled
Latin hypercube, seeded) and turns each into a sweep case
(``instance`` plus one ``vehicle.NAME`` per dimension); :func:`execute` runs
them with :func:`canhil.runner.sweep.run_tasks_local` or
:func:`canhil.runner.sweep.run_tasks_dask`; :func:`summarize` gives the pass rate,
the worst instance and the influence ranking of each scenario.

How close a run came to failing is its **margin**: per verdict, the signed
distance to the limit over the larger of ``|limit|`` and ``|measured|``
(``(limit - measured) / max(|limit|, |measured|)`` for ``<=``, the mirror for
``>=``; negative is a failure, and the scale keeps it within [-2, 2]; a failed
comparison with a limit near 0 reaches -1 as soon as it fails), the run's
margin the smallest over its verdicts. A verdict whose limit is 0 (a count that must be zero), and a passing
one exactly at its limit (a count that must equal it), has no scale: it
contributes nothing when it passes and ``-inf`` when it fails; so does a NaN or
an infinite measurement that fails.

**Influence** of a dimension is the absolute Spearman rank correlation between
its factor and the runs' margins over the scenario's instances (ranks, so a
monotone effect of any shape counts fully and an infinite margin is just the
highest rank); the robustness plot uses the two dimensions with the largest.

:func:`margins` searches outside the box: per dimension, the largest and the
smallest factor at which the scenario still passes with every other dimension
at the default vehicle's value, by bisection.

The runner imports no plant, ECU or scenario module: it gets the scenarios
from :func:`canhil.runner.scenario.load_scenarios`.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

from canhil.campaign.box import ToleranceBox
from canhil.errors import UserError
from canhil.runner.scenario import Scenario, load_scenarios
from canhil.runner.sweep import Case, Task

Result = dict[str, Any]
Runner = Callable[[Sequence[Task]], list[Result]]
"""Runs ``(scenario, case)`` tasks and returns their results in order (local processes or Dask)."""


def campaign_scenarios(names: Sequence[str]) -> list[Scenario]:
    """The named scenarios (each must have a box), or every scenario that has one."""
    registry = load_scenarios()
    if not names:
        return [s for s in registry.values() if s.box is not None and s.box.dimensions]
    unknown = [n for n in names if n not in registry]
    if unknown:
        raise UserError(f"unknown scenario {', '.join(unknown)}; `canhil scenarios` lists them")
    boxless = [n for n in names if not (registry[n].box and box_of(registry[n]).dimensions)]
    if boxless:
        raise UserError(f"scenario {', '.join(boxless)} has no tolerance box: a campaign has nothing to vary")
    return [registry[n] for n in names]


def box_of(scenario: Scenario) -> ToleranceBox:
    if scenario.box is None:
        raise UserError(f"scenario {scenario.name} has no tolerance box")
    return scenario.box


def instance_case(k: int, vehicle: Mapping[str, float]) -> Case:
    """The sweep case of instance ``k``: exact (``repr``) factors, so a worker rebuilds the same floats."""
    return {"instance": str(k), **{f"vehicle.{name}": repr(float(v)) for name, v in vehicle.items()}}


def plan(scenarios: Sequence[Scenario], n: int, seed: int) -> list[Task]:
    """``n`` instances of each scenario's box (seeded), as tasks in scenario then instance order.

    Instance ``k`` is a vehicle and its own sensor-noise realization: its runs take the noise seed
    ``seed + k`` (``canhil run SCENARIO --vehicle ... --seed seed+k`` repeats one). With one seed for every
    instance, a controller would be judged on a single noise sequence, and a sequence it happens to
    survive hides a weakness that another realization shows, as real time does: ``etc_stiction`` on its
    default vehicle passed with seed 0 and failed with seeds 1, 2 and 8 of 0-11 (a hold released on noise).
    """
    if n < 1:
        raise UserError(f"--instances must be at least 1, got {n}")
    return [(s.name, {**instance_case(k, v), "seed": str(seed + k)})
            for s in scenarios for k, v in enumerate(box_of(s).sample(n, seed))]


def verdict_margin(measured: float, comparison: str, limit: float, passed: bool) -> float:
    """Signed distance of ``measured`` to ``limit`` over the larger of ``|limit|`` and ``|measured|``
    (in [-2, 2]; negative: failed; no information, ``+inf``, for a passing count at its limit)."""
    if limit == 0.0 or not math.isfinite(limit) or not math.isfinite(measured) or (passed and measured == limit):
        return math.inf if passed else -math.inf
    d = limit - measured if comparison in ("<=", "<") else measured - limit
    return d / max(abs(limit), abs(measured))


def run_margin(result: Result) -> tuple[float, str]:
    """The run's margin (smallest over its verdicts) and the verdict that sets it."""
    worst, name = math.inf, ""
    failed = set(result["failed"])
    if not result["limits"] and failed:
        return -math.inf, next(iter(failed))
    for vname, (comparison, limit, _unit) in result["limits"].items():
        m = verdict_margin(result["verdicts"][vname], comparison, limit, vname not in failed)
        if m < worst or not name:
            worst, name = m, vname
    return worst, name


def describe_verdict(result: Result, name: str) -> str:
    """``name = measured unit (comparison limit)`` of one run's verdict (or the error it raised)."""
    if name not in result["limits"]:
        return name
    comparison, limit, unit = result["limits"][name]
    u = f" {unit}" if unit else ""
    return f"{name} = {result['verdicts'][name]:.4g}{u} ({comparison} {limit:.4g})"


def rank_correlation(x: Sequence[float], y: Sequence[float]) -> float:
    """Spearman's rho of ``x`` and ``y`` (average ranks for ties); 0 when either is constant."""
    import numpy as np
    from scipy.stats import rankdata

    if len(x) < 3:
        return 0.0
    yy = np.array([v if not math.isnan(v) else -math.inf for v in y], dtype=float)
    rx, ry = rankdata(np.asarray(x, dtype=float)), rankdata(yy)
    if np.ptp(rx) == 0 or np.ptp(ry) == 0:
        return 0.0
    return float(np.corrcoef(rx, ry)[0, 1])


@dataclass
class Summary:
    """One scenario's campaign: its runs and what they say."""

    scenario: str
    results: list[Result]
    influence: list[tuple[str, float]] = field(default_factory=list)
    """``(dimension, rho)`` by decreasing ``|rho|`` (rank correlation of factor and margin)."""

    @property
    def runs(self) -> int:
        return len(self.results)

    @property
    def passed(self) -> int:
        return sum(1 for r in self.results if r["passed"])

    @property
    def pass_rate(self) -> float:
        return self.passed / self.runs if self.runs else math.nan

    def margins(self) -> list[float]:
        return [run_margin(r)[0] for r in self.results]

    def worst(self) -> Result:
        """The run with the smallest margin (the first of equals)."""
        margins = self.margins()
        return self.results[min(range(len(margins)), key=lambda k: margins[k])]

    def failed_counts(self) -> list[tuple[str, int]]:
        """Each failed verdict (or error) with the number of runs it failed in, most frequent first."""
        counts: dict[str, int] = {}
        for r in self.results:
            for name in r["failed"]:
                counts[name] = counts.get(name, 0) + 1
        return sorted(counts.items(), key=lambda t: -t[1])

    def worst_line(self) -> str:
        r = self.worst()
        margin, name = run_margin(r)
        seed = f", noise seed {r['case']['seed']}" if "seed" in r["case"] else ""
        return (f"instance {r['case']['instance']}{seed} ({'PASS' if r['passed'] else 'FAIL'}): "
                f"{describe_verdict(r, name)}, margin {_pct(margin)}")


def _pct(m: float) -> str:
    return f"{100 * m:+.0f} %" if math.isfinite(m) else ("-inf" if m < 0 else "inf")


def summarize(scenarios: Sequence[Scenario], results: Sequence[Result]) -> list[Summary]:
    """Group the results by scenario (in ``scenarios`` order) and rank the dimensions' influence."""
    out = []
    by_name: dict[str, list[Result]] = {s.name: [] for s in scenarios}
    for r in results:
        by_name[r["scenario"]].append(r)
    for s in scenarios:
        rows = by_name[s.name]
        summary = Summary(s.name, rows)
        margins = summary.margins()
        rho = [(d, rank_correlation([r["vehicle"][d] for r in rows], margins)) for d in box_of(s).names]
        summary.influence = sorted(rho, key=lambda t: -abs(t[1]))
        out.append(summary)
    return out


def execute(tasks: Sequence[Task], base: dict[str, Any], *, jobs: int = 1, dask: str | Any | None = None,
            out_dir: str | None = None, desc: str = "campaign", events: Any = None) -> list[Result]:
    """Run the tasks (local processes or Dask); each result carries its ``scenario``. ``events``: see
    :data:`canhil.runner.sweep.Events` (local runs only)."""
    from canhil.runner.sweep import run_tasks_dask, run_tasks_local

    if dask is not None:
        results = run_tasks_dask(tasks, base, dask, out_dir, desc=f"{desc} (dask)")
    else:
        results = run_tasks_local(tasks, base, jobs, out_dir, desc=desc, events=events)
    for (name, _), r in zip(tasks, results, strict=True):
        r["scenario"] = name
    return results


def campaign_base(seed: int = 0, params: Mapping[str, float] | None = None, *, baselines: bool = True,
                  controller: str | None = None, plots: bool = False) -> dict[str, Any]:
    """The sweep ``base`` of a campaign: nominal vehicle under each instance (an instance names every
    dimension of its box), the scenario's baselines and comparison verdicts unless ``controller``; a
    run that raises is a failed run (its error in ``failed``), not the end of the campaign."""
    return {"seed": seed, "params": dict(params or {}), "bitrate": 500_000, "faults": "",
            "controller": controller, "vehicle": {}, "baselines": baselines and controller is None,
            "plots": plots, "catch_errors": True}


def preflight(scenarios: Sequence[Scenario], params: Mapping[str, float], controller: str | None) -> None:
    """Build every scenario once on the nominal vehicle with the user's ``params`` and ``controller``: a
    mistake there (an unknown ``--param``) is a :class:`UserError` now, not a failure of every run."""
    from canhil.runner.scenario import RunConfig

    for s in scenarios:
        if controller is not None and controller not in s.controllers:
            raise UserError(f"{s.name}: no controller {controller!r}; it has {', '.join(s.controllers)}")
        try:
            s.build(RunConfig(params=dict(params), vehicle={}, controller=controller))
        except UserError as exc:
            raise UserError(f"{s.name}: {exc}") from None


# -- margins outside the box ---------------------------------------------------------------

REACH = 3.0
"""How far past the box a margin search looks: this many box widths beyond each end."""
FLOOR = 0.1
"""A factor search downward stops at this share of the box's low end (0 when the low end is 0)."""


@dataclass
class Search:
    """One bisection: a dimension in one direction from the default vehicle's value."""

    dimension: str
    direction: int
    """+1: the largest passing value, -1: the smallest."""
    start: float
    far: float
    passing: float
    failing: float | None = None
    failing_verdict: str = ""
    steps: int = 0
    done: bool = False

    def probe(self) -> float:
        return self.far if self.failing is None else 0.5 * (self.passing + self.failing)


@dataclass(frozen=True)
class MarginRow:
    """What a search found: the last passing value and the first failing one (None: passed up to ``far``)."""

    scenario: str
    dimension: str
    lo: float
    hi: float
    default: float
    low_pass: float
    low_fail: float | None
    low_verdict: str
    high_pass: float
    high_fail: float | None
    high_verdict: str


def _limits(box: ToleranceBox, name: str, start: float) -> tuple[float, float]:
    d = box.dimension(name)
    width = d.hi - d.lo
    floor = 0.0 if d.lo <= 0.0 else FLOOR * d.lo
    return max(d.lo - REACH * width, floor), d.hi + REACH * width


def margins(scenario: Scenario, runner: Runner, *, rel_tol: float = 0.01, max_steps: int = 10,
            dimensions: Sequence[str] | None = None) -> tuple[list[MarginRow], Result]:
    """Per dimension, the smallest and largest value at which ``scenario`` passes, the other dimensions
    at the default vehicle's values (a dimension the default vehicle does not name: its nominal).

    Each search starts at the default vehicle's value (which must pass), probes the far end
    (:data:`REACH` box widths past the box, down to :data:`FLOOR`), and bisects between the last
    passing and the first failing value until they are within ``rel_tol`` of the box's width
    (``hi - lo`` of the dimension) or ``max_steps`` probes were made; all searches of
    the scenario advance together, one batch of runs per step. Bisection finds *a* boundary: if
    passing is not monotone in a dimension, a failing pocket between the start and the reported
    value can be missed. Returns the rows and the result at the default vehicle.
    """
    box = box_of(scenario)
    names = list(dimensions) if dimensions else box.names
    for n in names:
        box.dimension(n)
    default = {d.name: float(scenario.vehicle.get(d.name, d.nominal)) for d in box.dimensions}
    searches = []
    for n in names:
        low, high = _limits(box, n, default[n])
        for direction, far in ((-1, low), (1, high)):
            s = Search(n, direction, default[n], far, default[n])
            s.done = (far - default[n]) * direction <= 0
            searches.append(s)
    width = {n: box.dimension(n).hi - box.dimension(n).lo for n in names}

    def task(values: Mapping[str, float], k: int) -> Task:
        return (scenario.name, instance_case(k, values))

    first = runner([task(default, 0)])[0]
    if not first["passed"]:
        for s in searches:
            s.done, s.failing, s.passing = True, s.start, math.nan
            s.failing_verdict = run_margin(first)[1]
    while True:
        active = [s for s in searches if not s.done]
        if not active:
            break
        probes = [s.probe() for s in active]
        tasks = [task({**default, s.dimension: p}, k + 1) for k, (s, p) in enumerate(zip(active, probes, strict=True))]
        for s, p, r in zip(active, probes, runner(tasks), strict=True):
            s.steps += 1
            if r["passed"]:
                s.passing = p
                if s.failing is None:  # passed at the far end: no boundary within reach
                    s.done = True
            else:
                s.failing, s.failing_verdict = p, run_margin(r)[1]
            if s.failing is not None and (abs(s.failing - s.passing) <= rel_tol * width[s.dimension]
                                          or s.steps >= max_steps):
                s.done = True
    rows = []
    for n in names:
        lo_s, hi_s = (next(s for s in searches if s.dimension == n and s.direction == d) for d in (-1, 1))
        d = box.dimension(n)
        rows.append(MarginRow(scenario.name, n, d.lo, d.hi, default[n], lo_s.passing, lo_s.failing,
                              lo_s.failing_verdict, hi_s.passing, hi_s.failing, hi_s.failing_verdict))
    return rows, first


ERROR_TEXT = 70
"""An error's message is cut to this many characters in the margin table."""


def margin_table(rows: Sequence[MarginRow]) -> str:
    """A Markdown table: per dimension, the box, the default, the smallest and largest passing value
    (one row for a scenario that fails on its default vehicle)."""
    def why(verdict: str) -> str:
        return verdict if len(verdict) <= ERROR_TEXT else verdict[:ERROR_TEXT - 3] + "..."

    def side(passing: float, failing: float | None, verdict: str, direction: int) -> str:
        if failing is None:
            return f"{'<=' if direction < 0 else '>='} {passing:.3g} (no failure within reach)"
        return f"{passing:.4g} (fails at {failing:.4g}: {why(verdict)})"

    lines = ["| scenario | dimension | box | default | smallest passing | largest passing |",
             "|---|---|---|---|---|---|"]
    done: set[str] = set()
    for r in rows:
        if math.isnan(r.low_pass):
            if r.scenario not in done:
                done.add(r.scenario)
                lines.append(f"| `{r.scenario}` | all | | default vehicle | fails on its default vehicle "
                             f"({why(r.low_verdict)}) | |")
            continue
        lines.append(f"| `{r.scenario}` | {r.dimension} | {r.lo:g} to {r.hi:g} | {r.default:g} | "
                     f"{side(r.low_pass, r.low_fail, r.low_verdict, -1)} | "
                     f"{side(r.high_pass, r.high_fail, r.high_verdict, 1)} |")
    return "\n".join(lines)
