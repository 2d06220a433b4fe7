"""Engine-speed regulation by the spark multiplier: the O(T²) claim (15)–(20) in closed loop.

A loop whose sample period T can vary without breaking a bus contract: the
node keeps every message at its DBC cycle (``Spark_Cmd`` every 10 ms, read of
``Engine_Status`` every 10 ms) and computes a new multiplier only every
``hold_periods``-th period, holding it in between, so T = hold_periods·10 ms.

The regulated equation is the engine's, ṅ = b₃·T_e(n, Θ)·u + δ(t) (48), with
g = T_e(n, Θ)/J_e from the ECU's nominal torque map and inertia; δ (the shaft
torque over J_e, the map error) is unknown. Discretized with the command delay
d (sample to actuation) inside the period,

    n_{k+1} = n_k + g·(d·u_{k−1} + (T − d)·u_k) + T·δ_k,                      (15, 16)

the estimate δ̃_k = (n_k − n_{k−1})/T − g·(d·u_{k−2} + (T − d)·u_{k−1})/T (17) is the
mean disturbance of the previous period, and the deadbeat law

    u_k = (n_ref(t_{k+1}) − n_k − g·d·u_{k−1} − T·δ̃_k) / (g·(T − d))          (19)

leaves n_{k+1} − n_ref = T·(δ_k − δ̃_k) = O(T²) (20); without δ̃ (``compensate=False``)
the error is T·δ_k = O(T). The reference is a ramp from the speed measured at
``start_s``. ``debug_values``: the regulation error n − n_ref (rad/s), δ̃ (rad/s²)
and n_ref (rad/s).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Final

from canhil.codec import Network
from canhil.node import Node
from ecu.nominal import TractionNominal, engine_torque_map

RPM_TO_RAD_S: Final = 2.0 * math.pi / 60.0


@dataclass(frozen=True)
class SpeedRegulatorGains:
    """The regulation task and the period multiple."""

    hold_periods: int = 1
    """T = hold_periods × the node period."""
    compensate: bool = True
    """Use the disturbance estimate δ̃ (17) in the law (19)."""
    start_s: float = 0.5
    """Free run at ``initial_multiplier`` until then; the ramp starts from the speed measured then."""
    ramp_rpm_s: float = 900.0
    """Reference slope: inside what the multiplier range can give at the test's throttle."""
    initial_multiplier: float = 0.8
    multiplier_min: float = 0.6
    """u_min, hardware the ECU knows (below it: ignition cut)."""


class EngineSpeedRegulator:
    """The deadbeat law (19) with the estimate (17) on the engine equation, every T.

    Parameters
    ----------
    nominal
        The ECU's traction model (engine inertia, torque map).
    period_s
        Node period (the DBC cycle of ``Spark_Cmd``); T = ``gains.hold_periods``·period_s.
    gains
        :class:`SpeedRegulatorGains`.
    """

    def __init__(self, nominal: TractionNominal | None = None, period_s: float = 0.01,
                 gains: SpeedRegulatorGains | None = None) -> None:
        self.nominal = nominal or TractionNominal()
        self.gains = gains or SpeedRegulatorGains()
        if self.gains.hold_periods < 1:
            raise ValueError(f"hold_periods={self.gains.hold_periods} must be >= 1")
        self.period_s = period_s
        self.sample_s = period_s * self.gains.hold_periods
        self.torque_map = engine_torque_map(self.nominal)
        self.reset()

    def reset(self) -> None:
        self.calls = 0
        self.multiplier = self.gains.initial_multiplier
        self._u_prev = self.multiplier
        self._u_prev2 = self.multiplier
        self._n_prev = math.nan
        self._g_prev = 0.0
        self._d_prev = 0.0
        self.disturbance = math.nan
        self.reference = math.nan
        self.error = math.nan
        self._n0 = math.nan
        self._t0 = 0.0

    def debug_values(self) -> tuple[float, float, float]:
        """``ECU_Debug``: regulation error n − n_ref (rad/s), δ̃ (rad/s²), n_ref (rad/s)."""
        return self.error, self.disturbance, self.reference

    def step(self, engine_rpm: float, throttle_deg: float, delay_s: float) -> float:
        """One node period: the measured engine speed → the multiplier to send (held between samples)."""
        k = self.calls
        self.calls += 1
        if k % self.gains.hold_periods:
            return self.multiplier
        g_ = self.gains
        T = self.sample_s
        t = k * self.period_s
        n = engine_rpm * RPM_TO_RAD_S
        d = min(max(delay_s, 0.0), 0.5 * T)
        g = self.torque_map.torque(engine_rpm, throttle_deg) / self.nominal.engine_inertia
        if not math.isnan(self._n_prev):
            # (17): the mean disturbance over the last period, the inputs as they acted
            applied = self._d_prev * self._u_prev2 + (T - self._d_prev) * self._u_prev
            self.disturbance = (n - self._n_prev) / T - self._g_prev * applied / T
        if t + 1e-9 < g_.start_s:
            u = g_.initial_multiplier
        else:
            if math.isnan(self._n0):
                self._n0, self._t0 = n, t
            self.reference = self._n0 + g_.ramp_rpm_s * RPM_TO_RAD_S * (t - self._t0)
            self.error = n - self.reference
            target = self.reference + g_.ramp_rpm_s * RPM_TO_RAD_S * T
            delta = self.disturbance if (g_.compensate and not math.isnan(self.disturbance)) else 0.0
            u = (target - n - g * d * self._u_prev - T * delta) / (g * (T - d)) if g > 0.0 else 1.0
        u = min(max(u, g_.multiplier_min), 1.0)
        self._u_prev2, self._u_prev = self._u_prev, u
        self._n_prev, self._g_prev, self._d_prev = n, g, d
        self.multiplier = u
        return u


class SpeedRegulatorNode(Node):
    """The regulator as the ``ECU`` node: ``Engine_Status`` → ``Spark_Cmd`` every 10 ms, ``ECU_Debug``.

    Every message keeps its DBC cycle whatever T is (the bus contract of the traction loop);
    ``ECU_Debug`` carries :meth:`EngineSpeedRegulator.debug_values` (layout
    ``("traction", "speed-regulator")`` of :mod:`ecu.debug`).
    """

    def __init__(self, network: Network, regulator: EngineSpeedRegulator, *, phase_s: float = 0.002) -> None:
        from ecu.debug import layout, to_raw

        super().__init__(network, "ECU")
        self.regulator = regulator
        self.engine = self.on("Engine_Status")
        self._frame_s = 125.0 / network.bitrate
        self._to_raw = to_raw
        self._source, self._scales = layout("traction", "speed-regulator")
        self.every(regulator.period_s, self._run, phase_s=phase_s, name="speed_loop")
        self.transmit("ECU_Debug", self._debug, phase_s=phase_s + 0.0003)
        self._command = {"SparkTorqueMultiplier": 1.0}

    def _run(self, t_ns: int) -> None:
        if self.engine.last_good_ns is None:
            u = 1.0
        else:
            values = self.engine.values
            sampled = self.engine.last_rx_ns if self.engine.last_rx_ns is not None else t_ns
            delay = (t_ns - sampled) * 1e-9 + 2.0 * self._frame_s
            u = self.regulator.step(values["EngineSpeed"], values["ThrottleAngle"], delay)
        self._command["SparkTorqueMultiplier"] = u
        self.send("Spark_Cmd", self._command)

    def _debug(self, t_ns: int) -> dict[str, float]:
        values = self.regulator.debug_values()
        s = self._scales
        return {"Source": float(self._source), "DebugSurface": self._to_raw(values[0], s[0]),
                "DebugState1": self._to_raw(values[1], s[1]), "DebugState2": self._to_raw(values[2], s[2])}
