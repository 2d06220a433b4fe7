"""On-line maximization of an unknown unimodal map by periodic switching (§2.1).

y = f(x) is measured, f unknown with one maximum at x*; x is an integrator
output, ẋ = u. The law (1)–(3):

* s = f(x) − g(t), with g increasing (ġ = ρ > 0)                        (1)
* ṡ = (∂f/∂x)·u − ġ                                                     (2)
* u = M·sgn(sin(2π·s/α))                                                (3)

Where M·|∂f/∂x| > ġ a sliding mode exists on one of the surfaces
s = k·α (sin changes sign there with the right slope whichever the sign of
∂f/∂x), so y climbs with g and x moves toward x*; x ends confined to the band
|∂f/∂x| < ġ/M around x*, where s slips from surface to surface and u flips,
dithering x across the peak.

The class is a reusable piece: the traction controller and the optimal
DOFSAC use it on their own variables.
"""

from __future__ import annotations

import math


class PeriodicSwitchingOptimizer:
    """Discrete-time periodic-switching extremum seeker (1)–(3).

    Parameters
    ----------
    rate_limit
        M in (3): |ẋ| of the optimized variable, units of x per second.
    climb_rate
        ġ = ρ in (1): how fast the target g(t) rises, units of y per second.
    alpha
        α in (3): spacing of the sliding surfaces, units of y.
    period_s
        T: the optimizer runs once per period (x changes by ±M·T per step).
    x0
        Initial value of x.
    x_min, x_max
        Bounds of x (x is clamped; the integrator does not wind up).

    Notes
    -----
    ``g`` is re-anchored by whole multiples of α whenever |s| exceeds α: the
    law depends on s only modulo α, so this changes nothing but keeps g near
    y (s bounded, no float growth over long runs; after a drop of the map
    the optimizer resumes at once).
    """

    __slots__ = ("rate_limit", "climb_rate", "alpha", "period_s", "x", "x_min", "x_max",
                 "g", "direction", "_started", "_two_pi_over_alpha")

    def __init__(self, rate_limit: float, climb_rate: float, alpha: float, period_s: float,
                 x0: float, x_min: float = -math.inf, x_max: float = math.inf) -> None:
        if rate_limit <= 0.0 or climb_rate <= 0.0 or alpha <= 0.0 or period_s <= 0.0:
            raise ValueError(
                "PeriodicSwitchingOptimizer: rate_limit, climb_rate, alpha and period_s must be "
                f"positive (got {rate_limit}, {climb_rate}, {alpha}, {period_s})")
        if not x_min <= x0 <= x_max:
            raise ValueError(f"PeriodicSwitchingOptimizer: x0={x0} outside [{x_min}, {x_max}]")
        self.rate_limit = rate_limit
        self.climb_rate = climb_rate
        self.alpha = alpha
        self.period_s = period_s
        self.x = x0
        self.x_min = x_min
        self.x_max = x_max
        self.g = 0.0
        self.direction = 1.0
        """sgn(sin(2π·s/α)) of the latest step: the sign of ẋ."""
        self._started = False
        self._two_pi_over_alpha = 2.0 * math.pi / alpha

    def set_alpha(self, alpha: float) -> None:
        """Change α (a slowly varying scale; the surfaces move with it)."""
        if alpha != self.alpha:
            if alpha <= 0.0:
                raise ValueError(f"PeriodicSwitchingOptimizer: alpha={alpha} must be positive")
            self.alpha = alpha
            self._two_pi_over_alpha = 2.0 * math.pi / alpha

    @property
    def band_half_slope(self) -> float:
        """ġ/M: the sliding band is |∂f/∂x| < this."""
        return self.climb_rate / self.rate_limit

    def switching(self, y: float) -> float:
        """Update g and return Φ(s) = sgn(sin(2π·s/α)) for the measured y (no step of x)."""
        if not self._started:
            # start on a surface's stable side so the first move is upward in y
            self.g = y - 0.25 * self.alpha
            self._started = True
        s = y - self.g
        if s > self.alpha or s < -self.alpha:
            self.g += self.alpha * math.floor(s / self.alpha)
            s = y - self.g
        phase = math.sin(self._two_pi_over_alpha * s)
        if phase > 0.0:
            self.direction = 1.0
        elif phase < 0.0:
            self.direction = -1.0
        self.g += self.climb_rate * self.period_s
        return self.direction

    def step(self, y: float) -> float:
        """Take the measured y_k = f(x_k); return x_{k+1} (x integrates M·Φ(s) over T)."""
        x = self.x + self.rate_limit * self.period_s * self.switching(y)
        if x < self.x_min:
            x = self.x_min
        elif x > self.x_max:
            x = self.x_max
        self.x = x
        return x
