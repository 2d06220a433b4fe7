"""§2.1 periodic-switching optimizer on unknown unimodal maps."""

from __future__ import annotations

import math
from collections.abc import Callable

import numpy as np
import pytest

from ecu.optimizer import PeriodicSwitchingOptimizer

Map = tuple[Callable[[float], float], Callable[[float], float], tuple[float, float], float]


def unimodal_maps(seed: int) -> dict[str, Map]:
    """Seeded maps of several shapes: (f, f', domain, start)."""
    rng = np.random.default_rng(seed)
    c1, c2, c3 = rng.uniform(0.3, 1.3), rng.uniform(20, 100), rng.uniform(0.2, 0.5)
    xs, w, a = rng.uniform(-1, 1), rng.uniform(0.3, 1.0), rng.uniform(1, 3)
    cq, xq = rng.uniform(0.5, 2), rng.uniform(-1, 1)
    xa, sa = rng.uniform(0.3, 1.5), rng.uniform(1, 3)
    return {
        "burckhardt": (lambda x: c1 * (1 - math.exp(-c2 * x)) - c3 * x,
                       lambda x: c1 * c2 * math.exp(-c2 * x) - c3, (0.0, 1.0), 0.005),
        "gaussian": (lambda x: a * math.exp(-(x - xs) ** 2 / (2 * w * w)),
                     lambda x: -a * (x - xs) / (w * w) * math.exp(-(x - xs) ** 2 / (2 * w * w)),
                     (-3.0, 3.0), xs - 1.5 * w),
        "quadratic": (lambda x: 2 - cq * (x - xq) ** 2, lambda x: -2 * cq * (x - xq),
                      (-3.0, 3.0), xq + 1.5),
        "skewed": (lambda x: sa * x * math.exp(-x / xa),
                   lambda x: sa * math.exp(-x / xa) * (1 - x / xa), (0.0, 6.0), 0.1 * xa),
    }


@pytest.mark.parametrize("seed", [1, 2, 3, 4])
@pytest.mark.parametrize("shape", ["burckhardt", "gaussian", "quadratic", "skewed"])
def test_converges_into_band_and_stays(seed: int, shape: str) -> None:
    """x enters the band |∂f/∂x| < ġ/M around the maximum and stays (within one step each side).

    Design rule used: ġ = (f* − f(x0))/2 s, M = 10·ġ/max|f'| (so ġ/M is a tenth of the
    steepest slope) and α = 4·M·T·max|f'| (the sampled y moves by less than α/4 per step).
    """
    f, df, (lo, hi), x0 = unimodal_maps(seed)[shape]
    grid = np.linspace(lo, hi, 20001)
    values = np.array([f(x) for x in grid])
    slopes = np.abs([df(x) for x in grid])
    period = 1e-3
    climb = (values.max() - f(x0)) / 2.0
    rate = 10.0 * climb / slopes.max()
    alpha = 4.0 * rate * period * slopes.max()
    threshold = climb / rate
    peak = int(np.argmax(values))
    lo_i = hi_i = peak
    while lo_i > 0 and slopes[lo_i - 1] < threshold:
        lo_i -= 1
    while hi_i < len(grid) - 1 and slopes[hi_i + 1] < threshold:
        hi_i += 1
    band = (grid[lo_i], grid[hi_i])
    assert slopes[int(np.argmin(np.abs(grid - x0)))] > threshold  # start outside the band
    opt = PeriodicSwitchingOptimizer(rate, climb, alpha, period, x0, lo, hi)
    assert opt.band_half_slope == pytest.approx(threshold)
    xs = []
    for _ in range(round(12.0 / period)):
        xs.append(opt.x)
        opt.step(f(opt.x))
    trajectory = np.array(xs)
    inside = (trajectory >= band[0]) & (trajectory <= band[1])
    assert inside.any()
    entered = int(np.argmax(inside))
    assert entered * period < 5.0
    widen = 2 * rate * period
    after = trajectory[entered:]
    assert np.all((after >= band[0] - widen) & (after <= band[1] + widen))
    assert abs(opt.x - grid[peak]) < band[1] - band[0] + widen
    assert abs(opt.g - f(opt.x)) <= alpha  # re-anchored: s stays bounded


def test_dry_burckhardt_reproduces_the_quick_simulation() -> None:
    """plant-parameters.md: λ̇ = 5·sgn(sin(2πs/0.02)), ġ = 2 → λ settles in 0.158–0.183."""
    c1, c2, c3 = 1.2801, 23.99, 0.52
    opt = PeriodicSwitchingOptimizer(5.0, 2.0, 0.02, 1e-4, 0.02, 0.0, 1.0)
    tail = []
    for k in range(50000):
        lam = opt.x
        opt.step(c1 * (1 - math.exp(-c2 * lam)) - c3 * lam)
        if k > 20000:
            tail.append(opt.x)
    assert 0.155 < min(tail) and max(tail) < 0.186
    assert np.mean(tail) == pytest.approx(math.log(c1 * c2 / c3) / c2, abs=0.005)


def test_dither_period_follows_the_surfaces() -> None:
    """In the band y stays put while g climbs: Φ flips every α/(2ġ) seconds."""
    opt = PeriodicSwitchingOptimizer(1.0, 2.0, 0.1, 1e-3, 0.0)
    flips = 0
    last = opt.switching(0.0)
    for _ in range(2000):
        now = opt.switching(0.0)  # a flat map: every surface is crossed
        flips += now != last
        last = now
    assert flips == pytest.approx(2.0 * 2.0 / 0.1 * 2.0, rel=0.1)


def test_bounds_clamp_the_variable() -> None:
    opt = PeriodicSwitchingOptimizer(10.0, 1.0, 0.5, 0.01, 0.95, 0.0, 1.0)
    for _ in range(500):
        opt.step(opt.x)  # f(x) = x: the optimum is the upper bound
    assert opt.x == pytest.approx(1.0, abs=0.1)
    assert 0.0 <= opt.x <= 1.0


@pytest.mark.parametrize("args, match", [
    ((0.0, 1.0, 0.1, 0.01, 0.0), "positive"),
    ((1.0, -1.0, 0.1, 0.01, 0.0), "positive"),
    ((1.0, 1.0, 0.1, 0.01, 2.0, 0.0, 1.0), "outside"),
])
def test_bad_parameters(args: tuple[float, ...], match: str) -> None:
    with pytest.raises(ValueError, match=match):
        PeriodicSwitchingOptimizer(*args)
