"""Scenarios written on the test vocabulary: a stimulus spec on a :class:`~canhil.testing.Bench`,
judged by a scenario judge.

A spec is a function ``spec(bench)`` that plays the stimulus with the bench's calls (``set``,
``steps``, ``ramp``, ``fault``, ``run``, ...). :func:`spec_scenario` makes a
:class:`~canhil.runner.scenario.Scenario` of it: the scenario's nodes are the loop's plant and ECU and the
bench's tester playing the spec, its duration is where the spec's plan ends and its faults are the
spec's. So ``canhil run``, campaigns and the real-time runner run it like any other scenario.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from canhil.errors import UserError
from canhil.node import Node
from canhil.runner.scenario import RunConfig, Scenario
from canhil.testing.bench import Bench
from canhil.testing.loops import Loop

Spec = Callable[[Bench], None]


@dataclass(frozen=True)
class SpecPlan:
    """What a spec amounts to: its duration (s) and its faults (a ``--faults`` string)."""

    duration_s: float
    faults: str


def plan_of(loop: Loop, spec: Spec) -> SpecPlan:
    """Play ``spec`` on a bench that never runs: its duration and faults."""
    bench = Bench(loop, Path("."))
    spec(bench)
    if bench.plan.has_waits:
        raise UserError(f"{spec.__name__}: a scenario's spec has a fixed duration (no wait_until)")
    return SpecPlan(bench.now, ";".join(bench.faults))


def spec_nodes(loop: Loop, spec: Spec, config: RunConfig) -> list[Node]:
    """The loop's plant and ECU for ``config`` and a tester that plays ``spec``."""
    bench = Bench(loop, Path("."), network=config.net())
    spec(bench)
    return bench.nodes(config)


def spec_scenario(*, name: str, description: str, loop: Loop, spec: Spec, **fields: Any) -> Scenario:
    """A :class:`~canhil.runner.scenario.Scenario` whose stimulus is ``spec`` on ``loop``.

    ``fields`` are the scenario's other fields (``judge`` is required; ``controllers``, ``box`` and
    ``vehicle`` default to the loop's).
    """
    plan = plan_of(loop, spec)
    fields.setdefault("controllers", loop.controllers)
    fields.setdefault("box", loop.box)
    fields.setdefault("vehicle", loop.vehicle)

    def build(config: RunConfig) -> list[Node]:
        return spec_nodes(loop, spec, config)

    return Scenario(name=name, description=description, duration_s=plan.duration_s, build=build,
                    faults=plan.faults, **fields)
