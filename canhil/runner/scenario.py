"""HIL scenarios: what they are, how they run, how they are judged.

A :class:`Scenario` builds its nodes (plant, ECU, tester) for a
:class:`RunConfig`, runs for a duration under a fault plan, and is judged
from its bus log by ``judge(log_path, config)``, which returns numbered
:class:`Verdict` objects and extra metrics. A scenario may run several
controllers: the first is the one under test, the others are baselines
reported beside it. Once every controller has run, the scenario's optional
``compare(main, baselines, config)`` adds the verdicts that need both
("better than the baseline"): :meth:`Scenario.run_group` runs the lot.
Scenarios register themselves in :data:`REGISTRY`; packages announce the modules that define them
through the ``canhil.scenarios`` entry point group (canhil's own are in ``hil_tests``).
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any, Literal

from canhil.campaign.box import ToleranceBox
from canhil.codec import Network
from canhil.errors import UserError
from canhil.faults import FaultPlan, parse_faults
from canhil.node import Node
from canhil.virtual import VirtualRuntime

Comparison = Literal["<=", ">=", "<", ">"]


@dataclass(frozen=True)
class Verdict:
    """One judged number: ``measured comparison limit``."""

    name: str
    measured: float
    comparison: Comparison
    limit: float
    unit: str = ""

    @property
    def passed(self) -> bool:
        m, lim = self.measured, self.limit
        if m != m:  # NaN never passes
            return False
        return {"<=": m <= lim, ">=": m >= lim, "<": m < lim, ">": m > lim}[self.comparison]

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "measured": self.measured, "comparison": self.comparison,
                "limit": self.limit, "unit": self.unit, "passed": self.passed}

    def __str__(self) -> str:
        unit = f" {self.unit}" if self.unit else ""
        return f"{self.name} = {self.measured:.4g}{unit} ({self.comparison} {self.limit:.4g})"


@dataclass(frozen=True)
class NotJudged:
    """A verdict the run could not judge, and why (e.g. it needs frames a device under test does not
    send): reported beside the verdicts, never counted as passed or failed."""

    name: str
    reason: str

    def as_dict(self) -> dict[str, Any]:
        return {"name": self.name, "reason": self.reason}

    def __str__(self) -> str:
        return f"{self.name}: not judged ({self.reason})"


@dataclass
class RunConfig:
    """Everything a run may vary."""

    seed: int = 0
    controller: str | None = None
    params: dict[str, float] = field(default_factory=dict)
    bitrate: int = 500_000
    faults: FaultPlan = field(default_factory=FaultPlan)
    network: Network | None = None
    realtime: bool = False
    vehicle: dict[str, float] | None = None
    """The vehicle instance (dimension -> factor of the scenario's :attr:`Scenario.box`); ``None``: the
    scenario's default vehicle, ``{}``: the nominal one."""
    dut: str | None = None
    """``"ecu"`` / ``"plant"``: that side is a device under test on the bus, not the bench's own node
    (:mod:`canhil.dut`); judges leave out what needs frames it may not send."""

    def net(self) -> Network:
        if self.network is None:
            from canhil.codec import default_network

            self.network = default_network()
        return self.network


@dataclass
class RunResult:
    """Outcome of one scenario with one controller."""

    scenario: str
    controller: str
    verdicts: list[Verdict]
    metrics: dict[str, float]
    log_path: Path
    sim_s: float
    wall_s: float
    plots: list[Path] = field(default_factory=list)
    not_judged: list[NotJudged] = field(default_factory=list)
    """Verdicts that could not be judged (with the reason); they do not count as passed."""

    @property
    def passed(self) -> bool:
        return all(v.passed for v in self.verdicts)

    def as_dict(self) -> dict[str, Any]:
        return {
            "scenario": self.scenario, "controller": self.controller, "passed": self.passed,
            "verdicts": [v.as_dict() for v in self.verdicts], "metrics": self.metrics,
            "log": str(self.log_path), "sim_s": self.sim_s, "wall_s": self.wall_s,
            "speed_factor": self.sim_s / self.wall_s if self.wall_s > 0 else None,
            "plots": [str(p) for p in self.plots],
            "not_judged": [n.as_dict() for n in self.not_judged],
        }


Judge = Callable[[Path, RunConfig], tuple[list[Verdict], dict[str, float]]]
Builder = Callable[[RunConfig], list[Node]]
Plotter = Callable[[Path, RunConfig, Path], list[Path]]
Comparer = Callable[[RunResult, Sequence[RunResult], RunConfig], list[Verdict]]
"""``compare(main, baselines, config)``: verdicts of the controller under test against its baselines."""


@dataclass
class Scenario:
    """A HIL test case."""

    name: str
    description: str
    duration_s: float
    build: Builder
    judge: Judge
    controllers: tuple[str, ...] = ("default",)
    """The controller under test first, then its baselines."""
    faults: str = ""
    """Default fault specification (see :func:`canhil.faults.parse_faults`)."""
    plot: Plotter | None = None
    baseline_verdicts: bool = False
    """Whether baselines must pass their verdicts too (usually they are only reported)."""
    realtime_ok: bool = True
    """Whether the scenario can run in real time (needs no bus-level fault such as error frames)."""
    compare: Comparer | None = None
    """Verdicts comparing the controller under test with its baselines (run after all of them)."""
    box: ToleranceBox | None = None
    """The tolerance box the scenario is judged over (vehicle instances of a campaign come from it)."""
    vehicle: Mapping[str, float] = field(default_factory=dict)
    """The default vehicle instance (a stated off-nominal vehicle; empty: nominal)."""

    def config_for(self, config: RunConfig) -> RunConfig:
        """``config`` with the scenario's default vehicle where it names none."""
        if config.vehicle is None:
            return replace(config, vehicle=dict(self.vehicle))
        return config

    def baseline_dir(self, out_dir: Path, controller: str) -> Path:
        """Where a baseline's run goes: ``out_dir/baseline-<controller>``."""
        return out_dir / f"baseline-{controller}"

    def run_group(self, config: RunConfig, out_dir: Path,
                  controllers: Sequence[str] | None = None) -> list[RunResult]:
        """Run every controller (default: :attr:`controllers`), the first in ``out_dir``,
        the baselines beside it, then add the comparison verdicts (:meth:`finish`)."""
        names = tuple(controllers) if controllers else self.controllers
        config = self.config_for(config)
        results = []
        for k, controller in enumerate(names):
            sub = out_dir if k == 0 else self.baseline_dir(out_dir, controller)
            results.append(self.run(replace(config, controller=controller), sub))
        self.finish(results, config)
        return results

    def finish(self, results: list[RunResult], config: RunConfig) -> None:
        """Append :attr:`compare`'s verdicts to the first result (needs at least one baseline)."""
        if self.compare is not None and len(results) > 1:
            results[0].verdicts.extend(self.compare(results[0], results[1:], config))

    def run(self, config: RunConfig, out_dir: Path, *, log_name: str = "log.blf") -> RunResult:
        """Run once in virtual time, write the log under ``out_dir`` and judge it."""
        out_dir.mkdir(parents=True, exist_ok=True)
        config = self.config_for(config)
        network = config.net()
        plan = parse_faults(self.faults, network).extend(config.faults) if self.faults else config.faults
        log_path = out_dir / log_name
        nodes = self.build(config)
        t0 = time.perf_counter()
        with VirtualRuntime(nodes, bitrate=config.bitrate, faults=plan, seed=config.seed, log=log_path) as rt:
            rt.run(self.duration_s)
        wall = time.perf_counter() - t0
        verdicts, metrics = self.judge(log_path, config)
        plots = self.plot(log_path, config, out_dir) if self.plot is not None else []
        return RunResult(self.name, config.controller or self.controllers[0], verdicts, metrics,
                         log_path, self.duration_s, wall, plots)


REGISTRY: dict[str, Scenario] = {}
_ORIGIN: dict[str, str] = {}
"""The module each scenario was registered from (its place in :func:`load_scenarios`' order)."""

ENTRY_POINT_GROUP = "canhil.scenarios"
"""Packages ship scenarios as entry points of this group: each names a module that registers its
scenarios when imported and may list, in ``MODULES``, the modules whose scenarios come in that order
(canhil's own: ``hil_tests.scenarios``, declared in ``pyproject.toml``)."""


def register(scenario: Scenario) -> Scenario:
    if scenario.name in REGISTRY:
        raise ValueError(f"scenario {scenario.name} registered twice")
    REGISTRY[scenario.name] = scenario
    _ORIGIN[scenario.name] = sys._getframe(1).f_globals.get("__name__", "")
    return scenario


def load_scenarios() -> dict[str, Scenario]:
    """Every registered scenario: the modules named by the ``canhil.scenarios`` entry points are
    imported (they register theirs), then the registry comes back in a fixed order (each provider's
    ``MODULES`` in turn, registration order within a module, then anything registered elsewhere), the
    same whichever module happened to be imported first."""
    import importlib
    from importlib.metadata import entry_points

    order: list[str] = []
    for ep in sorted(entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
        provider = importlib.import_module(ep.value)
        order += [m.__name__ for m in getattr(provider, "MODULES", ())]
    rank = {m: k for k, m in enumerate(order)}
    names = sorted(REGISTRY, key=lambda n: rank.get(_ORIGIN.get(n, ""), len(rank)))  # stable: registration order
    return {n: REGISTRY[n] for n in names}


def select(names: Sequence[str]) -> list[Scenario]:
    registry = load_scenarios()
    if not names:
        return list(registry.values())
    unknown = [n for n in names if n not in registry]
    if unknown:
        raise UserError(f"unknown scenario {', '.join(unknown)}; `canhil scenarios` lists them")
    return [registry[n] for n in names]
