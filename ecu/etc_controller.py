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
RAMP_SPEED_SHARE: Final = 0.5
"""Setpoint changes faster than this share of the nominal no-load plate speed are steps."""
RAMP_HOLD_EXTRA_S: Final = 1e-3
RAMP_START_SHARE: Final = 0.5
RAMP_END_SHARE: Final = 0.5
"""A ramp sample whose rate is below this share of the ramp's (or reversed) ends the smoothing: the ramp's last
(partial) frame or a new ramp, taken as it comes (smoothed, a finished 300 deg/s ramp ran on at 150 deg/s)."""
SETPOINT_FRAME_S: Final = 0.01
OPEN_BRIDGE_A: Final = 0.05
OPEN_BRIDGE_PREDICTED_A: Final = 0.5
"""A measured current below ``OPEN_BRIDGE_A`` (5 sensor noise sigmas) while the model predicts more than
``OPEN_BRIDGE_PREDICTED_A`` (ten times as much) means an open bridge, not a model error."""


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
    braking: float = 1200.0
    """a_b, rad/s²: the deceleration the surface asks for far from the target. Robust choice (the
    β argument of (46) applied to the braking capacity): the nominal plate brakes at ≈ 1460 rad/s²
    (8 A), the weakest plate of the box (K_t −10 %, J +20 %, R +30 %, little friction) at ≈ 1000;
    1800 (the nominal calibration) overshot 4° there, 1200 stays ≤ 0.6°."""
    m1: float = 500.0
    """M1 of (67) (β of (45)–(46)), rad/s²: above the Coulomb level plus model errors."""
    m1_near: float = 800.0
    """M1 in the stiction region R_s (|ē| within ``escape_window_deg`` of a held setpoint; 0: ``m1``),
    rad/s². Sized by (46) for the box, not for the nominal plate: β must exceed the friction error there,
    static friction up to 2.6x the nominal Coulomb level (351 rad/s²) less the 70 % that (66) cancels,
    plus the hold current's error from the spring, preload and K_t spreads (~60): ≈ 320 rad/s². Within
    the boundary layer the switching term is M1·(2/π)·atan(k·s_w): at the layer's edge (k·|s_w| = 1)
    500 gives 250 (the plate sticks inside the layer), 800 gives 400. Far from the target ``m1``
    keeps 500 (a larger one overshoots the large steps on the weakest plate)."""
    m1_rest: float = 550.0
    """M1 inside the hold band (|ē| < ``hold_band_deg``) of a held setpoint, rad/s²: there the plate is
    within the verdict band and the switching term mostly turns the speed estimate's noise (0.3-0.9 rad/s
    at rest on a x2 sensor) into current (M1·(2/π)·k per rad/s inside the layer: 1020 at ``m1_near``,
    700 here), which shook low-friction plates (static band ±0.4 A for a x0.5 plate) so that they never
    came to rest to be held. Not smaller: a sticky plate at rest inside the band still needs the
    switching term to finish its approach (tried over the box at seeds 0 and 1: 150, 300 and 400 lose
    stiction instances or a default-vehicle seed, 650 a default seed; 550 passes both)."""
    k_surface: float = 2.0
    """k of sgn_k(s_w) (§2.4), s/rad: the boundary layer is |s_w| ≲ 1/k."""
    reach: float = 100.0
    """q, 1/s: proportional part of the reaching law ṡ_w = −M1·sgn_k(s_w) − q·s_w."""
    reach_tracking: float = 600.0
    """q, 1/s, on the part of |s_w| beyond ``reach_zone`` while the reference is a ramp (or was one
    less than ``track_window_s`` ago): the reaching phase at a ramp's start and end, where the
    reference is one frame ahead of (or past) the plate. With q = 100 the reaching law asked for
    ≈ 1200 rad/s² at |s_w| ≈ 3.5 rad/s (the overshoot at a 270 deg/s ramp's end), below the
    current limit; the PID brakes out of it at full voltage and won by 1-6 % of the RMS above
    220 deg/s (the braking curve's a_b was not the cause: 1500 changed nothing). q = 200-400 on the
    whole of s_w while tracking passed most of those, but its gain on the speed estimate's noise
    shook the plate (the speed-estimate verdict failed on noisy sticky plates): hence only beyond
    the zone. The robustness argument of (46) is unchanged: a larger reaching term only shortens
    the reaching phase, the sliding phase inside the zone keeps M1 and q."""
    reach_zone: float = 3.5
    """rad/s: |s_w| within which ``reach_tracking`` adds nothing: about 4σ of the speed estimate's noise
    on a ×2 sensor (0.3-0.9 rad/s), so that the extra gain acts on a reaching phase, not on noise. Over
    the box at seeds 0 and 1: 2 rad/s raised the speed-estimate error of noisy friction ×2 plates past
    its limit (three instances), 3 rad/s one instance per seed, 3.5 one at seed 0 (0.254, was 0.244)."""
    track_window_s: float = 0.05
    """After a ramp's last sample the reaching phase it leaves (the overshoot of the extrapolated
    frame, ≈ 3 deg at 300 deg/s, and the return) counts as tracking for this long."""
    current_jump_a: float = 3.0
    """In the tracking reaching phase (above), a current demand further than this from the predicted
    current is reached deadbeat (``current_pole`` 0): the ramp start needs the full voltage at once,
    not after the pole's 1-2 ms (with pole 0.6 the voltage rose 8, 11, 12 V over the first periods
    of a ramp while the PID's was 12 V at once)."""
    k_friction: float = 8.0
    """k of sgn_k(ẋ) in the Coulomb term of (66), s/rad."""
    friction_share: float = 0.7
    """Fraction of the nominal Coulomb level that (66) cancels (the rest damps)."""
    k_preload: float = 1.0 / (0.2 * DEG)
    """k of sgn_k(x − x0) in the preload term of (66), 1/rad."""
    escape_rate: float = 20000.0
    """Stiction escape, rad/s³: while the plate near the target is outside the hold band and
    not approaching it (its filtered angle moved towards it by less than ``motion_band_deg`` over
    ``motion_window_s``),
    β of (46) grows at this rate until the plate breaks away. Robustness (46): β must exceed
    the friction error |Δμ|; it is found on line instead of assumed (static friction of the
    box: 0.5 to 2.6 times the nominal Coulomb level)."""
    hold_band_deg: float = 0.07
    """|ē| (the filtered error) outside which the stiction escape acts on a plate at rest, and inside
    which ``m1_rest`` replaces ``m1_near``. A hold itself begins on the windowed mean
    (``rest_hold_band_deg``): the current demand is frozen at the nominal spring-and-preload current
    (the static friction holds the plate; no noise reaches the voltage, no stick-slip hunting)."""
    release_band_deg: float = 0.1
    """The verdict band: a held plate is released to the sliding-mode law when the mean error of the
    hold exceeds this by ``release_sigmas`` of that mean's noise (or |ē| leaves the escape window: a
    real disturbance)."""
    error_filter_s: float = 4e-3
    """Time constant of ē, the error the stiction escape and the choice of M1 decide on (the sensor noise of
    a worn sensor, 0.1 deg 1 sigma per track, averaged down by ≈ 3 in the held state)."""
    escape_window_deg: float = 1.0
    """The escape acts only within this |ē| (near the target; no wind-up during a large step)."""
    stuck_speed: float = 1.0
    """rad/s: a plate faster than this (well above the estimate's noise) is moving."""
    motion_band_deg: float = 0.04
    """A plate whose filtered error ē moved less than this over ``motion_window_s`` is at rest."""
    motion_window_s: float = 5e-3
    hold_judge_s: float = 24e-3
    """The mean error of a hold is judged against ``release_band_deg`` after this long: σ/√24 of the fused
    sensors is ≈ 0.011 deg for a x1.5 sensor (after 8 samples, 0.019: a plate held at 0.07 deg was released
    on noise and hunted)."""
    release_sigmas: float = 2.0
    """A judged hold is released when its mean error exceeds ``release_band_deg`` by this many standard
    deviations of the mean (estimated from the held samples' own spread, the sensor noise): a plate at
    rest inside the verdict band is not released on noise (a correction smaller than a stick-slip step
    only hunts)."""
    hold_early_judge_s: float = 8e-3
    """Before ``hold_judge_s`` a hold is released only if the mean exceeds twice the release band (a plate
    moved by something else, 4σ of the 8-sample mean of a x2 sensor beyond the band)."""
    hold_window_s: float = 50e-3
    """The mean error of a hold is the mean of the samples since it began up to this long, then a running
    mean over about this long (a plate moved by something else during a long hold, e.g. by the last
    commands before a bus silence, is released within this time, not after as long as the hold lasted)."""
    hold_speed: float = 0.5
    """rad/s: the speed estimate must be below this for a hold to begin."""
    rest_window_s: float = 8e-3
    """A hold begins on sample means, not on single noisy samples: the mean angle of the last
    ``rest_window_s`` (σ/√n of the fused sensors: ≈ 0.02 deg for a worn x1.5 sensor at 8 samples) must
    lie inside the hold band, and it must differ from the mean of the window before by less than
    ``rest_band_deg`` (the plate at rest), for ``rest_window_s`` in a row."""
    rest_band_deg: float = 0.07
    """Largest move of the windowed mean angle over one ``rest_window_s`` for a plate at rest: 0.07 deg
    in 8 ms is 9 deg/s (0.15 rad/s), at which even a x0.5 plate coasts ≈ 0.01 deg on its Coulomb
    friction. The difference of two 8-sample means of a plate at rest has σ ≈ 0.035 deg on a x2 sensor:
    at 0.05 deg (1.4σ) one window in six failed, so eight in a row rarely passed and a plate at rest on
    a noisy sensor waited 30-60 ms to be held while the law shook it (at 2σ: one in twenty). A hold
    begun on a plate moving at 20-40 deg/s (what the single-sample test let through) coasted 0.05 deg
    out of it; this band is far below that."""
    rest_hold_band_deg: float = 0.08
    """|mean angle − x_r| over ``rest_window_s`` below which a plate at rest is held: inside the verdict
    band (0.1 deg) by ≈ 1σ of the 8-sample mean of a x2 sensor, and wider than ``hold_band_deg`` on ē, where
    the escape starts (a plate at rest between the two was shaken by the escape and the switching term
    without breaking away, and never counted as held)."""
    breakaway_speed: float = 0.3
    """rad/s: a plate moving towards the target faster than this has broken away (β's escape ends)."""
    stiction_share: float = 0.5
    """Share of the nominal Coulomb level asked for at once against a plate at rest outside the
    hold band (the least friction a throttle body has: new, warm; the escape adds the rest)."""
    breakaway_decay: float = 0.5
    """Per period factor on β's escape part once the plate moves (a decay, not a reset: a noise
    blip of the plate's measured move does not undo the escape). The escape has grown past the static
    friction by then; what is left of it once the plate slips is surplus energy that carries the plate
    past a 0.2 deg target into a stick on the other side, and a new escape the other way (a stick-slip
    limit cycle: motor-current ripple at the held angle over 0.3 A). ``etc_stiction`` on the default
    vehicle, noise seeds 10-59 x ECU phases 0.05-0.95 ms (500 runs): 0.9 passed 481 (8 ripple failures),
    0.5 passes 488 (3); at seeds 0-9 x the same phases 0.9 passed 97 of 100, 0.5 100, 0.3 93. Over the
    box (50 instances, seeds 0-3) 0.9 and 0.5 both pass 157 of 200, 0.3 160, 0.0 161: the box cannot tell
    them apart. Not a cure: the small-step law still fails some default-vehicle runs (docs/ecu.md)."""
    current_pole: float = 0.6
    """Closed-loop pole of the discrete current layer (0: deadbeat s_z,k+1 = 0)."""
    observer_pole: float = 0.9
    """Eigenvalues of Φ22 + L·Φ12 of the speed observer (0: deadbeat, exact in n samples)."""
    disturbance_observer: bool = True
    """Estimate a lumped constant acceleration d with the plate speed (n = 3) and cancel it."""
    coulomb_rate: float = 10.0
    """1/τ, 1/s, of the means of the on-line Coulomb level μ̂ (:meth:`_PlateModel._adapt_coulomb`; 0: the
    nominal μ̄ only)."""
    coulomb_speed: float = 1.0
    """rad/s: μ̂ adapts only while the speed estimate is beyond this (the plate slides, well above the
    estimate's noise) in the same direction for two samples."""
    coulomb_speed_max: float = 6.0
    """rad/s: nor beyond this (a step's transient, where the viscous error, ±50 % of 4.2/s, is as large as
    the friction error)."""
    coulomb_accel: float = 300.0
    """rad/s²: nor while the modelled acceleration exceeds this (the inertia error, ±20 % of it)."""
    coulomb_min_s: float = 0.03
    """Sliding time in a direction before its mean enters μ̂ (the two-way estimate once both have it)."""
    coulomb_low: float = 1.0
    coulomb_high: float = 2.6
    """Bounds of μ̂ as shares of μ̄: up to the box's static friction (2.6), not below the nominal level. What
    failed was the return after a ramp's end on sticky plates (friction ×2: the speed estimate 60-100 deg/s
    high); on ×0.5 plates a μ̂ learned down to 0.5 made the speed estimate worse, not better (``etc_tracking``
    seed 0 instance 8: 0.240 → 0.262 of the RMS speed, the limit 0.25; with 0.4 as the bound)."""
    disturbance_share: float = 1.0
    """Weight of the O(T²) disturbance estimate (17) in the current layer (0: off)."""
    position_gain: float = 1.0
    """Weight of the new measurement in the angle the law uses: x = ŷ + g·(y − ŷ), ŷ the
    observer's one-step prediction (1: the raw sample; < 1 filters the sensor noise)."""
    position_gain_near: float = 0.5
    """The same weight in the stiction region of a step's target (the setpoint constant and not the end
    of a ramp, |ē| within ``escape_window_deg``), for the law only (the hold's and the rest test's means
    keep the raw samples): there a sample's noise (0.07 deg on a x2 sensor, through C1 and the switching
    term about 1 A of demand) exceeds the whole static-friction band of a x0.5 plate (±0.4 A) and shook
    such plates so that they never came to rest to be held; half the innovation halves it. Over the box
    (``etc_stiction``, 50 instances, with ``rest_band_deg`` 0.07): 43 instead of 35 pass at seed 0,
    37 instead of 35 at seed 1 (0.4: 38 and 42; 0.3: 41 at seed 0). The price is lag: the prediction
    assumes the nominal friction, so a low-friction plate that broke away is seen late and can overshoot
    the 0.1 deg band (the remaining failures of that kind)."""
    braking_load_share: float = 1.0
    """Share of the nominal spring-and-preload load at the target taken off a_b where it acts along the
    approach, on a step (:meth:`EtcSlidingModeController._set_braking`; 0: one a_b both ways). At 20 deg
    the nominal load is ≈ 200 rad/s² downwards: the weakest plate of the box (J +20 %, K_t −10 %,
    R +30 %, spring +15 %, preload +20 %) brakes at ≈ 1000 rad/s² less ≈ 230 of that load and overshot
    the 80 → 20 deg step by 2.1 deg (limit 2) when asked for 1200. ``etc_step`` over the box (50
    instances, compiled): seeds 0-3 pass 191 of 200 with 1, 188 with 0 (won: seed 0 instance 9, seed 1
    instance 5, seed 2 instance 3, seed 3 instances 3 and 9; lost: seed 1 instance 20, a 0.11 deg rest
    against 0.1, and seed 3 instance 38, current ripple); ``etc_stiction`` and ``etc_tracking``
    unchanged at seeds 0 and 1 (along a ramp, and on a ramp's hedged first frame, the curve keeps one
    a_b: with the load there ``etc_tracking`` seed 1 instance 8 lost to the PID by 0.6 % of the RMS)."""
    braking_floor: float = 0.5
    """a_b of the braking curve is at least this share of ``braking``."""
    ramp_speed_share: float = RAMP_SPEED_SHARE
    """A setpoint change is a ramp sample if its rate (the change over the interval since the
    previous change) is at most this share of the nominal plate's no-load speed at full supply
    (supply / back-EMF constant, ≈ 1790 deg/s: ≈ 900 deg/s); faster: a step. The rule depends
    only on the nominal model, not on any scenario's ramp rate."""
    ramp_hold_extra_s: float = RAMP_HOLD_EXTRA_S
    ramp_start_share: float = RAMP_START_SHARE
    """The first change after a hold may be the first sample of a ramp: extrapolate it for one
    frame at this share of the rate it implies over one ``setpoint_frame_s`` (0: a step)."""
    setpoint_frame_s: float = SETPOINT_FRAME_S
    """The ``Driver_Cmd`` cycle time of the bus contract (the DBC's GenMsgCycleTime)."""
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
    """PID on the plate angle with friction and setpoint-rate feed-forward (tuned at 1 ms).

    Units: V/rad, V/(rad·s), V·s/rad. The defaults are the result of
    ``python -m tools.tune_etc_pid`` (reproducible: Nelder–Mead of
    :func:`scipy.optimize.minimize` from the previous grid-search gains, on the
    *nominal* plant, over the profiles of ``etc_step``, ``etc_tracking`` and
    ``etc_stiction``; the cost is the sum of each scenario's key numbers over
    their limits, with a penalty for every failed verdict). Like the SMC, the PID
    knows only :class:`~ecu.nominal.EtcNominal`.
    """

    kp: float = 300.8
    ki: float = 606.4
    kd: float = 2.597
    friction_share: float = 0.7044
    """Share of the nominal Coulomb level fed forward, in the direction of the motion asked for."""
    k_friction: float = 8.0
    """k of sgn_k(ẋ_r + C_f·e) in the friction feed-forward, s/rad."""
    c_friction: float = 51.35
    """C_f, 1/s: the error's weight in the direction of the friction feed-forward."""
    rate_share: float = 1.0
    """Weight of the setpoint-rate feed-forward (back EMF and viscous friction at ẋ_r)."""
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


class _Reference:
    """x_r and ẋ_r from the setpoint stream (both controllers): ramp samples and steps.

    A change is a ramp sample if its rate (the change over the interval since
    the previous change, at most ``hold_max_s`` earlier) is below
    ``rate_max`` (a share of the nominal plate's no-load speed: no scenario's
    ramp rate enters); otherwise, and for the first change after a hold, a step.
    A ramp sample is extrapolated at the estimated rate for as long as the
    interval that brought it (one frame) plus ``extra_s``; if no new value has
    come by then the ramp has ended and x_r is the last value (at most one
    frame's move past the target). A change that arrives less than two frames
    after the previous one spans one frame of the sender's clock: its rate is
    the change over one frame, whatever the arrival jitter (on a real bus a
    frame delayed 5 ms and the next on time would otherwise read as half and
    twice the ramp's rate); a longer interval counts its whole frames.
    """

    def __init__(self, period_s: float, rate_max: float, extra_s: float, hold_max_s: float = 0.03,
                 start_share: float = 0.0, frame_s: float = 0.01) -> None:
        self.period = period_s
        self.rate_max = rate_max
        self.start_share = start_share
        self.frame_steps = max(round(frame_s / period_s), 1)
        self.extra_steps = max(round(extra_s / period_s), 0)
        self.hold_max_steps = max(round(hold_max_s / period_s), 1)
        self.reset()

    def reset(self) -> None:
        self.setpoint = math.nan
        self.rate = 0.0
        self.ramp_rate = 0.0
        self.since_change = 0
        self.hold_steps = 0
        self.ramp_samples = 0

    def update(self, setpoint: float) -> tuple[float, float]:
        period = self.period
        last = self.setpoint
        if setpoint != last:
            jump = setpoint - last
            steps = self.since_change
            frame = self.frame_steps
            if steps and steps < 2 * frame:  # one frame of the sender's clock, whatever the arrival jitter
                rate = jump / (frame * period)
            else:  # frames lost on the way (or a pause): the interval's whole frames
                rate = jump / (round(steps / frame) * frame * period) if steps else math.inf
            if steps and steps <= self.hold_max_steps and -self.rate_max < rate < self.rate_max:
                ramp_rate = self.ramp_rate
                if self.ramp_samples and rate * ramp_rate > 0.0 and (
                        RAMP_END_SHARE * ramp_rate < rate < ramp_rate / RAMP_END_SHARE
                        or ramp_rate / RAMP_END_SHARE < rate < RAMP_END_SHARE * ramp_rate):
                    self.ramp_rate += 0.5 * (rate - ramp_rate)  # the same ramp: smooth the frame jitter
                elif self.ramp_samples:  # much slower (the ramp's last, partial frame) or reversed: take it
                    self.ramp_rate = rate
                else:  # the second sample of a ramp: its first real rate, nothing to smooth
                    self.ramp_rate = rate
                    self.ramp_samples = 1
            elif steps > self.hold_max_steps and self.start_share > 0.0 and -self.rate_max < (
                    jump / (self.frame_steps * period)) < self.rate_max:
                # the first change after a hold: a step or the first sample of a ramp that began one
                # frame ago; hedge with ``start_share`` of that ramp's rate (confirmed or dropped
                # by the next frame)
                self.ramp_rate = self.start_share * jump / (self.frame_steps * period)
                self.ramp_samples = 0
                steps = self.frame_steps
            else:  # a step, or the first change after a hold (a ramp is known from its second sample)
                self.ramp_rate = 0.0
                self.ramp_samples = 0
            self.hold_steps = min(steps + self.extra_steps, self.hold_max_steps)
            self.setpoint = setpoint
            self.since_change = 0
        since = self.since_change = self.since_change + 1
        if since > self.hold_steps:  # no new sample within a frame: the ramp has ended
            self.rate = 0.0
            return setpoint, 0.0
        rate = self.rate = self.ramp_rate
        return setpoint + rate * (since - 1) * period, rate


def _advance_unseen(m: _PlateModel, current_a: float, samples: int) -> float:
    """Before a period's sample: the observer advances over the ``samples - 1`` samples the ECU did not
    see, on its own predictions (:meth:`_PlateModel.observe` with ``measured=False``); returns the
    speed estimate (``samples == 0``: the last one, the observer stays at the sample it has seen).

    The plant samples every period and each ``ETC_Sensor`` frame carries one sample. A frame
    delayed behind other frames (arbitration: the 10 ms frames, the ECU's own command) arrives
    after the ECU's task ran: that period sees the last period's sample again (``samples == 0``)
    and the next one two new ones (``samples == 2``). The observer (28)–(34) advances one sample
    per call, so a sample taken twice would tell it the plate stood still for a period (and the
    next one that it moved twice as far), and a sample lost would shift its time base. For a
    repeated sample the law predicts across its age (more than a period: two voltages,
    :meth:`EtcSlidingModeController._set_delay`) from the observer's estimate at that sample.
    """
    for _ in range(samples - 1):
        m.observe(0.0, current_a, False)
    return m.speed


class _PlateModel:
    """What both controllers share: the nominal model (63) and the speed observer."""

    def __init__(self, nominal: EtcNominal, timing: EtcTiming, observer_pole: float,
                 disturbance: bool, coulomb_rate: float = 0.0, coulomb_speed: float = 1.0,
                 coulomb_range: tuple[float, float] = (1.0, 1.0), coulomb_min_s: float = 0.03,
                 coulomb_speed_max: float = 6.0, coulomb_accel: float = 300.0) -> None:
        self.nominal = nominal
        self.timing = timing
        t = timing.period_s
        self.period_s = t
        self.spring = nominal.spring          # a12·a21
        self.viscous = nominal.a22
        self.gain = nominal.plate_gain         # a12·a23
        self.preload = nominal.preload         # a12·κ
        self.coulomb_nominal = nominal.coulomb  # a12·μ̄
        self.coulomb = nominal.coulomb         # a12·μ: the estimate (the nominal one unless adapted)
        self.coulomb_gain = coulomb_rate * t if disturbance else 0.0
        self.coulomb_speed = coulomb_speed
        self.coulomb_speed_max = coulomb_speed_max
        self.coulomb_accel = coulomb_accel
        self.coulomb_min_steps = max(round(coulomb_min_s / t), 1)
        self._coulomb_up = self._coulomb_down = 0.0
        self._coulomb_up_n = self._coulomb_down_n = 0
        self.coulomb_low = coulomb_range[0] * nominal.coulomb
        self.coulomb_high = coulomb_range[1] * nominal.coulomb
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
        self.voltage_before = 0.0

    def observe(self, position: float, current: float, measured: bool = True) -> float:
        """Speed estimate at the new sample (plate rad/s) from the observer (28)–(34).

        ``measured=False``: a sample the ECU did not see (its frame was lost, or came together with
        the next one); the observer's own prediction stands in for it (a zero innovation,
        ``position`` is not used) and :attr:`position` is that prediction afterwards.
        """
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
        # the stick test on the static friction: at least the nominal level (a plate's static friction is
        # up to 1.3 times its sliding friction; the estimate μ̂ is of the sliding one)
        stick = coulomb if coulomb > self.coulomb_nominal else self.coulomb_nominal
        if -0.05 < v < 0.05 and -stick < static < stick:
            accel_in = -self.spring * x - self.viscous * v - d  # stuck: no acceleration
        else:
            ref = v if (v > 0.05 or v < -0.05) else static
            accel_in = drive - (coulomb if ref > 0.0 else -coulomb)
        obs.propagate(accel_in)
        if not measured:
            position = obs.y_hat
        speed = obs.correct(position)
        if self.coulomb_gain and measured:
            # a steady slide: the speed beyond its noise and below the step transients, the modelled
            # acceleration small (the inertia and viscous errors would enter μ̂ otherwise)
            lo, hi = self.coulomb_speed, self.coulomb_speed_max
            a_model = accel_in + self.spring * x + self.viscous * v + d
            if -self.coulomb_accel < a_model < self.coulomb_accel and (
                    (lo < speed < hi and lo < v < hi) or (-hi < speed < -lo and -hi < v < -lo)):
                self._adapt_coulomb(1.0 if speed > 0.0 else -1.0)
        self.position, self.current, self.speed = position, current, speed
        self.disturbance = obs.disturbance
        return speed

    def _adapt_coulomb(self, direction: float) -> None:
        """On-line Coulomb level a12·μ of (63) from the observer's lumped disturbance, while the plate slides.

        The observer (28)–(34) lumps every model error into a constant acceleration d. The Coulomb
        part of it, (μ̂ − μ)·a12·sgn(ẋ), switches sign with the motion, which a constant cannot hold:
        after each reversal d is wrong by twice the friction error (on a ×2 plate 2·135 rad/s²) until
        it has converged again, and the speed estimate is off by tens of degrees per second. While the
        plate slides one way the observer's total of the two terms, F = d − μ̂·sgn(ẋ), is
        D − μ·sgn(ẋ), D the direction-independent error (spring, preload, K_t: up to ≈ 60 rad/s²,
        as large as the friction error of a ×0.5 plate). Its means over the motions each way
        (exponentially weighted, ``coulomb_gain`` = T/τ per sliding period) separate the two:
        μ̂ = (F̄₋ − F̄₊)/2 once each direction has slid for ``coulomb_min_steps``. Before that, from
        one direction alone, D and μ cannot be told apart: μ̂ = ∓F̄± (D taken as 0), which the lower
        bound μ̄ keeps from going below the nominal level (a plate that slides only one way keeps μ̄ or
        a higher level; on ``etc_tracking`` this one-way estimate lowered the worst speed-estimate error
        of seed 0 from 0.244 to 0.238 of the RMS speed and the mean from 0.151 to 0.148). μ̂ is bounded
        to [``coulomb_low``, ``coulomb_high``]. d takes the change with the opposite sign
        (:meth:`PlateSpeedObserver.shift_disturbance`), so the observer's prediction of the next sample
        is unchanged and only its split moves.
        """
        total = self.observer.disturbance - self.coulomb * direction
        gain = self.coulomb_gain
        if direction > 0.0:
            n = self._coulomb_up_n = self._coulomb_up_n + 1
            self._coulomb_up += (total - self._coulomb_up) * (gain if n * gain > 1.0 else 1.0 / n)
        else:
            n = self._coulomb_down_n = self._coulomb_down_n + 1
            self._coulomb_down += (total - self._coulomb_down) * (gain if n * gain > 1.0 else 1.0 / n)
        up = self._coulomb_up_n >= self.coulomb_min_steps
        down = self._coulomb_down_n >= self.coulomb_min_steps
        if up and down:
            c_new = 0.5 * (self._coulomb_down - self._coulomb_up)
        elif up:  # one direction only: D taken as 0 (μ̂ only rises above μ̄ on it, see the bounds)
            c_new = -self._coulomb_up
        elif down:
            c_new = self._coulomb_down
        else:
            return
        c = self.coulomb
        if c_new < self.coulomb_low:
            c_new = self.coulomb_low
        elif c_new > self.coulomb_high:
            c_new = self.coulomb_high
        self.observer.shift_disturbance((c_new - c) * direction)
        self.coulomb = c_new

    def take(self, position: float, current: float, samples: int, unseen_current: float) -> float:
        """The speed estimate after a period that brought ``samples`` new sensor samples (both controllers'
        sample handling): one, :meth:`observe` it; none, the observer stays at the sample it has; two or more,
        it advances over the unseen ones on its predictions with ``unseen_current`` (:func:`_advance_unseen`),
        then observes the newest."""
        if samples == 1 or not self.started:
            return self.observe(position, current)
        v = _advance_unseen(self, unseen_current, samples)
        if samples > 1:
            v = self.observe(position, current)
        return v

    def reset(self) -> None:
        self.started = False
        self.coulomb = self.coulomb_nominal
        self._coulomb_up = self._coulomb_down = 0.0
        self._coulomb_up_n = self._coulomb_down_n = 0
        self.voltage = 0.0
        self.voltage_before = 0.0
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
       ξ's cancel), plus a proportional reaching term. In the stiction region
       R_s of (42), judged on sample means: a plate whose 8 ms mean angle has
       rested within the hold band for 8 ms is *held* (the demand is the
       nominal spring-and-preload current, no sensor noise reaches the
       voltage) until the mean error of the hold leaves the verdict band by
       two standard deviations of that mean; inside the band M1 is smaller
       (``m1_rest``: the speed estimate's noise must not shake the plate);
       outside it (on the filtered error ē) and not approaching the target,
       β_s grows (from half the nominal Coulomb level in the direction asked
       for) until the plate breaks away.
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
                                 g.disturbance_observer, g.coulomb_rate, g.coulomb_speed,
                                 (g.coulomb_low, g.coulomb_high), g.coulomb_min_s,
                                 g.coulomb_speed_max, g.coulomb_accel)
        self.c1 = g.c1
        self.braking = g.braking
        self._curve = (g.braking / (2.0 * g.c1 * g.c1), 2.0 * g.braking, g.braking / (2.0 * g.c1), g.braking)
        """φ's braking curve with one a_b both ways: (knee, 2·a_b, a_b/(2·C1), a_b)."""
        self.m1 = g.m1 * TWO_OVER_PI
        self.m1_near = (g.m1_near if g.m1_near > 0.0 else g.m1) * TWO_OVER_PI
        self.reach = g.reach
        self.reach_extra = g.reach_tracking - g.reach
        self.reach_zone = g.reach_zone
        self.track_steps = max(round(g.track_window_s / self.timing.period_s), 0)
        self.current_jump = g.current_jump_a
        self.m1_rest = g.m1_rest * TWO_OVER_PI
        self.k_surface = g.k_surface
        self.friction_unshared = (1.0 - g.friction_share) * self.model.coulomb_nominal
        self.k_friction = g.k_friction
        self.preload_term = self.model.preload * TWO_OVER_PI
        self.k_preload = g.k_preload
        self.escape_step = g.escape_rate * self.timing.period_s
        self.hold_band = g.hold_band_deg * DEG
        self.release_band = g.release_band_deg * DEG
        self.error_gain = 1.0 - math.exp(-self.timing.period_s / g.error_filter_s)
        self.stuck_speed = g.stuck_speed
        self.breakaway_decay = g.breakaway_decay
        self.escape_window = g.escape_window_deg * DEG
        self.motion_band = g.motion_band_deg * DEG
        self.hold_speed = g.hold_speed
        self.hold_min_steps = max(round(g.hold_judge_s / self.timing.period_s), 1)
        self.hold_early_steps = max(round(g.hold_early_judge_s / self.timing.period_s), 1)
        self.release_sigmas = g.release_sigmas
        self.hold_window_steps = max(round(g.hold_window_s / self.timing.period_s), self.hold_min_steps)
        self.breakaway_speed = g.breakaway_speed
        self.stiction_level = g.stiction_share * self.model.coulomb
        self.motion_steps = max(round(g.motion_window_s / self.timing.period_s), 1)
        self.rest_steps = max(round(g.rest_window_s / self.timing.period_s), 1)
        self.rest_band = g.rest_band_deg * DEG * self.rest_steps
        self.rest_hold_band = g.rest_hold_band_deg * DEG
        self.current_pole = g.current_pole
        self.disturbance_share = g.disturbance_share
        self.reference = _Reference(self.timing.period_s,
                                    g.ramp_speed_share * self.model.supply / self.model.back_emf,
                                    g.ramp_hold_extra_s, start_share=g.ramp_start_share,
                                    frame_s=g.setpoint_frame_s)
        self.position_gain = g.position_gain
        self.position_gain_near = g.position_gain_near
        self.braking_load_share = g.braking_load_share
        self.braking_floor = g.braking_floor
        self._set_braking(self.model.x0)
        self._delay_key = -1
        self._delay_cache: dict[float, tuple[float, float]] = {}
        self._set_delay(self.timing.delay_s)
        self.reset()

    def _set_braking(self, xr: float) -> None:
        """The braking curve of φ for a target ``xr``, per direction of the approach.

        The braking deceleration a_b is asked of the motor. Where the nominal spring and preload at the
        target act along the approach (a move down to a target above limp-home, up to one below it),
        the motor must brake against them as well: the curve asks a_b less that load (times
        ``braking_load_share``, at least ``braking_floor`` of a_b), so that the weakest plate of the box
        can still brake as the curve asks. Against the approach the load helps braking; a_b stays.
        """
        m = self.model
        dev = xr - m.x0
        load = m.spring * dev - (m.preload if dev > 0.0 else -m.preload if dev < 0.0 else 0.0)
        share = self.braking_load_share
        floor = self.braking_floor * self.braking
        down = max(self.braking - share * max(-load, 0.0), floor)  # e > 0: the plate comes down
        up = max(self.braking - share * max(load, 0.0), floor)     # e < 0: the plate goes up
        c1 = self.c1
        self._curve_down = (down / (2.0 * c1 * c1), 2.0 * down, down / (2.0 * c1), down)
        self._curve_up = (up / (2.0 * c1 * c1), 2.0 * up, up / (2.0 * c1), up)
        self._brake_xr = xr

    def _tracking(self, ef: float, xr_rate: float) -> bool:
        """The reference is a ramp, or was one less than ``track_window_s`` ago, or is the hedged first
        frame of one (the first change after a hold) with the plate outside the escape window (a
        0.2 deg step of ``etc_stiction`` is not: the stiction region keeps its own gains)."""
        ref = self.reference
        if ref.ramp_samples:
            return xr_rate != 0.0 or ref.since_change <= self.track_steps
        return ref.ramp_rate != 0.0 and not -self.escape_window < ef < self.escape_window

    def _set_delay(self, delay_s: float) -> None:
        """The delay d from the sample to the new voltage acting, and the current's decays across it.

        d < T: the last voltage acts over [0, d] after the sample (``decay_delay`` = e^(a33·d)) and the
        new one until the next sample (``decay_rest`` = e^(a33·(T − d))). T <= d < 2T (the ECU runs
        before this period's frame has come, on the last one, or that frame waited behind others):
        the voltage before the last acts over [0, d − T] (``decay_delay`` = e^(a33·(d − T))), the last
        one over the rest, the next sample is taken under it (``decay_rest`` = e^(a33·(2T − d))), and
        the new voltage acts only after that sample.
        """
        period = self.timing.period_s
        delay_s = min(max(delay_s, 0.0), 1.95 * period)
        cached = self._delay_cache.get(delay_s)
        if cached is None:
            a33 = self.model.a33
            if delay_s < period:
                cached = (math.exp(a33 * delay_s), math.exp(a33 * (period - delay_s)))
            else:
                cached = (math.exp(a33 * (delay_s - period)), math.exp(a33 * (2.0 * period - delay_s)))
            if len(self._delay_cache) < 256:
                self._delay_cache[delay_s] = cached
        self.delay = delay_s
        self.two_voltages = delay_s >= period
        self.decay_delay, self.decay_rest = cached

    @property
    def speed_estimate(self) -> float:
        """Latest plate speed estimate, rad/s."""
        return self.model.speed

    def debug_values(self) -> tuple[float, float, float]:
        """``(s_w, ẋ, d)`` of the last period, SI units.

        ``s_w`` (rad/s): the first layer's sliding variable ė + φ(e) (44)–(46) that the
        switching term −M1·sgn_k(s_w) acts on; ``ẋ`` (rad/s): the plate-speed estimate of
        the observer (28)–(34); ``d`` (rad/s²): the observer's lumped disturbance
        acceleration (the model error the law cancels; with the stiction escape β it
        explains the current asked for).
        """
        return self.surface, self.model.speed, self.model.disturbance

    def reset(self) -> None:
        """Forget the state (after a fallback): the next step re-initializes from the sample."""
        self.model.reset()
        self.current_error = 0.0
        self.predicted_current = 0.0
        self.escape = 0.0
        self._near = False
        self.error_filtered = 0.0
        self.holding = False
        self.hold_current = 0.0
        self.hold_target = 0.0
        self.escape_sign = 0.0
        self.current_filtered = 0.0
        self._hold_mean = 0.0
        self._hold_square = 0.0
        self._hold_last = 0.0
        self._hold_n = 0
        self._last_xr = 0.0
        self._ef_history = [0.0] * self.motion_steps
        self._xr_history = [0.0] * self.motion_steps
        self._x_history = [0.0] * (2 * self.rest_steps)
        self._x_index = 0
        self._x_count = 0
        self._rest_count = 0
        self._x_new = 0.0
        self._x_old = 0.0
        self._ef_index = 0
        self.demand_filtered = 0.0
        self.surface = 0.0
        self.current_demand = 0.0
        self.reference.reset()

    def step(self, position_deg: float, current_a: float, setpoint_deg: float,
             delay_s: float | None = None, samples: int = 1) -> float:
        """One period: measured angle (deg), current (A), setpoint (deg) → voltage (V).

        ``delay_s`` overrides the timing's delay for this period (the node
        knows the age of the sample it uses). ``samples``: how many sensor samples were taken
        since the sample of the last period (the frame counter's step): 1 as a rule; 0 when this
        period's frame came late and the sample is the last period's again; 2 or more after that,
        or when frames were lost (:func:`_advance_unseen`).
        """
        m = self.model
        if delay_s is not None:
            key = round(delay_s * 1e5)  # 10 µs resolution: the exponentials are cached
            if key != self._delay_key:
                self._delay_key = key
                self._set_delay(key * 1e-5)
        x = position_deg * DEG
        started = m.started
        v = m.take(x, current_a, samples, self.predicted_current)
        if self.position_gain != 1.0 and started:
            x -= (1.0 - self.position_gain) * m.observer.e_y
        x_law = x  # the angle the law uses; in the stiction region it leans on the observer's prediction
        if self._near and started:
            x_law = x - (1.0 - self.position_gain_near) * m.observer.e_y
        d = self.delay
        if started and samples == 1:  # (17) on the current equation: measured minus predicted
            predicted = self.predicted_current
            if (-OPEN_BRIDGE_A < current_a < OPEN_BRIDGE_A
                    and not -OPEN_BRIDGE_PREDICTED_A < predicted < OPEN_BRIDGE_PREDICTED_A):
                # no current where the model expects some: the bridge is off (the plant's safe state after
                # a command timeout), not a model error; (17) would wind the voltage up to the supply
                self.current_error = 0.0
            else:
                self.current_error = current_a - predicted
        # prediction across the delay (the current under the voltage still applied)
        r = m.resistance
        back_emf = m.back_emf * v
        steady_old = (m.voltage - back_emf) / r
        two_voltages = self.two_voltages
        if two_voltages:
            # d >= T: the voltage before the last acts first, for d − T, then the last for T
            steady_before = (m.voltage_before - back_emf) / r
            z_mid = steady_before + (current_a - steady_before) * self.decay_delay
            z_d = steady_old + (z_mid - steady_old) * m.decay
        else:
            z_mid = current_a
            z_d = steady_old + (current_a - steady_old) * self.decay_delay
        x0 = m.x0
        xp = x_law + v * d
        if v > 0.05 or v < -0.05:
            accel = (m.gain * current_a + m.spring * (x_law - x0) + m.viscous * v + m.disturbance
                     - (m.preload if x > x0 else -m.preload) - (m.coulomb if v > 0 else -m.coulomb))
            vp = v + accel * d
        else:
            vp = v
        # reference, clipped inside the stops
        ref_deg = setpoint_deg
        lo, hi = m.x_low, m.x_high
        xr, xr_rate = self.reference.update(ref_deg * DEG)
        if xr < lo:
            xr, xr_rate = lo, 0.0
        elif xr > hi:
            xr, xr_rate = hi, 0.0
        xr += xr_rate * d
        # first layer: s_w = ė + φ(e)
        e = xp - xr
        de = vp - xr_rate
        if xr != self._brake_xr:
            self._set_braking(xr)
        if self.reference.ramp_samples or self.reference.ramp_rate != 0.0:  # a ramp or its first frame: one a_b
            down = up = self._curve
        else:
            down, up = self._curve_down, self._curve_up
        # each curve: (knee, 2·a_b, a_b/(2·C1), a_b)
        if e > down[0]:
            root = math.sqrt(down[1] * e)
            phi = root - down[2]
            slope = down[3] / root
        elif e < -up[0]:
            root = math.sqrt(-up[1] * e)
            phi = up[2] - root
            slope = up[3] / root
        else:
            phi = self.c1 * e
            slope = self.c1
        s_w = de + phi
        self.surface = s_w
        # the error the hold and the escape decide on: ē, filtered (no prediction: the plate at rest)
        ef = self.error_filtered
        if started:
            # a known change of the reference moves ē at once (the filter is for the sensor noise)
            ef += self._last_xr - xr
            ef += self.error_gain * (x - xr - ef)
        else:
            ef = x - xr
        self.error_filtered = ef
        self._last_xr = xr
        # at rest: ē has moved less than the motion band over the last ``motion_steps`` periods
        # (the speed estimate alone cannot tell: its noise is as large as a 0.2 deg step's speed)
        hist = self._ef_history
        k = self._ef_index
        moved = ef - hist[k]
        hist[k] = ef
        # the plate's own move over the window (ē's move less the reference's: the first frame after
        # a hold extrapolates x_r, and ē relative to it stood still while the plate moved)
        moved_plate = moved + xr - self._xr_history[k]
        self._xr_history[k] = xr
        self._ef_index = k + 1 if k + 1 < len(hist) else 0
        self.current_filtered += self.error_gain * (current_a - self.current_filtered)
        # sums of the measured angle over the last ``rest_steps`` samples and over the ones before
        xh = self._x_history
        j = self._x_index
        n_rest = self.rest_steps
        j_mid = j - n_rest if j >= n_rest else j + n_rest
        x_mid = xh[j_mid]
        self._x_new += x - x_mid
        self._x_old += x_mid - xh[j]
        xh[j] = x
        self._x_index = j + 1 if j + 1 < len(xh) else 0
        if self._x_count < len(xh):
            self._x_count += 1
        rest_mean = self._x_new / n_rest - xr
        if (self._x_count >= len(xh) and -self.rest_band < self._x_new - self._x_old < self.rest_band
                and -self.rest_hold_band < rest_mean < self.rest_hold_band):
            self._rest_count += 1
        else:
            self._rest_count = 0
        # for a whole window in a row (a single window pair also matches at the turning point of a bounce)
        at_rest = self._rest_count >= n_rest
        stuck = (-self.motion_band < moved < self.motion_band
                 and -self.stuck_speed < v < self.stuck_speed and started)
        if self.holding:
            # the plate at rest: the mean of the samples since the hold began is its error (σ/√n)
            n = self._hold_n
            if n < self.hold_window_steps:
                n += 1
                self._hold_n = n
            err = x - xr
            mean = self._hold_mean = self._hold_mean + (err - self._hold_mean) / n
            step_err = err - self._hold_last
            self._hold_last = err
            # the sensor noise's variance from successive differences (a move of the plate counts once)
            noise_var = self._hold_square = self._hold_square + (0.5 * step_err * step_err - self._hold_square) / n
            # a mean of a few samples is still noise: the band doubles before the hold is judged; after,
            # the plate is released only when its mean is outside the band by ``release_sigmas`` of the
            # mean's own noise (the sample variance of the held plate is the sensors' noise; the running
            # mean over the window counts as 2·n − 1 samples)
            if n >= self.hold_min_steps:
                count = n if n < self.hold_window_steps else 2 * n - 1
                band = self.release_band + self.release_sigmas * math.sqrt(noise_var / count)
            elif n >= self.hold_early_steps:
                band = 2.0 * self.release_band
            else:
                band = math.inf
            if (xr != self.hold_target or mean > band or mean < -band
                    or ef > self.escape_window or ef < -self.escape_window):
                self.holding = False
        elif (stuck and xr_rate == 0.0 and -self.hold_speed < v < self.hold_speed and at_rest):
            self.holding = True
            self._hold_mean = x - xr
            self._hold_square = 0.0
            self._hold_last = x - xr
            self._hold_n = 1
            # the nominal current that balances spring and preload here: inside the true
            # static-friction band for every plate whose K_t, spring and preload errors leave it so
            dev_h = x - m.x0
            self.hold_current = (-m.spring * dev_h
                                 + self.preload_term * math.atan(self.k_preload * dev_h)) / m.gain
            self.hold_target = xr
            self.escape = 0.0
        pole = self.current_pole
        if self.holding:  # static friction holds the plate: keep the current, pass no noise on
            z_fl = self.hold_current
        else:
            # stiction escape: β of (46) grows while the plate near the target rests outside the
            # hold band (the stiction region R_s of (42)); it decays once the plate moves and ends
            # when ē changes sign (no wind-up, no hunting)
            escape = self.escape
            raw = x - xr
            # broken away: the plate (its filtered angle) moved towards the target by more than the motion
            # band over the window (the speed estimate cannot tell: its model's friction is not the plate's)
            if self.reference.ramp_samples:  # along a ramp: ē to the moving x_r, as before
                moved_plate = moved
            approach = moved_plate if ef < 0.0 else -moved_plate
            if escape * raw < 0.0 or ef * self.escape_sign < 0.0:
                escape = 0.0  # past the target: the plate has broken away
            # (66)'s Coulomb term: the estimate μ̂ less the nominal share left uncancelled (with μ̂ = μ̄ the
            # nominal ``friction_share``; the friction error that d held before μ̂ adapted is cancelled too)
            level = m.coulomb - self.friction_unshared
            friction = (level if level > 0.0 else 0.0) * TWO_OVER_PI * math.atan(self.k_friction * vp)
            if -self.escape_window < ef < self.escape_window and (ef > self.hold_band or ef < -self.hold_band):
                if approach < self.motion_band:
                    escape += self.escape_step if ef > 0.0 else -self.escape_step
                    # at rest the Coulomb term of (66) acts against the motion asked for (sgn ẋ = 0
                    # says nothing): the least friction of a plate, ``stiction_share`` of nominal
                    friction = self.stiction_level if ef < 0.0 else -self.stiction_level
                else:
                    escape *= self.breakaway_decay
            else:
                escape = 0.0
            self.escape = escape
            self.escape_sign = 1.0 if ef > 0.0 else -1.0
            reach = self.reach * s_w
            if xr_rate == 0.0 and -self.escape_window < ef < self.escape_window:
                m1 = self.m1_rest if -self.hold_band < ef < self.hold_band else self.m1_near
            else:
                m1 = self.m1
                # the reaching phase of a ramp (its start, its end): faster reaching beyond the zone
                zone = self.reach_zone
                if (s_w > zone or s_w < -zone) and self._tracking(ef, xr_rate):
                    reach += self.reach_extra * (s_w - zone if s_w > 0.0 else s_w + zone)
                    if self.current_jump > 0.0:
                        pole = -1.0  # decided below, against the predicted current
            accel_d = (-slope * de - m1 * math.atan(self.k_surface * s_w)
                       - reach - self.escape)
            # (65)-(66): the current that gives accel_d on the nominal model
            dev = xp - x0
            z_fl = (accel_d - m.spring * dev - m.viscous * vp - m.disturbance
                    + self.preload_term * math.atan(self.k_preload * dev) + friction) / m.gain
        lim = m.current_limit
        if z_fl > lim:
            z_fl = lim
        elif z_fl < -lim:
            z_fl = -lim
        # the next period's law is in the stiction region of a step's target (decided on this period's
        # reference and ē; not at the end of a ramp, where the plate arrives moving)
        self._near = (xr_rate == 0.0 and -self.escape_window < ef < self.escape_window
                      and self.reference.ramp_samples == 0)
        self.current_demand = z_fl
        self.demand_filtered += self.error_gain * (z_fl - self.demand_filtered)
        # second layer (67) in discrete time: equivalent control on s_z = z − z_fl
        back_emf_p = m.back_emf * vp
        if pole < 0.0:  # tracking reaching phase: a large change of the demand is reached deadbeat
            pole = 0.0 if (z_fl - z_d > self.current_jump or z_d - z_fl > self.current_jump) else self.current_pole
        target = z_fl + pole * (z_d - z_fl) - self.disturbance_share * self.current_error
        decay = m.decay
        u = r * (target - decay * z_d) / (1.0 - decay) + back_emf_p
        supply = m.supply
        if u > supply:
            u = supply
        elif u < -supply:
            u = -supply
        steady_new = (u - back_emf_p) / r
        if two_voltages:  # the next sample comes before u acts
            self.predicted_current = steady_old + (z_mid - steady_old) * self.decay_rest
        else:
            self.predicted_current = steady_new + (z_d - steady_new) * self.decay_rest
        m.voltage_before = m.voltage
        m.voltage = u
        return u


class EtcPidController:
    """PID baseline with friction and setpoint-rate feed-forward, on the same inputs as the SMC.

    ``u = R·(z_s + z_c) + k_e·ẋ_r + Kp·e + Ki·∫e − Kd·(ẋ − ẋ_r)`` with ``e = x_r − x``,
    ẋ from the same speed observer (28)–(34), x_r and ẋ_r from the same setpoint
    stream handling as the SMC; feed-forwards on the nominal model (63):
    ``z_s`` the current that holds the plate against the spring and the
    limp-home preload, ``z_c = share·μ̄·a12/(a12·a23)·sgn_k(ẋ_r + C_f·e)`` the
    Coulomb friction in the direction of the motion asked for, and
    ``k_e·ẋ_r`` the back EMF plus the viscous friction at the setpoint rate.
    The integrator is frozen while the voltage saturates in its direction
    (anti-windup) and inside a small dead band; the output saturates at ±supply.
    """

    def __init__(self, nominal: EtcNominal | None = None, timing: EtcTiming | None = None,
                 gains: EtcPidGains | None = None) -> None:
        self.nominal = nominal or EtcNominal()
        self.timing = timing or EtcTiming()
        self.gains = gains or EtcPidGains.for_period(self.timing.period_s)
        g = self.gains
        m = self.model = _PlateModel(self.nominal, self.timing, g.observer_pole, False)
        self.kp, self.kd = g.kp, g.kd
        self.ki_t = g.ki * self.timing.period_s
        self.deadband = g.integrator_deadband_deg * DEG
        self.i_limit = g.integrator_limit_v
        self.k_preload = 1.0 / (0.2 * DEG)
        self.friction_v = g.friction_share * m.coulomb / m.gain * m.resistance * TWO_OVER_PI
        self.k_friction = g.k_friction
        self.c_friction = g.c_friction
        self.rate_v = g.rate_share * (m.back_emf - m.viscous / m.gain * m.resistance)
        self.reference = _Reference(self.timing.period_s,
                                    RAMP_SPEED_SHARE * m.supply / m.back_emf,
                                    RAMP_HOLD_EXTRA_S, start_share=RAMP_START_SHARE,
                                    frame_s=SETPOINT_FRAME_S)
        self.reset()

    @property
    def speed_estimate(self) -> float:
        return self.model.speed

    def debug_values(self) -> tuple[float, float, float]:
        """``(e, ẋ, I)``: the tracking error x_r − x (rad; the PID has no sliding variable, e is what
        its gains act on), the plate-speed estimate (rad/s) and the integrator state (V)."""
        return self.error, self.model.speed, self.integral

    def reset(self) -> None:
        self.model.reset()
        self.reference.reset()
        self.integral = 0.0
        self.error = 0.0
        self.setpoint = math.nan
        self.current_demand = 0.0

    def step(self, position_deg: float, current_a: float, setpoint_deg: float,
             delay_s: float | None = None, samples: int = 1) -> float:
        """One period: measured angle (deg), current (A), setpoint (deg) → voltage (V).

        ``samples`` as for :meth:`EtcSlidingModeController.step` (the same sample handling).
        """
        m = self.model
        x = position_deg * DEG
        v = m.take(x, current_a, samples, m.current)
        ref, ref_rate = self.reference.update(setpoint_deg * DEG)
        if ref < m.x_low:
            ref, ref_rate = m.x_low, 0.0
        elif ref > m.x_high:
            ref, ref_rate = m.x_high, 0.0
        self.setpoint = ref
        e = self.error = ref - x
        dev = x - m.x0
        z_ff = (-m.spring * dev
                + m.preload * TWO_OVER_PI * math.atan(self.k_preload * dev)) / m.gain
        self.current_demand = z_ff
        u = (m.resistance * z_ff + self.friction_v * math.atan(self.k_friction * (ref_rate + self.c_friction * e))
             + self.rate_v * ref_rate + self.kp * e + self.integral - self.kd * (v - ref_rate))
        supply = m.supply
        if (e > self.deadband and u < supply) or (e < -self.deadband and u > -supply):
            integral = self.integral + self.ki_t * e
            self.integral = min(max(integral, -self.i_limit), self.i_limit)
        if u > supply:
            u = supply
        elif u < -supply:
            u = -supply
        m.voltage_before = m.voltage
        m.voltage = u
        return u
