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

from canhil.codec import Network, Reception
from canhil.node import Node
from ecu.nominal import TorqueMap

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
    angle_true_deg: np.ndarray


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
    out = {k: np.zeros(n) for k in ("t", "a", "r", "u", "i", "v", "w", "x")}
    for k in range(n):
        t = k * period_s
        pos, cur = sens.read(plant)
        out["x"][k] = plant.theta / DEG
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
    return EtcRun(out["t"], out["a"], out["r"], out["u"], out["i"], out["v"], out["w"], out["x"])


@dataclass
class StepMetrics:
    settle_s: float
    overshoot_deg: float
    steady_error_deg: float
    limit_cycle_deg: float
    """Peak-to-peak of the angle over the last part of the hold (0: at rest)."""


def step_metrics(run: EtcRun, start_s: float, end_s: float, band_deg: float = 0.5,
                 tail_s: float = 0.1) -> StepMetrics:
    """Metrics of the step that starts at ``start_s`` (the setpoint changes there), on the
    true plate angle: settle time into ±band, overshoot, |mean error| and peak-to-peak over
    the last ``tail_s``."""
    sel = (run.t >= start_s) & (run.t < end_s)
    t = run.t[sel] - start_s
    a = run.angle_true_deg[sel]
    target = float(run.setpoint_deg[sel][-1])
    initial = float(run.angle_true_deg[run.t < start_s][-1]) if np.any(run.t < start_s) else a[0]
    outside = np.abs(a - target) > band_deg
    last = np.nonzero(outside)[0][-1] + 1 if outside.any() else 0
    settle = float(t[last]) if last < len(t) else math.inf
    direction = math.copysign(1.0, target - initial)
    overshoot = max(0.0, float(np.max((a - target) * direction)))
    tail = a[t >= (end_s - start_s) - tail_s]
    return StepMetrics(settle, overshoot, float(abs(np.mean(tail) - target)),
                       float(tail.max() - tail.min()))


def staircase(times: Sequence[float], values: Sequence[float]) -> Callable[[float], float]:
    def ref(t: float) -> float:
        out = values[0]
        for tt, vv in zip(times, values, strict=True):
            if t >= tt:
                out = vv
        return out
    return ref


# -- pneumatic throttle actuator (§5) -----------------------------------------------


@dataclass
class PtaPhysics:
    """Two second-order models switched by the valves (plant-parameters.md, all [G]),
    deliberately a little off the ECU's nominal ones."""

    vacuum_wn: float = 9.5
    vacuum_zeta: float = 0.85
    vacuum_target_deg: float = 85.0
    vent_wn: float = 13.5
    vent_zeta: float = 1.05
    vent_target_deg: float = 7.0
    leak_rate: float = 0.4
    """Angle drift toward closed while holding, deg/s."""
    min_deg: float = 7.0
    max_deg: float = 85.0


class PtaPlant:
    def __init__(self, physics: PtaPhysics | None = None, angle_deg: float = 7.0) -> None:
        self.p = physics or PtaPhysics()
        self.angle = angle_deg
        self.rate = 0.0

    def advance(self, valve: str, duration_s: float, substep_s: float = 5e-4) -> None:
        p = self.p
        steps = max(1, round(duration_s / substep_s))
        h = duration_s / steps
        for _ in range(steps):
            if valve == "VACUUM":
                acc = -2 * p.vacuum_zeta * p.vacuum_wn * self.rate + p.vacuum_wn**2 * (
                    p.vacuum_target_deg - self.angle)
            elif valve == "VENT":
                acc = -2 * p.vent_zeta * p.vent_wn * self.rate + p.vent_wn**2 * (
                    p.vent_target_deg - self.angle)
            else:
                acc = -2 * p.vacuum_zeta * p.vacuum_wn * (self.rate + p.leak_rate)
            self.rate += acc * h
            self.angle += self.rate * h
            if self.angle <= p.min_deg:
                self.angle, self.rate = p.min_deg, max(0.0, self.rate)
            elif self.angle >= p.max_deg:
                self.angle, self.rate = p.max_deg, min(0.0, self.rate)


def run_pta(controller: Callable[[float, float], str], setpoint: Callable[[float], float],
            duration_s: float, *, period_s: float = 0.01, sigma_deg: float = 0.2,
            seed: int = 3, physics: PtaPhysics | None = None, start_deg: float = 7.0,
            rate_estimate: Callable[[], float] | None = None) -> dict[str, np.ndarray]:
    plant = PtaPlant(physics, start_deg)
    rng = np.random.default_rng(seed)
    n = round(duration_s / period_s)
    out = {k: np.zeros(n) for k in ("t", "angle", "measured", "setpoint", "rate", "rate_est")}
    valves = []
    delay = 0.3e-3
    valve = "VENT"
    for k in range(n):
        t = k * period_s
        meas = quantize(plant.angle + sigma_deg * rng.standard_normal(), 0.01)
        ref = setpoint(t)
        out["t"][k] = t
        out["angle"][k] = plant.angle
        out["rate"][k] = plant.rate
        new_valve = controller(meas, ref)
        out["measured"][k] = meas
        out["setpoint"][k] = ref
        out["rate_est"][k] = rate_estimate() if rate_estimate else math.nan
        plant.advance(valve, delay)
        valve = new_valve
        plant.advance(valve, period_s - delay)
        valves.append(valve)
    out["valve"] = np.array(valves)
    return out


# -- traction (48): vehicle, wheel, compliant driveline, engine ---------------------


BURCKHARDT = {
    "dry": (1.2801, 23.99, 0.52),
    "wet": (0.857, 33.822, 0.347),
    "snow": (0.1946, 94.129, 0.0646),
    "ice": (0.05, 306.39, 0.0),
}


def friction_coefficient(surface: str, slip: float) -> float:
    c1, c2, c3 = BURCKHARDT[surface]
    lam = abs(slip)
    return math.copysign(c1 * (1.0 - math.exp(-c2 * lam)) - c3 * lam, slip)


def peak_coefficient(surface: str) -> float:
    return max(friction_coefficient(surface, s) for s in np.linspace(0.001, 1.0, 4000))


@dataclass
class TractionPhysics:
    mass: float = 1450.0
    radius: float = 0.30
    wheel_inertia: float = 2.0
    drag: float = 0.40
    normal_load: float = 8500.0
    shaft_stiffness: float = 4600.0
    shaft_damping: float = 46.0
    gear: float = 12.0
    engine_inertia: float = 0.14
    engine_damping: float = 0.01
    torque_scale: float = 1.0
    """Scales the in-test engine map (not the ECU's: a deliberate model error)."""
    multiplier_min: float = 0.6


def engine_torque(physics: TractionPhysics, n_rad_s: float, throttle_deg: float) -> float:
    """A smooth static map: full-load curve × throttle opening (≈ 160 N·m × torque_scale)."""
    rpm = max(n_rad_s * 60 / (2 * math.pi), 600.0)
    full = 120.0 + 0.02 * rpm - 2.5e-6 * rpm * rpm
    opening = 1.0 - math.exp(-max(throttle_deg, 0.0) / 12.0)
    return physics.torque_scale * full * opening


def calibrated_map(physics: TractionPhysics, gain: float = 0.92, offset: float = 4.0) -> TorqueMap:
    """The ECU's torque map for the in-test engine, with a calibration error (gain, offset)."""
    return TorqueMap.from_function(
        lambda rpm, deg: gain * engine_torque(physics, rpm * 2 * math.pi / 60, deg) + offset)


class TractionPlant:
    """(48): ``m·v̇ = F − c·v²``; ``J_w·ẇ = T_s − r·F``; ``Ψ̇ = n/K_g − w``;
    ``J_e·ṅ = T_e·u − T_s/K_g − B_e·n`` with ``T_s = K·Ψ + D·(n/K_g − w)`` and
    ``F = N·μ(λ)``, λ = (w·r − v)/max(w·r, v)."""

    def __init__(self, physics: TractionPhysics | None = None, speed_m_s: float = 2.0) -> None:
        self.p = physics or TractionPhysics()
        self.v = speed_m_s
        self.w = speed_m_s / self.p.radius
        self.twist = 0.0
        self.n = self.w * self.p.gear
        self.force = 0.0
        self.slip = 0.0

    def advance(self, multiplier: float, throttle_deg: float, surface: str, duration_s: float,
                substep_s: float = 1e-4) -> None:
        p = self.p
        u = min(max(multiplier, p.multiplier_min), 1.0)
        steps = max(1, round(duration_s / substep_s))
        h = duration_s / steps
        for _ in range(steps):
            ground = self.w * p.radius
            slip = (ground - self.v) / max(ground, self.v, 0.5)
            force = p.normal_load * friction_coefficient(surface, slip)
            rel = self.n / p.gear - self.w
            shaft = p.shaft_stiffness * self.twist + p.shaft_damping * rel
            te = engine_torque(p, self.n, throttle_deg) * u
            self.v += h * (force - p.drag * self.v * self.v) / p.mass
            self.w += h * (shaft - p.radius * force) / p.wheel_inertia
            self.twist += h * rel
            self.n += h * (te - shaft / p.gear - p.engine_damping * self.n) / p.engine_inertia
            self.force, self.slip = force, slip


def run_traction(controller: Callable[[float, float, float, float], float],
                 surface: Callable[[float], str], throttle: Callable[[float], float],
                 duration_s: float, *, period_s: float = 0.01, physics: TractionPhysics | None = None,
                 seed: int = 5, force_estimate: Callable[[], float] | None = None,
                 speed_m_s: float = 2.0) -> dict[str, np.ndarray]:
    """Closed loop: controller(engine_rpm, throttle_deg, driven_kmh, undriven_kmh) → multiplier."""
    plant = TractionPlant(physics, speed_m_s)
    rng = np.random.default_rng(seed)
    n = round(duration_s / period_s)
    keys = ("t", "force", "peak", "slip", "u", "rpm", "v", "force_est")
    out = {k: np.zeros(n) for k in keys}
    u = 1.0
    for k in range(n):
        t = k * period_s
        surf = surface(t)
        rpm = quantize(plant.n * 60 / (2 * math.pi) + 2.0 * rng.standard_normal(), 0.25)
        driven = quantize(plant.w * plant.p.radius * 3.6, 0.01)
        undriven = quantize(plant.v * 3.6, 0.01)
        th = throttle(t)
        out["t"][k] = t
        out["force"][k] = plant.force
        out["peak"][k] = plant.p.normal_load * peak_coefficient_cached(surf)
        out["slip"][k] = plant.slip
        out["rpm"][k] = rpm
        out["v"][k] = plant.v
        new_u = controller(rpm, quantize(th, 0.01), driven, undriven)
        out["u"][k] = new_u
        out["force_est"][k] = force_estimate() if force_estimate else math.nan
        plant.advance(u, th, surf, 0.3e-3)
        u = new_u
        plant.advance(u, th, surf, period_s - 0.3e-3)
    return out


_PEAKS: dict[str, float] = {}


def peak_coefficient_cached(surface: str) -> float:
    if surface not in _PEAKS:
        _PEAKS[surface] = peak_coefficient(surface)
    return _PEAKS[surface]


# -- small bus nodes for the node tests ----------------------------------------------


class EtcTestPlantNode(Node):
    """The in-test throttle model as a ``PLANT`` node: ``ETC_Cmd`` held from its arrival,
    ``ETC_Sensor`` sampled every 1 ms (both position sensors, the current)."""

    def __init__(self, network: Network, physics: EtcPhysics | None = None,
                 sensors: EtcSensors | None = None, start_deg: float | None = None) -> None:
        super().__init__(network, "PLANT")
        self.plant = EtcPlant(physics, start_deg)
        self.sensors = sensors or EtcSensors(0.02, 0.01)
        self.voltage = 0.0
        self.t_ns = 0
        self.commands = 0
        self.on("ETC_Cmd", self._command)
        self.transmit("ETC_Sensor", self._sample)

    def _advance(self, t_ns: int) -> None:
        if t_ns > self.t_ns:
            self.plant.advance(self.voltage, (t_ns - self.t_ns) * 1e-9)
            self.t_ns = t_ns

    def _command(self, t_ns: int, reception: Reception) -> None:
        if reception.ok:
            self._advance(t_ns)
            self.voltage = float(reception.values["MotorVoltage"])
            self.commands += 1

    def _sample(self, t_ns: int) -> dict[str, float]:
        self._advance(t_ns)
        pos, cur = self.sensors.read(self.plant)
        return {"ThrottlePosition": pos, "ThrottleSensor2": 4.5 - 0.04 * pos, "MotorCurrent": cur}


class DriverNode(Node):
    """Sends ``Driver_Cmd`` every 10 ms with ``setpoint(t)``."""

    def __init__(self, network: Network, setpoint: Callable[[float], float]) -> None:
        super().__init__(network, "TESTER")
        self.setpoint = setpoint
        self.transmit("Driver_Cmd", lambda t_ns: {"ThrottleSetpoint": self.setpoint(t_ns * 1e-9),
                                                  "PedalPosition": 0.0}, phase_s=0.0001)
