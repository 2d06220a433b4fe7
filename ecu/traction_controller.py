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
from dataclasses import dataclass, replace
from typing import Final

from ecu.estimators import LowPass
from ecu.nominal import TorqueMap, TractionNominal, engine_torque_map
from ecu.optimizer import PeriodicSwitchingOptimizer

RPM_TO_RAD_S: Final = 2.0 * math.pi / 60.0
KMH_TO_M_S: Final = 1.0 / 3.6


class WheelForceEstimator:
    """Tire force from the discrete disturbance estimator (17) on the wheel equation.

    Three estimates of the same force F_d, each (17) on one equation of the
    driveline (48), are blended by complementary filters, each where it is
    best:

    * **shaft** (fast part): the driven-wheel equation ``J_w·ẇ = T_s − r·F_d − B_w·w``
      with the half-shaft torque ``T_s = k_s·Ψ + c_s·(n/K_g − w)``, the twist Ψ
      integrated from the measured engine and driven-wheel speeds (trapezoidal,
      Ψ̇ = n/K_g − w). No torque map and no multiplier timing in it, and only
      the small wheel inertia multiplies a differentiated speed, so it follows a
      surface change or a spin-up within a sample with little noise; but Ψ's
      constant is unknown and its integral drifts.
    * **torque** (middle part): the two-inertia sum of the wheel and engine
      equations, ``J_w·ẇ + K_g²·J_e·ṅ/K_g = K_g·ū·T_e − B_w·w − K_g²·B_e·n/K_g − r·F_d``,
      with T_e from the ECU's map (trapezoidal over the period) and ū the mean
      multiplier over the period (the previous command up to the actuation
      delay, the new one after it). It sets the shaft estimate's offset
      (time constant ``tau_s``), except over periods where the map torque is not
      known well enough: a torque step between samples (a pedal step) or the
      fuel-cut band near the rev limit, where the torque is a steep function of
      rpm; then the offset is held.
    * **vehicle** (slow part): ``m·V̇ = F_d − c·V²`` on the undriven wheels, unbiased
      but noisy; its difference from the blend, filtered (``vehicle_tau_s`` then
      ``bias_tau_s``), removes the bias of a torque-map error, of the unknown
      wheel damping and of the twist drift, and gives the torque-map correction
      used in B̂.

    Without the driven-wheel speed the shaft part is off (w = n/K_g: the slow
    model (49)); without the undriven wheel speed the bias is frozen.

    Parameters
    ----------
    nominal, torque_map
        The ECU's vehicle/engine model and torque map.
    period_s
        T.
    tau_s
        Time constant of the torque-equation offset of the shaft estimate.
    vehicle_tau_s, bias_tau_s
        The two filters of the vehicle-equation bias correction.
    output_tau_s
        Optional low-pass of the published estimate (0: none).
    torque_step_nm
        A map torque change between samples above this (per unit of the map's
        peak torque) stops the torque equation's update for that period.
    rev_margin_rpm
        The torque equation is not used above ``rev_limit_rpm`` minus this.
    """

    def __init__(self, nominal: TractionNominal, torque_map: TorqueMap, period_s: float,
                 tau_s: float = 0.1, vehicle_tau_s: float = 0.1, bias_tau_s: float = 0.1,
                 output_tau_s: float = 0.0, torque_step_share: float = 0.08,
                 rev_margin_rpm: float = 50.0) -> None:
        self.nominal = nominal
        self.torque_map = torque_map
        self.period_s = period_s
        self.gear = nominal.gear_ratio
        self.radius = nominal.wheel_radius_m
        self.mass = nominal.mass_kg
        self.drag_per_mass = nominal.drag / nominal.mass_kg
        self.wheel_inertia = nominal.wheel_inertia
        self.engine_inertia_w = nominal.engine_inertia * nominal.gear_ratio**2
        self.wheel_damping = nominal.wheel_damping
        self.engine_damping_w = nominal.engine_damping * nominal.gear_ratio**2
        self.stiffness = nominal.shaft_stiffness
        self.shaft_damping = nominal.shaft_damping
        self.cut_rpm = nominal.rev_limit_rpm - rev_margin_rpm
        peak = max((max(row) for row in torque_map.table), default=1.0)
        self.torque_step = torque_step_share * max(peak, 1.0)
        self.offset_gain = -math.expm1(-period_s / tau_s)
        self.vehicle_gain = -math.expm1(-period_s / vehicle_tau_s)
        self.bias_gain = -math.expm1(-period_s / bias_tau_s)
        self.output_gain = -math.expm1(-period_s / output_tau_s) if output_tau_s > 0.0 else 1.0
        self.multiplier_slow = LowPass(vehicle_tau_s, period_s)
        self.reset()

    def reset(self) -> None:
        self._we_prev: float | None = None
        self._w_prev: float | None = None
        self._v_prev: float | None = None
        self._rpm_prev = 0.0
        self._torque = 0.0
        self._torque_prev = 0.0
        self._shaft_prev = 0.0
        self._u_now = 1.0
        self._u_mean = 1.0
        self.twist = 0.0
        self.offset = 0.0
        self._offset_ready = False
        self.vehicle_lag = 0.0
        self.bias = 0.0
        self.blend = 0.0
        self.raw = 0.0
        self.torque_force = 0.0
        self.shaft_force = 0.0
        self.trusted = False
        self._force = 0.0
        self.multiplier_slow.value = 1.0

    @property
    def force(self) -> float:
        """Tire-force estimate F̂_d, N."""
        return self._force

    @property
    def unfiltered(self) -> float:
        """The blend plus the vehicle-equation correction (before the output filter), N."""
        return self.blend + self.bias

    @property
    def torque_correction(self) -> float:
        """Torque-map error implied by the bias, N·m (ΔT = bias·r_e/(K_g·ū))."""
        u = self.multiplier_slow.value
        return self.bias * self.radius / (self.gear * u) if u > 0.05 else 0.0

    def update(self, engine_rpm: float, throttle_deg: float,
               vehicle_speed_m_s: float | None = None,
               wheel_speed_m_s: float | None = None) -> float:
        """Take the new samples (engine rpm, throttle, undriven and driven wheel speeds in m/s);
        return the force estimate (N)."""
        period = self.period_s
        we = engine_rpm * RPM_TO_RAD_S / self.gear
        w = wheel_speed_m_s / self.radius if wheel_speed_m_s is not None else we
        torque = self.torque_map.torque(engine_rpm, throttle_deg)
        rel = we - w
        we_prev, w_prev = self._we_prev, self._w_prev
        if we_prev is not None and w_prev is not None:
            r = self.radius
            w_mean = 0.5 * (w + w_prev)
            wheel_accel = (w - w_prev) / period
            known = self.wheel_damping * w_mean + self.wheel_inertia * wheel_accel
            # torque equation (17) on the sum of the wheel and engine equations
            torque_force = (self.gear * self._u_mean * 0.5 * (torque + self._torque_prev) - known
                            - self.engine_damping_w * 0.5 * (we + we_prev)
                            - self.engine_inertia_w * (we - we_prev) / period) / r
            self.torque_force = self.raw = torque_force
            trusted = (-self.torque_step < torque - self._torque_prev < self.torque_step
                       and engine_rpm < self.cut_rpm and self._rpm_prev < self.cut_rpm)
            self.trusted = trusted
            if wheel_speed_m_s is not None:
                # shaft equation (17) on the driven wheel, the twist from the speeds
                self.twist += 0.5 * period * (rel + (we_prev - w_prev))
                shaft = self.stiffness * self.twist + self.shaft_damping * rel
                shaft_force = (0.5 * (shaft + self._shaft_prev) - known) / r
                self._shaft_prev = shaft
            else:
                shaft_force = 0.0
            self.shaft_force = shaft_force
            if not self._offset_ready:
                if trusted:
                    self.offset = torque_force - shaft_force
                    self._offset_ready = True
            elif trusted:
                self.offset += self.offset_gain * (torque_force - shaft_force - self.offset)
            if self._offset_ready:
                blend = self.blend = shaft_force + self.offset
                if vehicle_speed_m_s is not None and self._v_prev is not None:
                    v_prev = self._v_prev
                    force_v = self.mass * ((vehicle_speed_m_s - v_prev) / period
                                           + self.drag_per_mass * v_prev * v_prev)
                    self.vehicle_lag += self.vehicle_gain * (force_v - blend - self.vehicle_lag)
                    self.bias += self.bias_gain * (self.vehicle_lag - self.bias)
                self._force += self.output_gain * (blend + self.bias - self._force)
            self.multiplier_slow.update(self._u_mean)
        else:
            self.twist = 0.0
            self._shaft_prev = self.shaft_damping * rel
        self._we_prev, self._w_prev = we, w
        self._v_prev = vehicle_speed_m_s
        self._rpm_prev = engine_rpm
        self._torque_prev = torque
        self._torque = torque
        return self._force

    def applied(self, multiplier: float, delay_s: float = 0.0) -> None:
        """Record the multiplier computed from the latest samples: it acts from ``delay_s``
        after them (the previous one before), so the coming period's mean ū weighs both."""
        share = min(max(delay_s / self.period_s, 0.0), 1.0)
        self._u_mean = share * self._u_now + (1.0 - share) * multiplier
        self._u_now = multiplier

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
    force_tau_s: float = 0.02
    """Output filter of the force estimate (see :class:`WheelForceEstimator`)."""
    offset_tau_s: float = 0.1
    """Time constant of the torque-equation offset of the shaft estimate."""
    vehicle_tau_s: float = 0.1
    bias_tau_s: float = 0.1
    """The two filters of the vehicle-equation bias correction."""
    equivalent_tau_s: float = 0.0
    """Extra filter of the force used in Â (0: none; a lagging Â lets the slip drift)."""
    min_speed_m_s: float = 1.0
    actuation_delay_s: float = 0.0
    """From the samples to the new multiplier acting at the engine (when the caller does not
    say: the node passes the measured sample age plus the frame times)."""
    stable_slip: float = 0.02
    """Below this traction slip the tire is taken to be on the stable side of its curve."""
    knee_elasticity: float = 0.3
    """Intervene when the force's slope over the last ``slope_slip`` of slip increase is below
    this share of F̂/λ (the curve has bent over: near or past the peak)."""
    slope_slip: float = 0.02
    """The slip rise over which that slope is measured (several times the slip's noise)."""
    spin_slip: float = 0.25
    """Intervene above this slip in any case (a spinning wheel)."""
    reach_exit_drop: float = 0.05
    reach_exit_drop_min_n: float = 150.0
    """The reaching phase (u = u_min) ends once the slip is back at the knee or the force has
    fallen this share (at least ``reach_exit_drop_min_n``, above the estimate's noise) below
    its largest value in the phase: the slip has come back across the peak."""
    release_s: float = 0.2
    release_share: float = 0.8
    release_slip: float = 0.5
    """Stop intervening once, for ``release_share`` of the time (filtered with ``release_s``),
    the law has asked for u ≥ 1 or the slip has stayed below ``release_slip`` × the knee's:
    the engine cannot take the tire past its peak (the torque-limited, no-needless-cut case,
    e.g. after a driveline shuffle carried the slip over the knee once)."""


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
        self.estimator = WheelForceEstimator(self.nominal, self.torque_map, period_s,
                                             g.offset_tau_s, g.vehicle_tau_s, g.bias_tau_s,
                                             g.force_tau_s)
        self.slow_force = LowPass(max(g.equivalent_tau_s, 1e-9), period_s)
        self.memory_decay = math.exp(-period_s / g.peak_memory_s)
        self.radius = self.nominal.wheel_radius_m
        self.full_share = LowPass(g.release_s, period_s)
        self.reset()

    def reset(self) -> None:
        self.estimator.reset()
        self.multiplier = 1.0
        self.surface = 0.0
        self.peak_memory = 0.0
        self.reference = self.gains.reference_min_n
        self.slow_force.value = 0.0
        self._first = True
        self.slip = 0.0
        self._release()

    def _release(self) -> None:
        """Stop intervening (u = 1); re-arm the knee detector and the switching function."""
        g = self.gains
        self.intervening = False
        self.reaching = False
        self.knee_slip = math.inf
        self.reach_peak = 0.0
        self._anchor_slip = math.inf
        self._anchor_force = 0.0
        self.full_share.value = 0.0
        # climb_rate is replaced every step by λ·(F^r − F̂); the value here only seeds it
        self.switch = PeriodicSwitchingOptimizer(1.0, 1.0, g.alpha_min_n, self.period_s, 0.0)

    @property
    def force_estimate(self) -> float:
        return self.estimator.force

    def _past_knee(self, slip: float, force: float) -> bool:
        """Whether the tire has left the stable side of its curve (the force no longer rises
        with the slip as on the linear part), from the estimated force and the measured slip;
        sets :attr:`knee_slip` (where the force stopped rising) when it has."""
        g = self.gains
        anchor = self._anchor_slip
        if slip >= g.spin_slip:
            self.knee_slip = min(anchor, g.spin_slip)
            return True
        if slip <= anchor or slip < g.stable_slip:
            self._anchor_slip, self._anchor_force = slip, force
            return False
        rise = slip - anchor
        if rise < g.slope_slip:
            return False
        slope = (force - self._anchor_force) / rise
        self._anchor_slip, self._anchor_force = slip, force
        if force <= 0.0 or slope < g.knee_elasticity * force / slip:
            self.knee_slip = anchor
            return True
        return False

    def step(self, engine_rpm: float, throttle_deg: float, driven_kmh: float,
             undriven_kmh: float, delay_s: float | None = None) -> float:
        """One period → spark torque multiplier (``delay_s``: sample to actuation, if known)."""
        nom = self.nominal
        g = self.gains
        est = self.estimator
        vehicle = undriven_kmh * KMH_TO_M_S
        wheel = driven_kmh * KMH_TO_M_S
        force = est.update(engine_rpm, throttle_deg, vehicle,
                           wheel if driven_kmh > 0.0 else None)
        w = engine_rpm * RPM_TO_RAD_S / nom.gear_ratio
        v = max(vehicle, g.min_speed_m_s) / self.radius
        if self._first:
            self.slow_force.value = force
            self._first = False
        slow = self.slow_force.update(force)
        self.peak_memory = max(force, self.peak_memory * self.memory_decay)
        self.reference = max(g.reference_ratio * self.peak_memory, g.reference_min_n)
        slip = (wheel - vehicle) / wheel if wheel > vehicle and wheel > g.min_speed_m_s else 0.0
        self.slip = slip
        unfiltered = est.unfiltered
        if self.reaching:
            # reaching: back below the knee, or the force has passed its maximum on the way
            self.reach_peak = max(self.reach_peak, unfiltered)
            drop = max(g.reach_exit_drop * self.reach_peak, g.reach_exit_drop_min_n)
            if slip <= self.knee_slip or unfiltered < self.reach_peak - drop:
                self.reaching = False
                self._anchor_slip, self._anchor_force = slip, unfiltered
                self.switch = PeriodicSwitchingOptimizer(1.0, 1.0, g.alpha_min_n, self.period_s,
                                                         0.0)
        elif (slip >= g.spin_slip if self.intervening else self._past_knee(slip, unfiltered)):
            # past the knee (spinning up): reach back with the whole authority, then slide
            self.intervening = self.reaching = True
            self.reach_peak = unfiltered
        if self.reaching:
            u = nom.multiplier_min
            self.surface = 0.0
        elif self.intervening:
            u = self._law(w, v, slow, force)
            done = u >= 1.0 or slip < g.release_slip * self.knee_slip
            if self.full_share.update(1.0 if done else 0.0) > g.release_share:
                self._release()
        else:
            u = self._idle()
            self.surface = 0.0
        self.multiplier = u
        est.applied(u, g.actuation_delay_s if delay_s is None else delay_s)
        return u

    def _idle(self) -> float:
        """The multiplier while not intervening: full torque."""
        return 1.0

    def _coefficients(self, w: float, v: float, slow: float) -> tuple[float, float]:
        """Â (52) and B̂ (53) of σ̇ = (A + B·u)/V (51) on the slow model (49)."""
        nom = self.nominal
        b_hat = nom.a3_bar * self.estimator.torque
        a_hat = (-nom.a2_bar * w + nom.b2_bar * slow + nom.a1 * w * v
                 - nom.b1 * slow * w / v)
        return a_hat, b_hat

    def _switching(self, force: float, a_hat: float) -> tuple[float, float]:
        """Φ(s) and γ of the law (periodic switching on s = F̂ − g(t), ġ = Λ(e))."""
        g = self.gains
        sw = self.switch
        sw.climb_rate = min(max(g.lam * (self.reference - force), 1e-9), g.climb_max)
        sw.set_alpha(max(g.alpha_ratio * self.peak_memory, g.alpha_min_n))
        phi = sw.switching(force)
        self.surface = force - sw.g
        gamma = g.beta * g.delta_a + (g.beta - 1.0) * abs(a_hat) + g.switching_gain
        return phi, gamma

    def _anti_windup(self, u: float, phi: float) -> None:
        if u >= 1.0 and phi > 0.0:
            # anti-windup of ∫λe in (50): the multiplier is at full torque and the switching
            # asks for more slip, so the target g(t) must not climb away from the force (at
            # u_min it keeps climbing: s leaves the band that asks for less slip; a spin that
            # u_min cannot stop is the reaching phase's business)
            sw = self.switch
            sw.g -= sw.climb_rate * self.period_s

    def _law(self, w: float, v: float, slow: float, force: float) -> float:
        """(51)–(55): u = B̂⁻¹·[−Â + γ·Φ(s)], clipped to [u_min, 1]."""
        a_hat, b_hat = self._coefficients(w, v, slow)
        phi, gamma = self._switching(force, a_hat)
        u = (-a_hat + gamma * phi) / b_hat if b_hat > 1e-6 else 1.0
        self._anti_windup(u, phi)
        return min(max(u, self.nominal.multiplier_min), 1.0)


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
             undriven_kmh: float, delay_s: float | None = None) -> float:
        u = self.law(self.rate.update(engine_rpm))
        self.multiplier = u
        return u


@dataclass(frozen=True)
class OptimalDofsacGains:
    """§3.3: the DOFSAC threshold ρ set by the §3.2 sliding-mode law on the loop (56)."""

    switching_gain: float = 4.0
    """M of the law, rad/s² of wheel acceleration (as :attr:`TractionSmcGains.switching_gain`)."""
    lam: float = 1.0
    """λ of Λ(e) (as :attr:`TractionSmcGains.lam`)."""
    threshold_min: float = -2000.0
    """ρ may go below 0 (a cut without engine acceleration: at u = 1 + K·ρ ≤ u_min the whole
    authority)."""
    threshold_max: float = 4000.0
    force_tau_s: float = 0.04
    """Output filter of the force estimate (:class:`WheelForceEstimator`)."""
    actuation_delay_s: float = 0.0
    """Sample to actuation when the caller does not say (see :class:`TractionSmcGains`)."""


class _ThresholdLaw(TractionSlidingModeController):
    """(56): the §3.2 law with the DOFSAC in the loop, its output the set point ρ̃ = 1 + K·ρ.

    With u = ρ̃ − K·ṅ_f and ṅ_f ≈ c·ẇ (c = K_g·60/2π rpm/s per rad/s²), the slow wheel
    equation (49) becomes ẇ = (−ā2·w + b̄2·F_d + ā3·T_e·ρ̃)/D, D = 1 + ā3·T_e·K·c: the
    coefficients â2, b̂2, â3 of (56) are ā2/D, b̄2/D, ā3/D, and the law
    ρ̃ = B̂⁻¹·[−Â + γ·Φ(s)] follows. While not intervening ρ is the fixed threshold.
    """

    def __init__(self, dofsac: DofsacController, nominal: TractionNominal, period_s: float,
                 gains: TractionSmcGains, torque_map: TorqueMap, rho_min: float,
                 rho_max: float) -> None:
        self.dofsac = dofsac
        self.rho_min, self.rho_max = rho_min, rho_max
        self.rate_per_accel = nominal.gear_ratio * 60.0 / (2.0 * math.pi)
        super().__init__(nominal, period_s, gains, torque_map)

    def _idle(self) -> float:
        dofsac = self.dofsac
        dofsac.threshold = dofsac.gains.threshold_rpm_s
        return dofsac.law(dofsac.rate.value)

    def _law(self, w: float, v: float, slow: float, force: float) -> float:
        nom = self.nominal
        dofsac = self.dofsac
        k = dofsac.gains.gain
        b = nom.a3_bar * self.estimator.torque
        d = 1.0 + b * k * self.rate_per_accel
        b_hat = b / d
        a_hat = ((-nom.a2_bar * w + nom.b2_bar * slow) / d + nom.a1 * w * v
                 - nom.b1 * slow * w / v)
        phi, gamma = self._switching(force, a_hat)
        set_point = (-a_hat + gamma * phi) / b_hat if b_hat > 1e-6 else 1.0
        dofsac.threshold = min(max((set_point - 1.0) / k, self.rho_min), self.rho_max)
        u = dofsac.law(dofsac.rate.value)
        self._anti_windup(u, phi)
        return u


class OptimalDofsacController(DofsacController):
    """Optimal DOFSAC (§3.3): the threshold set by a sliding-mode law that maximizes the
    estimated tire force (56), with no sensor beyond the SMC's.

    The same supervision as :class:`TractionSlidingModeController` (the fixed threshold
    until the tire passes its knee, a reaching phase at u_min, then the law on ρ).
    """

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
        outer = replace(TractionSmcGains(), switching_gain=o.switching_gain, lam=o.lam,
                        force_tau_s=o.force_tau_s, actuation_delay_s=o.actuation_delay_s)
        self.outer = _ThresholdLaw(self, self.nominal, self.period_s, outer, self.torque_map,
                                   o.threshold_min, o.threshold_max)

    @property
    def estimator(self) -> WheelForceEstimator:
        return self.outer.estimator

    @property
    def force_estimate(self) -> float:
        return self.outer.estimator.force

    def step(self, engine_rpm: float, throttle_deg: float, driven_kmh: float,
             undriven_kmh: float, delay_s: float | None = None) -> float:
        self.rate.update(engine_rpm)
        u = self.outer.step(engine_rpm, throttle_deg, driven_kmh, undriven_kmh, delay_s)
        if self.outer.reaching:
            self.threshold = self.optimizer_gains.threshold_min
        self.multiplier = u
        return u
