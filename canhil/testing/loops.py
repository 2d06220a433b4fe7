"""Loops a bench can run: the plant and the ECU of one control loop, registered by the package that has them.

canhil's core knows no plant and no ECU. A package announces the module that
registers its loops through the ``canhil.loops`` entry point group (canhil's own
loops are in ``hil_tests.loops``, declared in ``pyproject.toml``), exactly as
scenarios come through ``canhil.scenarios`` (:mod:`canhil.runner.scenario`).
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from canhil.campaign.box import ToleranceBox
from canhil.errors import UserError
from canhil.node import Node
from canhil.runner.scenario import RunConfig

ENTRY_POINT_GROUP = "canhil.loops"


@dataclass(frozen=True)
class Loop:
    """One closed loop without its tester: what :meth:`canhil.testing.Hil.bench` builds.

    Parameters
    ----------
    name
        The loop's name (``etc``, ``pta``).
    description
        One line for listings.
    build
        ``build(config)``: the plant and ECU nodes of the loop for a :class:`~canhil.runner.scenario.RunConfig`
        (its seed, controller, ``--param`` overrides and vehicle instance).
    stimulus
        The tester-side messages the loop needs and their signals' values before any stimulus
        (the tester sends each at its DBC cycle).
    messages
        The messages of the loop (the bus checks judge these).
    controllers
        The ECU's controllers, the default first.
    vehicle, box
        The stated default vehicle instance and the tolerance box the plant is drawn from.
    """

    name: str
    description: str
    build: Callable[[RunConfig], list[Node]]
    stimulus: Mapping[str, Mapping[str, float]]
    messages: tuple[str, ...] = ()
    controllers: tuple[str, ...] = ("default",)
    vehicle: Mapping[str, float] = field(default_factory=dict)
    box: ToleranceBox | None = None


LOOPS: dict[str, Loop] = {}


def register_loop(loop: Loop) -> Loop:
    """Add ``loop`` to :data:`LOOPS` (once per name)."""
    if loop.name in LOOPS:
        raise ValueError(f"loop {loop.name} registered twice")
    LOOPS[loop.name] = loop
    return loop


def load_loops() -> dict[str, Loop]:
    """Every registered loop: the modules named by the ``canhil.loops`` entry points are imported first."""
    import importlib
    from importlib.metadata import entry_points

    for ep in sorted(entry_points(group=ENTRY_POINT_GROUP), key=lambda e: e.name):
        importlib.import_module(ep.value)
    return dict(LOOPS)


def get_loop(name: str) -> Loop:
    """The loop called ``name``; a :class:`~canhil.errors.UserError` naming the known ones otherwise."""
    loops = load_loops()
    if name not in loops:
        known = ", ".join(sorted(loops)) or "none (is canhil installed? `pip install -e .` registers its loops)"
        raise UserError(f"unknown loop {name!r}; loops: {known}")
    return loops[name]
