"""Traction control by dynamic spark advance (§3): sliding-mode and DOFSAC controllers.

All three controllers take, once per period (10 ms), the engine speed (rpm),
the throttle angle (deg) and the wheel speeds (km/h), and return the spark
torque multiplier u ∈ [u_min, 1] (1: no intervention):

* :class:`TractionSlidingModeController`: §3.2, the tire force from the
  discrete disturbance estimator (17) on the slow wheel equation (49), the
  periodic switching function of (3) on s = e + ∫λe (50), and the reference
  force above any peak, so that the force is held in a band around the
  unknown maximum (55).
* :class:`DofsacController`: the baseline DOFSAC, a band-pass filtered
  engine-speed derivative against a fixed threshold.
* :class:`OptimalDofsacController`: §3.3, the same with the threshold moved by
  the periodic-switching optimizer (:mod:`ecu.optimizer`) to maximize the
  estimated tire force, with no extra sensor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from ecu.estimators import LowPass
from ecu.nominal import TorqueMap, TractionNominal, engine_torque_map
from ecu.optimizer import PeriodicSwitchingOptimizer

RPM_TO_RAD_S = 2.0 * math.pi / 60.0
KMH_TO_M_S = 1.0 / 3.6


class WheelForceEstimator:
    """Tire force from the discrete disturbance estimator (17) on the wheel equation (49).

    The slow model (49), ``ẇ = −ā2·w + b̄2·F_d + ā3·T_e(w, Θ)·u``, is
    ``ẇ = f + g·u + δ`` with the tire force in the disturbance δ = b̄2·F_d.
    With ``w = n/K_g`` from the measured engine speed and T_e from the ECU's
    torque map, δ̃_k = (w_k − w_{k−1})/T − f_{k−1} − g_{k−1}·u_{k−1} (17) gives
    F̂ = δ̃/b̄2, low-pass filtered (the equivalent-value filter (9)) against the
    driveline shuffle and the speed quantization.

    A torque-map error ΔT biases that estimate by −ā3·ΔT·u/b̄2 (hundreds of
    newtons for a few N·m). The same estimator (17) on the vehicle equation,
    ``V̇ = −(c/m)·V² + F_d/m`` (the undriven wheels), gives an unbiased but
    noisier force; a complementary filter takes the fast part from the wheel
    equation and the slow part from the vehicle equation, and the bias gives
    the torque-map correction used in B̂. Without the undriven wheel speed the
    correction is frozen.

    Parameters
    ----------
    nominal, torque_map
        The ECU's vehicle/engine model and torque map.
    period_s
        T.
    tau_s
        Time constant of the fast (wheel-equation) force filter.
    vehicle_tau_s
        Time constant of the vehicle-equation force filter (and of the wheel
        force compared with it, so that their lags match).
    bias_tau_s
        Time constant of the bias correction.
    """

    def __init__(self, nominal: TractionNominal, torque_map: TorqueMap, period_s: float,
                 tau_s: float = 0.03, vehicle_tau_s: float = 0.1,
                 bias_tau_s: float = 0.1) -> None:
        self.nominal = nominal
        self.torque_map = torque_map
        self.period_s = period_s
        self.a2 = nominal.a2_bar
        self.b2 = nominal.b2_bar
        self.a3 = nominal.a3_bar
        self.gear = nominal.gear_ratio
        self.mass = nominal.mass_kg
        self.drag_per_mass = nominal.drag / nominal.mass_kg
        self.fast = LowPass(tau_s, period_s)
        self.wheel_slow = LowPass(vehicle_tau_s, period_s)
        self.vehicle_slow = LowPass(vehicle_tau_s, period_s)
        self.multiplier_slow = LowPass(vehicle_tau_s, period_s)
        self.bias_filter = LowPass(bias_tau_s, period_s)
        self.reset()

    def reset(self) -> None:
        self._w_prev: float | None = None
        self._v_prev: float | None = None
        self._u_prev = 1.0
        self._torque_prev = 0.0
        self._torque = 0.0
        self.raw = 0.0
        for f in (self.fast, self.wheel_slow, self.vehicle_slow, self.bias_filter):
            f.value = 0.0
        self.multiplier_slow.value = 1.0
        self._steps = 0

    @property
    def force(self) -> float:
        """Tire-force estimate F̂_d, N."""
        return self.fast.value + self.bias_filter.value

    @property
    def vehicle_force(self) -> float:
        """The slower force estimate from the vehicle equation, N."""
        return self.vehicle_slow.value

    @property
    def torque_correction(self) -> float:
        """Torque-map error implied by the bias, N·m (ΔT = −bias·b̄2/(ā3·ū))."""
        u = self.multiplier_slow.value
        return -self.bias_filter.value * self.b2 / (self.a3 * u) if u > 0.05 else 0.0

    def update(self, engine_rpm: float, throttle_deg: float,
               vehicle_speed_m_s: float | None = None) -> float:
        """Take the new sample; return the force estimate (N)."""
        w = engine_rpm * RPM_TO_RAD_S / self.gear
        period = self.period_s
        if self._w_prev is not None:
            known = -self.a2 * self._w_prev + self.a3 * self._torque_prev * self._u_prev
            delta = (w - self._w_prev) / period - known          # (17): δ̃ = b̄2·F̂
            raw = delta / self.b2
            self.raw = raw
            first = self._steps == 0
            if first:
                self.fast.value = self.wheel_slow.value = raw
            else:
                self.fast.update(raw)
                self.wheel_slow.update(raw)
            self.multiplier_slow.update(self._u_prev)
            if vehicle_speed_m_s is not None and self._v_prev is not None:
                v_prev = self._v_prev
                force_v = self.mass * ((vehicle_speed_m_s - v_prev) / period
                                       + self.drag_per_mass * v_prev * v_prev)
                if self.vehicle_slow.value == 0.0 and first:
                    self.vehicle_slow.value = force_v
                else:
                    self.vehicle_slow.update(force_v)
                if self._steps > 5:
                    self.bias_filter.update(self.vehicle_slow.value - self.wheel_slow.value)
            self._steps += 1
        self._w_prev = w
        self._v_prev = vehicle_speed_m_s
        self._torque = self.torque_map.torque(engine_rpm, throttle_deg)
        return self.force

    def applied(self, multiplier: float) -> None:
        """Record the multiplier that acts over the coming period (for the next (17))."""
        self._u_prev = multiplier
        self._torque_prev = self._torque

    @property
    def torque(self) -> float:
        """Engine torque at the latest sample (corrected map, best spark), N·m."""
        return self._torque + self.torque_correction


@dataclass(frozen=True)
class TractionSmcGains:
    """Gains of the §3.2 controller (slip rates in ratio units per second)."""

    reference_ratio: float = 1.4
    """F_d^r = reference_ratio × the largest force estimated lately: above the peak of whatever
    surface the tire is on, without knowing it."""
    reference_min_n: float = 500.0
    peak_memory_s: float = 1.0
    """The remembered largest force decays with this time constant (a μ drop is forgotten)."""
    lam: float = 1.0
    """λ of Λ(e) = λ·e, 1/s, saturated at ``climb_max``: how fast g(t) climbs toward F_d^r."""
    climb_max: float = 5000.0
    """Saturation of Λ(e), N/s: with F_d^r far above the peak ġ = climb_max, which must stay
    below what the slip can deliver beyond the peak (|∂F/∂σ|·M/V), else no sliding."""
    switching_gain: float = 4.0
    """M, rad/s² of wheel acceleration: the slip moves at ±M/V."""
    alpha_ratio: float = 0.2
    """α of Φ(s) = sgn(sin(2π·s/α)) as a fraction of the largest force estimated lately: the
    sampled force must move less than α/2 per period for the discrete sliding (the steep side
    of the curve moves it by ≈ (∂F/∂σ)·M·T/V), and that scales with the surface like F."""
    alpha_min_n: float = 50.0
    beta: float = 1.0
    """β = (B_max/B_min)^½; 1 because the torque map is corrected on line (see
    :class:`WheelForceEstimator`), √1.5 for an uncorrected ±20 % map."""
    delta_a: float = 0.0
    """δ_A, rad/s²: bound on the error of Â."""
    force_tau_s: float = 0.04
    equivalent_tau_s: float = 0.0
    """Extra filter of the force used in Â (0: none; a lagging Â lets the slip drift)."""
    min_speed_m_s: float = 1.0


class TractionSlidingModeController:
    """§3.2 sliding-mode dynamic spark advance.

    Parameters
    ----------
    nominal
        :class:`~ecu.nominal.TractionNominal`.
    period_s
        ECU period (10 ms).
    gains
        :class:`TractionSmcGains`.
    torque_map
        The ECU's torque map (default: :func:`~ecu.nominal.engine_torque_map`).

    Notes
    -----
    With σ = w/V (V the vehicle speed as an equivalent wheel speed, from the
    undriven wheels), the slow model gives σ̇ = (A + B·u)/V (51) with
    A = −ā2·w + b̄2·F + a1·w·V − b1·F·w/V (52), B = ā3·T_e(w, Θ) (53). The law
    is u = B̂⁻¹·[−Â + γ·Φ(s)], Φ(s) = sgn(sin(2π·s/α)),
    γ = β·δ_A + (β − 1)·|Â| + M, s = e + ∫λ·e, e = F̂ − F^r, clipped to [u_min, 1].
    F^r is kept a fixed ratio above the largest force estimated lately, so it is above
    the peak of whatever surface the tire is on: e < 0 always and s = F̂ − g(t) with
    ġ = λ·(F^r − F̂) > 0, the periodic-switching optimizer (1)–(3) acting on the slip,
    which holds F̂ in the band (55) around the unknown maximum. α scales with the force
    (the sampled force must move less than α/2 per period), and the integral is frozen
    while the clipped multiplier cannot move the slip the way Φ asks (anti-windup: a
    torque-limited launch keeps u = 1).
    """

    def __init__(self, nominal: TractionNominal | None = None, period_s: float = 0.01,
                 gains: TractionSmcGains | None = None,
                 torque_map: TorqueMap | None = None) -> None:
        self.nominal = nominal or TractionNominal()
        self.period_s = period_s
        self.gains = gains or TractionSmcGains()
        self.torque_map = torque_map or engine_torque_map(self.nominal)
        g = self.gains
        self.estimator = WheelForceEstimator(self.nominal, self.torque_map, period_s, g.force_tau_s)
        self.slow_force = LowPass(max(g.equivalent_tau_s, 1e-9), period_s)
        self.memory_decay = math.exp(-period_s / g.peak_memory_s)
        self.radius = self.nominal.wheel_radius_m
        self.reset()

    def reset(self) -> None:
        self.estimator.reset()
        g = self.gains
        # climb_rate is replaced every step by λ·(F^r − F̂); the value here only seeds it
        self.switch = PeriodicSwitchingOptimizer(1.0, 1.0, g.alpha_min_n, self.period_s, 0.0)
        self.multiplier = 1.0
        self.surface = 0.0
        self.peak_memory = 0.0
        self.reference = self.gains.reference_min_n
        self.slow_force.value = 0.0
        self._first = True

    @property
    def force_estimate(self) -> float:
        return self.estimator.force

    def step(self, engine_rpm: float, throttle_deg: float, driven_kmh: float,
             undriven_kmh: float) -> float:
        """One period → spark torque multiplier."""
        nom = self.nominal
        g = self.gains
        est = self.estimator
        force = est.update(engine_rpm, throttle_deg, undriven_kmh * KMH_TO_M_S)
        w = engine_rpm * RPM_TO_RAD_S / nom.gear_ratio
        v = max(undriven_kmh * KMH_TO_M_S, g.min_speed_m_s) / self.radius
        if self._first:
            self.slow_force.value = force
            self._first = False
        slow = self.slow_force.update(force)
        b_hat = nom.a3_bar * est.torque
        a_hat = (-nom.a2_bar * w + nom.b2_bar * slow + nom.a1 * w * v
                 - nom.b1 * slow * w / v)
        self.peak_memory = max(force, self.peak_memory * self.memory_decay)
        self.reference = max(g.reference_ratio * self.peak_memory, g.reference_min_n)
        sw = self.switch
        sw.climb_rate = min(max(g.lam * (self.reference - force), 1e-9), g.climb_max)
        sw.set_alpha(max(g.alpha_ratio * self.peak_memory, g.alpha_min_n))
        phi = sw.switching(force)
        self.surface = force - sw.g
        gamma = g.beta * g.delta_a + (g.beta - 1.0) * abs(a_hat) + g.switching_gain
        if b_hat > 1e-6:
            u = (-a_hat + gamma * phi) / b_hat
        else:
            u = 1.0
        if (u >= 1.0 and phi > 0.0) or (u <= nom.multiplier_min and phi < 0.0):
            # anti-windup of ∫λe in (50): the multiplier is at its bound in the direction the
            # switching asks for, so the target g(t) must not climb away from the force
            sw.g -= sw.climb_rate * self.period_s
        u = min(max(u, nom.multiplier_min), 1.0)
        self.multiplier = u
        est.applied(u)
        return u


@dataclass(frozen=True)
class DofsacGains:
    """Baseline DOFSAC: u = 1 − K·max(0, ṅ_f − ρ), ṅ_f the band-pass filtered rpm rate."""

    threshold_rpm_s: float = 2600.0
    """ρ, tuned in advance for a dry launch (the engine acceleration at the dry peak)."""
    gain: float = 4e-4
    """K, per rpm/s."""
    low_hz: float = 0.0
    high_hz: float = 10.0
    """Band-pass corners of the rpm differentiator (plant-parameters suggests 1–10 Hz for the
    shuffle; a low corner above the launch time scale hides a steady spin, so 0 by default)."""


class _RpmRate:
    """Band-pass filtered derivative of the engine speed (a practical differentiator).

    The sampled difference quotient through a first-order low-pass at
    ``high_hz``, minus its own low-pass at ``low_hz`` (a first-order high-pass;
    ``low_hz = 0`` keeps the DC: the steady acceleration of a spin).
    """

    def __init__(self, period_s: float, low_hz: float, high_hz: float) -> None:
        self.period_s = period_s
        self.smooth = LowPass(1.0 / (2 * math.pi * high_hz), period_s)
        self.drift = LowPass(1.0 / (2 * math.pi * low_hz), period_s) if low_hz > 0.0 else None
        self.prev: float | None = None
        self.value = 0.0

    def update(self, rpm: float) -> float:
        if self.prev is None:
            self.prev = rpm
            return 0.0
        rate = (rpm - self.prev) / self.period_s
        self.prev = rpm
        smooth = self.smooth.update(rate)
        self.value = smooth - self.drift.update(smooth) if self.drift is not None else smooth
        return self.value


class DofsacController:
    """Baseline DOFSAC: spark retard in proportion to the filtered rpm rate above a fixed threshold."""

    def __init__(self, nominal: TractionNominal | None = None, period_s: float = 0.01,
                 gains: DofsacGains | None = None) -> None:
        self.nominal = nominal or TractionNominal()
        self.period_s = period_s
        self.gains = gains or DofsacGains()
        self.reset()

    def reset(self) -> None:
        g = self.gains
        self.rate = _RpmRate(self.period_s, g.low_hz, g.high_hz)
        self.threshold = g.threshold_rpm_s
        self.multiplier = 1.0

    @property
    def force_estimate(self) -> float:
        return math.nan

    def law(self, rpm_rate: float) -> float:
        u = 1.0 - self.gains.gain * max(0.0, rpm_rate - self.threshold)
        return min(max(u, self.nominal.multiplier_min), 1.0)

    def step(self, engine_rpm: float, throttle_deg: float, driven_kmh: float,
             undriven_kmh: float) -> float:
        u = self.law(self.rate.update(engine_rpm))
        self.multiplier = u
        return u


@dataclass(frozen=True)
class OptimalDofsacGains:
    """§3.3: the DOFSAC threshold ρ moved by the periodic-switching optimizer."""

    rate_limit: float = 10000.0
    """M: |ρ̇|, rpm/s per second."""
    climb_rate: float = 500.0
    """ġ, N/s."""
    alpha_n: float = 300.0
    threshold_min: float = 0.0
    threshold_max: float = 4000.0
    force_tau_s: float = 0.04


class OptimalDofsacController(DofsacController):
    """Optimal DOFSAC (§3.3): the threshold maximizes the estimated tire force."""

    def __init__(self, nominal: TractionNominal | None = None, period_s: float = 0.01,
                 gains: DofsacGains | None = None, optimizer: OptimalDofsacGains | None = None,
                 torque_map: TorqueMap | None = None) -> None:
        self.optimizer_gains = optimizer or OptimalDofsacGains()
        nominal = nominal or TractionNominal()
        self.torque_map = torque_map or engine_torque_map(nominal)
        super().__init__(nominal, period_s, gains)

    def reset(self) -> None:
        super().reset()
        o = self.optimizer_gains
        self.estimator = WheelForceEstimator(self.nominal, self.torque_map, self.period_s,
                                             o.force_tau_s)
        x0 = min(max(self.gains.threshold_rpm_s, o.threshold_min), o.threshold_max)
        self.optimizer = PeriodicSwitchingOptimizer(o.rate_limit, o.climb_rate, o.alpha_n,
                                                    self.period_s, x0, o.threshold_min,
                                                    o.threshold_max)

    @property
    def force_estimate(self) -> float:
        return self.estimator.force

    def step(self, engine_rpm: float, throttle_deg: float, driven_kmh: float,
             undriven_kmh: float) -> float:
        force = self.estimator.update(engine_rpm, throttle_deg, undriven_kmh * KMH_TO_M_S)
        self.threshold = self.optimizer.step(force)
        u = self.law(self.rate.update(engine_rpm))
        self.multiplier = u
        self.estimator.applied(u)
        return u
