"""Expectations judged from a decoded log: each one a named :class:`~canhil.runner.scenario.Verdict`."""

from __future__ import annotations

import math

import numpy as np

from canhil.logdata import LogData
from canhil.runner.scenario import Verdict
from canhil.testing.plan import Band


def band_of(*, within: tuple[float, float] | None = None, between: tuple[float, float] | None = None,
            above: float | None = None, below: float | None = None, equals: float | None = None) -> Band:
    """Exactly one of ``within=(target, tolerance)``, ``between=(lo, hi)``, ``above=x``, ``below=x``,
    ``equals=x``."""
    given = [k for k, v in (("within", within), ("between", between), ("above", above), ("below", below),
                            ("equals", equals)) if v is not None]
    if len(given) != 1:
        raise TypeError("give exactly one of within=, between=, above=, below=, equals= "
                        f"(got {', '.join(given) or 'none'})")
    if equals is not None:
        return Band(float(equals), float(equals))
    if within is not None:
        target, tol = within
        if not tol >= 0:
            raise ValueError(f"within=({target}, {tol}): the tolerance must be >= 0")
        return Band(target - tol, target + tol)
    if between is not None:
        lo, hi = between
        if not lo <= hi:
            raise ValueError(f"between=({lo}, {hi}): lo must not exceed hi")
        return Band(float(lo), float(hi))
    if above is not None:
        return Band(float(above), math.inf)
    assert below is not None
    return Band(-math.inf, float(below))


def samples(log: LogData, message: str, signal: str, start_s: float, end_s: float) -> tuple[np.ndarray, np.ndarray]:
    """The good frames' times and values of ``message.signal`` in ``[start_s, end_s]``."""
    m = log[message]
    if m.t.size == 0:
        return m.t, m.t
    sel = (m.t >= start_s) & (m.t <= end_s)
    return m.t[sel], m[signal][sel]


def band_verdict(name: str, y: np.ndarray, band: Band, unit: str = "") -> Verdict:
    """The verdict that every sample of ``y`` lies in ``band``.

    The measured value is the one that decides: for a two-sided band the largest distance from its
    centre (limit: the half width), for ``above`` the smallest sample, for ``below`` the largest, for
    one value (``equals``) the number of frames with another; no sample at all is NaN (never passes).
    """
    if band.lo == band.hi:
        return Verdict(name, float(np.count_nonzero(y != band.lo)) if y.size else math.nan, "<=", 0.0, "frames")
    if band.lo == -math.inf:
        return Verdict(name, float(np.max(y)) if y.size else math.nan, "<=", band.hi, unit)
    if band.hi == math.inf:
        return Verdict(name, float(np.min(y)) if y.size else math.nan, ">=", band.lo, unit)
    centre, half = 0.5 * (band.lo + band.hi), 0.5 * (band.hi - band.lo)
    return Verdict(name, float(np.max(np.abs(y - centre))) if y.size else math.nan, "<=", half, unit)
