"""Vehicle sensors: seeded Gaussian noise and the redundant throttle position pair.

Sensors are sampled by the plant node at each transmit instant. Noise is
white and Gaussian, one independent stream per sensor channel, drawn from
``numpy.random.default_rng`` children of one seed (so adding a channel does
not change the others). Quantization is not done here: the DBC scaling
quantizes when the node encodes the frame.

Drawing one normal variate from numpy costs about a microsecond, so each
channel draws blocks of variates and hands them out one by one as Python
floats: the 1 ms throttle loop samples three channels every millisecond.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Final

import numpy as np

NOISE_BLOCK: Final = 1024
"""Variates drawn from numpy at a time, per channel."""


class GaussianNoise:
    """One channel of white Gaussian noise with standard deviation ``sigma``.

    Parameters
    ----------
    sigma
        Standard deviation in the unit of the signal (0 disables the noise).
    rng
        The channel's own generator.
    """

    __slots__ = ("sigma", "_rng", "_next")

    def __init__(self, sigma: float, rng: np.random.Generator) -> None:
        if sigma < 0:
            raise ValueError(f"noise standard deviation must be >= 0, got {sigma}")
        self.sigma = float(sigma)
        self._rng = rng
        self._next: Callable[[], float] = iter(()).__next__

    def __call__(self) -> float:
        """The next noise sample."""
        try:
            return self._next()
        except StopIteration:
            if self.sigma == 0.0:
                self._next = iter([0.0] * NOISE_BLOCK).__next__
            else:
                block = self._rng.standard_normal(NOISE_BLOCK) * self.sigma
                self._next = iter(block.tolist()).__next__
            return self._next()


class NoiseSource:
    """Independent noise channels from one seed.

    Channel ``k`` (in the order :meth:`channel` is called) uses the ``k``-th
    child of ``numpy.random.SeedSequence(seed)``, so a given seed always gives
    the same samples on the same channel.
    """

    def __init__(self, seed: int | None) -> None:
        self._seq = np.random.SeedSequence(seed)

    def channel(self, sigma: float) -> GaussianNoise:
        """A new independent channel with standard deviation ``sigma``."""
        (child,) = self._seq.spawn(1)
        return GaussianNoise(sigma, np.random.default_rng(child))


@dataclass(frozen=True)
class Tps2Characteristic:
    """The second throttle position sensor: a falling line in volts.

    ``volts = offset_v + gain_v_per_deg * angle_deg`` with the DBC comment's
    4.5 V - 0.04 V/deg: 4.22 V at the 7 deg stop, 1.1 V at the 85 deg stop.
    A different gain and sign than sensor 1, as real TPS pairs have, so a
    common-mode fault cannot look plausible on both.
    """

    offset_v: float = 4.5
    gain_v_per_deg: float = -0.04

    def volts(self, angle_deg: float) -> float:
        return self.offset_v + self.gain_v_per_deg * angle_deg

    def angle_deg(self, volts: float) -> float:
        """Inverse characteristic (what a receiver computes)."""
        return (volts - self.offset_v) / self.gain_v_per_deg


class ThrottlePositionPair:
    """Two redundant throttle position sensors with independent noise.

    Parameters
    ----------
    noise_deg
        Noise of sensor 1 (degrees).
    noise_v
        Noise of sensor 2 (volts).
    characteristic
        Sensor 2's line.
    """

    __slots__ = ("_noise1", "_noise2", "offset_v", "gain_v_per_deg")

    def __init__(self, noise_deg: GaussianNoise, noise_v: GaussianNoise,
                 characteristic: Tps2Characteristic = Tps2Characteristic()) -> None:
        self._noise1 = noise_deg
        self._noise2 = noise_v
        self.offset_v = characteristic.offset_v
        self.gain_v_per_deg = characteristic.gain_v_per_deg

    def sample(self, angle_deg: float) -> tuple[float, float]:
        """``(sensor 1 in deg, sensor 2 in V)`` for the true plate angle."""
        return (angle_deg + self._noise1(),
                self.offset_v + self.gain_v_per_deg * angle_deg + self._noise2())
