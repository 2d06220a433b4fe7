"""Helpers shared by the plant models: documented parameters and overrides.

Every plant keeps its parameters in one frozen dataclass whose fields are made
with :func:`parameter`, which records the unit and the source of the default
in the field metadata. :func:`with_overrides` applies ``--param name=value``
style overrides and names the valid fields when a name is unknown;
:func:`parameter_table` renders the fields for the README and ``--help``.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Mapping
from typing import Any, TypeVar

from canhil.errors import UserError

P = TypeVar("P")


def parameter(default: float, unit: str, source: str, *, doc: str = "") -> Any:
    """A dataclass field with its unit and the source of its default value.

    Parameters
    ----------
    default
        Default value.
    unit
        SI unit (``"kg m^2"``, ``"V"``, ``"-"`` for dimensionless).
    source
        Where the default comes from; ``[G]`` marks a guess, as in
        ``docs/plant-parameters.md``.
    doc
        One-line meaning of the parameter.
    """
    return dataclasses.field(default=default, metadata={"unit": unit, "source": source, "doc": doc})


def parameter_names(params_type: type) -> list[str]:
    """Names of the fields of a parameter dataclass, in declaration order."""
    return [f.name for f in dataclasses.fields(params_type)]


def with_overrides(params: P, overrides: Mapping[str, float]) -> P:
    """A copy of ``params`` with some fields replaced.

    Raises
    ------
    UserError
        For a name that is not a field (the message lists the valid names) or a
        value the parameter class rejects.
    """
    assert dataclasses.is_dataclass(params) and not isinstance(params, type)
    valid = parameter_names(type(params))
    unknown = [name for name in overrides if name not in valid]
    if unknown:
        raise UserError(
            f"unknown parameter {', '.join(repr(u) for u in unknown)} for "
            f"{type(params).__name__}; valid names: {', '.join(valid)}"
        )
    try:
        return dataclasses.replace(params, **{k: float(v) for k, v in overrides.items()})
    except ValueError as exc:
        raise UserError(f"{type(params).__name__}: {exc}") from exc


def parameter_table(params: Any) -> str:
    """A Markdown table of the fields of a parameter dataclass instance."""
    lines = ["| name | value | unit | meaning | source |", "|---|---|---|---|---|"]
    for f in dataclasses.fields(params):
        meta = f.metadata
        lines.append(
            f"| `{f.name}` | {getattr(params, f.name):g} | {meta.get('unit', '')} | "
            f"{meta.get('doc', '')} | {meta.get('source', '')} |"
        )
    return "\n".join(lines)


def require(condition: bool, message: str) -> None:
    """Raise :class:`ValueError` with ``message`` unless ``condition`` holds."""
    if not condition:
        raise ValueError(message)


def event_time(fn: Callable[[float], tuple[float, float]], t_hi: float, tol: float) -> float:
    """Time in ``(0, t_hi]`` at which a decreasing event function has just reached 0.

    Parameters
    ----------
    fn
        ``t -> (f(t), f'(t))`` with ``f(0) >= 0`` and ``f(t_hi) < 0`` (an event
        happened in the interval).
    t_hi
        End of the interval (s).
    tol
        Width to which the bracket around the root is closed (s).

    Returns
    -------
    float
        The upper end of the final bracket: ``f <= 0`` there, so the event has
        happened by then, and it is within ``4*tol`` of the root.

    Notes
    -----
    Safeguarded Newton iteration: each Newton step aims ``tol`` past the root
    from whichever side it starts, so the bracket closes from both ends
    (plain Newton on a convex function approaches from one side only); a
    step that leaves the bracket is replaced by bisection.
    """
    lo, hi = 0.0, t_hi
    f_lo = fn(0.0)[0]
    f_hi = fn(t_hi)[0]
    # t = 0 counts as the positive side: an event function that starts at 0
    # (a speed right after a breakaway) is looking for its *next* zero
    t = hi * f_lo / (f_lo - f_hi) if f_lo > 0.0 else 0.5 * hi
    if not 0.0 < t < hi:
        t = 0.5 * hi
    for _ in range(200):
        f, rate = fn(t)
        if f > 0.0:
            lo = t
        else:
            hi = t
        if hi - lo <= 4.0 * tol:
            break
        nt = -1.0
        if rate < 0.0:
            nt = t - f / rate + (tol if f > 0.0 else -tol)
        t = nt if lo < nt < hi else 0.5 * (lo + hi)
    return hi
