"""In-test plant models for the ECU tests, written from the paper's equations.

These are *not* :mod:`plant_emulator` (the ECU must work against a plant it
does not share code with): small, independent models of §3 (48), §4 (57–63)
and §5 with the numbers of ``plant-parameters.md``, seeded sensor noise and the
bus quantization, plus closed-loop harnesses with the ECU's timing (sample,
compute, actuate after a delay).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field

import numpy as np

DEG = math.pi / 180.0


def quantize(value: float, step: float) -> float:
    return round(value / step) * step


# -- electronic throttle (57)-(62), Karnopp friction --------------------------------


@dataclass
class EtcPhysics:
    """Plate-side DV-E5 numbers (plant-parameters.md)."""

    inertia: float = 0.0021
    viscous: float = 0.0088
    torque_constant: float = 0.383
    resistance: float = 1.5
    inductance: float = 1.5e-3
    spring: float = 0.087
    preload: float = 0.396
    coulomb: float = 0.284
    limp_home_deg: float = 11.0
    preload_width_deg: float = 0.2
    """f2 of (60): γ·sat((θ − θ0)/width), a stiff step at the limp-home angle."""
    stop_low_deg: float = 7.0
    stop_high_deg: float = 85.0
    supply_v: float = 12.0
    stick_speed: float = 1e-4
    """|v| below which the Karnopp stick test applies, rad/s."""


class EtcPlant:
    """Plate angle θ (rad), plate speed v (rad/s), motor current i (A).

    ``J·v̇ = K_t·i − K_s·(θ − θ0) − f2(θ) − B·v − friction``, ``L·i̇ = −R·i − K_t·v + u``
    with Karnopp stick-slip (stuck while the net torque is below the Coulomb
    level), inelastic stops, exact exponential steps of the current.
    """

    def __init__(self, physics: EtcPhysics | None = None, angle_deg: float | None = None,
                 substep_s: float = 2e-5) -> None:
        self.p = physics or EtcPhysics()
        self.theta = (self.p.limp_home_deg if angle_deg is None else angle_deg) * DEG
        self.speed = 0.0
        self.current = 0.0
        self.substep = substep_s
        self.decay = math.exp(-substep_s * self.p.resistance / self.p.inductance)

    def _static_torque(self) -> float:
        p = self.p
        dev = (self.theta - p.limp_home_deg * DEG) / (p.preload_width_deg * DEG)
        dev = max(-1.0, min(1.0, dev))
        return (p.torque_constant * self.current - p.spring * (self.theta - p.limp_home_deg * DEG)
                - p.preload * dev)

    def advance(self, voltage: float, duration_s: float) -> None:
        p = self.p
        u = max(-p.supply_v, min(p.supply_v, voltage))
        steps = max(1, round(duration_s / self.substep))
        h = duration_s / steps
        decay = self.decay if abs(h - self.substep) < 1e-12 else math.exp(-h * p.resistance / p.inductance)
        lo, hi = p.stop_low_deg * DEG, p.stop_high_deg * DEG
        for _ in range(steps):
            i_inf = (u - p.torque_constant * self.speed) / p.resistance
            self.current = i_inf + (self.current - i_inf) * decay
            drive = self._static_torque() - p.viscous * self.speed
            v = self.speed
            if abs(v) < p.stick_speed:
                if abs(drive) <= p.coulomb:
                    self.speed = 0.0
                    continue
                acc = (drive - math.copysign(p.coulomb, drive)) / p.inertia
                v_new = acc * h
            else:
                acc = (drive - math.copysign(p.coulomb, v)) / p.inertia
                v_new = v + acc * h
                if v_new * v < 0.0:
                    v_new = 0.0
            theta = self.theta + 0.5 * (v + v_new) * h
            if theta <= lo:
                theta, v_new = lo, max(0.0, v_new)
            elif theta >= hi:
                theta, v_new = hi, min(0.0, v_new)
            self.theta = theta
            self.speed = v_new


@dataclass
class EtcSensors:
    position_sigma_deg: float = 0.01
    current_sigma_a: float = 0.01
    position_step_deg: float = 0.01
    current_step_a: float = 0.001
    seed: int = 1
    rng: np.random.Generator = field(init=False)

    def __post_init__(self) -> None:
        self.rng = np.random.default_rng(self.seed)

    def read(self, plant: EtcPlant) -> tuple[float, float]:
        noise = self.rng.standard_normal(2)
        pos = quantize(plant.theta / DEG + self.position_sigma_deg * noise[0], self.position_step_deg)
        cur = quantize(plant.current + self.current_sigma_a * noise[1], self.current_step_a)
        return pos, cur


@dataclass
class EtcRun:
    t: np.ndarray
    angle_deg: np.ndarray
    setpoint_deg: np.ndarray
    voltage: np.ndarray
    current: np.ndarray
    speed_est: np.ndarray
    speed_true: np.ndarray


def run_etc(controller: Callable[[float, float, float], float], setpoint: Callable[[float], float],
            duration_s: float, *, period_s: float = 1e-3, compute_delay_s: float = 0.5e-3,
            actuation_delay_s: float = 0.25e-3, physics: EtcPhysics | None = None,
            sensors: EtcSensors | None = None, start_deg: float | None = None,
            speed_estimate: Callable[[], float] | None = None) -> EtcRun:
    """Closed loop with the bus timing: sample at k·T, compute after ``compute_delay_s``,
    the voltage acts from k·T + compute + actuation delay until the next one acts."""
    plant = EtcPlant(physics, start_deg)
    sens = sensors or EtcSensors()
    n = round(duration_s / period_s)
    delay = compute_delay_s + actuation_delay_s
    assert delay < period_s
    voltage = 0.0
    out = {k: np.zeros(n) for k in ("t", "a", "r", "u", "i", "v", "w")}
    for k in range(n):
        t = k * period_s
        pos, cur = sens.read(plant)
        ref = setpoint(t)
        new_v = controller(pos, cur, ref)
        plant.advance(voltage, delay)
        voltage = new_v
        plant.advance(voltage, period_s - delay)
        out["t"][k] = t
        out["a"][k] = pos
        out["r"][k] = ref
        out["u"][k] = new_v
        out["i"][k] = cur
        out["v"][k] = speed_estimate() if speed_estimate else math.nan
        out["w"][k] = plant.speed
    return EtcRun(out["t"], out["a"], out["r"], out["u"], out["i"], out["v"], out["w"])


@dataclass
class StepMetrics:
    settle_s: float
    overshoot_deg: float
    steady_error_deg: float
    limit_cycle_deg: float
    """Peak-to-peak of the angle over the last part of the hold (0: at rest)."""


def step_metrics(run: EtcRun, start_s: float, end_s: float, band_deg: float = 0.5,
                 tail_s: float = 0.1) -> StepMetrics:
    """Metrics of the step that starts at ``start_s`` (the setpoint changes there)."""
    sel = (run.t >= start_s) & (run.t < end_s)
    t = run.t[sel] - start_s
    a = run.angle_deg[sel]
    target = float(run.setpoint_deg[sel][-1])
    initial = float(run.angle_deg[run.t < start_s][-1]) if np.any(run.t < start_s) else a[0]
    outside = np.abs(a - target) > band_deg
    last = np.nonzero(outside)[0][-1] + 1 if outside.any() else 0
    settle = float(t[last]) if last < len(t) else math.inf
    direction = math.copysign(1.0, target - initial)
    overshoot = max(0.0, float(np.max((a - target) * direction)))
    tail = a[t >= (end_s - start_s) - tail_s]
    return StepMetrics(settle, overshoot, float(np.max(np.abs(tail - target))),
                       float(tail.max() - tail.min()))


def staircase(times: Sequence[float], values: Sequence[float]) -> Callable[[float], float]:
    def ref(t: float) -> float:
        out = values[0]
        for tt, vv in zip(times, values, strict=True):
            if t >= tt:
                out = vv
        return out
    return ref
