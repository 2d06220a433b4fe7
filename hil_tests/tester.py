"""The HIL tester node: drives ``Driver_Cmd`` from a stimulus over time."""

from __future__ import annotations

from canhil.codec import Network
from canhil.node import Node
from canhil.testing.profiles import Profile, piecewise_linear, steps

__all__ = ["Profile", "Tester", "piecewise_linear", "steps"]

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
