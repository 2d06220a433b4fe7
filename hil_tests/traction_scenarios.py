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
from canhil.scenario import RunConfig, RunResult, Scenario, Verdict, register
from hil_tests.common import bus_verdicts, controller_of, log_of, no_worse_than, route_params
from hil_tests.logdata import LogData
from hil_tests.plots import traction_plot
from hil_tests.tester import Tester
from plant_emulator import TractionParams, with_overrides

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
"""Left out of the estimator verdict after each surface change: 2.5 time constants of the ECU's 40 ms
force filter (the estimate cannot know a jump before it has seen it)."""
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


def traction_nodes(config: RunConfig, design: TractionDesign) -> list[Node]:
    """Plant, ECU (10 ms) and tester (constant pedal) of a traction scenario."""
    from ecu.node import make_ecu_node
    from plant_emulator import SurfaceSchedule, TractionPlantNode

    design = effective_design(design, config)
    p = route_params("traction", config.params, scenario_names=(SURFACE,),
                     plant_defaults=design.plant_overrides(), ecu_defaults=design.ecu_overrides())
    schedule = SurfaceSchedule.parse(design.schedule)
    net = config.net()
    plant = TractionPlantNode(net, with_overrides(TractionParams(), p.plant), seed=config.seed, schedule=schedule)
    ecu = make_ecu_node("traction", controller_of(config, CONTROLLERS[0]), network=net,
                        period_s=p.ecu_period_s, params=p.ecu)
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
    return out


def speed_window_excursion(log: LogData, design: TractionDesign) -> float:
    """Largest distance (m/s) of the vehicle speed outside the design's authority-checked window."""
    wheels = log["Wheel_Speeds"]
    if wheels.t.size == 0:
        return math.nan
    t, lo, hi, _ = design.speed_window()
    v = wheels["UndrivenWheelSpeed"] / 3.6
    lo_at, hi_at = np.interp(wheels.t, t, lo), np.interp(wheels.t, t, hi)
    return float(max(0.0, np.max(lo_at - v), np.max(v - hi_at)))


def force_estimate_error(log: LogData, after: float = LAUNCH_S) -> tuple[float, float]:
    """RMS of the force estimate's error over the current ``TireForceMax`` and in newtons.

    Each ``ECU_Estimates`` frame is paired with the ``Plant_Truth`` frame
    nearest in time; the launch transient and :data:`ESTIMATE_SETTLE_S` after
    every surface change are left out.
    """
    est, truth = log["ECU_Estimates"], log["Plant_Truth"]
    if est.t.size == 0 or truth.t.size < 2:
        return math.nan, math.nan
    j = np.clip(np.searchsorted(truth.t, est.t), 1, truth.t.size - 1)
    j = np.where(np.abs(truth.t[j - 1] - est.t) <= np.abs(truth.t[j] - est.t), j - 1, j)
    changes = truth.t[1:][np.diff(truth["Surface"]) != 0]
    keep = (est.t >= after) & (np.abs(truth.t[j] - est.t) <= 0.004)
    for c in changes:
        keep &= ~((est.t >= c) & (est.t < c + ESTIMATE_SETTLE_S))
    err = est["TireForceEstimate"][keep] - truth["TireForce"][j][keep]
    peak = truth["TireForceMax"][j][keep]
    if err.size == 0:
        return math.nan, math.nan
    return float(np.sqrt(np.mean((err / peak) ** 2))), float(np.sqrt(np.mean(err**2)))


def common_verdicts(log: LogData, config: RunConfig, design: TractionDesign) -> tuple[list[Verdict], dict[str, float]]:
    verdicts = [Verdict("speed outside the authority-checked window", speed_window_excursion(log, design),
                        "<=", SPEED_WINDOW_SLACK_M_S, "m/s")]
    metrics: dict[str, float] = {}
    if controller_of(config, CONTROLLERS[0]) in ESTIMATING:
        rel, err = force_estimate_error(log)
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
        verdicts = [
            Verdict("mean force / TireForceMax after 1 s", n["force_ratio"], ">=", FORCE_TARGET),
            Verdict("slip in the 90 %-force band (share)", n["slip_band_share"], ">=", SLIP_BAND_SHARE),
        ]
        more, metrics = common_verdicts(log, config, run_design)
        return [*verdicts, *more], {**n, **metrics}

    return judge


def compare_launch(main: RunResult, baselines: Sequence[RunResult], config: RunConfig) -> list[Verdict]:
    return [no_worse_than(main, baselines, "mean force / TireForceMax after 1 s", against=b, tolerance=-BEAT_BY,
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
