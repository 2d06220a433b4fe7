"""The HIL tester node: drives ``Driver_Cmd`` from a stimulus over time."""

from __future__ import annotations

import bisect
from collections.abc import Callable, Sequence

from canhil.codec import Network
from canhil.node import Node

Profile = Callable[[float], float]


def steps(times: Sequence[float], values: Sequence[float]) -> Profile:
    """Piecewise-constant profile: ``values[k]`` from ``times[k]`` on (``values[0]`` before)."""
    t = [float(x) for x in times]
    v = [float(x) for x in values]
    if len(t) != len(v) or not t:
        raise ValueError(f"steps: {len(t)} times and {len(v)} values")

    def profile(time_s: float) -> float:
        return v[max(bisect.bisect_right(t, time_s) - 1, 0)]

    return profile


def piecewise_linear(times: Sequence[float], values: Sequence[float]) -> Profile:
    """Linear interpolation between ``(times[k], values[k])``, held at the ends."""
    t = [float(x) for x in times]
    v = [float(x) for x in values]
    if len(t) != len(v) or not t:
        raise ValueError(f"piecewise_linear: {len(t)} times and {len(v)} values")

    def profile(time_s: float) -> float:
        k = bisect.bisect_right(t, time_s)
        if k == 0:
            return v[0]
        if k == len(t):
            return v[-1]
        t0, t1 = t[k - 1], t[k]
        return v[k - 1] + (v[k] - v[k - 1]) * (time_s - t0) / (t1 - t0)

    return profile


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
