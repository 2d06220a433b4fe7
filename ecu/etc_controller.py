"""Electronic throttle control (§4): multi-layer friction-compensating SMC and a PID baseline.

Both controllers take, once per ECU period, the measured plate angle (deg),
the measured motor current (A) and the setpoint (deg), and return the motor
voltage (V, saturated to ±supply). Both get the plate speed from the same
discrete equivalent-control observer (28)–(34) (:class:`~ecu.observers.PlateSpeedObserver`)
on the approximate model (63). Plain-float arithmetic with precomputed
constants: a step costs a few microseconds of CPython.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, replace
from typing import Final

from ecu.nominal import DEG, EtcNominal
from ecu.observers import PlateSpeedObserver

TWO_OVER_PI: Final = 2.0 / math.pi


@dataclass(frozen=True)
class EtcTiming:
    """When things happen within one ECU period.

    ``sample_age_s``: age of the sensor sample when the controller runs (the
    sensor frame's flight plus the ECU's phase after it); ``actuation_delay_s``:
    from the controller run to the voltage acting at the motor (the command
    frame's flight). Their sum is the delay the controller predicts across.
    """

    period_s: float = 1e-3
    sample_age_s: float = 0.5e-3
    actuation_delay_s: float = 0.25e-3

    def __post_init__(self) -> None:
        if self.period_s <= 0.0:
            raise ValueError(f"EtcTiming: period_s={self.period_s} must be positive")
        if not 0.0 <= self.delay_s < self.period_s:
            raise ValueError(
                f"EtcTiming: delay {self.delay_s * 1e3:.3f} ms must lie in [0, period "
                f"{self.period_s * 1e3:.3f} ms)")

    @property
    def delay_s(self) -> float:
        return self.sample_age_s + self.actuation_delay_s


@dataclass(frozen=True)
class EtcSmcGains:
    """Gains of the multi-layer SMC (44)–(47), (65)–(67), in plate radians (tuned at 1 ms).

    The first layer's sliding variable is s_w = ė + φ(e): φ(e) = C1·e near the
    target (the paper's s_w = ė_x + C1·e_x) and, beyond the point where the
    slopes match, the braking curve sgn(e)·(√(2·a_b·|e|) − a_b/(2·C1)) of a
    proximate time-optimal servo, so that far from the target the reaching
    phase is a full-voltage acceleration followed by a braking of at most a_b.
    """

    c1: float = 150.0
    """C1, 1/s: decay rate of the error on s_w = 0."""
    braking: float = 1800.0
    """a_b, rad/s²: the deceleration the surface asks for far from the target."""
    m1: float = 500.0
    """M1 of (67) (β of (45)–(46)), rad/s²: above the Coulomb level plus model errors."""
    k_surface: float = 2.0
    """k of sgn_k(s_w) (§2.4), s/rad: the boundary layer is |s_w| ≲ 1/k."""
    reach: float = 100.0
    """q, 1/s: proportional part of the reaching law ṡ_w = −M1·sgn_k(s_w) − q·s_w."""
    k_friction: float = 8.0
    """k of sgn_k(ẋ) in the Coulomb term of (66), s/rad."""
    friction_share: float = 0.7
    """Fraction of the nominal Coulomb level that (66) cancels (the rest damps)."""
    k_preload: float = 1.0 / (0.2 * DEG)
    """k of sgn_k(x − x0) in the preload term of (66), 1/rad."""
    escape_rate: float = 20000.0
    """Stiction escape, rad/s³: while the plate is stuck (|ẋ| < ``stuck_speed``) outside
    the hold band, β of (46) grows at this rate until the plate breaks away."""
    hold_band_deg: float = 0.04
    """|e| below which the plate may stay stuck (no escape: no stick-slip hunting)."""
    stuck_speed: float = 0.2
    """rad/s."""
    current_pole: float = 0.6
    """Closed-loop pole of the discrete current layer (0: deadbeat s_z,k+1 = 0)."""
    observer_pole: float = 0.9
    """Eigenvalues of Φ22 + L·Φ12 of the speed observer (0: deadbeat, exact in n samples)."""
    disturbance_observer: bool = True
    """Estimate a lumped constant acceleration d with the plate speed (n = 3) and cancel it."""
    disturbance_share: float = 1.0
    """Weight of the O(T²) disturbance estimate (17) in the current layer (0: off)."""
    position_gain: float = 1.0
    """Weight of the new measurement in the angle the law uses: x = ŷ + g·(y − ŷ), ŷ the
    observer's one-step prediction (1: the raw sample; < 1 filters the sensor noise)."""
    ramp_jump_deg: float = 1.5
    """Setpoint changes up to this size are a ramp (their rate is ẋ_r of (66)); larger: a step."""
    ramp_hold_extra_s: float = 1e-3
    """After a ramp sample, x_r keeps its rate for the interval over which that sample came
    (one ``Driver_Cmd`` frame, measured) plus this much (frame jitter), then stops at the last
    value received: a ramp that has ended overshoots its target by at most one frame's move."""

    @classmethod
    def for_period(cls, period_s: float, **overrides: float) -> EtcSmcGains:
        """Defaults (tuned at 1 ms) adapted to another ECU period.

        The poles keep their time constants (p → p^(T/1 ms)); above 1 ms the
        loop gains shrink with the longer hold so that the sampled loop stays
        stable (C1 ∝ r^−½, q ∝ r^−¾, k ∝ r^−0.9 with r = T/1 ms): slower, but no
        limit cycle, at the long periods of a robustness sweep.
        """
        base = cls()
        ratio = period_s / 1e-3
        values: dict[str, float] = {
            "observer_pole": base.observer_pole ** ratio,
            "current_pole": base.current_pole ** ratio,
        }
        if ratio > 1.0:
            values.update(c1=base.c1 * ratio**-0.5, reach=base.reach * ratio**-0.75,
                          k_surface=base.k_surface * ratio**-0.9)
        values.update(overrides)
        return replace(base, **values)  # type: ignore[arg-type]


@dataclass(frozen=True)
class EtcPidGains:
    """PID on the plate angle, voltage output, with the nominal static feedforward (tuned at 1 ms).

    Units: V/rad, V/(rad·s), V·s/rad. The defaults come from a grid search on
    the in-test model of §4: the fastest settling with overshoot ≤ 2° and no
    limit cycle (a larger ``ki`` trades settling time for steady error).
    """

    kp: float = 300.0
    ki: float = 600.0
    kd: float = 2.5
    integrator_deadband_deg: float = 0.03
    """No integration while |e| is below this (no stick-slip hunting at the held angle)."""
    integrator_limit_v: float = 6.0
    observer_pole: float = 0.9

    @classmethod
    def for_period(cls, period_s: float, **overrides: float) -> EtcPidGains:
        """Defaults adapted to another period (the same rules as :meth:`EtcSmcGains.for_period`)."""
        base = cls()
        ratio = period_s / 1e-3
        values: dict[str, float] = {"observer_pole": base.observer_pole ** ratio}
        if ratio > 1.0:
            values.update(kp=base.kp * ratio**-0.75, kd=base.kd * ratio**-0.5,
                          ki=base.ki * ratio**-0.75)
        values.update(overrides)
        return replace(base, **values)


class _PlateModel:
    """What both controllers share: the nominal model (63) and the speed observer."""

    def __init__(self, nominal: EtcNominal, timing: EtcTiming, observer_pole: float,
                 disturbance: bool) -> None:
        self.nominal = nominal
        self.timing = timing
        t = timing.period_s
        self.period_s = t
        self.spring = nominal.spring          # a12·a21
        self.viscous = nominal.a22
        self.gain = nominal.plate_gain         # a12·a23
        self.preload = nominal.preload         # a12·κ
        self.coulomb = nominal.coulomb         # a12·μ
        self.x0 = nominal.x0
        self.x_low = nominal.stop_low_deg * DEG
        self.x_high = nominal.stop_high_deg * DEG
        poles = [observer_pole] * (2 if disturbance else 1)
        self.observer = PlateSpeedObserver(self.spring, self.viscous, t, poles, disturbance)
        self.supply = nominal.supply_v
        self.resistance = nominal.resistance
        self.back_emf = nominal.back_emf
        self.current_limit = nominal.current_limit_a
        self.a33 = nominal.a33
        self.decay = math.exp(nominal.a33 * t)
        self.started = False
        self.position = 0.0
        self.speed = 0.0
        self.disturbance = 0.0
        self.current = 0.0
        self.voltage = 0.0

    def observe(self, position: float, current: float) -> float:
        """Speed estimate at the new sample (plate rad/s) from the observer (28)–(34)."""
        obs = self.observer
        if not self.started:
            obs.reset(position)
            self.started = True
            self.position, self.current, self.speed, self.disturbance = position, current, 0.0, 0.0
            return 0.0
        # known input of the last period: mean current, preload, Coulomb with a Karnopp test
        x = self.position
        mean_current = 0.5 * (self.current + current)
        dev = self.x0 - x
        if dev > 0.001:
            preload = self.preload
        elif dev < -0.001:
            preload = -self.preload
        else:
            preload = self.preload * dev * 1000.0
        drive = self.gain * mean_current + preload - self.spring * self.x0
        v = self.speed
        d = self.disturbance
        static = drive + self.spring * x + self.viscous * v + d
        coulomb = self.coulomb
        if -0.05 < v < 0.05 and -coulomb < static < coulomb:
            accel_in = -self.spring * x - self.viscous * v - d  # stuck: no acceleration
        else:
            ref = v if (v > 0.05 or v < -0.05) else static
            accel_in = drive - (coulomb if ref > 0.0 else -coulomb)
        obs.propagate(accel_in)
        speed = obs.correct(position)
        self.position, self.current, self.speed = position, current, speed
        self.disturbance = obs.disturbance
        return speed

    def reset(self) -> None:
        self.started = False
        self.voltage = 0.0
        self.speed = 0.0
        self.disturbance = 0.0


class EtcSlidingModeController:
    """Multi-layer friction-compensating sliding-mode controller (44)–(47), (65)–(67).

    Parameters
    ----------
    nominal
        The approximate model (63) (:class:`~ecu.nominal.EtcNominal`).
    timing
        ECU period and the delays between sample, computation and actuation.
    gains
        :class:`EtcSmcGains` (default: :meth:`EtcSmcGains.for_period` of the period).

    Notes
    -----
    Per period, with the angle x (measured), the speed ẋ and a lumped
    disturbance d (observer (28)–(34) on [x, ẋ, d]) and the current z
    (measured), all predicted across the known delay to the instant the new
    voltage acts:

    1. First layer (44)–(46): s_w = ė + φ(e), desired acceleration
       ẍ_d = ẍ_r − φ'(e)·ė − M1·sgn_k(s_w) − q·s_w, which is (66) with the w
       of (67) (ë = −ξ1·ė − ξ2·e + w collapses to ṡ_w = −M1·sgn_k(s_w), the
       ξ's cancel), plus a proportional reaching term. While the plate is
       stuck outside the hold band (the stiction region R_s of (42)) β grows
       until it breaks away.
    2. The current that produces ẍ_d on (64), the friction-compensating z_fl
       of (65)–(66): z_fl = [ẍ_d − a12·a21·(x − x0) − a22·ẋ − d
       + a12·κ·sgn_k(x − x0) + a12·μ·sgn_k(ẋ)]/(a12·a23), clipped to the
       current limit.
    3. Second layer (47)/(67), s_z = z − z_fl, **in discrete time**. Not
       u = −M·sgn(s_z): at 1 ms against L/R = 1 ms that would chatter the
       current by several amperes. Instead the discrete equivalent control
       (Utkin–Drakunov): the voltage that puts s_z,k+1 at ``current_pole``·s_z
       (0: exactly on s_z = 0) on the exact ZOH model of
       ż = a32·ω + a33·z + b·u, with the delay inside the period, corrected by
       the O(T²) disturbance estimate (17) of that equation (measured minus
       predicted current), then saturated at ±M = ±supply. Outside the
       reachable set this *is* −M·sgn(s_z); inside it the current reaches z_fl
       without switching, so the voltage is smooth and the current ripple is
       only what the ZOH and the sensor noise leave.
    """

    def __init__(self, nominal: EtcNominal | None = None, timing: EtcTiming | None = None,
                 gains: EtcSmcGains | None = None) -> None:
        self.nominal = nominal or EtcNominal()
        self.timing = timing or EtcTiming()
        self.gains = gains or EtcSmcGains.for_period(self.timing.period_s)
        g = self.gains
        self.model = _PlateModel(self.nominal, self.timing, g.observer_pole,
                                 g.disturbance_observer)
        self.c1 = g.c1
        self.braking = g.braking
        self.knee = g.braking / (2.0 * g.c1 * g.c1)
        self.offset = g.braking / (2.0 * g.c1)
        self.two_braking = 2.0 * g.braking
        self.m1 = g.m1 * TWO_OVER_PI
        self.reach = g.reach
        self.k_surface = g.k_surface
        self.friction = g.friction_share * self.model.coulomb * TWO_OVER_PI
        self.k_friction = g.k_friction
        self.preload_term = self.model.preload * TWO_OVER_PI
        self.k_preload = g.k_preload
        self.escape_step = g.escape_rate * self.timing.period_s
        self.hold_band = g.hold_band_deg * DEG
        self.stuck_speed = g.stuck_speed
        self.current_pole = g.current_pole
        self.disturbance_share = g.disturbance_share
        self.ramp_jump = g.ramp_jump_deg * DEG
        period = self.timing.period_s
        self.ramp_hold_extra_steps = max(round(g.ramp_hold_extra_s / period), 0)
        self.ramp_hold_max_steps = max(round(0.03 / period), 1)
        self.position_gain = g.position_gain
        self._delay_key = -1
        self._delay_cache: dict[float, tuple[float, float]] = {}
        self._set_delay(self.timing.delay_s)
        self.reset()

    def _set_delay(self, delay_s: float) -> None:
        period = self.timing.period_s
        delay_s = min(max(delay_s, 0.0), 0.95 * period)
        cached = self._delay_cache.get(delay_s)
        if cached is None:
            cached = (math.exp(self.model.a33 * delay_s),
                      math.exp(self.model.a33 * (period - delay_s)))
            if len(self._delay_cache) < 256:
                self._delay_cache[delay_s] = cached
        self.delay = delay_s
        self.decay_delay, self.decay_rest = cached

    @property
    def speed_estimate(self) -> float:
        """Latest plate speed estimate, rad/s."""
        return self.model.speed

    def reset(self) -> None:
        """Forget the state (after a fallback): the next step re-initializes from the sample."""
        self.model.reset()
        self.current_error = 0.0
        self.predicted_current = 0.0
        self.escape = 0.0
        self.surface = 0.0
        self.current_demand = 0.0
        self.setpoint = math.nan
        self.setpoint_rate = 0.0
        self._since_change = 0
        self.ramp_rate = 0.0
        self._hold_steps = 0
        self._ramp_samples = 0

    def _reference(self, setpoint: float) -> tuple[float, float]:
        """x_r and ẋ_r from the setpoint stream: small changes are a ramp, large ones a step.

        A ramp sample is extrapolated at the estimated rate for as long as the
        interval that brought it (one frame) plus ``ramp_hold_extra_s``; if no
        new value has come by then the ramp has ended and x_r is the last
        value (at most one frame's move past the target, not a fixed hold).
        """
        period = self.timing.period_s
        last = self.setpoint
        if setpoint != last:
            jump = setpoint - last
            steps = self._since_change
            if steps and -self.ramp_jump < jump < self.ramp_jump:
                rate = jump / (steps * period)
                if steps > self.ramp_hold_max_steps:
                    # the first change after a hold: a small step or the start of a ramp; half
                    # its mean rate (a gentle push that helps the plate break away)
                    self.ramp_rate = 0.5 * rate
                    self._ramp_samples = 0
                elif self._ramp_samples:
                    self.ramp_rate += 0.5 * (rate - self.ramp_rate)
                else:  # the second sample of a ramp: its first real rate, nothing to smooth
                    self.ramp_rate = rate
                    self._ramp_samples = 1
            else:  # a step
                self.ramp_rate = 0.0
                self._ramp_samples = 0
            self._hold_steps = min(steps + self.ramp_hold_extra_steps, self.ramp_hold_max_steps)
            self.setpoint = setpoint
            self._since_change = 0
        since = self._since_change = self._since_change + 1
        if since > self._hold_steps:  # no new sample within a frame: the ramp has ended
            self.setpoint_rate = 0.0
            return setpoint, 0.0
        rate = self.setpoint_rate = self.ramp_rate
        return setpoint + rate * (since - 1) * period, rate

    def step(self, position_deg: float, current_a: float, setpoint_deg: float,
             delay_s: float | None = None) -> float:
        """One period: measured angle (deg), current (A), setpoint (deg) → voltage (V).

        ``delay_s`` overrides the timing's delay for this period (the node
        knows the age of the sample it uses).
        """
        if delay_s is not None:
            key = round(delay_s * 1e5)  # 10 µs resolution: the exponentials are cached
            if key != self._delay_key:
                self._delay_key = key
                self._set_delay(key * 1e-5)
        m = self.model
        x = position_deg * DEG
        started = m.started
        v = m.observe(x, current_a)
        if self.position_gain != 1.0 and started:
            x -= (1.0 - self.position_gain) * m.observer.e_y
        d = self.delay
        if started:  # (17) on the current equation: measured minus predicted
            self.current_error = current_a - self.predicted_current
        # prediction across the delay (the current under the voltage still applied)
        r = m.resistance
        back_emf = m.back_emf * v
        steady_old = (m.voltage - back_emf) / r
        z_d = steady_old + (current_a - steady_old) * self.decay_delay
        x0 = m.x0
        xp = x + v * d
        if v > 0.05 or v < -0.05:
            accel = (m.gain * current_a + m.spring * (x - x0) + m.viscous * v + m.disturbance
                     - (m.preload if x > x0 else -m.preload) - (m.coulomb if v > 0 else -m.coulomb))
            vp = v + accel * d
        else:
            vp = v
        # reference, clipped inside the stops
        ref_deg = setpoint_deg
        lo, hi = m.x_low, m.x_high
        xr, xr_rate = self._reference(ref_deg * DEG)
        if xr < lo:
            xr, xr_rate = lo, 0.0
        elif xr > hi:
            xr, xr_rate = hi, 0.0
        xr += xr_rate * d
        # first layer: s_w = ė + φ(e)
        e = xp - xr
        de = vp - xr_rate
        if e > self.knee:
            root = math.sqrt(self.two_braking * e)
            phi = root - self.offset
            slope = self.braking / root
        elif e < -self.knee:
            root = math.sqrt(-self.two_braking * e)
            phi = self.offset - root
            slope = self.braking / root
        else:
            phi = self.c1 * e
            slope = self.c1
        s_w = de + phi
        self.surface = s_w
        # stiction escape: β grows while stuck outside the hold band (leave R_s of (42))
        if -self.stuck_speed < v < self.stuck_speed and (e > self.hold_band or e < -self.hold_band):
            escape = self.escape + (self.escape_step if e > 0.0 else -self.escape_step)
            self.escape = escape if escape * e > 0.0 else 0.0
        else:
            self.escape = 0.0
        accel_d = (-slope * de - self.m1 * math.atan(self.k_surface * s_w)
                   - self.reach * s_w - self.escape)
        # (65)-(66): the current that gives accel_d on the nominal model
        dev = xp - x0
        z_fl = (accel_d - m.spring * dev - m.viscous * vp - m.disturbance
                + self.preload_term * math.atan(self.k_preload * dev)
                + self.friction * math.atan(self.k_friction * vp)) / m.gain
        lim = m.current_limit
        if z_fl > lim:
            z_fl = lim
        elif z_fl < -lim:
            z_fl = -lim
        self.current_demand = z_fl
        # second layer (67) in discrete time: equivalent control on s_z = z − z_fl
        back_emf_p = m.back_emf * vp
        target = z_fl + self.current_pole * (z_d - z_fl) - self.disturbance_share * self.current_error
        decay = m.decay
        u = r * (target - decay * z_d) / (1.0 - decay) + back_emf_p
        supply = m.supply
        if u > supply:
            u = supply
        elif u < -supply:
            u = -supply
        steady_new = (u - back_emf_p) / r
        self.predicted_current = steady_new + (z_d - steady_new) * self.decay_rest
        m.voltage = u
        return u


class EtcPidController:
    """PID baseline on the same inputs as :class:`EtcSlidingModeController`.

    ``u = R·z_ff + Kp·e + Ki·∫e − Kd·ẋ`` with ``e = x_r − x``, ẋ from the same
    speed observer (28)–(34), ``z_ff`` the nominal current that holds the plate
    against the spring and the limp-home preload; the integrator is frozen
    while the voltage saturates in its direction (anti-windup) and inside a
    small dead band; the output saturates at ±supply.
    """

    def __init__(self, nominal: EtcNominal | None = None, timing: EtcTiming | None = None,
                 gains: EtcPidGains | None = None) -> None:
        self.nominal = nominal or EtcNominal()
        self.timing = timing or EtcTiming()
        self.gains = gains or EtcPidGains.for_period(self.timing.period_s)
        g = self.gains
        self.model = _PlateModel(self.nominal, self.timing, g.observer_pole, False)
        self.kp, self.kd = g.kp, g.kd
        self.ki_t = g.ki * self.timing.period_s
        self.deadband = g.integrator_deadband_deg * DEG
        self.i_limit = g.integrator_limit_v
        self.k_preload = 1.0 / (0.2 * DEG)
        self.reset()

    @property
    def speed_estimate(self) -> float:
        return self.model.speed

    def reset(self) -> None:
        self.model.reset()
        self.integral = 0.0
        self.setpoint = math.nan
        self.current_demand = 0.0

    def step(self, position_deg: float, current_a: float, setpoint_deg: float,
             delay_s: float | None = None) -> float:
        """One period: measured angle (deg), current (A), setpoint (deg) → voltage (V)."""
        m = self.model
        x = position_deg * DEG
        v = m.observe(x, current_a)
        ref = min(max(setpoint_deg * DEG, m.x_low), m.x_high)
        self.setpoint = ref
        e = ref - x
        dev = x - m.x0
        z_ff = (-m.spring * dev
                + m.preload * TWO_OVER_PI * math.atan(self.k_preload * dev)) / m.gain
        self.current_demand = z_ff
        u = m.resistance * z_ff + self.kp * e + self.integral - self.kd * v
        supply = m.supply
        if (e > self.deadband and u < supply) or (e < -self.deadband and u > -supply):
            integral = self.integral + self.ki_t * e
            self.integral = min(max(integral, -self.i_limit), self.i_limit)
        if u > supply:
            u = supply
        elif u < -supply:
            u = -supply
        m.voltage = u
        return u
