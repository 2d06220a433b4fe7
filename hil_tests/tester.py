"""The HIL tester node: drives ``Driver_Cmd`` from a stimulus over time."""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from canhil.codec import Network
from canhil.node import Node

Profile = Callable[[float], float]


def steps(times: Sequence[float], values: Sequence[float]) -> Profile:
    """Piecewise-constant profile: ``values[k]`` from ``times[k]`` on (``values[0]`` before)."""
    t = np.asarray(times, dtype=float)
    v = np.asarray(values, dtype=float)

    def profile(time_s: float) -> float:
        k = int(np.searchsorted(t, time_s, side="right")) - 1
        return float(v[max(k, 0)])

    return profile


def piecewise_linear(times: Sequence[float], values: Sequence[float]) -> Profile:
    """Linear interpolation between ``(times[k], values[k])``, held at the ends."""
    t = np.asarray(times, dtype=float)
    v = np.asarray(values, dtype=float)
    return lambda time_s: float(np.interp(time_s, t, v))


class Tester(Node):
    """Sends ``Driver_Cmd`` with the setpoint and pedal profiles at its DBC cycle.

    Parameters
    ----------
    network
        The DBC network.
    setpoint, pedal
        ``ThrottleSetpoint`` (deg) and ``PedalPosition`` (%) as functions of time (s).
    """

    def __init__(self, network: Network, setpoint: Profile | None = None, pedal: Profile | None = None) -> None:
        super().__init__(network, "TESTER")
        self.setpoint = setpoint or (lambda t: 0.0)
        self.pedal = pedal or (lambda t: 0.0)
        self.transmit("Driver_Cmd", self._driver)

    def _driver(self, t_ns: int) -> dict[str, float]:
        t = t_ns * 1e-9
        return {"ThrottleSetpoint": self.setpoint(t), "PedalPosition": self.pedal(t)}
