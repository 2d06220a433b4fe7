"""Traction scenarios (§3): a launch at constant pedal, spark-advance traction control.

The loop: ``TractionPlantNode`` (vehicle, driveline, engine map, Burckhardt
tires) and the ECU's traction loop at 10 ms; the tester holds the pedal. The
§3.2 sliding-mode controller is under test; the §3.3 optimal DOFSAC is
reported beside it, the fixed-threshold DOFSAC and no control are the
baselines it must beat.

A scenario is only meaningful where the spark multiplier has the authority
to hold the tire at its peak: a constant multiplier ``u*`` in ``[u_min, 1]``
must exist that holds the peak force at every speed the launch passes
through. :class:`TractionDesign` states the vehicle (gear, engine torque
scale, ``u_min``), the pedal and the start speed of each scenario, and
:meth:`TractionDesign.authority` evaluates ``u*`` with the plant's own
quasi-steady equations (:func:`plant_emulator.peak_hold_authority`) over the
speed window the car can be in at each instant: between the trajectories
under 50 % and 100 % of the peak force. ``tests/test_hil_traction_design.py``
asserts it for every scenario, and each run checks from its log that the car
stayed in that window. With the default vehicle (first gear, 2.2 L, ``u_min``
0.6) only snow and ice have (narrow, speed-dependent) windows, hence:

* ``traction_snow``: second gear, default engine and ``u_min``;
* ``traction_wet``: first gear, a 500 N m engine (torque scale 5), ``u_min``
  0.5 (spark retard with cylinder cut-off);
* ``traction_mu_jump``: second gear, a 600 N m engine (scale 6), ``u_min`` 0.6:
  wet and dry are both within authority; ice has no interior maximum (its
  curve rises monotonically, so any multiplier at or above ``u*`` holds the
  force within 1 % of its supremum) and needs only ``u* <= 1``;
* ``traction_dry``: the default vehicle at full throttle, where the engine
  cannot reach the dry peak (``u* > 1`` everywhere): the right answer is no
  intervention, and the scenario checks that the controller does not cut
  torque needlessly (the false-positive case of traction control).

The ECU is calibrated for the vehicle: the design's gear, torque scale and
``u_min`` go to its nominal model too (``--param`` with a plant-only name
such as ``engine_torque_scale`` changes the plant alone: a model error).
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from canhil.errors import UserError
from canhil.node import Node
from canhil.runner.scenario import RunConfig, RunResult, Scenario, Verdict, register
from hil_tests.common import bus_verdicts, controller_of, log_of, nearest_truth, no_worse_than, route_params
from hil_tests.logdata import LogData
from hil_tests.plots import traction_plot
from hil_tests.tester import Tester
from plant_emulator import TractionParams, with_overrides
from plant_emulator.tolerances import BOXES, DEFAULT_VEHICLES

CONTROLLERS = ("smc", "optimal-dofsac", "dofsac", "none")
"""Under test first, then reported beside it; ``dofsac`` and ``none`` are the baselines to beat."""
BASELINES = ("dofsac", "none")
LOOP_MESSAGES = ("Spark_Cmd", "Engine_Status", "Wheel_Speeds", "Driver_Cmd", "Plant_Truth", "ECU_Status",
                 "ECU_Estimates")
LAUNCH_S = 1.0
"""The launch transient: the numbers are taken after the first second."""
FORCE_TARGET = 0.90
"""Mean tire force over ``TireForceMax`` after the launch transient."""
SLIP_BAND_SHARE = 0.80
"""Share of the time after the launch with the slip inside the surface's 90 %-force band."""
FORCE_ESTIMATE_LIMIT = 0.15
"""RMS of (``ECU_Estimates.TireForceEstimate`` - truth) / ``TireForceMax``, after the launch transient."""
ESTIMATE_SETTLE_S = 0.1
"""Left out of the estimator verdict after each surface change at least: five time constants of the
SMC's 20 ms output filter (2.5 of the optimal DOFSAC's 40 ms; the estimate cannot know a jump before it
has seen it); longer where the new force is not observable that fast (:func:`observable_after`)."""
SPEED_WINDOW_SLACK_M_S = 0.3
"""Slack on the authority-checked speed window (the tip-in at t = 0 builds the force up over ~0.1 s)."""
FORCE_SHARE_LOW = 0.5
"""Lower edge of the speed window: the trajectory under this share of the peak force."""
NO_INTERVENTION_MULTIPLIER = 0.98
"""traction_dry: mean multiplier after the launch (1 = no intervention)."""
DRY_FORCE_TOLERANCE = 0.01
"""traction_dry: the force ratio may fall this much below no control's."""
BEAT_BY = 0.001
"""The force ratio must exceed each baseline's by this much (better, not equal within rounding)."""
ACTIVITY_LIMIT = 0.05
"""Mean |Δu| of ``Spark_Cmd.SparkTorqueMultiplier`` per 10 ms cycle after the launch. The multiplier
becomes spark retard through a static torque-ratio map: 1 → 0.6 is about 25-30 deg of retard, so 0.05
is about 3 deg of spark per cycle on average, and at 1100-6500 rpm (4 cylinders, 0.4-2.2 combustion
events per cycle) a torque step of about 5 % per event: the size of a spark engine's own
cycle-to-cycle torque variation (COV of IMEP 2-5 %), which the drive line already filters. A
multiplier that flips between 0.5 and 1.0 every cycle (|Δu| ≈ 0.5) changes the torque by half at
every event: audible, felt in the drive line (shuffle at 2-8 Hz is excited by its sub-harmonics)
and, at u below 0.6, needs ignition cut with its catalyst load."""
ESTIMATING = ("smc", "optimal-dofsac")
"""Controllers that send a tire-force estimate."""


@dataclass(frozen=True)
class TractionDesign:
    """The vehicle, pedal and start of a traction scenario.

    Parameters
    ----------
    schedule
        Surfaces over time, ``SurfaceSchedule.parse`` syntax (``"WET,ICE@1.5,DRY@2.5"``).
    throttle_deg
        Throttle angle the pedal asks for (the pedal is ``throttle / 0.85`` %).
    initial_speed_m_s
        Start speed, wheels rolling without slip.
    gear_ratio, torque_scale, u_min
        Overall gear ratio (12: first, 7: second), engine torque scale (2: the
        default 2.2 L), lowest spark multiplier.
    duration_s
        Length of the run.
    force_share_low
        The slowest car the window allows accelerates with this share of the peak force
        (0 for a launch the engine limits: the car may be as slow as it started).
    """

    schedule: str
    throttle_deg: float
    initial_speed_m_s: float
    gear_ratio: float
    torque_scale: float
    u_min: float
    duration_s: float
    force_share_low: float = FORCE_SHARE_LOW
    """Lower edge of the speed window: the trajectory under this share of the peak force."""

    @property
    def pedal_pct(self) -> float:
        return 100.0 * self.throttle_deg / 85.0

    def plant_overrides(self) -> dict[str, float]:
        return {"gear_ratio": self.gear_ratio, "engine_torque_scale": self.torque_scale,
                "spark_multiplier_min": self.u_min, "initial_speed_m_s": self.initial_speed_m_s}

    def ecu_overrides(self) -> dict[str, float]:
        return {"gear_ratio": self.gear_ratio, "torque_scale": self.torque_scale, "multiplier_min": self.u_min}

    def plant_params(self, extra: dict[str, float] | None = None) -> TractionParams:
        return with_overrides(TractionParams(), {**self.plant_overrides(), **(extra or {})})

    def speed_window(self, dt: float = 0.02) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]:
        """Times, lowest and highest vehicle speed, and surface: trajectories under 50 % and 100 % of
        the peak force of the surface at each instant (drag included)."""
        from plant_emulator import SurfaceSchedule
        from plant_emulator.traction import TIRE_CURVES

        p = self.plant_params()
        sched = SurfaceSchedule.parse(self.schedule)
        n = round(self.duration_s / dt) + 1
        t = np.arange(n) * dt
        lo, hi = np.empty(n), np.empty(n)
        surfaces = [sched.surface_at(float(x)) for x in t]
        v_lo = v_hi = self.initial_speed_m_s
        m, cd, load = p.vehicle_mass_kg, p.drag_coefficient_kg_m, p.normal_load_n
        for k in range(n):
            lo[k], hi[k] = v_lo, v_hi
            peak = TIRE_CURVES[surfaces[k]].peak_mu * load
            v_lo += dt * (self.force_share_low * peak - cd * v_lo * v_lo) / m
            v_hi += dt * (peak - cd * v_hi * v_hi) / m
        return t, lo, hi, surfaces

    def authority(self, speeds_per_instant: int = 5, dt: float = 0.05) -> dict[str, tuple[float, float, float]]:
        """Per surface: the lowest and highest holding multiplier ``u*`` over the speed window, and the
        highest engine speed (rpm) at the peak slip; from :func:`plant_emulator.peak_hold_authority`."""
        from plant_emulator import peak_hold_authority

        p = self.plant_params()
        t, lo, hi, surfaces = self.speed_window(dt)
        out: dict[str, tuple[float, float, float]] = {}
        for k in range(t.size):
            for v in np.linspace(lo[k], hi[k], speeds_per_instant):
                a = peak_hold_authority(surfaces[k], self.throttle_deg, float(v), p)
                u_lo, u_hi, rpm = out.get(surfaces[k], (math.inf, -math.inf, 0.0))
                out[surfaces[k]] = (min(u_lo, a.multiplier), max(u_hi, a.multiplier), max(rpm, a.engine_speed_rpm))
        return out

    def summary(self) -> str:
        """The authority range in words, for the description."""
        parts = []
        for surface, (u_lo, u_hi, _) in self.authority().items():
            parts.append(f"{surface.lower()} u* {u_lo:.2f}-{u_hi:.2f}")
        return ", ".join(parts)


SURFACE = "surface"
"""Scenario parameter: a ``Plant_Truth.Surface`` code (0 DRY, 1 WET, 2 SNOW, 3 ICE, 4 CONCRETE) that
replaces the schedule by that one surface, e.g. ``--sweep surface=1,2,3``."""


def effective_design(design: TractionDesign, config: RunConfig) -> TractionDesign:
    """The design with the run's ``surface`` parameter applied (the speed window follows the surface)."""
    from plant_emulator import SURFACES

    if SURFACE not in config.params:
        return design
    code = int(config.params[SURFACE])
    if not 0 <= code < len(SURFACES) or code != config.params[SURFACE]:
        raise UserError(f"--param surface={config.params[SURFACE]:g}: a Plant_Truth.Surface code, "
                        f"0-{len(SURFACES) - 1} ({', '.join(f'{k} {s}' for k, s in enumerate(SURFACES))})")
    return replace(design, schedule=SURFACES[code])


def instance_params(config: RunConfig, design: TractionDesign) -> tuple[TractionParams, float]:
    """The plant parameters of the run's vehicle instance (what the rig simulates; the ECU never sees
    them) and the ECU's period (s)."""
    design = effective_design(design, config)
    p = route_params("traction", config.params, scenario_names=(SURFACE,),
                     plant_defaults=design.plant_overrides(), ecu_defaults=design.ecu_overrides(),
                     vehicle=config.vehicle)
    return with_overrides(TractionParams(), p.plant), p.ecu_period_s or 0.01


def traction_nodes(config: RunConfig, design: TractionDesign) -> list[Node]:
    """Plant, ECU (10 ms) and tester (constant pedal) of a traction scenario."""
    from ecu.node import make_ecu_node
    from plant_emulator import SurfaceSchedule, TractionPlantNode

    design = effective_design(design, config)
    p = route_params("traction", config.params, scenario_names=(SURFACE,),
                     plant_defaults=design.plant_overrides(), ecu_defaults=design.ecu_overrides(),
                     vehicle=config.vehicle)
    schedule = SurfaceSchedule.parse(design.schedule)
    net = config.net()
    plant = TractionPlantNode(net, with_overrides(TractionParams(), p.plant), seed=config.seed, schedule=schedule)
    ecu = make_ecu_node("traction", controller_of(config, CONTROLLERS[0]), network=net,
                        params=p.ecu, **p.ecu_kwargs())
    pedal = design.pedal_pct
    return [plant, ecu, Tester(net, pedal=lambda t: pedal)]


# -- numbers from the log ------------------------------------------------------

def force_band(surface_code: int, share: float = 0.9) -> tuple[float, float]:
    """Slips at which the surface's force is at least ``share`` of its peak (``lo``, ``hi``)."""
    from plant_emulator import SURFACES
    from plant_emulator.traction import TIRE_CURVES

    curve = TIRE_CURVES[SURFACES[surface_code]]
    grid = np.linspace(0.0, 1.0, 4001)
    mu = curve.c1 * (1.0 - np.exp(-curve.c2 * grid)) - curve.c3 * grid
    ok = grid[mu >= share * curve.peak_mu]
    return float(ok[0]), float(ok[-1])


def traction_numbers(log: LogData, after: float = LAUNCH_S) -> dict[str, float]:
    """Mean force ratio, slip band share and percentiles, mean multiplier, after ``after``."""
    truth, spark = log["Plant_Truth"], log["Spark_Cmd"]
    out: dict[str, float] = {}
    if truth.t.size == 0:
        return {"force_ratio": math.nan, "slip_band_share": math.nan}
    sel = truth.t >= after
    force, peak = truth["TireForce"][sel], truth["TireForceMax"][sel]
    slip, surface = truth["Slip"][sel], truth["Surface"][sel].astype(int)
    ratio = force / np.where(peak > 0, peak, np.nan)
    out["force_ratio"] = float(np.nanmean(ratio))
    out["force_ratio_min"] = float(np.nanmin(ratio))
    inside = np.zeros(slip.size, dtype=bool)
    for code in np.unique(surface):
        lo, hi = force_band(int(code))
        m = surface == code
        inside[m] = (slip[m] >= lo) & (slip[m] <= hi)
        out[f"force_ratio[{code}]"] = float(np.nanmean(ratio[m]))
    out["slip_band_share"] = float(np.mean(inside)) if inside.size else math.nan
    out["slip_p5"] = float(np.percentile(slip, 5)) if slip.size else math.nan
    out["slip_p95"] = float(np.percentile(slip, 95)) if slip.size else math.nan
    out["slip_max"] = float(np.max(slip)) if slip.size else math.nan
    s_sel = spark.t >= after
    out["multiplier_mean"] = float(np.mean(spark["SparkTorqueMultiplier"][s_sel])) if s_sel.any() else math.nan
    out["multiplier_activity"] = multiplier_activity(log, after)
    return out


def slip_in_band(log: LogData, after: float = LAUNCH_S) -> np.ndarray:
    """Per ``Plant_Truth`` frame after ``after``: whether the slip is in its surface's 90 %-force band."""
    truth = log["Plant_Truth"]
    sel = truth.t >= after
    slip, surface = truth["Slip"][sel], truth["Surface"][sel].astype(int)
    inside = np.zeros(slip.size, dtype=bool)
    for code in np.unique(surface):
        lo, hi = force_band(int(code))
        m = surface == code
        inside[m] = (slip[m] >= lo) & (slip[m] <= hi)
    return inside


def multiplier_activity(log: LogData, after: float = LAUNCH_S) -> float:
    """Mean |Δu| per ``Spark_Cmd`` cycle after ``after`` (0: a constant multiplier)."""
    spark = log["Spark_Cmd"]
    u = spark["SparkTorqueMultiplier"][spark.t >= after] if spark.t.size else np.zeros(0)
    return float(np.mean(np.abs(np.diff(u)))) if u.size > 1 else math.nan


def band_reachable(log: LogData, params: TractionParams, throttle_deg: float,
                   after: float = LAUNCH_S) -> np.ndarray:
    """Per ``Plant_Truth`` frame after ``after``: whether the instance can hold its tire in the
    90 %-force band at all (the physical bound of the slip-band verdict).

    The band is reachable where a constant multiplier u* in [u_min, 1] holds the peak force at
    the frame's vehicle speed on its surface (:func:`plant_emulator.peak_hold_authority` with the
    instance's own parameters: what the rig simulates, never told to the ECU), or where the
    surface has no interior maximum (ice: any spin keeps the force within 1 % of its supremum).
    u* > 1: the engine cannot take the tire to its peak (a heavy car with a weak engine on dry);
    u* < u_min: the whole authority cannot pull the slip back under the band.
    """
    from plant_emulator import SURFACES, peak_hold_authority
    from plant_emulator.traction import TIRE_CURVES

    truth, wheels = log["Plant_Truth"], log["Wheel_Speeds"]
    sel = truth.t >= after
    if not sel.any() or wheels.t.size == 0:
        return np.zeros(int(sel.sum()), dtype=bool)
    speed = np.interp(truth.t[sel], wheels.t, wheels["UndrivenWheelSpeed"] / 3.6)
    codes = truth["Surface"][sel].astype(int)
    out = np.empty(codes.size, dtype=bool)
    for k, (code, v) in enumerate(zip(codes, speed, strict=True)):
        name = SURFACES[int(code)]
        if TIRE_CURVES[name].c3 == 0.0:
            out[k] = True
            continue
        u = peak_hold_authority(name, throttle_deg, float(v), params).multiplier
        out[k] = params.spark_multiplier_min <= u <= 1.0
    return out


SLIP_BAND_BOUND_MARGIN = 0.02
"""Margin below an instance's own physical bound of the slip-band share (:func:`slip_band_bound`) where
that bound is below :data:`SLIP_BAND_SHARE`: the rounding of the share to samples (0.01 per sample
after the launch on a 2 s run) and a sample's jitter of the frames."""
CONFIRM_SAMPLES = 2
"""The bound's controller cuts once the true slip has been above the peak on this many consecutive
samples: the ECU measures the slip from two noisy wheel speeds (σ 0.05 km/h each: ≈ 0.005 of slip at
launch speeds), so one sample a few thousandths past the peak is not yet evidence of a spin (and its
knee detector wants the force to stop rising with the slip, a slope over two samples at least)."""


PEDAL_VALID_FRAMES = 2
"""The plant takes a command from its second good frame (``canhil.codec.Monitor``'s default
``recovery_frames``): the pedal acts from the second ``Driver_Cmd`` frame."""


def slip_band_bound(log: LogData, params: TractionParams, design: TractionDesign,
                    after: float = LAUNCH_S) -> float:
    """The instance's own upper bound of the slip-band share after ``after``: the share of samples with
    the slip not above its surface's 90 %-force band under the best control a sampled ECU that does not
    know the tire curve can apply on this rig's bus schedule.

    The instance's plant (its own parameters: what the rig simulates, never told to the ECU) is run
    with the run's own timing (the pedal from the ``Driver_Cmd`` frame the plant takes it from, the
    second: :data:`PEDAL_VALID_FRAMES`; the samples at the
    ``Wheel_Speeds`` frames, each command acting at the next ``Spark_Cmd`` frame) and the true slip:
    u = 1 until the slip has been above the surface's peak slip on :data:`CONFIRM_SAMPLES` samples,
    then u = u_min while it stays above. No controller can know the peak before the slip has passed it
    (the curve is unknown, §3), nor tell a spin from the slip's noise on less evidence, nor act before
    its command is on the bus, nor cut harder than u_min. Where u_min cannot hold a wheel
    that has spun past the peak (a strong, light car on wet: full spark retard still out-pulls the tire
    at high slip until the engine speed rises), even this controller spends that time above the band,
    so no controller stays in it longer. Slips below the band count as in it (a better controller
    would hold them there), so this is an upper bound.
    """
    from plant_emulator import SURFACES, SurfaceSchedule, TractionVehicle
    from plant_emulator.traction import TIRE_CURVES

    samples, commands, driver = log["Wheel_Speeds"].t, log["Spark_Cmd"].t, log["Driver_Cmd"].t
    if samples.size == 0 or commands.size == 0 or driver.size < PEDAL_VALID_FRAMES:
        return 1.0
    schedule = SurfaceSchedule.parse(design.schedule)
    car = TractionVehicle(params, schedule)
    pedal_at = float(driver[PEDAL_VALID_FRAMES - 1])
    car.advance_to(round(pedal_at * 1e9))
    car.set_pedal(design.pedal_pct)
    hi = {name: force_band(code)[1] for code, name in enumerate(SURFACES)}
    inside = total = above = 0
    c = 0
    for t in samples:
        t = float(t)
        if t < pedal_at:
            continue
        car.advance_to(round(t * 1e9))
        slip = car.slip
        surface = schedule.surface_at(t)
        if t >= after:
            total += 1
            inside += slip <= hi[surface]
        while c < commands.size and commands[c] <= t:
            c += 1
        if c == commands.size:
            break
        car.advance_to(round(float(commands[c]) * 1e9))
        above = above + 1 if slip > TIRE_CURVES[surface].peak_slip else 0
        car.set_spark_multiplier(params.spark_multiplier_min if above >= CONFIRM_SAMPLES else 1.0)
    return inside / total if total else 1.0


def speed_window_excursion(log: LogData, design: TractionDesign) -> float:
    """Largest distance (m/s) of the vehicle speed outside the design's authority-checked window."""
    wheels = log["Wheel_Speeds"]
    if wheels.t.size == 0:
        return math.nan
    t, lo, hi, _ = design.speed_window()
    v = wheels["UndrivenWheelSpeed"] / 3.6
    lo_at, hi_at = np.interp(wheels.t, t, lo), np.interp(wheels.t, t, hi)
    return float(max(0.0, np.max(lo_at - v), np.max(v - hi_at)))


def observable_after(peak_n: float, mass_kg: float, speed_noise_m_s: float, period_s: float = 0.01,
                     limit: float = FORCE_ESTIMATE_LIMIT) -> float:
    """Time after a force step before any estimator can know the new force to ``limit`` x ``peak_n``
    from the vehicle equation m·V̇ = F − c·V² (s).

    On a surface the engine cannot hold (ice: u* far below u_min) the wheel spins up to the rev
    limit and the engine rides its fuel cut, where the torque map is not known (the ECU's
    closed-throttle torque differs from the engine's by 43 N·m at scale 6); the twist integral
    drifts with a radius error; what is left is the undriven wheels' speed. The minimum-variance
    unbiased estimate of a constant V̇ from n samples (period T, white noise σ_V) is the line fit,
    σ(V̇) = σ_V·(12/(n·(n² − 1)))^½/T, so the force is known to ``limit``·peak (one σ, the
    ideal estimator's RMS) only after n samples with n·(n² − 1) ≥ 12·(m·σ_V/(T·limit·peak))².
    Ice on the default vehicle (m = 1624 kg, σ_V = 0.05 km/h, peak 476 N): n = 23, 0.23 s; wet
    and dry (peaks 16-23 times ice): 4 and 3 samples, below :data:`ESTIMATE_SETTLE_S`.
    """
    if peak_n <= 0.0 or speed_noise_m_s <= 0.0:
        return 0.0
    need = 12.0 * (mass_kg * speed_noise_m_s / (period_s * limit * peak_n)) ** 2
    n = 2
    while n * (n * n - 1) < need:
        n += 1
    return n * period_s


def force_estimate_error(log: LogData, after: float = LAUNCH_S,
                         settle: Callable[[float], float] | None = None) -> tuple[float, float]:
    """RMS of the force estimate's error over the current ``TireForceMax`` and in newtons.

    Each ``ECU_Estimates`` frame is paired with the ``Plant_Truth`` frame
    nearest in time; the launch transient and, after every surface change,
    ``settle(new TireForceMax)`` (at least :data:`ESTIMATE_SETTLE_S`) are left out.
    A pair is in that window when either of its frames is after the change and the estimate
    is before the window's end: with the two processes' frames jittered (real time), the
    frame nearest an estimate sent just before the change can be the first truth frame
    after it, which would judge an estimate made on the old surface against the new one.
    """
    est, truth = log["ECU_Estimates"], log["Plant_Truth"]
    if est.t.size == 0 or truth.t.size < 2:
        return math.nan, math.nan
    j, near = nearest_truth(truth.t, est.t)
    index = np.flatnonzero(np.diff(truth["Surface"]) != 0) + 1
    keep = (est.t >= after) & near
    latest = np.maximum(est.t, truth.t[j])
    for k in index:
        c = truth.t[k]
        wait = max(ESTIMATE_SETTLE_S, settle(float(truth["TireForceMax"][k])) if settle is not None else 0.0)
        keep &= ~((latest >= c) & (est.t < c + wait))
    err = est["TireForceEstimate"][keep] - truth["TireForce"][j][keep]
    peak = truth["TireForceMax"][j][keep]
    if err.size == 0:
        return math.nan, math.nan
    return float(np.sqrt(np.mean((err / peak) ** 2))), float(np.sqrt(np.mean(err**2)))


def common_verdicts(log: LogData, config: RunConfig, design: TractionDesign) -> tuple[list[Verdict], dict[str, float]]:
    verdicts = [Verdict("speed outside the authority-checked window", speed_window_excursion(log, design),
                        "<=", SPEED_WINDOW_SLACK_M_S, "m/s"),
                Verdict("multiplier activity (mean |du| per cycle)", multiplier_activity(log), "<=",
                        ACTIVITY_LIMIT)]
    metrics: dict[str, float] = {}
    if controller_of(config, CONTROLLERS[0]) in ESTIMATING:
        plant, ecu_period = instance_params(config, design)

        def settle(peak: float) -> float:
            return observable_after(peak, plant.vehicle_mass_kg, plant.wheel_speed_noise_kmh / 3.6, ecu_period)

        rel, err = force_estimate_error(log, settle=settle)
        verdicts.append(Verdict("force estimate error (RMS / TireForceMax)", rel, "<=",
                                FORCE_ESTIMATE_LIMIT))
        metrics["force_estimate_rms_n"] = err
    bus, bus_m = bus_verdicts(log, config, LOOP_MESSAGES)
    return [*verdicts, *bus], {**metrics, **bus_m}


def judge_for(design: TractionDesign) -> Callable[[Path, RunConfig], tuple[list[Verdict], dict[str, float]]]:
    def judge(log_path: Path, config: RunConfig) -> tuple[list[Verdict], dict[str, float]]:
        log = log_of(log_path, config)
        n = traction_numbers(log)
        run_design = effective_design(design, config)
        plant, _ = instance_params(config, design)
        reachable = band_reachable(log, plant, run_design.throttle_deg)
        inside = slip_in_band(log)
        n["band_reachable_share"] = float(np.mean(reachable)) if reachable.size else math.nan
        n["slip_band_share_reachable"] = (float(np.mean(inside[reachable])) if reachable.any()
                                          else math.nan)
        # the instance's own physical bound of the share (a spun-up wheel that u_min cannot hold):
        # the limit is that bound minus a stated margin where it is below the nominal limit
        bound = slip_band_bound(log, plant, run_design)
        n["slip_band_share_bound"] = bound
        band_limit = n["slip_band_share_limit"] = min(SLIP_BAND_SHARE, bound - SLIP_BAND_BOUND_MARGIN)
        verdicts = [
            Verdict("mean force / TireForceMax after 1 s", n["force_ratio"], ">=", FORCE_TARGET),
            Verdict("slip in the 90 %-force band (share, where reachable)",
                    n["slip_band_share_reachable"] if reachable.any() else 1.0, ">=", band_limit),
        ]
        more, metrics = common_verdicts(log, config, run_design)
        return [*verdicts, *more], {**n, **metrics}

    return judge


def compare_launch(main: RunResult, baselines: Sequence[RunResult], config: RunConfig) -> list[Verdict]:
    """The force ratio must beat each baseline by :data:`BEAT_BY`; on an instance that can never reach
    its 90 %-force band after the launch (``band_reachable_share`` 0: u* > 1 at every instant, the
    engine cannot take the tire to its peak and full torque is already the best answer) it must be
    no worse than each by :data:`DRY_FORCE_TOLERANCE`, the traction_dry rule."""
    reachable = main.metrics.get("band_reachable_share", 1.0)
    tolerance = DRY_FORCE_TOLERANCE if reachable == 0.0 else -BEAT_BY
    return [no_worse_than(main, baselines, "mean force / TireForceMax after 1 s", against=b, tolerance=tolerance,
                          label="force ratio")
            for b in BASELINES if any(r.controller == b for r in baselines)]


def plot_for(name: str) -> Callable[[Path, RunConfig, Path], list[Path]]:
    def plot(log_path: Path, config: RunConfig, out_dir: Path) -> list[Path]:
        return traction_plot(log_path, config, out_dir, name)

    return plot


# -- the scenarios -------------------------------------------------------------------

SNOW = TractionDesign("SNOW", throttle_deg=12.0, initial_speed_m_s=5.0, gear_ratio=7.0, torque_scale=2.0,
                      u_min=0.6, duration_s=3.0)
WET = TractionDesign("WET", throttle_deg=21.0, initial_speed_m_s=3.0, gear_ratio=12.0, torque_scale=5.0,
                     u_min=0.5, duration_s=2.0)
MU_JUMP = TractionDesign("WET,ICE@1.5,DRY@2.5", throttle_deg=35.0, initial_speed_m_s=10.0, gear_ratio=7.0,
                         torque_scale=6.0, u_min=0.6, duration_s=3.5)
DRY = TractionDesign("DRY", throttle_deg=85.0, initial_speed_m_s=5.0, gear_ratio=12.0, torque_scale=2.0,
                     u_min=0.6, duration_s=2.0, force_share_low=0.0)
DESIGNS = {"traction_snow": SNOW, "traction_wet": WET, "traction_mu_jump": MU_JUMP, "traction_dry": DRY}


def _launch(name: str, design: TractionDesign, what: str, authority: str) -> Scenario:
    return register(Scenario(
        name=name,
        box=BOXES["traction"],
        vehicle=DEFAULT_VEHICLES["traction"],
        description=f"{what}; authority {authority}: mean force >= 90 % of TireForceMax after 1 s, "
                    "above the fixed-threshold DOFSAC and no control",
        duration_s=design.duration_s,
        build=lambda config: traction_nodes(config, design),
        judge=judge_for(design),
        controllers=CONTROLLERS,
        plot=plot_for(name),
        compare=compare_launch,
    ))


TRACTION_SNOW = _launch(
    "traction_snow", SNOW,
    "launch on snow from 5 m/s at 12 deg throttle in 2nd gear (default 2.2 L engine, u_min 0.6)",
    "snow u* 0.77-0.80")
TRACTION_WET = _launch(
    "traction_wet", WET,
    "launch on wet asphalt from 3 m/s at 21 deg throttle in 1st gear, 500 N m engine (torque scale 5), u_min 0.5",
    "wet u* 0.59-0.91")
TRACTION_MU_JUMP = _launch(
    "traction_mu_jump", MU_JUMP,
    "wet -> ice at 1.5 s -> dry at 2.5 s from 10 m/s at 35 deg throttle in 2nd gear, 600 N m engine "
    "(torque scale 6), u_min 0.6",
    "wet u* 0.63-0.75, dry u* 0.90-0.96, ice u* 0.06 (below u_min, but the ice curve has no maximum: "
    "a spinning wheel keeps 99 % of its force)")


def judge_dry(log_path: Path, config: RunConfig) -> tuple[list[Verdict], dict[str, float]]:
    """No needless intervention: the engine cannot reach the dry peak, so the multiplier must stay at 1."""
    from plant_emulator.traction import TIRE_CURVES

    log = log_of(log_path, config)
    n = traction_numbers(log)
    verdicts = [
        Verdict("mean multiplier after 1 s (no needless cut)", n["multiplier_mean"], ">=",
                NO_INTERVENTION_MULTIPLIER),
        Verdict("largest slip after 1 s (< dry peak slip)", n["slip_max"], "<=", TIRE_CURVES["DRY"].peak_slip),
    ]
    more, metrics = common_verdicts(log, config, effective_design(DRY, config))
    return [*verdicts, *more], {**n, **metrics}


def compare_dry(main: RunResult, baselines: Sequence[RunResult], config: RunConfig) -> list[Verdict]:
    if not any(r.controller == "none" for r in baselines):
        return []
    return [no_worse_than(main, baselines, "force_ratio", against="none", tolerance=DRY_FORCE_TOLERANCE,
                          label="force ratio")]


TRACTION_DRY = register(Scenario(
    name="traction_dry",
    box=BOXES["traction"],
    vehicle=DEFAULT_VEHICLES["traction"],
    description="full-throttle launch on dry asphalt from 5 m/s in 1st gear with the default 2.2 L engine: the "
                "engine cannot reach the dry peak (u* > 1), so the controller must not intervene: mean "
                "multiplier >= 0.98, force within 1 % of no control",
    duration_s=DRY.duration_s,
    build=lambda config: traction_nodes(config, DRY),
    judge=judge_dry,
    controllers=CONTROLLERS,
    plot=plot_for("traction_dry"),
    compare=compare_dry,
))
