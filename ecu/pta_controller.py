"""Pneumatic throttle actuator control (§5): switching SMC with a switched Kalman filter.

The actuator has three valve states: VACUUM (the cylinder pulls the throttle
open), VENT (the return spring closes it) and HOLD (both valves closed, the
chamber pressure held). The sliding variable is s = ė + k·e with
e = θ − θ_des; the law picks VENT for s > +band, VACUUM for s < −band and HOLD
in between. θ̇ is not measured: a Kalman filter with one linear model per
valve state (:class:`~ecu.observers.SwitchedKalmanFilter`), switched with the
valve command, estimates it.
"""

from __future__ import annotations

import cmath
import math
from dataclasses import dataclass
from typing import Final

from ecu.nominal import PtaNominal
from ecu.observers import AffineModel, SwitchedKalmanFilter

HOLD: Final = "HOLD"
VACUUM: Final = "VACUUM"
VENT: Final = "VENT"
VALVE_STATES = (HOLD, VACUUM, VENT)
DEG_TO_RAD: Final = math.pi / 180.0


def pta_kalman_filter(nominal: PtaNominal, period_s: float) -> SwitchedKalmanFilter:
    """The switched Kalman filter of §5 from the nominal identified models."""
    vacuum = AffineModel(nominal.vacuum_wn, nominal.vacuum_zeta, nominal.vacuum_target_deg)
    vent = AffineModel(nominal.vent_wn, nominal.vent_zeta, nominal.vent_target_deg)
    hold = AffineModel(nominal.vacuum_wn, nominal.vacuum_zeta, 0.0, stiffness=False)
    return SwitchedKalmanFilter({VACUUM: vacuum, VENT: vent, HOLD: hold}, period_s,
                                nominal.angle_noise_deg, nominal.process_noise)


class _FilteredValveLoop:
    """What both PTA controllers share: the switched Kalman filter, advanced with the valve
    commands of the last period and corrected with the measured angle.

    A command takes effect ``command_delay_s`` after the angle it was computed from was
    sampled (the ECU's phase plus the frame), so over the period between two samples the
    valve chosen two periods ago still acts for that delay and the last one for the rest:
    the filter's mean is propagated over both pieces with the exact flow of each model
    (its covariance with the last valve's model over the whole period)."""

    nominal: PtaNominal
    period_s: float
    command_delay_s: float

    def _reset_filter(self) -> None:
        self.filter = pta_kalman_filter(self.nominal, self.period_s)
        self.valve = HOLD
        self._valve_before = HOLD
        self.angle = 0.0
        self.rate = 0.0
        self._started = False
        self._build_split()

    def _mode_params(self, valve: str) -> tuple[float, float, float]:
        """(stiffness ω², damping 2ζω, target) of a valve state's model (nominal here)."""
        n = self.nominal
        if valve == VACUUM:
            return n.vacuum_wn**2, 2.0 * n.vacuum_zeta * n.vacuum_wn, n.vacuum_target_deg
        if valve == VENT:
            return n.vent_wn**2, 2.0 * n.vent_zeta * n.vent_wn, n.vent_target_deg
        return 0.0, 2.0 * n.vacuum_zeta * n.vacuum_wn, 0.0

    def _build_split(self) -> None:
        delay = min(max(self.command_delay_s, 0.0), self.period_s)
        self._split: dict[str, tuple[tuple[float, float, float, float, float, float],
                                     tuple[float, float, float, float, float, float]]] = {}
        for valve in VALVE_STATES:
            stiffness, damping, target = self._mode_params(valve)
            self._split[valve] = (affine_zoh(stiffness, damping, target, delay),
                                  affine_zoh(stiffness, damping, target, self.period_s - delay))

    @property
    def rate_estimate(self) -> float:
        """θ̇ estimate, deg/s."""
        return self.rate

    def _estimate(self, angle_deg: float) -> tuple[float, float]:
        """Predict with the valve states of the last period, correct with ``angle_deg``:
        (θ, θ̇) estimates."""
        kf = self.filter
        if self._started:
            before, valve = self._valve_before, self.valve
            if before == valve or self.command_delay_s <= 0.0:
                kf.predict(valve)
            else:
                a, r = kf.angle, kf.rate
                f00, f01, f10, f11, c0, c1 = self._split[before][0]
                a, r = f00 * a + f01 * r + c0, f10 * a + f11 * r + c1
                f00, f01, f10, f11, c0, c1 = self._split[valve][1]
                a, r = f00 * a + f01 * r + c0, f10 * a + f11 * r + c1
                kf.predict(valve)
                kf.angle, kf.rate = a, r
        self._started = True
        self._valve_before = self.valve
        angle, rate = kf.correct(angle_deg)
        self.angle, self.rate = angle, rate
        return angle, rate


def affine_zoh(stiffness: float, damping: float, target: float,
               period_s: float) -> tuple[float, float, float, float, float, float]:
    """Exact discretization of ``θ'' = −damping·θ' + stiffness·(target − θ)`` over ``period_s``.

    Returns ``(f00, f01, f10, f11, c0, c1)`` with ``x_{k+1} = F·x_k + c`` for ``x = (θ, θ')``,
    in plain floats (Putzer's formula ``e^{AT} = r₁·I + r₂·(A − λ₁I)``; complex poles in
    complex arithmetic, the double pole of a critically damped model by its limit).
    ``stiffness = 0`` is the unforced (HOLD) model.
    """
    T = period_s
    if stiffness == 0.0:
        decay = math.exp(-damping * T)
        travel = (1.0 - decay) / damping if damping > 0.0 else T
        return 1.0, travel, 0.0, decay, 0.0, 0.0
    disc = cmath.sqrt(complex(damping * damping - 4.0 * stiffness))
    l1 = 0.5 * (-damping + disc)
    l2 = 0.5 * (-damping - disc)
    e1 = cmath.exp(l1 * T)
    if abs(l1 - l2) < 1e-9 * max(abs(l1), 1.0):
        r2 = T * e1
    else:
        r2 = (e1 - cmath.exp(l2 * T)) / (l1 - l2)
    f00 = (e1 + r2 * (0.0 - l1)).real
    f01 = r2.real
    f10 = (r2 * -stiffness).real
    f11 = (e1 + r2 * (-damping - l1)).real
    # equilibrium (target, 0): c = (I − F)·(target, 0)
    return f00, f01, f10, f11, (1.0 - f00) * target, -f10 * target


@dataclass(frozen=True)
class PtaSmcGains:
    """Gains of the switching controller of §5 and of its on-line model correction."""

    k: float | None = None
    """k of s = ė + k·e, 1/s. Default: the HOLD damping 2·ζ·ω_n of the vacuum model, as
    estimated on line (``adapt``) starting from the nominal one: then HOLD keeps s
    constant (it is the equivalent control on s = 0: holding now stops the plate on
    target, s/k is the predicted rest error), VACUUM raises s and VENT lowers it."""
    hold_band: float = 6.0
    """HOLD while |s| < this, deg/s (the plain sign law, ``predictive=False``)."""
    settle_band_deg: float = 0.0
    """Inside this |e| and with a small rate, HOLD."""
    settle_rate: float = 8.0
    """deg/s."""
    predictive: bool = True
    """Choose the valve state whose one-step prediction of s (on the corrected models) is
    nearest 0 — the discrete-time form of sgn(s) with a finite input set — instead of
    the plain sign law with the HOLD band."""
    hold_preference: float = 5.0
    """A valve is opened only when it brings s this much (deg/s) closer to 0 than HOLD
    (the one-step law, ``plans=False``)."""
    plans: bool = True
    """Choose among short valve plans (pulse, coast, counter-pulse, then HOLD) the one whose
    predicted rest angle θ + θ̇/a_h (s/k, the point where HOLD stops the plate) is nearest
    the target, counting each valve switch as ``switch_cost_deg``; apply its first period
    and plan again next period (receding horizon). Off: the one-step law."""
    fine_band_deg: float = 4.0
    """Plans only once the predicted rest error |s|/k is below this, deg; farther out the
    one-step law (fast strokes)."""
    pulse_max: int = 4
    """Longest pulse of one valve in a plan, periods."""
    gap_max: int = 4
    """Longest coast between a pulse and its counter-pulse, periods."""
    switch_cost_deg: float = 0.25
    """What a valve switch costs in predicted rest error, deg (valve wear, > 10 switches/s)."""
    effort_cost_deg: float = 0.2
    """What each period with a valve open costs beyond the first, deg: of two plans that land
    alike the gentler wins (a long pulse cancelled by a long counter-pulse lands wherever the
    model error puts it)."""
    model_uncertainty: float = 0.1
    """Fraction by which a pulse's rest-angle jump may differ from the (corrected) model's."""
    tolerance_deg: float = 0.6
    """At rest (``rest_law``): the worst-case rest error a correction plan may leave at its plain
    cost; beyond it each degree counts ``tolerance_weight`` times more (the steady error is
    judged against 1 deg, and a plate left at rest 0.8 deg off drifts out with the leak)."""
    tolerance_weight: float = 3.0
    limit_deg: float = 1.0
    """At rest: the steady-error requirement (``pta_step`` judges the mean |θ − θ_des| against 1 deg)."""
    limit_weight: float = 8.0
    """At rest, each degree of worst-case error beyond ``limit_deg`` counts this much more again: a
    rest known to be beyond the requirement is corrected even by a pulse pair whose worst case is only
    a little better (at 20 deg, 1.1 deg low: HOLD, or a VENT/VACUUM pair netting +1.6 deg whose worst
    case is 1.0 deg). Over three 50-instance campaigns (seeds 0-2) 0 held 101 of 150 runs, 8 106,
    20 104."""
    command_delay_s: float = 0.002
    """Age of the angle when the command takes effect (sample to ECU activation plus the
    command frame): the last valve state acts that long into each plan."""
    adapt: bool = False
    """Correct the nominal models on line: the HOLD damping from the coasting angle, the
    gain of each valve from the rest-angle jump of its pulses (``PtaModelCorrection``)."""
    adapt_min: float = 0.5
    """Smallest correction factor on a nominal coefficient."""
    adapt_max: float = 2.0
    """Largest correction factor on a nominal coefficient."""
    rest_law: bool = True
    """At rest in HOLD (the valve closed ``rest_wait`` periods, |θ̇| estimate < ``rest_rate``),
    decide on the mean of the measured angles since (at most ``rest_window`` of them), not on
    the filter's estimate: a correction is made only when that mean is off the target by more
    than two switch costs and ``rest_z`` of its own standard error (a noise sample never
    triggers a pulse)."""
    rest_wait: int = 6
    """Periods with the valve closed before a rest may begin: a 10 ms correcting pulse leaves the
    plate coasting at 5-10 deg/s for about that long, and a rest begun earlier took the coast for
    an error (with ``guard_deg`` 1.5, pta_step campaigns of seeds 0 and 1: 3 74 of 100 passed, 6 75,
    10 74)."""
    rest_rate: float = 5.0
    """deg/s."""
    rest_window: int = 16
    rest_min: int = 5
    """Fewest samples of a rest before it may be corrected."""
    rest_z: float = 3.0
    drift_horizon_s: float = 0.25
    """At rest the error is judged where the leak will have moved the plate this much later
    (the middle of the next half second): a correction aims past the target by that drift."""
    leak_sigma: float = 0.015
    """Prior standard deviation of the leak rate around the nominal one, 1/s."""
    leak_skip: int = 10
    """Samples at the start of a rest left out of its drift (the end of the coast)."""
    rest_uncertainty: float = 0.08
    """``model_uncertainty`` of the rest law's plans: their pulses start from a rest measured on
    16 samples and are planned with the measured pulse gains (``learn_pulse``), so less uncertain
    than a stroke's. Trusting them more lets the rest law use pulse/counter-pulse pairs, whose net
    is finer than one pulse: 0.2 held 17 of the 50 campaign instances, 0.1 32, 0.08 40, 0.05 36
    (more switching)."""
    learn_pulse: bool = True
    """Measure each valve's pulse gain from the rest-to-rest jump of single correcting pulses and
    plan the rest law's corrections with it (``_measure_pulse``)."""
    guard_deg: float = 1.5
    """After a correction of the rest law, until the plate is at rest again (the rest law's next
    sample) or the setpoint changes: HOLD while the filter's predicted rest error |s|/k is below
    this, deg, instead of planning. The rest law judges its correction at rest, on the mean of the
    measured angles; the stroke plans, on the filter's estimate of a barely moving plate, took the
    plate that a pulse pair had left 1° off for a stroke end and chased it with pulse after pulse
    (pta_step campaigns of seeds 0 and 1, 100 instances, with ``rest_wait`` 3: off 71 passed, 1.0
    71, 1.25 72, 1.5 74, 2 73, 3 42; with ``rest_wait`` 6: off 70, 1.0 71, 1.5 75, 2 68). 0: off."""
    pair_retry: bool = True
    """At rest, once a pulse pair has been tried at the current setpoint, another pair only while the
    rest is beyond the steady-error requirement (``limit_deg``); within it, single pulses or HOLD. A
    pair nets the difference of two jumps each known only within the model error (at 30 deg about
    +3.4 and -3.0 deg, nominal), so a rest that a pair left off needs a correction again because the
    pair missed, and the same model misses again: the retries were the *valve switching rate at the
    held setpoint* failures (each pair three switches). pta_step campaigns (50 instances): seed 0
    37 -> 39 passed, seed 1 38 -> 38, seed 2 31 -> 32, none lost (a threshold of 0.8 or 0.9 deg: no
    change, 1.1: 107 of 150, 1.2: 105, 1.5: 94)."""
    commit_wait: bool = True
    """Carry out the wait of a plan that coasts before its pulse (HOLD for w periods, then the pulse):
    its pulse is due w periods later and comes then unless a plan without a wait (or HOLD forever)
    wins meanwhile, instead of the wait being planned anew each period (the receding horizon put off
    the pulse of a stroke stopped 2 deg short for 0.25 s: while the plate coasts up on VACUUM the pulse
    is weaker a period later, so waiting always looked better, until the rest law corrected it at rest
    and the step settled 1 ms late on the default vehicle, seed 2). pta_step campaigns (50 instances,
    with ``pair_retry``): seeds 0-2 39, 40, 32 passed against 39, 38, 32 (settle time; a little more
    valve switching on 5 instances)."""
    filter_pulse_gain: float = 0.5
    """Exponent w on the measured pulse gains (``learn_pulse``) in the switched Kalman filter's
    VACUUM and VENT models (§5's filter, one affine model per valve state): their ω² is scaled by
    ``pulse_gain``**w, so the filter (and the one-step law) predicts the plate during and after a
    pulse with the gain measured at rest rather than the nominal one; the stroke plans keep the
    nominal models. 0: the nominal models, as before. A gain is measured from rests of as few as
    five noisy samples and is ω²/a_h rather than ω², so it is trusted only halfway: pta_step
    campaigns (50 instances), seeds 0/1/2 passed 39/40/32 with 0, 39/36/34 with 1, 40/40/33 with 0.5."""
    pulse_gain_bounds: tuple[float, float] = (0.6, 1.6)
    """Bounds of a measured pulse gain (ω² ±32 %, a_h ±32 %: 0.57–1.75 at the box's corners)."""


class PtaModelCorrection:
    """On-line correction of the nominal pneumatic models: the HOLD damping and the valve gains.

    The ECU knows only the nominal identified models (:class:`~ecu.nominal.PtaNominal`); a
    real actuator's natural frequencies and damping ratios are ±15 % off (ω² and 2ζω up to
    ±32 %). What the law of :class:`PtaSlidingModeController` needs most is the HOLD
    damping a_h = 2ζ_v·ω_v (the predicted rest angle θ + θ̇/a_h decides when to stop) and
    the velocity a 10 ms pulse gives (ω²·|θ_valve − θ|·T). Both are estimated from the
    measured angle alone, as the equivalent value of the model error:

    * **HOLD damping.** While both valves stay closed the angle obeys
      θ_{k+1} − θ_k = ρ·(θ_k − θ_{k−1}), ρ = e^{−a_h·T} (the leak is a far slower drift).
      Two three-period differences five periods apart share no sample, so
      ρ⁵ = Σ D_b·D_a / Σ D_a² is free of the noise correlation of adjacent differences;
      only differences larger than ``min_travel_deg`` (fast coasts) enter, which keeps the
      noise share of Σ D_a² below a few per cent.
    * **Valve gains.** A pulse of one to three periods followed by a HOLD coast moves the
      rest angle r = θ + θ̇/a_h. The observed jump of r (filter estimates, eight periods
      after the pulse) over the jump the model predicted at the pulse is the gain error;
      the factor on that valve's ω² moves halfway (geometrically) towards it.

    The factors stay in [``lo``, ``hi``].
    """

    WINDOW: Final = 9
    LAG: Final = 5
    SPAN: Final = 3
    SETTLE_STEPS: Final = 8
    MAX_PULSE: Final = 3

    def __init__(self, period_s: float, lo: float, hi: float, min_travel_deg: float = 1.5) -> None:
        self.period_s = period_s
        self.lo = lo
        self.hi = hi
        self.min_travel_deg = min_travel_deg
        self.reset()

    def reset(self) -> None:
        self.damping_factor = 1.0
        self.vacuum_factor = 1.0
        self.vent_factor = 1.0
        self._angles: list[float] = []
        self._valves: list[str] = []
        self._s_ab = 0.0
        self._s_aa = 0.0
        self.pulses_learned = 0

    def observe(self, angle_deg: float, valve_before: str) -> bool:
        """Add a measured angle (``valve_before`` held since the previous one); True when the
        HOLD damping sums changed."""
        angles, valves = self._angles, self._valves
        angles.append(angle_deg)
        valves.append(valve_before)
        if len(angles) > self.WINDOW:
            del angles[0]
            del valves[0]
        if len(angles) < self.WINDOW:
            return False
        for v in valves:
            if v != HOLD:
                return False
        d_a = angles[self.SPAN] - angles[0]
        if -self.min_travel_deg < d_a < self.min_travel_deg:
            return False
        d_b = angles[self.LAG + self.SPAN] - angles[self.LAG]
        self._s_ab += d_a * d_b
        self._s_aa += d_a * d_a
        return True

    def damping(self, nominal: float) -> float:
        """The HOLD damping a_h, 1/s (nominal until coasts were seen)."""
        if self._s_aa < 2.0 * self.min_travel_deg**2 or self._s_ab <= 0.0:
            return nominal * self.damping_factor
        measured = -math.log(self._s_ab / self._s_aa) / (self.LAG * self.period_s)
        self.damping_factor = min(max(measured / nominal, self.lo), self.hi)
        return nominal * self.damping_factor

    def learn_pulse(self, valve: str, predicted_jump: float, observed_jump: float) -> None:
        """Move the gain factor of ``valve`` towards ``observed / predicted`` rest-angle jump."""
        if -1.0 < predicted_jump < 1.0:
            return
        ratio = observed_jump / predicted_jump
        ratio = min(max(ratio, 0.5), 2.0)
        step = math.sqrt(ratio)
        if valve == VACUUM:
            self.vacuum_factor = min(max(self.vacuum_factor * step, self.lo), self.hi)
        elif valve == VENT:
            self.vent_factor = min(max(self.vent_factor * step, self.lo), self.hi)
        self.pulses_learned += 1


class PtaSlidingModeController(_FilteredValveLoop):
    """s = ė + k·e with u ∈ {VACUUM, VENT} and a HOLD band; ė from the switched Kalman filter.

    Parameters
    ----------
    nominal
        The identified models (:class:`~ecu.nominal.PtaNominal`).
    period_s
        ECU period (10 ms).
    gains
        :class:`PtaSmcGains`.

    Notes
    -----
    With ``adapt`` the filter's and the law's models are those of :class:`PtaModelCorrection`
    (the nominal ones until the first coasts and pulses were seen), and k follows the
    estimated HOLD damping.
    """

    def __init__(self, nominal: PtaNominal | None = None, period_s: float = 0.01,
                 gains: PtaSmcGains | None = None) -> None:
        self.nominal = nominal or PtaNominal()
        self.period_s = period_s
        self.gains = gains or PtaSmcGains()
        g = self.gains
        self.command_delay_s = g.command_delay_s
        self.hold_damping_nominal = 2.0 * self.nominal.vacuum_zeta * self.nominal.vacuum_wn
        self.k = g.k if g.k is not None else self.hold_damping_nominal
        self.correction = PtaModelCorrection(period_s, g.adapt_min, g.adapt_max)
        self.reset()

    def reset(self) -> None:
        self.correction.reset()
        self.hold_damping = self.hold_damping_nominal
        self._reset_filter()
        self.surface = 0.0
        if self.gains.k is None:
            self.k = self.hold_damping
        self._pulse_valve = HOLD
        self._pulse_steps = 0
        self._pulse_start: tuple[float, float] = (0.0, 0.0)
        self._pulse_predicted = 0.0
        self._coast_steps = 0
        self._plans: list[tuple[str, float, float, float, float, int]] = []
        self._rests: list[float] = []
        self._plan_slope = 0.0
        self._last_plan: tuple[str, float, float, float, float, str] = (HOLD, math.nan, 0.0, 0.0, 0.0, HOLD)
        self._jumps: list[tuple[float, float]] = []
        self._rest_plans: list[tuple[str, float, float, float, float, int]] = []
        self._rest_jumps: list[tuple[float, float]] = []
        self.pulse_gain = [1.0, 1.0]
        self._probe: tuple[int, float, float, float] = (-1, 0.0, 0.0, 0.0)
        self._probe_periods = 0
        self._gain_logs = [0.0, 0.0]
        self._gain_counts = [0, 0]
        self._rest_samples: list[float] = []
        self._rest_all: list[float] = []
        self._guard = False
        self._paired = False
        self._best_plan = 0
        self._due: tuple[str, int] = (HOLD, 0)
        self._guard_target = math.nan
        self._hold_periods = 0
        self.leak_estimate = self.nominal.hold_leak_per_s
        self._leak_info = 0.0
        self._leak_sum = 0.0
        if self.gains.plans:
            self._build_plans()

    def _build_plans(self) -> None:
        """Precompute each plan's rest angle as an affine function p·θ + q·θ̇ + c of the state.

        A plan is a valve sequence followed by HOLD forever; its rest angle is
        r = θ_N + θ̇_N/a_h after the sequence, affine in the state because each valve model is.
        Entries: (first valve, p, q, c, cost of its switches and open periods in deg, index of
        the plan it extends by its last pulse: 0, HOLD forever, for a single pulse).
        """
        g = self.gains
        models = self.filter.discrete
        plans = self._plan_table(models)
        self._plans = plans
        seqs = self._plan_sequences()
        self._plan_waits = [sum(1 for v in q if v == HOLD) if q and q[0] == HOLD else 0
                            for q in seqs]
        self._plan_pulse = [next((v for v in q if v != HOLD), HOLD) for q in seqs]
        self._rests = [0.0] * len(plans)
        self._jumps = self._jump_table(models)
        # |Δcost| of any plan <= slope·(|Δθ| + |Δθ̇|), slope (1 + 4u)·max(|p|, |q|) (taken twice)
        worst = max(max(abs(pl[1]), abs(pl[2])) for pl in plans)
        self._plan_slope = (1.0 + 2.0 * g.model_uncertainty) * 2.0 * worst
        self._last_plan = (HOLD, math.nan, 0.0, 0.0, 0.0, HOLD)
        self._build_rest_plans()

    def _build_rest_plans(self) -> None:
        """The plans of the rest law: the same table on the models whose valve gains ω² are
        scaled by the pulse gains measured at rest (``pulse_gain``)."""
        if self.pulse_gain[0] == 1.0 and self.pulse_gain[1] == 1.0:
            self._rest_plans = self._plans
            self._rest_jumps = self._jumps
            return
        n = self.nominal
        T = self.period_s
        models = dict(self.filter.discrete)
        a_vac = self._mode_params(VACUUM)[1]
        a_vent = self._mode_params(VENT)[1]
        models[VACUUM] = affine_zoh(self._mode_params(VACUUM)[0] * self.pulse_gain[0], a_vac,
                                    n.vacuum_target_deg, T)
        models[VENT] = affine_zoh(self._mode_params(VENT)[0] * self.pulse_gain[1], a_vent,
                                  n.vent_target_deg, T)
        self._rest_plans = self._plan_table(models)
        self._rest_jumps = self._jump_table(models)

    def _plan_sequences(self) -> list[tuple[str, ...]]:
        """The valve sequence of each plan of :meth:`_plan_table`, in its order (HOLD after it)."""
        g = self.gains
        pmax, gmax = int(g.pulse_max), int(g.gap_max)
        seqs: list[tuple[str, ...]] = [()]
        for valve, other in ((VACUUM, VENT), (VENT, VACUUM)):
            for n in range(1, pmax + 1):
                seqs.append((valve,) * n)
                for gap in range(gmax + 1):
                    for n2 in range(1, pmax + 1):
                        seqs.append((valve,) * n + (HOLD,) * gap + (other,) * n2)
            for wait in range(1, gmax + 1):
                for n in range(1, pmax + 1):
                    seqs.append((HOLD,) * wait + (valve,) * n)
        return seqs

    def _jump_table(self, models: dict[str, tuple[float, ...]]) -> list[tuple[float, float]]:
        """Rest-angle jump of one pulse from rest at x, J(x) = slope·x + offset (exact, affine),
        for VACUUM and VENT."""
        inv = 1.0 / self.hold_damping
        jumps: list[tuple[float, float]] = []
        for valve in (VACUUM, VENT):
            f00, _, f10, _, c0, c1 = models[valve][:6]
            jumps.append((f00 + inv * f10 - 1.0, c0 + inv * c1))
        return jumps

    def _plan_table(self, models: dict[str, tuple[float, ...]]) -> list[tuple[str, float, float, float, float, int]]:
        """The plan table of :meth:`_build_plans` on the discrete ``models``."""
        g = self.gains
        inv = 1.0 / self.hold_damping
        sw, effort = g.switch_cost_deg, g.effort_cost_deg
        plans: list[tuple[str, float, float, float, float, int]] = [(HOLD, 1.0, inv, 0.0, 0.0, 0)]

        def then(mat: tuple[float, float, float, float, float, float],
                 valve: str) -> tuple[float, float, float, float, float, float]:
            f00, f01, f10, f11, c0, c1 = models[valve][:6]
            m00, m01, m10, m11, b0, b1 = mat
            return (f00 * m00 + f01 * m10, f00 * m01 + f01 * m11,
                    f10 * m00 + f11 * m10, f10 * m01 + f11 * m11,
                    f00 * b0 + f01 * b1 + c0, f10 * b0 + f11 * b1 + c1)

        def add(first: str, mat: tuple[float, float, float, float, float, float],
                switches: int, open_periods: int, parent: int) -> int:
            m00, m01, m10, m11, b0, b1 = mat
            plans.append((first, m00 + inv * m10, m01 + inv * m11, b0 + inv * b1,
                          sw * switches + effort * (open_periods - 1), parent))
            return len(plans) - 1

        identity = (1.0, 0.0, 0.0, 1.0, 0.0, 0.0)
        for valve, other in ((VACUUM, VENT), (VENT, VACUUM)):
            pulse = identity
            for n in range(1, int(g.pulse_max) + 1):
                pulse = then(pulse, valve)
                single = add(valve, pulse, 1, n, 0)
                coast = pulse
                for gap in range(int(g.gap_max) + 1):
                    if gap:
                        coast = then(coast, HOLD)
                    counter = coast
                    for n2 in range(1, int(g.pulse_max) + 1):
                        counter = then(counter, other)
                        add(valve, counter, 2 if gap == 0 else 3, n + n2, single)
            wait = identity
            for _ in range(int(g.gap_max)):
                wait = then(wait, HOLD)
                pulse = wait
                for n in range(1, int(g.pulse_max) + 1):
                    pulse = then(pulse, valve)
                    add(HOLD, pulse, 2, n, 0)
        return plans

    def _plan(self, angle: float, rate: float, target: float, over: float = 0.0,
              pairs: bool = True) -> str:
        """The first valve of the plan with the smallest worst-case rest error plus switch cost.

        The state is first carried over the command delay with the valve still applied. A
        plan's worst-case error is |r − target| + u·Σ|J_i|, J_i the rest-angle jump of each
        of its pulses (every pulse's effect is uncertain by the fraction u,
        ``model_uncertainty``): the worst-case analysis of §5 applied to a finite plan.

        Parameters
        ----------
        angle, rate
            State (deg, deg/s).
        target
            Rest angle aimed at, deg.
        over
            0 for the stroke plans; the rest law's ``tolerance_weight`` (its plans, with the
            measured pulse gains, ``rest_uncertainty`` and the tolerance and limit weights).
        pairs
            False: leave out the plans with a counter-pulse (``pair_retry``).
        """
        current = self.valve
        f00, f01, f10, f11, c0, c1 = self._split[current][0]
        angle, rate = f00 * angle + f01 * rate + c0, f10 * angle + f11 * rate + c1
        g = self.gains
        sw = g.switch_cost_deg
        hold_error = angle + rate / self.hold_damping - target
        if current == HOLD and -2.0 * sw <= hold_error <= 2.0 * sw:
            # every other plan switches at least twice (open, close): HOLD is the best plan
            return HOLD
        u = g.rest_uncertainty if over > 0.0 else g.model_uncertainty
        tol = g.tolerance_deg
        limit = g.limit_deg
        limit_weight = g.limit_weight
        last = self._last_plan
        if (over == 0.0 and last[0] == current and last[1] == target
                and self._plan_slope * (abs(angle - last[2]) + abs(rate - last[3])) < 0.5 * last[4]):
            # no plan's cost can have moved by half the margin the last choice won by
            return last[5]
        rests = self._rests
        best_valve = HOLD
        best = math.inf
        best_by_first = [math.inf, math.inf, math.inf]
        best_i = 0
        i = 0
        for first, p, q, c, extra, parent in (self._rest_plans if over > 0.0 else self._plans):
            r = p * angle + q * rate + c
            rests[i] = r
            worst_error = abs(r - target)
            if i:
                r_parent = rests[parent]
                worst_error += u * abs(r - r_parent)
                if parent:
                    worst_error += u * abs(r_parent - rests[0])
            cost = worst_error + extra
            if not pairs and parent:
                cost = math.inf
            if worst_error > tol:
                cost += over * (worst_error - tol)
                if over > 0.0 and worst_error > limit:
                    cost += limit_weight * (worst_error - limit)
            if first != current:
                cost += sw
            slot = 0 if first == HOLD else (1 if first == VACUUM else 2)
            if cost < best_by_first[slot]:
                best_by_first[slot] = cost
            if cost < best - 1e-9:
                best, best_valve, best_i = cost, first, i
            i += 1
        self._best_plan = best_i
        margin = min(x for x in best_by_first if x > best) - best if max(best_by_first) > best else 0.0
        self._last_plan = (current, target, angle, rate, margin, best_valve)
        return best_valve

    def debug_values(self) -> tuple[float, float, float]:
        """``ECU_Debug``: s (rad/s), the θ̇ estimate (rad/s), the HOLD damping estimate a_h (1/s)."""
        return self.surface * DEG_TO_RAD, self.rate * DEG_TO_RAD, self.hold_damping

    def _mode_params(self, valve: str) -> tuple[float, float, float]:
        """(stiffness, damping, target) of a valve state's corrected model."""
        n = self.nominal
        c = self.correction
        if valve == VACUUM:
            return n.vacuum_wn**2 * c.vacuum_factor, self.hold_damping, n.vacuum_target_deg
        if valve == VENT:
            return n.vent_wn**2 * c.vent_factor, 2.0 * n.vent_zeta * n.vent_wn, n.vent_target_deg
        return 0.0, self.hold_damping, 0.0

    def _update_models(self) -> None:
        """Rediscretize the filter's three models with the corrected coefficients."""
        n = self.nominal
        c = self.correction
        a_h = self.hold_damping
        T = self.period_s
        models = self.filter.discrete
        q_hold, q_vac, q_vent = models[HOLD][6:], models[VACUUM][6:], models[VENT][6:]
        models[HOLD] = affine_zoh(0.0, a_h, 0.0, T) + q_hold
        models[VACUUM] = affine_zoh(n.vacuum_wn**2 * c.vacuum_factor, a_h, n.vacuum_target_deg, T) + q_vac
        models[VENT] = affine_zoh(n.vent_wn**2 * c.vent_factor, 2.0 * n.vent_zeta * n.vent_wn,
                                  n.vent_target_deg, T) + q_vent
        if self.gains.k is None:
            self.k = a_h
        self._build_split()
        if self.gains.plans:
            self._build_plans()
        if self.gains.filter_pulse_gain > 0.0:
            self._apply_filter_gain()

    def _rest(self, angle: float, rate: float) -> float:
        return angle + rate / self.hold_damping

    def _learn(self, angle_deg: float, angle: float, rate: float) -> None:
        """Feed the correction with the new measurement and the last period's valve."""
        c = self.correction
        if c.observe(angle_deg, self.valve):
            a_h = c.damping(self.hold_damping_nominal)
            if abs(a_h - self.hold_damping) > 1e-3 * self.hold_damping:
                self.hold_damping = a_h
                self._update_models()
        # pulse bookkeeping: the valve chosen last period has just acted
        if self.valve != HOLD:
            self._coast_steps = 0
            return
        if self._pulse_valve != HOLD and self._pulse_steps <= PtaModelCorrection.MAX_PULSE:
            self._coast_steps += 1
            if self._coast_steps >= PtaModelCorrection.SETTLE_STEPS:
                a0, r0 = self._pulse_start
                observed = self._rest(angle, rate) - self._rest(a0, r0)
                c.learn_pulse(self._pulse_valve, self._pulse_predicted, observed)
                self._pulse_valve = HOLD
                self._update_models()
        else:
            self._pulse_valve = HOLD

    def _predicted_surface(self, valve: str, angle: float, rate: float, target: float) -> float:
        f00, f01, f10, f11, c0, c1 = self.filter.discrete[valve][:6]
        angle_next = f00 * angle + f01 * rate + c0
        rate_next = f10 * angle + f11 * rate + c1
        return rate_next + self.k * (angle_next - target)

    def _start_pulse(self, valve: str, angle: float, rate: float) -> None:
        """Remember where a pulse starts and what rest-angle jump the model predicts for it."""
        if self.valve == HOLD:
            self._pulse_valve = valve
            self._pulse_steps = 1
            self._pulse_start = (angle, rate)
            self._pulse_predicted = 0.0
            self._coast_steps = 0
        elif valve == self._pulse_valve:
            self._pulse_steps += 1
        else:
            self._pulse_steps = PtaModelCorrection.MAX_PULSE + 1
        f00, f01, f10, f11, c0, c1 = self.filter.discrete[valve][:6]
        self._pulse_predicted += (f00 * angle + f01 * rate + c0 + (f10 * angle + f11 * rate + c1)
                                  / self.hold_damping) - self._rest(angle, rate)

    def step(self, angle_deg: float, setpoint_deg: float) -> str:
        """One period: measured angle and setpoint (deg) → the valve state for the next period."""
        angle, rate = self._estimate(angle_deg)
        g = self.gains
        if g.adapt:
            self._learn(angle_deg, angle, rate)
        lo, hi = self.nominal.min_angle_deg, self.nominal.max_angle_deg
        target = min(max(setpoint_deg, lo), hi)
        e = angle - target
        s = rate + self.k * e
        self.surface = s
        if target != self._guard_target:
            self._guard_target = target
            self._guard = False
            self._paired = False
        rest = self._rest_valve(angle_deg, rate, target, e) if g.rest_law else ""
        due = self._due
        self._due = (HOLD, 0)
        if rest:
            valve = rest
        elif -g.settle_band_deg < e < g.settle_band_deg and -g.settle_rate < rate < g.settle_rate:
            valve = HOLD
        elif g.plans and -g.fine_band_deg < s / self.k < g.fine_band_deg:
            if self._guard and -g.guard_deg < s / self.k < g.guard_deg:
                valve = HOLD
            else:
                valve = self._plan(angle, rate, target)
                if g.commit_wait:
                    valve = self._commit(valve, due)
        elif g.predictive:
            valve = HOLD
            best = abs(self._predicted_surface(HOLD, angle, rate, target)) - g.hold_preference
            for candidate in (VACUUM, VENT):
                value = abs(self._predicted_surface(candidate, angle, rate, target))
                if value < best:
                    best, valve = value, candidate
        elif s > g.hold_band:
            valve = VENT
        elif s < -g.hold_band:
            valve = VACUUM
        else:
            valve = HOLD
        if self._probe[0] >= 0:
            self._probe_periods += 1
            if self._probe_periods > 1 and valve != HOLD:
                # not a single pulse followed by a rest: nothing to learn from
                self._probe = (-1, 0.0, 0.0, 0.0)
        if g.adapt and valve != HOLD:
            self._start_pulse(valve, angle, rate)
        if valve != HOLD:
            if g.rest_law:
                self._learn_leak()
            self._rest_samples.clear()
            self._hold_periods = 0
        self.valve = valve
        return valve

    def _learn_leak(self) -> None:
        """A rest ends: its drift (a straight line through the measured angles after the first
        ``leak_skip`` of them) updates the leak estimate k of θ̇ = k·(θ_vent − θ), the one
        disturbance HOLD leaves uncompensated, weighted by its information, with a prior."""
        g = self.gains
        values = self._rest_all[int(g.leak_skip):]
        self._rest_all = []
        m = len(values)
        if m < 20:
            return
        T = self.period_s
        mean_j = 0.5 * (m - 1)
        mean_y = math.fsum(values) / m
        sxx = 0.0
        sxy = 0.0
        for j, y in enumerate(values):
            sxx += (j - mean_j) ** 2
            sxy += (j - mean_j) * (y - mean_y)
        slope = sxy / sxx / T
        lever = self.nominal.vent_target_deg - mean_y
        if -5.0 < lever < 5.0:
            return
        resid = math.fsum((y - mean_y - slope * T * (j - mean_j)) ** 2 for j, y in enumerate(values)) / (m - 2)
        sigma2 = max(resid, self.nominal.angle_noise_deg**2)
        info = lever * lever * sxx * T * T / sigma2
        self._leak_info += info
        self._leak_sum += info * slope / lever
        prior = 1.0 / g.leak_sigma**2
        self.leak_estimate = (prior * self.nominal.hold_leak_per_s + self._leak_sum) / (prior + self._leak_info)

    def _commit(self, valve: str, pending: tuple[str, int]) -> str:
        """``commit_wait``: the valve to apply when the stroke plans chose ``valve``.

        When the cheapest plan waits w periods before its pulse, the pulse is due in w periods; a due
        pulse of the same valve left from the last period counts down instead of restarting, and is
        applied when it falls due (the rest of that plan: the pulse, then HOLD, §5's plan of a
        finite valve sequence carried out). ``pending`` is the last period's due pulse (valve,
        periods left), (HOLD, 0) when there was none.
        """
        i = self._best_plan
        wait = self._plan_waits[i] if valve == HOLD and i else 0
        if not wait:
            return valve
        pulse = self._plan_pulse[i]
        due_valve, due = pending
        if due_valve == pulse:
            due -= 1
            if due <= 0:
                return pulse
            self._due = (pulse, min(due, wait))
        else:
            self._due = (pulse, wait)
        return HOLD

    def _rest_valve(self, angle_deg: float, rate: float, target: float, e: float) -> str:
        """The rest law (``rest_law``): "" when it does not apply, else the valve state."""
        g = self.gains
        samples = self._rest_samples
        if self.valve != HOLD:
            self._hold_periods = 0
            samples.clear()
            self._rest_all = []
            return ""
        self._hold_periods += 1
        if not samples and (self._hold_periods < g.rest_wait or not -g.rest_rate < rate < g.rest_rate):
            return ""
        if not -g.fine_band_deg < e < g.fine_band_deg:
            return ""
        samples.append(angle_deg)
        self._guard = False
        if len(samples) > g.rest_window:
            del samples[0]
        n = len(samples)
        if n < g.rest_min:
            return HOLD
        mean = math.fsum(samples) / n
        var = math.fsum((x - mean) ** 2 for x in samples) / (n - 1)
        sigma = max(math.sqrt(var), self.nominal.angle_noise_deg)
        self._rest_all.append(angle_deg)
        if len(self._rest_all) > 400:
            del self._rest_all[0]
        drift = self.leak_estimate * (self.nominal.vent_target_deg - mean)
        now = mean + drift * 0.5 * (n - 1) * self.period_s
        if g.learn_pulse and self._probe[0] >= 0:
            self._measure_pulse(now, drift)
        aim = target - drift * g.drift_horizon_s
        error = now - aim
        if -2.0 * g.switch_cost_deg <= error <= 2.0 * g.switch_cost_deg:
            return HOLD
        if abs(error) < g.rest_z * sigma / math.sqrt(n):
            return HOLD
        if g.plans:
            pairs = not (g.pair_retry and self._paired and -g.limit_deg < error < g.limit_deg)
            valve = self._plan(now, 0.0, aim, g.tolerance_weight, pairs)
            if valve != HOLD:
                self._paired = self._paired or self._rest_plans[self._best_plan][5] != 0
                self._guard = g.guard_deg > 0.0
            if g.learn_pulse and valve != HOLD:
                index = 0 if valve == VACUUM else 1
                slope, offset = self._rest_jumps[index]
                self._probe = (index, now, slope * now + offset, 0.0)
                self._probe_periods = 0
            return valve
        return ""

    def _measure_pulse(self, now: float, drift: float) -> None:
        """A rest after a single-period correcting pulse: its rest-to-rest jump (the leak's drift
        over the time between taken out) over the jump the rest law's model predicted gives that
        valve's pulse gain (the ratio of the actuator's ω²/a_h to the nominal one, what a 10 ms
        pulse does, ω²·|θ_valve − θ|·T/a_h). Each valve's gain is the geometric mean of its
        measurements, bounded to ``pulse_gain_bounds``; the rest law's plans are rebuilt with it."""
        g = self.gains
        index, before, predicted, _ = self._probe
        self._probe = (-1, 0.0, 0.0, 0.0)
        if -0.5 < predicted < 0.5:
            return
        observed = now - before - drift * self._probe_periods * self.period_s
        lo, hi = g.pulse_gain_bounds
        ratio = min(max(self.pulse_gain[index] * observed / predicted, lo), hi)
        self._gain_logs[index] += math.log(ratio)
        self._gain_counts[index] += 1
        self.pulse_gain[index] = math.exp(self._gain_logs[index] / self._gain_counts[index])
        self._build_rest_plans()
        if g.filter_pulse_gain > 0.0:
            self._apply_filter_gain()

    def _apply_filter_gain(self) -> None:
        """``filter_pulse_gain``: rediscretize the filter's VACUUM and VENT models (and the split
        periods of :meth:`_estimate`) with ω² scaled by the measured pulse gain to the power w
        (the process noise Q_m of each model is kept; a valve not measured keeps its model)."""
        w = self.gains.filter_pulse_gain
        T = self.period_s
        delay = min(max(self.command_delay_s, 0.0), T)
        models = self.filter.discrete
        for index, valve in ((0, VACUUM), (1, VENT)):
            if self.pulse_gain[index] == 1.0:
                continue
            stiffness, damping, target = self._mode_params(valve)
            stiffness *= self.pulse_gain[index] ** w
            models[valve] = affine_zoh(stiffness, damping, target, T) + models[valve][6:]
            self._split[valve] = (affine_zoh(stiffness, damping, target, delay),
                                  affine_zoh(stiffness, damping, target, T - delay))


@dataclass(frozen=True)
class PtaPidGains:
    """PID baseline: the PID output through a three-level quantizer (units deg, s).

    The gains are tuned, not guessed: ``bench/tune_pta_pid.py`` minimises the sum of
    ``pta_step``'s four key numbers over their limits (settle, steady error, overshoot,
    valve switches; a failed verdict costs ten times more) on the nominal actuator, the
    scenario's own step profile, noise seeds 0-2, by scipy's differential evolution (seed 0)
    and a Nelder-Mead polish. It printed kp 2.54, ki 4.51, kd 0.0911, deadband 3.91 (cost
    2.43; the earlier hand-set kp 1, ki 0.5, kd 0.08, deadband 1.2: 16.9).
    """

    kp: float = 2.54
    ki: float = 4.51
    kd: float = 0.0911
    deadband: float = 3.91
    integrator_limit: float = 2.0
    command_delay_s: float = 0.002
    """As :attr:`PtaSmcGains.command_delay_s` (the same filter)."""


class PtaPidController(_FilteredValveLoop):
    """PID baseline on the same inputs: c = Kp·e + Ki·∫e + Kd·ė (ė from the same Kalman filter),
    VENT for c > deadband, VACUUM for c < −deadband, HOLD otherwise."""

    def __init__(self, nominal: PtaNominal | None = None, period_s: float = 0.01,
                 gains: PtaPidGains | None = None) -> None:
        self.nominal = nominal or PtaNominal()
        self.period_s = period_s
        self.gains = gains or PtaPidGains()
        self.command_delay_s = self.gains.command_delay_s
        self.reset()

    def reset(self) -> None:
        self._reset_filter()
        self.integral = 0.0

    def step(self, angle_deg: float, setpoint_deg: float) -> str:
        angle, rate = self._estimate(angle_deg)
        g = self.gains
        target = min(max(setpoint_deg, self.nominal.min_angle_deg), self.nominal.max_angle_deg)
        e = angle - target
        self.integral = min(max(self.integral + g.ki * e * self.period_s, -g.integrator_limit),
                            g.integrator_limit)
        c = g.kp * e + self.integral + g.kd * rate
        valve = VENT if c > g.deadband else (VACUUM if c < -g.deadband else HOLD)
        self.valve = valve
        return valve

    def debug_values(self) -> tuple[float, float, float]:
        """``ECU_Debug``: no sliding variable (NaN), the θ̇ estimate (rad/s), the integral term (rad)."""
        return math.nan, self.rate * DEG_TO_RAD, self.integral * DEG_TO_RAD
