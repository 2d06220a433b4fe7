"""Tolerance boxes: how far a real vehicle may be from the nominal one, and instances inside.

A :class:`Dimension` is one way a real vehicle differs from the model the
ECU was calibrated on (a wear, load, temperature or unit-to-unit spread),
expressed as a factor on one or more plant parameters (``kind="scale"``),
as a factor on the ratio of two parameters (``kind="ratio"``: static over
Coulomb friction), or as a value of a scenario parameter (``kind="value"``:
the setpoint ramp rate of a stimulus). A :class:`ToleranceBox` is the
product of its dimensions' ranges; a vehicle instance is a mapping from
dimension name to factor (or value), a missing name meaning nominal.

Instances come from :meth:`ToleranceBox.sample`: the box's corners first
(all low, all high, then seeded distinct mixed corners), then a scrambled
Latin hypercube over the interior (:class:`scipy.stats.qmc.LatinHypercube`).
The same ``(n, seed)`` gives the same instances.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Literal

from canhil.errors import UserError

Vehicle = Mapping[str, float]
"""A vehicle instance: dimension name -> factor (``scale``/``ratio``) or value (``value``)."""

Kind = Literal["scale", "ratio", "value"]


@dataclass(frozen=True)
class Dimension:
    """One spread of a real vehicle around the nominal one.

    Parameters
    ----------
    name
        Short name, used in ``--vehicle`` and in ``campaign.csv``.
    lo, hi
        The range: factors for ``scale``/``ratio``, values for ``value``.
    why
        The physical cause (wear, load, temperature, unit-to-unit spread).
    fields
        ``scale``: the plant parameters multiplied by the factor; ``ratio``:
        ``(numerator, denominator)``, the numerator becomes ``factor x``
        (base numerator / base denominator) x the (scaled) denominator;
        ``value``: the one scenario parameter set to the value.
    kind
        ``scale``, ``ratio`` or ``value``.
    nominal
        The nominal factor or value (1 for factors).
    target
        ``plant`` (a plant parameter) or ``scenario`` (a stimulus parameter).
    """

    name: str
    lo: float
    hi: float
    why: str
    fields: tuple[str, ...]
    kind: Kind = "scale"
    nominal: float = 1.0
    target: Literal["plant", "scenario"] = "plant"

    def __post_init__(self) -> None:
        if not self.lo <= self.nominal <= self.hi:
            raise ValueError(f"dimension {self.name}: nominal {self.nominal} outside [{self.lo}, {self.hi}]")
        if self.kind == "ratio" and len(self.fields) != 2:
            raise ValueError(f"dimension {self.name}: a ratio needs (numerator, denominator)")
        if self.kind == "value" and len(self.fields) != 1:
            raise ValueError(f"dimension {self.name}: a value sets one parameter")

    def describe_range(self) -> str:
        if self.kind == "value":
            return f"{self.lo:g} to {self.hi:g}"
        def pct(f: float) -> str:
            return f"{100.0 * (f - 1.0):+.0f} %"
        if self.lo >= 0.0 and (self.lo == 0.0 or self.hi / max(self.lo, 1e-12) >= 1.99):
            return f"x{self.lo:g} to x{self.hi:g}"
        return f"{pct(self.lo)} to {pct(self.hi)}"


@dataclass(frozen=True)
class ToleranceBox:
    """The product of some dimensions' ranges for one plant."""

    plant: str
    dimensions: tuple[Dimension, ...]
    known: tuple[str, ...] = field(default=())
    """Plant parameters the ECU may know exactly (hardware: gear ratio, u_min), stated for the docs."""

    def __post_init__(self) -> None:
        names = [d.name for d in self.dimensions]
        if len(set(names)) != len(names):
            raise ValueError(f"{self.plant} box: a dimension name repeats")

    @property
    def names(self) -> list[str]:
        return [d.name for d in self.dimensions]

    def dimension(self, name: str) -> Dimension:
        for d in self.dimensions:
            if d.name == name:
                return d
        raise UserError(f"{self.plant} vehicle: unknown dimension {name!r}; valid: {', '.join(self.names)}")

    def only(self, names: Iterable[str]) -> ToleranceBox:
        """The box of these dimensions only (a scenario judged over part of the plant's box)."""
        keep = set(names)
        return ToleranceBox(self.plant, tuple(d for d in self.dimensions if d.name in keep), self.known)

    def without(self, names: Iterable[str]) -> ToleranceBox:
        drop = set(names)
        return self.only(n for n in self.names if n not in drop)

    def nominal(self) -> dict[str, float]:
        return {d.name: d.nominal for d in self.dimensions}

    def check(self, vehicle: Vehicle, *, inside: bool = False) -> None:
        """Unknown names are an error; with ``inside``, so is a value outside its range."""
        for name, value in vehicle.items():
            d = self.dimension(name)
            if not math.isfinite(value):
                raise UserError(f"{self.plant} vehicle: {name}={value} is not a finite number")
            if inside and not d.lo - 1e-12 <= value <= d.hi + 1e-12:
                raise UserError(f"{self.plant} vehicle: {name}={value:g} is outside the box [{d.lo:g}, {d.hi:g}]")

    def contains(self, vehicle: Vehicle) -> bool:
        return all(self.dimension(n).lo - 1e-12 <= v <= self.dimension(n).hi + 1e-12 for n, v in vehicle.items())

    def at_unit(self, u: Sequence[float]) -> dict[str, float]:
        """The instance at unit-cube coordinates ``u`` (0 = low end, 1 = high end of each range)."""
        return {d.name: d.lo + (d.hi - d.lo) * float(x) for d, x in zip(self.dimensions, u, strict=True)}

    def corners(self, n: int, seed: int = 0) -> list[dict[str, float]]:
        """Up to ``n`` distinct corners: all low, all high, then seeded random mixed corners."""
        import numpy as np

        d = len(self.dimensions)
        total = 2 ** d
        n = min(n, total)
        out: list[tuple[int, ...]] = []
        if n >= 1:
            out.append((0,) * d)
        if n >= 2:
            out.append((1,) * d)
        rng = np.random.default_rng(seed)
        seen = set(out)
        while len(out) < n:
            c = tuple(int(x) for x in rng.integers(0, 2, size=d))
            if c not in seen:
                seen.add(c)
                out.append(c)
        return [self.at_unit(c) for c in out]

    def sample(self, n: int, seed: int = 0, corner_share: float = 0.2) -> list[dict[str, float]]:
        """``n`` instances: ``corner_share`` of them corners (at least the two extreme ones when
        ``n >= 2``), the rest a scrambled Latin hypercube over the box, seeded."""
        from scipy.stats import qmc

        if n <= 0 or not self.dimensions:
            return []
        k = min(n, max(min(2, n), round(corner_share * n)), 2 ** len(self.dimensions))
        out = self.corners(k, seed)
        rest = n - len(out)
        if rest > 0:
            lhs = qmc.LatinHypercube(d=len(self.dimensions), seed=seed).random(rest)
            out += [self.at_unit(row) for row in lhs]
        return out

    def apply(self, vehicle: Vehicle, base: Mapping[str, float]) -> tuple[dict[str, float], dict[str, float]]:
        """Plant overrides and scenario parameters of ``vehicle`` over the plant's ``base`` values.

        ``base`` holds the values the run would otherwise use (plant defaults, the scenario's and
        the user's overrides); factors multiply them.
        """
        self.check(vehicle)
        plant: dict[str, float] = {}
        scenario: dict[str, float] = {}
        ratios = []
        for d in self.dimensions:
            if d.name not in vehicle:
                continue
            f = float(vehicle[d.name])
            if d.kind == "scale":
                for name in d.fields:
                    plant[name] = f * float(base[name])
            elif d.kind == "ratio":
                ratios.append((d, f))
            else:
                scenario[d.fields[0]] = f
        for d, f in ratios:  # after the scales: the denominator may have been scaled
            num, den = d.fields
            base_ratio = float(base[num]) / float(base[den]) if float(base[den]) else 1.0
            plant[num] = f * base_ratio * plant.get(den, float(base[den]))
        return plant, scenario

    def table_rows(self, base: Mapping[str, float] | None = None) -> list[tuple[str, str, str, str, str]]:
        """``(dimension, parameters, nominal, range, why)`` rows for the docs."""
        rows = []
        for d in self.dimensions:
            if d.kind == "value":
                nominal = f"{d.nominal:g}"
            elif base is not None and d.kind == "scale":
                nominal = ", ".join(f"{base[f]:g}" for f in d.fields)
            else:
                nominal = "x1"
            rows.append((d.name, ", ".join(d.fields), nominal, d.describe_range(), d.why))
        return rows


def parse_vehicle(text: str, box: ToleranceBox) -> dict[str, float]:
    """``name=factor,name=factor`` (``nominal`` or empty: every factor 1)."""
    text = text.strip()
    if text in ("", "nominal"):
        return {}
    out: dict[str, float] = {}
    for item in text.split(","):
        name, eq, value = item.partition("=")
        if not eq:
            raise UserError(f"--vehicle {item!r}: expected name=factor (names: {', '.join(box.names)})")
        try:
            out[name.strip()] = float(value)
        except ValueError:
            raise UserError(f"--vehicle {item!r}: {value!r} is not a number") from None
    box.check(out)
    return out


def resolve_vehicle(text: str, box: ToleranceBox | None, default: Vehicle) -> dict[str, float]:
    """The vehicle ``--vehicle TEXT`` names: ``default`` (the scenario's default vehicle), ``nominal``
    (every factor 1), ``name=factor,...`` (those factors, the rest nominal), or ``default,name=factor,...``
    (the default vehicle with those factors changed)."""
    items = [x.strip() for x in text.split(",") if x.strip()]
    start: dict[str, float] = {}
    if items and items[0] in ("default", "nominal"):
        start = dict(default) if items[0] == "default" else {}
        items = items[1:]
    if not items:
        return start
    if box is None:
        raise UserError(f"--vehicle {text!r}: this scenario has no tolerance box (no vehicle dimensions)")
    return {**start, **parse_vehicle(",".join(items), box)}


def vehicle_label(vehicle: Vehicle, default: Vehicle) -> str:
    """``default``, ``nominal`` or ``custom``: which vehicle an instance is."""
    if not vehicle:
        return "nominal"
    return "default" if dict(vehicle) == dict(default) else "custom"


def format_vehicle(vehicle: Vehicle) -> str:
    """``name=factor,...`` (what ``--vehicle`` reads back), ``nominal`` when empty."""
    return ",".join(f"{k}={v:g}" for k, v in vehicle.items()) or "nominal"
