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


class VehicleSlope:
    """Exponentially weighted least-squares line through the vehicle-speed samples (§2.2).

    The slope is the acceleration V̇ of the vehicle equation m·V̇ = F_d − c·V², the
    minimum-variance estimate for a force that is constant over the memory ``tau_s``;
    :meth:`restart` forgets everything (an expanding window from there: after n samples
    the slope's noise is σ_V·(12/n³)^½/T). Times are kept relative to the latest sample,
    so the sums stay bounded.
    """

    def __init__(self, period_s: float, tau_s: float) -> None:
        self.period_s = period_s
        self.decay = math.exp(-period_s / tau_s) if tau_s > 0.0 else 1.0
        self.restart()

    def restart(self) -> None:
        self.s0 = 0.0
        self.s1 = 0.0
        self.s2 = 0.0
        self.sv = 0.0
        self.stv = 0.0
        self.count = 0

    def update(self, v: float) -> None:
        """Take a sample one period after the previous one."""
        t, q = self.period_s, self.decay
        s0, s1 = self.s0, self.s1
        # shift the time origin to the new sample (the old ones are at −T and earlier)
        self.s2 = q * (self.s2 - 2.0 * t * s1 + t * t * s0)
        self.s1 = q * (s1 - t * s0)
        self.stv = q * (self.stv - t * self.sv)
        self.s0 = q * s0 + 1.0
        self.sv = q * self.sv + v
        self.count += 1

    @property
    def slope(self) -> float:
        """V̇ of the fitted line (0 with fewer than 3 samples)."""
        den = self.s0 * self.s2 - self.s1 * self.s1
        if self.count < 3 or den <= 0.0:
            return 0.0
        return (self.s0 * self.stv - self.s1 * self.sv) / den

    @property
    def value(self) -> float:
        """V of the fitted line at the latest sample."""
        return (self.sv - self.slope * self.s1) / self.s0 if self.s0 > 0.0 else 0.0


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

    **Hold** (the torque equation not trusted: the fuel-cut band at the rev limit, where the
    ECU's closed-throttle torque differs from the engine's by 43 N·m at torque scale 6, or a
    pedal step): the twist drifts with a radius error (≈ 50 kN/s at the rev limit for 3 %)
    and the map is unknown, so the estimate is the vehicle equation alone, through the
    exponentially weighted line fit of the undriven-wheel speed (:class:`VehicleSlope`), the
    minimum-variance estimate of a constant force. The fit restarts where the force has just
    changed: at a spin-up (the controller's reaching phase) or, while held, at a step of the
    shaft-equation force. Its error is the mass and drag error of the box (a car 25 % heavier
    than the ECU's reads 20 % low) plus σ_V·(12/(n(n²−1)))^½·m/T after n samples. After the
    hold the vehicle bias of before it is restored and the offset restarts from the torque
    equation.

    While the wheel is faster than the car (traction slip > 0) the tire drives it: the
    published estimate is clipped at 0, and a hold that starts below 0 starts at 0 (right
    after a μ drop the routes can briefly say otherwise).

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
    drift_tau_s
        Time constant of the type-2 offset loop (offset and a drift per rad of wheel angle,
        so the twist drift of a radius error, ∝ w, is followed without lag); 0: the
        first-order offset of ``tau_s``.
    vehicle_weight
        Share of the vehicle-equation correction in the estimate and in B̂ while the torque
        equation is trusted.
    min_wheel_speed_rad_s
        Floor of w in the drift loop's gain.
    hold_untrusted
        Hold the blend while the torque equation is not trusted, the vehicle correction then
        carrying the estimate with weight 1; back in the trusted range the offset restarts
        from the torque equation.
    inertia_uncertainty, inertia_trust_share
        When the first is > 0, the torque equation is also distrusted while that share of
        its inertial term exceeds ``inertia_trust_share`` of the force (a spin-up).
    hold_follow_s
        For this long after a hold starts, the blend still follows the twist (with the
        learned drift) before it is frozen.
    hold_tau_s, hold_restore_bias, hold_fit_tau_s, hold_fit_min, hold_jump_n, hold_scale
        The hold (see :class:`TractionSmcGains` of the same names).
    box_fusion, route_range, mass_max, ratio_memory_s, ratio_min_n, ratio_prior_n, hold_mass_share
        The fusion with the tolerance box (:meth:`_fuse`): ``route_range`` the range of the
        engine's torque over its radius (each over the ECU's), ``mass_max`` the largest mass over
        the ECU's; the rest as in :class:`TractionSmcGains`.
    """

    def __init__(self, nominal: TractionNominal, torque_map: TorqueMap, period_s: float,
                 tau_s: float = 0.1, vehicle_tau_s: float = 0.1, bias_tau_s: float = 0.1,
                 output_tau_s: float = 0.0, torque_step_share: float = 0.08,
                 rev_margin_rpm: float = 50.0, drift_tau_s: float = 0.0,
                 vehicle_weight: float = 1.0, min_wheel_speed_rad_s: float = 5.0,
                 hold_untrusted: bool = False, inertia_uncertainty: float = 0.0,
                 inertia_trust_share: float = 0.1, hold_follow_s: float = 0.0,
                 hold_tau_s: float = 0.0, hold_restore_bias: bool = False,
                 hold_fit_tau_s: float = 0.0, hold_fit_min: int = 5,
                 hold_jump_n: float = 0.0, hold_scale: bool = False,
                 box_fusion: bool = False, route_range: tuple[float, float] = (1.0, 1.0),
                 mass_max: float = 1.0, ratio_memory_s: float = 1.0,
                 ratio_min_n: float = 1000.0, ratio_prior_n: float = 10.0,
                 hold_mass_share: float = 1.0) -> None:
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
        # type-2 offset loop: e'' + (2/τ_d)·e' + (1/τ_d²)·e = 0 for a drift rate ∝ w
        self.drift_tau_s = drift_tau_s
        self.drift_p = 2.0 * period_s / drift_tau_s if drift_tau_s > 0.0 else 0.0
        self.drift_i = period_s / drift_tau_s**2 if drift_tau_s > 0.0 else 0.0
        self.min_wheel_speed = min_wheel_speed_rad_s
        self.vehicle_weight = vehicle_weight
        self.hold_untrusted = hold_untrusted
        self.inertia_uncertainty = inertia_uncertainty
        self.spin_inertia_uncertainty = 0.0
        self.held_unfiltered = False
        """See :attr:`unfiltered` (set by the controller from its gains)."""
        self.spinning = False
        self.inertia_trust_share = inertia_trust_share
        self.hold_follow_s = hold_follow_s
        self.clamp_traction = True
        self.vehicle_gain = -math.expm1(-period_s / vehicle_tau_s)
        self.hold_gain = -math.expm1(-period_s / hold_tau_s) if hold_tau_s > 0.0 else 0.0
        self.hold_restore_bias = hold_restore_bias
        self.hold_fit = VehicleSlope(period_s, hold_fit_tau_s) if hold_fit_tau_s > 0.0 else None
        self.hold_recent_s = 0.2
        self.hold_fit_min = hold_fit_min
        self.hold_jump_n = hold_jump_n
        self.hold_scale = hold_scale
        self.bias_gain = -math.expm1(-period_s / bias_tau_s)
        self.box_fusion = box_fusion
        self.route_log_lo = math.log(route_range[0])
        self.route_log_hi = math.log(route_range[1])
        self.mass_log_max = math.log(mass_max)
        self.ratio_decay = math.exp(-period_s / ratio_memory_s)
        self.ratio_min_n = ratio_min_n
        self.ratio_prior_n = ratio_prior_n
        self.hold_mass_share = hold_mass_share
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
        self.drift = 0.0
        self.holding = False
        self.held_s = 0.0
        self._bias_saved = 0.0
        self._lag_saved = 0.0
        self._hold_ratio = 1.0
        self._ratios = [1.0, 1.0, 1.0]
        self._offset_ready = False
        self.vehicle_lag = 0.0
        self.bias = 0.0
        self.blend = 0.0
        self.raw = 0.0
        self.torque_force = 0.0
        self.shaft_force = 0.0
        self._shaft_force_prev = 0.0
        self.trusted = False
        self._force = 0.0
        self._target = 0.0
        self._correction = 0.0
        self.multiplier_slow.value = 1.0
        # the ratio of the vehicle route to the torque route, as a least-squares fit of
        # F_V = ρ·F_T over the trusted samples, starting from a prior of ratio_prior_n samples of
        # ratio_min_n at the box's central ratio
        centre = 0.5 * (self.route_log_lo + self.route_log_hi) - 0.5 * self.mass_log_max
        self._s_tt = self.ratio_prior_n * self.ratio_min_n**2
        self._s_vt = math.exp(centre) * self._s_tt
        self.route_scale = 1.0
        self.mass_scale = 1.0
        self._fuse()

    @property
    def force(self) -> float:
        """Tire-force estimate F̂_d, N."""
        return self._force

    @property
    def unfiltered(self) -> float:
        """The estimate before the output filter, N: the blend plus the vehicle-equation
        correction, and in a hold (with ``held_unfiltered``) what the output filter follows there
        (the line fit), not the held blend (on ice at the rev limit the blend read ≈ 3.9 kN for the
        true 440 N, so a controller comparing it saw no grip return on dry)."""
        if self.holding and self.held_unfiltered:
            return self._target
        return self.blend + self.vehicle_weight * self.bias

    @property
    def torque_correction(self) -> float:
        """Torque-map error implied by the applied bias, N·m (ΔT = w_v·bias·r_e/(K_g·ū))."""
        u = self.multiplier_slow.value
        correction = self._correction if self.box_fusion else self.vehicle_weight * self.bias
        return correction * self.radius / (self.gear * u) if u > 0.05 else 0.0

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
            if (self.spin_inertia_uncertainty > 0.0 and self.spinning and we > we_prev
                    and self.spin_inertia_uncertainty * self.engine_inertia_w * (we - we_prev) / (period * r)
                    > self.inertia_trust_share * max(abs(self._force), 200.0)):
                # the controller's reaching phase and the engine still accelerating (a wheel
                # spinning up that u_min cannot stop: ice): the inertia's spread alone makes the
                # torque equation wrong by more than the trusted share of the force
                trusted = False
            if self.inertia_uncertainty > 0.0:
                # a strong engine acceleration (a spin-up): the inertia's spread alone makes
                # the torque equation wrong by more than the trusted share of the force
                inertial = self.engine_inertia_w * abs(we - we_prev) / (period * r)
                trusted = trusted and (self.inertia_uncertainty * inertial
                                       <= self.inertia_trust_share * max(abs(self._force), 200.0))
            self.trusted = trusted
            if wheel_speed_m_s is not None:
                # shaft equation (17) on the driven wheel, the twist from the speeds
                self.twist += 0.5 * period * (rel + (we_prev - w_prev))
                shaft = self.stiffness * self.twist + self.shaft_damping * rel
                shaft_force = (0.5 * (shaft + self._shaft_prev) - known) / r
                self._shaft_prev = shaft
            else:
                shaft_force = 0.0
            self._shaft_force_prev = self.shaft_force
            self.shaft_force = shaft_force
            if not self._offset_ready:
                if trusted:
                    self.offset = torque_force - shaft_force
                    self._offset_ready = True
            elif self.hold_untrusted and not trusted:
                # neither the torque equation (fuel cut, pedal step) nor the twist (its drift
                # grows with the speed of a spinning wheel) can be relied on: hold the blend,
                # and let the vehicle equation's correction (weight 1 meanwhile) carry the force
                if self.held_s < self.hold_follow_s:
                    # at first the twist still follows a change of the force (its drift,
                    # compensated as learned, stays small over a short time)
                    self.offset += period * self.drift * w_mean
                else:
                    self.offset = self.blend - shaft_force
                if not self.holding:
                    self._bias_saved = self.bias
                    self._lag_saved = self.vehicle_lag
                    if self.hold_fit is None or self.hold_fit.count * period > self.hold_recent_s:
                        self._save_ratio()
                    if self.hold_fit is not None and self.hold_fit.count * period > self.hold_recent_s:
                        self.hold_fit.restart()
                elif (self.hold_fit is not None and self.hold_jump_n > 0.0
                      and abs(shaft_force - self._shaft_force_prev - period * self.drift * w_mean)
                      > self.hold_jump_n):
                    # the shaft equation sees a step of the force within a sample (a surface
                    # change while held): the line fit restarts there
                    self.hold_fit.restart()
                if (not self.holding and self.clamp_traction and self.blend < 0.0
                        and wheel_speed_m_s is not None and vehicle_speed_m_s is not None
                        and wheel_speed_m_s > vehicle_speed_m_s):
                    # entering a hold with the wheel faster than the car (it drives it): F_d >= 0
                    self.offset -= self.blend
                self.holding = True
                self.held_s += period
            elif self.drift_tau_s > 0.0:
                if self.holding and trusted:
                    # back from a hold: restart from the torque equation (as at the start)
                    if self.hold_restore_bias:
                        self.bias = self._bias_saved
                        self.vehicle_lag = self._lag_saved
                    self.offset = torque_force - shaft_force - self.vehicle_weight * self.bias
                    self.holding = False
                    self.held_s = 0.0
                # the twist integrates n/K_g − w with the ECU's radius: a radius error makes it
                # drift at a rate ∝ w, which the offset follows with zero lag (type 2)
                self.offset += period * self.drift * w_mean
                if trusted:
                    err = torque_force - shaft_force - self.offset
                    self.offset += self.drift_p * err
                    self.drift += self.drift_i * err / max(w_mean, self.min_wheel_speed)
            elif trusted:
                self.offset += self.offset_gain * (torque_force - shaft_force - self.offset)
            if self._offset_ready:
                blend = self.blend = shaft_force + self.offset
                if vehicle_speed_m_s is not None and self._v_prev is not None:
                    v_prev = self._v_prev
                    force_v = self.mass * ((vehicle_speed_m_s - v_prev) / period
                                           + self.drag_per_mass * v_prev * v_prev)
                    if self.holding and self.hold_gain > 0.0:
                        self.vehicle_lag += self.hold_gain * (force_v - blend - self.vehicle_lag)
                        self.bias += self.hold_gain * (self.vehicle_lag - self.bias)
                    else:
                        self.vehicle_lag += self.vehicle_gain * (force_v - blend - self.vehicle_lag)
                        self.bias += self.bias_gain * (self.vehicle_lag - self.bias)
                    if self.box_fusion and trusted and not self.holding and blend > self.ratio_min_n:
                        decay = self.ratio_decay
                        self._s_tt = decay * self._s_tt + blend * blend
                        self._s_vt = decay * self._s_vt + force_v * blend
                        self._fuse()
                weight = 1.0 if self.holding else self.vehicle_weight
                target = blend + weight * self.bias
                if self.box_fusion:
                    target *= self.mass_scale if self.holding else self.route_scale
                    self._correction = target - blend
                if not self.holding:
                    # the published estimate over the vehicle route (its mass and drag error as
                    # the trusted torque route sees it), three periods old (before a step)
                    vehicle_route = blend + self.bias
                    ratio = (min(max(target / vehicle_route, 0.8), 1.25) if vehicle_route > 1000.0
                             else 1.0)
                    ratios = self._ratios
                    ratios[0], ratios[1], ratios[2] = ratios[1], ratios[2], ratio
                fit = self.hold_fit
                if fit is not None and vehicle_speed_m_s is not None:
                    fit.update(vehicle_speed_m_s)
                    if self.holding and fit.count >= self.hold_fit_min:
                        v_fit = fit.value
                        target = self._hold_ratio * self.mass * (fit.slope + self.drag_per_mass * v_fit * v_fit)
                        if self.box_fusion:
                            target *= self.mass_scale
                self._target = target
                self._force += self.output_gain * (target - self._force)
                if (self.clamp_traction and wheel_speed_m_s is not None and vehicle_speed_m_s is not None
                        and wheel_speed_m_s > vehicle_speed_m_s and self._force < 0.0):
                    # the wheel is faster than the car: the tire drives it, F_d >= 0 whatever
                    # the surface (the routes can say otherwise for a moment after a μ drop)
                    self._force = 0.0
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

    def _fuse(self) -> None:
        """Scale the routes by the vehicle the two of them and the tolerance box allow.

        With ``k`` the engine's torque over the ECU's map, ``ρ_r`` its wheel radius over the ECU's and
        ``μ`` its mass over the ECU's, the torque route reads ``F·ρ_r/k`` and the vehicle route
        ``F/μ`` (drag aside). Their ratio ``ρ = k/(μ·ρ_r)`` is observable, ``q = ln(k/ρ_r)`` and
        ``ln μ`` separately are not: any ``q`` in ``[ln ρ, ln ρ + ln μ_max]`` inside the box's
        ``[ln(k_min/ρ_r,max), ln(k_max/ρ_r,min)]`` explains the same samples. The estimate is the
        middle of that interval (in logarithms: the smallest worst-case relative error over the
        vehicles it cannot tell apart), so ``F̂ = e^q̂·F_T`` while the torque route is trusted.
        ``route_scale`` converts the blended estimate ``F_T·(1 − w + w·ρ)`` to it. In a hold the
        vehicle route is scaled by ``mass_scale = e^(s·(q̂ − ln ρ))``, ``s`` = ``hold_mass_share``
        (1: the same estimate of the mass as the trusted route's, in ``[1, μ_max]``). Both routes
        are (17) on an equation of (48). The fit takes the unfiltered vehicle route: its noise (the
        differentiated speed), white and uncorrelated with the torque route, averages out of
        ``Σ F_V·F_T / Σ F_T²``.
        """
        rho = self._s_vt / self._s_tt
        log_rho = math.log(min(max(rho, 0.25), 4.0))
        lo = max(log_rho, self.route_log_lo)
        hi = min(log_rho + self.mass_log_max, self.route_log_hi)
        q = 0.5 * (lo + hi) if lo <= hi else (self.route_log_hi if log_rho > self.route_log_hi
                                              else self.route_log_lo)
        w = self.vehicle_weight
        self.route_scale = math.exp(q) / max(1.0 - w + w * rho, 0.25)
        self.mass_scale = math.exp(self.hold_mass_share * min(max(q - log_rho, 0.0), self.mass_log_max))

    @property
    def ratio(self) -> float:
        """The fitted ratio ρ of the vehicle route to the torque route (see :meth:`_fuse`)."""
        return self._s_vt / self._s_tt

    def restart_fit(self) -> None:
        """A force step is likely now (a spin-up): the vehicle line fit forgets the past."""
        fit = self.hold_fit
        if fit is not None and not self.holding and fit.count * self.period_s > self.hold_recent_s:
            fit.restart()
            self._save_ratio()

    def _save_ratio(self) -> None:
        """The vehicle route's ratio to the estimate so far (its mass and drag error, learned
        where the torque route was trusted), to be carried into a hold."""
        self._hold_ratio = self._ratios[0] if self.hold_scale else 1.0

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
    """β = (B_max/B_min)^½ of γ = β·δ_A + (β − 1)·|Â| + M (§3.2). 1 by default: B̂ = ā3·T̂_e uses
    the same map as the torque-equation force estimate, so a torque error scales F̂ and B̂ alike
    and cancels in u_eq = −Â/B̂ (b̄2·F̂/B̂ = −r·F/(K_g·T_true)); what is left is the lumped
    inertia (J_w ± 20 %, J_e ± 15 %: 7.43-10.29 kg·m² in 2nd gear, β = 1.177). In this sampled
    loop a larger γ hurts: (β − 1)·|Â| (|Â| ≈ 50 rad/s² from b̄2·F̂ alone on snow) is twice M, so
    u flips between u_min and 1 and the |Δu| activity verdict fails. Re-measured with the
    line-fit hold, seed 0, the default vehicle and the 50 instances of ``canhil campaign
    SCENARIO --instances 50 --controller smc --param beta=…`` (51 runs): β = 1 passes snow
    51, wet 50, mu_jump 49; β = 1.05 49, 49, 47; β = 1.177 29, 36, 44 (19 of snow's 22
    failures the activity verdict, the default vehicle among them). Re-measured with the spin gate
    (``canhil campaign traction_snow traction_wet traction_mu_jump traction_dry --instances 50
    --param beta=1.177``, seed 0, with the baselines): 26, 31, 41, 50 of 50 against 49, 49, 48, 50
    with β = 1, the activity verdict failing on 22 snow and 18 wet instances. So β = 1."""
    delta_a: float = 0.0
    """δ_A, rad/s²: bound on the error of Â (the β·δ_A term of γ). The estimate's error of
    10 % of F̂ is 5-9 rad/s² of Â; on the 51 runs above δ_A = 1 passes snow 49, wet 50,
    mu_jump 49 and δ_A = 3 50, 50, 49 (0: 51, 50, 49), β = 1.177 with δ_A = 3 27, 31, 45:
    never better than 0, so it stays 0 (M = 4 already exceeds the Â error the sliding
    condition (54) needs at the band around the peak)."""
    force_tau_s: float = 0.02
    """Output filter of the force estimate (see :class:`WheelForceEstimator`)."""
    offset_tau_s: float = 0.1
    """Time constant of the torque-equation offset of the shaft estimate."""
    vehicle_tau_s: float = 0.1
    bias_tau_s: float = 0.1
    """The two filters of the vehicle-equation bias correction."""
    drift_tau_s: float = 0.1
    """Time constant of the type-2 offset loop that follows the twist drift (0: first order)."""
    vehicle_weight: float = 0.3
    """Share of the vehicle-equation bias applied to the estimate and to B̂. The vehicle
    equation is unbiased only for the ECU's mass and drag (the box: mass +0…+25 %, drag ±30 %),
    the torque equation only for its torque map (±10 %); a campaign over the box
    (``tools/traction_campaign.py``) has 0 (torque equation only) fail the force-estimate limit
    on snow, 1 fail it on snow and wet for heavy cars, 0.3 pass both."""
    hold_untrusted: bool = True
    """While the torque equation is not trusted (the fuel-cut band, a pedal step) hold the
    blend (at once: following the twist for a while with the learned drift, the estimator's
    ``hold_follow_s``, did worse) and let the vehicle
    equation carry the estimate alone (the line fit of ``hold_fit_tau_s``; without it the
    vehicle correction with weight 1): on a wheel spinning at the rev limit neither the map
    (the ECU's motoring torque differs from the engine's by 26 N·m at 6560 rpm: 360 N of tire
    force) nor the twist (a radius error of 1.5 % drifts it by ≈ 23 kN/s at 100 rad/s) can be
    relied on. traction_mu_jump's force-estimate verdict with the verdict's former fixed 0.1 s
    window after a surface change and before the line fit: nominal vehicle 0.060 with the
    hold, 0.159 without; default vehicle 0.209 with, 1.174 without (0.262 when the hold first
    follows the twist for 0.1 s)."""
    hold_tau_s: float = 0.0
    """Time constant of both vehicle-route filters while held (0: ``vehicle_tau_s``, ``bias_tau_s``;
    only used without the line fit, ``hold_fit_tau_s`` = 0)."""
    hold_restore_bias: bool = True
    """At the end of a hold, restore the vehicle-route bias of before it (the map and mass error
    belong to the vehicle, not to the surface the hold crossed)."""
    hold_fit_tau_s: float = 0.3
    """Memory of the vehicle-speed line fit (:class:`VehicleSlope`) that carries the estimate
    while held: F̂ = m·(V̇ + c/m·V²) of the fitted line, the minimum-variance route where the map
    (fuel cut) and the twist (radius drift) are not known. 0: the held blend plus the filtered
    vehicle correction instead. traction_mu_jump over the default vehicle and its 50 campaign
    instances (seed 0, SMC only, the verdict's observability window): force-estimate verdict
    passed by 49 of 51 with the fit, 18 without; the default vehicle 0.113, 0.122."""
    hold_fit_min: int = 5
    """Samples since a restart before the fit is used (fewer: the estimate keeps its value)."""
    hold_jump_n: float = 2000.0
    """While held, a step of the shaft-equation force beyond this within one period (after the
    learned drift) restarts the fit: a surface change during the hold (a car already at the rev
    limit on wet). The drift of a 3 % radius error is ≈ 500 N per period at the rev limit; the
    wet → ice step ≈ 5 kN."""
    restart_fit_on_reach: bool = False
    """Restart the fit when the reaching phase starts (a spin-up: the force has just changed),
    at most once per 0.2 s, and not again by the hold that follows. Off: the hold's own restart
    (when it starts, or at a step of the shaft-equation force) remains. ``traction_mu_jump`` seed 0
    instance 6 (wet → ice, the wheel spun up at u_min): with it the ice force read 20–40 % high
    for 0.2 s beyond the verdict's observability window (RMS 0.21 of the ice peak over 1.8–2.1 s,
    0.19 without), force-estimate error 0.153 → 0.146 (limit 0.15). ``canhil campaign
    traction_snow traction_wet traction_mu_jump traction_dry --instances 50 --jobs 1`` (pure
    Python): seed 0 50 / 50 / 49 / 50 against 50 / 50 / 48 / 50 with it on, seed 1 50 / 49 / 44 / 50
    either way. The optimal DOFSAC baseline keeps it on."""
    hold_scale: bool = False
    """Scale the held fit by the published estimate's ratio to the vehicle route before the spin
    (a mass error learned against the torque route). Measured: median force-estimate error over
    those 51 runs 0.078 against 0.097, but 48 against 49 passed (a torque or radius error then
    passes into the fit), so off."""
    box_fusion: bool = True
    """Scale the estimate by the vehicle the two routes and the tolerance box allow
    (:meth:`WheelForceEstimator._fuse`): the ratio of the vehicle route to the torque route is
    fitted over the trusted samples, and the torque scale over the radius scale is taken as the
    middle of what that ratio leaves possible inside the box. The routes alone cannot separate a
    heavy car from a strong engine: the blend read 0.82–0.86 of the true force on a car with mass
    × 1.25, torque × 1.1 and radius × 0.97 (``traction_wet``, force-estimate error 0.171)."""
    torque_scale_range: tuple[float, float] = (0.9, 1.1)
    radius_scale_range: tuple[float, float] = (0.97, 1.03)
    mass_scale_max: float = 1.25
    """The tolerances the ECU is designed for (the vehicle's specification, not its instance): engine
    torque over the map, wheel radius over the nominal, vehicle mass over the nominal (unladen)."""
    ratio_memory_s: float = 1.0
    """Memory of the ratio fit (over the samples it takes: trusted, not held, force above
    ``ratio_min_n``)."""
    ratio_min_n: float = 1000.0
    ratio_prior_n: float = 10.0
    """The fit starts from this many samples of ``ratio_min_n`` at the box's central ratio."""
    hold_mass_share: float = 0.5
    """The share (in logarithms) of the fused mass scale applied to the vehicle route in a hold. There
    the vehicle route carries the estimate alone, mostly on ice, where a light car with a weak engine
    and its twin, a heavy car with a strong one, read the same ratio: the full scale (1) reads the
    light car's ice force up to 12 % high, none (0) the heavy car's 20 % low. Campaigns of
    ``traction_snow traction_wet traction_mu_jump traction_dry``, 50 instances, seeds 0–4 (1,000 runs
    with the baselines): 1 passes 971, 0.5 976, 0 971; without the fusion (``box_fusion=0``) 968, 15
    of them failing the force-estimate verdict (4 with 0.5)."""
    held_unfiltered: bool = True
    """In a hold the controller's unfiltered force is what the output filter follows (the line fit),
    not the held blend (see :attr:`WheelForceEstimator.unfiltered`)."""
    hold_follow_s: float = 0.0
    """For this long after a hold starts the blend still follows the twist with the learned drift."""
    spin_inertia_uncertainty: float = 0.15
    """As ``inertia_uncertainty``, but only in the reaching phase and while the engine still
    accelerates (a spin-up that u_min cannot stop): the torque equation is then not trusted and the
    hold (line fit, restarted when the phase started) carries the estimate. On ice the wheel spins
    up to the rev limit in ≈ 0.22 s at ≈ 1200 rad/s² of engine acceleration, and the torque route
    read 1.5 kN for the true 425 N (engine inertia +15 %, map −10 %, radius +3 %) until the fuel-cut
    hold began at the rev limit. 0: off."""
    inertia_uncertainty: float = 0.0
    """Relative spread of the engine inertia by which the torque equation is distrusted during
    a strong engine acceleration (0: off; 0.15 was tried: traction_dry then cuts needlessly on
    12 of 32 vehicles)."""
    rev_margin_rpm: float = 50.0
    """The torque equation is not trusted above the rev limit minus this."""
    equivalent_tau_s: float = 0.0
    """Extra filter of the force used in Â (0: none; a lagging Â lets the slip drift)."""
    accel_fit_tau_s: float = 0.1
    """Memory of the line fit of the undriven-wheel speed (:class:`VehicleSlope`) whose slope V̇ replaces
    the model's −a1·V² + b1·F̂ in Â (52): Â = −ā2·w + b̄2·F̂ − (w/V)·V̇/r. The model's V̇ carries the
    mass and drag error of the box and the estimate's error divided by the ECU's mass (a car 25 %
    heavier with an estimate 8 % high: V̇ 35 % high, ≈ 6 rad/s² of Â at σ = 1.2, more than M), which
    biases u_eq toward more slip; the measured one has only the speed noise (≈ 0.15 m/s² after 10
    samples, 0.6 rad/s² of Â). 0: the model."""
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
    knee_backoff_slip: float = 0.005
    """The knee is placed at most this far below the slip at which it was detected (0: at the
    start of the last slope measurement, which a fast tip-in leaves far below: the reaching
    phase then pulled the slip back to ≈ 0.01 on snow and a torque-limited car never got its
    force back). Campaign over the box (``tools.traction_campaign --instances 50 --seeds
    0,1,2 --controllers smc``): 0 passes snow 50, 50, 51 and wet 51, 47, 51 of 52 per seed;
    0.005 passes snow 52, 51, 52 and wet 51, 49, 51."""
    knee_confirm: bool = True
    """A knee seen by the slope test is taken only when the next sample, against the same anchor, still
    shows it (the slip still risen by ``slope_slip``, the slope still below the threshold). The anchor
    is the lowest slip since the last test, a noise minimum, so a single-sample slip spike on the
    linear part can fake a bent curve: the slip's noise is σ ≈ 0.004 at 18 km/h (two wheel speeds of
    σ 0.05 km/h), and during a tip-in the force rises 10 % per sample (traction_dry, instance 31 of
    ``canhil campaign traction_dry --instances 50``: a "knee" at 0.11 s from a slip of 0.007 to 0.030
    in two samples, the true rise 0.005, the true slope 3× the threshold; the car then stayed cut,
    mean multiplier 0.953). A real knee costs one period more."""
    knee_slide_rate: float = 2.0
    """At a knee (below ``spin_slip``) skip the reaching phase and start the law at once where the
    slip creeps over the flat top of the curve: it rises slower than this many M (V·σ̇, the slope
    of a line fit of σ = w/V over ``accel_fit_tau_s``, below ``knee_slide_rate``·M) and the force
    has not fallen over the knee test's slip rise (beyond the peak a reaching phase is still
    wanted). ``traction_snow`` seed 0 instance 27: 0.037 → 0.057 in 0.9 s at u = 1, the peak at
    0.06: u_min pulled the slip back to 0.03 (force ratio 0.993 against the DOFSAC's 0.995).
    0: off."""
    spin_slip: float = 0.25
    """Intervene above this slip in any case (a spinning wheel)."""
    grip_release: float = 3.0
    """End the intervention (u = 1, knee detector re-armed) when, in the reaching phase, F̂ rises
    above this many times its value when the phase started: the tire grips again (ice → dry), and
    a car that cannot reach the new peak must not stay cut. traction_mu_jump, heavy cars with a
    weak engine (dry u* > 1): dry force ratio 0.926 → 0.951 (instance 40), 0.818 → 0.830
    (instance 2); the default vehicle 0.991 → 0.988. 0: off."""
    grip_release_from_low: bool = True
    """Measure ``grip_release`` from the lowest force since the intervention began, not from the
    start of its reaching phase: a
    spin on wet that u_min cannot stop runs on into ice (the force falls to ≈ 440 N) and then onto
    dry, where the force rises twentyfold but never to 3× the wet force the phase started at, so the
    knee found on wet (≈ 0.1, below the dry peak slip 0.17) ended the phase and the sliding phase
    started from there (``traction_mu_jump`` instance 19: dry force ratio 0.944). Released, the knee
    detector is re-armed and re-cuts above ``spin_slip`` with the knee placed there."""
    spin_gate: bool = True
    """Cut (enter the reaching phase, at the knee or above ``spin_slip``) only where the slow model
    (49) says full torque can still spin the wheel up: σ̇ = (Â + B̂)/V > 0 at u = 1, i.e. the
    equivalent control u_eq = −Â/B̂ < 1. Where u_eq ≥ 1 the engine cannot carry the tire past
    the force it has now, so a slip rise there is the drive line's shuffle (the shaft unwinding
    after a tip-in or after ice → dry), which decays by itself; cutting into it only pumps the
    shuffle (traction_dry, instance 30 of ``canhil campaign traction_dry --instances 50``: a
    knee "seen" at 0.22 s with u_eq = 1.66, force ratio 1.6 % below no control's)."""
    spin_gate_ratio: float = 1.0
    """Cut only where ``spin_gate_ratio``·u_eq < 1. β = 1.177 here is the paper's worst case of B
    (B_min = B̂/β: full torque certainly spins the wheel up): over the 50 instances of ``canhil
    campaign traction_snow traction_wet traction_mu_jump traction_dry --instances 50 --param
    spin_gate_ratio=…`` (seed 0, with the baselines) 1.0 passes 49, 49, 48, 50; 1.05 49, 49, 47, 50
    (snow instance 27 passes, 36 fails instead); 1.177 47, 48, 46, 50: a cut a car needed and did
    not get costs more than the needless one it saves, so 1."""
    spin_gate_knee_slow: bool = True
    """At the knee (slip below ``spin_slip``) the gate reads the filtered force the law uses, above it
    the unfiltered one: on the curve's top the unfiltered estimate's noise decides a u_eq ≈ 1 case at
    random (traction_mu_jump instances 2 and 4 lost their wet cuts with it: force ratio 0.981 against
    0.998), while a spinning wheel is where the force jumps (ice → dry) and the 20 ms filter lags
    (instance 23: three samples at u_min on dry with the filtered force)."""
    grip_release_sliding: bool = True
    """Apply ``grip_release`` in the sliding phase too, not only while reaching (a reaching phase
    on ice that ends at the knee as the wheel lands on dry must not leave the car cut on dry)."""
    reach_exit_drop: float = 0.05
    reach_exit_drop_min_n: float = 150.0
    """The reaching phase (u = u_min) ends once the slip is back at the knee or the force has
    fallen this share (at least ``reach_exit_drop_min_n``, above the estimate's noise) below
    its largest value in the phase: the slip has come back across the peak."""
    reach_exit_falling: bool = True
    """The force-drop exit of the reaching phase counts only with the slip below the one at which the
    phase's largest force was seen: beyond the peak the force also falls while the slip still runs
    further out (a tip-in that u_min cannot stop at once), and leaving u_min there feeds the spin
    (traction_wet, instance 8: two such exits at slip 0.60 on the way up). Off (``canhil campaign
    traction_wet traction_mu_jump --instances 50 --param reach_exit_falling=0``): traction_wet 49
    of 50 either way, traction_mu_jump 47 instead of 48 (instance 2 fails)."""
    equivalent_bias_tau_s: float = 0.0
    """Time constant τ of the equivalent-control compensation of Â's error in the sliding phase,
    (8), (9), (13): the mean of the switching term γ·Φ is what the slow model's σ̇·V = A + B·u
    lacks, [γ·Φ]_eq = −(A − Â), so its integral c (ċ = γ·Φ/τ, held while the clipped multiplier
    cannot move the slip the way Φ asks) is added to −Â. Without it a 500 N error of F̂ is
    17 rad/s² of Â (b̄2 ≈ −0.034 per kg·m), four times M, and the slip stays wherever the bias
    balances M (``traction_mu_jump`` instance 2: wet slip 0.05 with Φ = +1 for 0.2 s, the wet
    peak at 0.13; 0.05 s lifts its wet force ratio 0.870 → 0.992, instance 23's 0.926 → 0.998).
    Measured worse over the box, so off: ``canhil campaign traction_snow traction_wet
    traction_mu_jump traction_dry --instances 50 --param equivalent_bias_tau_s=0.05`` (seed 0, with
    the baselines) passes 25 / 41 / 46 / 50 against 49 / 50 / 48 / 50 with it off (24 / 36 / 35 / 50
    without ``equivalent_bias_response``): on snow the integral pumps the slip across the narrow
    peak (the slip-band verdict fails on 25 cars), on wet the multiplier chatters (activity, 7)."""
    equivalent_bias_max: float = 20.0
    """Bound on |c|, rad/s² (five times M)."""
    equivalent_bias_response: float = 0.5
    """c integrates only while the measured slip does not follow Φ: V·σ̇ along Φ (the slope of a
    line fit of σ = w/V over ``accel_fit_tau_s``) below this share of γ. Where the slip moves as Φ
    asks and the force still does not follow g(t) (the flat top of the curve: s crosses the bands
    of Φ one after the other), there is no bias to learn (0: integrate always)."""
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
                                             g.force_tau_s, rev_margin_rpm=g.rev_margin_rpm,
                                             drift_tau_s=g.drift_tau_s,
                                             vehicle_weight=g.vehicle_weight,
                                             hold_untrusted=g.hold_untrusted,
                                             inertia_uncertainty=g.inertia_uncertainty,
                                             hold_follow_s=g.hold_follow_s, hold_tau_s=g.hold_tau_s,
                                             hold_restore_bias=g.hold_restore_bias,
                                             hold_fit_tau_s=g.hold_fit_tau_s, hold_fit_min=g.hold_fit_min,
                                             hold_jump_n=g.hold_jump_n, hold_scale=g.hold_scale,
                                             box_fusion=g.box_fusion,
                                             route_range=(g.torque_scale_range[0] / g.radius_scale_range[1],
                                                          g.torque_scale_range[1] / g.radius_scale_range[0]),
                                             mass_max=g.mass_scale_max, ratio_memory_s=g.ratio_memory_s,
                                             ratio_min_n=g.ratio_min_n, ratio_prior_n=g.ratio_prior_n,
                                             hold_mass_share=g.hold_mass_share)
        self.slow_force = LowPass(max(g.equivalent_tau_s, 1e-9), period_s)
        self.memory_decay = math.exp(-period_s / g.peak_memory_s)
        self.radius = self.nominal.wheel_radius_m
        self.full_share = LowPass(g.release_s, period_s)
        self.accel_fit = VehicleSlope(period_s, g.accel_fit_tau_s) if g.accel_fit_tau_s > 0.0 else None
        self.estimator.spin_inertia_uncertainty = g.spin_inertia_uncertainty
        self.estimator.held_unfiltered = g.held_unfiltered
        self.sigma_fit = VehicleSlope(period_s, max(g.accel_fit_tau_s, 0.05))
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
        if self.accel_fit is not None:
            self.accel_fit.restart()
        self.sigma_fit.restart()
        self._release()

    def _release(self) -> None:
        """Stop intervening (u = 1); re-arm the knee detector and the switching function."""
        g = self.gains
        self.intervening = False
        self.reaching = False
        self.knee_slip = math.inf
        self.reach_peak = 0.0
        self.reach_peak_slip = 0.0
        self.reach_start = 0.0
        self._anchor_slip = math.inf
        self._anchor_force = 0.0
        self.knee_slope = -math.inf
        self._knee_pending = False
        self.full_share.value = 0.0
        self.eq_bias = 0.0
        # climb_rate is replaced every step by λ·(F^r − F̂); the value here only seeds it
        self.switch = PeriodicSwitchingOptimizer(1.0, 1.0, g.alpha_min_n, self.period_s, 0.0)

    @property
    def force_estimate(self) -> float:
        return self.estimator.force

    def debug_values(self) -> tuple[float, float, float]:
        """``(s, F̂, σ)`` of the latest step, SI units.

        * s (N): the sliding variable the switching Φ(s) = sgn(sin(2π·s/α)) acts on,
          s = F̂ − g(t) of (50) with ġ = Λ(e) (0 while not intervening or reaching);
        * F̂ (N): the tire-force estimate (:class:`WheelForceEstimator`);
        * σ (ratio): the measured traction slip that the knee detector and the release
          compare with the knee's (``knee_slip``).
        """
        return self.surface, self.estimator.force, self.slip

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
            self._knee_pending = False
            return False
        rise = slip - anchor
        if rise < g.slope_slip:
            # (a pending knee whose slip fell back below the test's rise was the slip's noise)
            self._knee_pending = False
            return False
        slope = (force - self._anchor_force) / rise
        if force <= 0.0 or slope < g.knee_elasticity * force / slip:
            if g.knee_confirm and not self._knee_pending:
                # confirm on the next sample, against the same anchor
                self._knee_pending = True
                return False
            self._knee_pending = False
            self.knee_slope = slope
            self._anchor_slip, self._anchor_force = slip, force
            self.knee_slip = max(anchor, slip - g.knee_backoff_slip) if g.knee_backoff_slip > 0.0 else anchor
            return True
        self._knee_pending = False
        self._anchor_slip, self._anchor_force = slip, force
        return False

    def step(self, engine_rpm: float, throttle_deg: float, driven_kmh: float,
             undriven_kmh: float, delay_s: float | None = None) -> float:
        """One period → spark torque multiplier (``delay_s``: sample to actuation, if known)."""
        nom = self.nominal
        g = self.gains
        est = self.estimator
        vehicle = undriven_kmh * KMH_TO_M_S
        wheel = driven_kmh * KMH_TO_M_S
        est.spinning = self.reaching
        force = est.update(engine_rpm, throttle_deg, vehicle,
                           wheel if driven_kmh > 0.0 else None)
        w = engine_rpm * RPM_TO_RAD_S / nom.gear_ratio
        v = max(vehicle, g.min_speed_m_s) / self.radius
        if self.accel_fit is not None:
            self.accel_fit.update(vehicle)
        self.sigma_fit.update(wheel / max(vehicle, g.min_speed_m_s))
        if self._first:
            self.slow_force.value = force
            self._first = False
        slow = self.slow_force.update(force)
        self.peak_memory = max(force, self.peak_memory * self.memory_decay)
        self.reference = max(g.reference_ratio * self.peak_memory, g.reference_min_n)
        slip = (wheel - vehicle) / wheel if wheel > vehicle and wheel > g.min_speed_m_s else 0.0
        self.slip = slip
        unfiltered = est.unfiltered
        if self.intervening and g.grip_release_from_low and self.reach_start > 0.0:
            self.reach_start = min(self.reach_start, max(unfiltered, g.reference_min_n))
        if (self.intervening and not self.reaching and g.grip_release_sliding and g.grip_release > 0.0
                and self.reach_start > 0.0 and unfiltered > g.grip_release * self.reach_start):
            # the tire grips again while sliding (ice → dry): the spin is over
            self._release()
        if self.reaching:
            # reaching: back below the knee, or the force has passed its maximum on the way
            if unfiltered > self.reach_peak:
                self.reach_peak, self.reach_peak_slip = unfiltered, slip
            drop = max(g.reach_exit_drop * self.reach_peak, g.reach_exit_drop_min_n)
            if (g.grip_release > 0.0 and self.reach_start > 0.0
                    and unfiltered > g.grip_release * self.reach_start):
                # the force has risen far above where the spin started: the tire grips again
                # (a higher μ), the spin is over; re-arm the knee detector at full torque
                self._release()
            elif slip <= self.knee_slip or (unfiltered < self.reach_peak - drop
                                            and (not g.reach_exit_falling or slip < self.reach_peak_slip)):
                self.reaching = False
                self._anchor_slip, self._anchor_force = slip, unfiltered
                self.switch = PeriodicSwitchingOptimizer(1.0, 1.0, g.alpha_min_n, self.period_s,
                                                         0.0)
        elif ((slip >= g.spin_slip if self.intervening else self._past_knee(slip, unfiltered))
              and (not g.spin_gate or self._can_spin(w, v, unfiltered if slip >= g.spin_slip
                                                      or not g.spin_gate_knee_slow else slow))):
            # past the knee (spinning up): reach back with the whole authority, then slide
            fit = self.sigma_fit
            creeping = (g.knee_slide_rate > 0.0 and not self.intervening and slip < g.spin_slip
                        and fit.count >= 3 and v * fit.slope < g.knee_slide_rate * g.switching_gain
                        and self.knee_slope >= 0.0)
            self.intervening = True
            self.reaching = not creeping
            self.reach_peak, self.reach_peak_slip = unfiltered, slip
            self.reach_start = max(unfiltered, g.reference_min_n)
            if creeping:
                # the slip creeps over the knee (the flat top of the curve): the law alone holds
                # it there; u_min would pull it back below the peak
                self.switch = PeriodicSwitchingOptimizer(1.0, 1.0, g.alpha_min_n, self.period_s, 0.0)
            elif g.restart_fit_on_reach:
                est.restart_fit()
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

    def _can_spin(self, w: float, v: float, force: float) -> bool:
        """Whether full torque still spins the wheel up on the slow model (49): σ̇ = (Â + B̂)/V > 0
        at u = 1 (51), i.e. u_eq = −Â/B̂ < 1 (:attr:`TractionSmcGains.spin_gate`, ``spin_gate_ratio``),
        Â at ``force`` (see ``spin_gate_knee_slow``)."""
        a_hat, b_hat = self._coefficients(w, v, force)
        return self.gains.spin_gate_ratio * a_hat + b_hat > 0.0

    def _idle(self) -> float:
        """The multiplier while not intervening: full torque."""
        return 1.0

    def _coefficients(self, w: float, v: float, slow: float) -> tuple[float, float]:
        """Â (52) and B̂ (53) of σ̇ = (A + B·u)/V (51) on the slow model (49)."""
        nom = self.nominal
        b_hat = nom.a3_bar * self.estimator.torque
        fit = self.accel_fit
        if fit is not None and fit.count >= 3:
            # the vehicle's acceleration measured (the slope of the undriven-wheel speed), not modelled
            a_hat = -nom.a2_bar * w + nom.b2_bar * slow - w / v * fit.slope / self.radius
        else:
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
        g = self.gains
        a_hat, b_hat = self._coefficients(w, v, slow)
        phi, gamma = self._switching(force, a_hat)
        u = (-a_hat + self.eq_bias + gamma * phi) / b_hat if b_hat > 1e-6 else 1.0
        self._anti_windup(u, phi)
        u_min = self.nominal.multiplier_min
        if g.equivalent_bias_tau_s > 0.0:  # off by default (measured worse): nothing in the loop then
            self._equivalent_bias(u, u_min, phi, gamma, v)
        return min(max(u, u_min), 1.0)

    def _equivalent_bias(self, u: float, u_min: float, phi: float, gamma: float, v: float) -> None:
        """``equivalent_bias_tau_s``: integrate the switching term while the slip does not follow Φ."""
        g = self.gains
        fit = self.sigma_fit
        responding = (g.equivalent_bias_response > 0.0 and fit.count >= 3
                      and phi * v * fit.slope >= g.equivalent_bias_response * gamma)
        if not responding and not (u >= 1.0 and phi > 0.0) and not (u <= u_min and phi < 0.0):
            # (8), (9), (13): the integral of the switching term is the equivalent control of Â's error
            lim = g.equivalent_bias_max
            self.eq_bias = min(max(self.eq_bias + gamma * phi * self.period_s / g.equivalent_bias_tau_s,
                                   -lim), lim)


@dataclass(frozen=True)
class DofsacGains:
    """Baseline DOFSAC: u = 1 − K·max(0, ṅ_f − ρ), ṅ_f the band-pass filtered rpm rate."""

    threshold_rpm_s: float = 1650.0
    """ρ: the single threshold best over the traction scenarios, by ``python -m
    tools.dofsac_threshold --grid=-2000:4000:50`` (the largest worst-surface force ratio over
    traction_snow, _wet and _mu_jump on the nominal vehicle, among the thresholds that leave
    traction_dry uncut, mean multiplier ≥ 0.98). Without that constraint 200 rpm/s is best
    (worst force ratio 0.907) but cuts the dry launch to u = 0.69; no threshold that leaves the
    dry launch alone ever acts on snow (worst ratio 0.867, snow's no-control value)."""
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

    def debug_values(self) -> tuple[float, float, float]:
        """``(s, ṅ_f, ρ)`` of the latest step in rad/s² of engine acceleration.

        s = ṅ_f − ρ is the switching variable of the law u = 1 − K·max(0, s) (it cuts where
        s > 0); ṅ_f the band-pass filtered engine acceleration, ρ the threshold.
        """
        rate = self.rate.value * RPM_TO_RAD_S
        threshold = self.threshold * RPM_TO_RAD_S
        return rate - threshold, rate, threshold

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
                        force_tau_s=o.force_tau_s, actuation_delay_s=o.actuation_delay_s,
                        restart_fit_on_reach=True)
        self.outer = _ThresholdLaw(self, self.nominal, self.period_s, outer, self.torque_map,
                                   o.threshold_min, o.threshold_max)

    @property
    def estimator(self) -> WheelForceEstimator:
        return self.outer.estimator

    @property
    def force_estimate(self) -> float:
        return self.outer.estimator.force

    def debug_values(self) -> tuple[float, float, float]:
        """``(s, F̂, ρ)`` of the latest step, SI units.

        * s (N): the sliding variable of the outer law (56), s = F̂ − g(t), on which the
          periodic switching moves the threshold (0 while not intervening or reaching);
        * F̂ (N): the tire-force estimate;
        * ρ (rad/s² of engine acceleration): the threshold the outer law set.
        """
        return self.outer.surface, self.outer.estimator.force, self.threshold * RPM_TO_RAD_S

    def step(self, engine_rpm: float, throttle_deg: float, driven_kmh: float,
             undriven_kmh: float, delay_s: float | None = None) -> float:
        self.rate.update(engine_rpm)
        u = self.outer.step(engine_rpm, throttle_deg, driven_kmh, undriven_kmh, delay_s)
        if self.outer.reaching:
            self.threshold = self.optimizer_gains.threshold_min
        self.multiplier = u
        return u
