"""What the HIL scenarios share: parameter routing, the loop's nodes, numbers from the log.

Parameters
----------
A scenario's ``--param name=value`` goes to whoever knows the name: a field of
the plant's parameter dataclass (:class:`~plant_emulator.EtcParams`, ...) goes
to the plant, a field of the ECU's nominal model or gains (``ecu.nominal``,
``*Gains``) to the ECU, a name both know (``gear_ratio`` of the traction
plant and of the ECU's nominal vehicle) to both: the ECU is calibrated for
the vehicle it drives. ``plant.NAME`` / ``ecu.NAME`` address one side only
(a model error on purpose); ``ecu_period_s`` sets the ECU's control period and
``ecu_phase_s`` when in each period it runs (a real ECU does not choose its phase
against the plant's sensor frames).
A name nobody knows is a :class:`~canhil.errors.UserError` that lists the
valid ones.

Verdicts
--------
Everything is computed from the bus log (:func:`hil_tests.logdata.load_log`):
the stimulus from ``Driver_Cmd`` as the tester sent it, the plant from its
sensor frames and from ``Plant_Truth`` / ``Plant_TruthThrottle``, the ECU from
its commands, ``ECU_Status`` and ``ECU_Estimates``.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Mapping, Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np

from canhil.errors import UserError
from canhil.faults import Corrupt, Delay, Drop, ErrorFrames, FaultPlan, Freeze, Silence, parse_faults
from canhil.runner.scenario import RunConfig, RunResult, Verdict
from hil_tests.logdata import LogData

ECU_PERIOD_PARAM = "ecu_period_s"
ECU_PHASE_PARAM = "ecu_phase_s"
TIMEOUT_CYCLES = 3
"""A command or sensor message is invalid 3 cycle times after its last good frame."""
REALTIME_VIOLATION_PCT = 5.0
"""Real time: share of frames allowed later than 1.5 cycles (operating-system scheduling)."""
BUS_LOAD_LIMIT_PCT = 70.0
"""Highest bus load a loop may put on the 500 kbit/s bus (headroom for the vehicle's other traffic)."""
TPS2_OFFSET_V = 4.5
TPS2_GAIN_V_PER_DEG = -0.04
"""The second throttle position sensor on the bus: V = 4.5 - 0.04 V/deg x angle."""


# -- parameters ----------------------------------------------------------------

def _plant_params(loop: str) -> Any:
    from plant_emulator import EtcParams, PtaParams, TractionParams

    return {"etc": EtcParams(), "pta": PtaParams(), "traction": TractionParams()}[loop]


def _ecu_objects(loop: str) -> list[Any]:
    from ecu.etc_controller import EtcPidGains, EtcSmcGains
    from ecu.nominal import EtcNominal, PtaNominal, TractionNominal
    from ecu.pta_controller import PtaPidGains, PtaSmcGains
    from ecu.traction_controller import DofsacGains, OptimalDofsacGains, TractionSmcGains

    return {
        "etc": [EtcNominal(), EtcSmcGains(), EtcPidGains()],
        "pta": [PtaNominal(), PtaSmcGains(), PtaPidGains()],
        "traction": [TractionNominal(), TractionSmcGains(), DofsacGains(), OptimalDofsacGains()],
    }[loop]


@dataclass(frozen=True)
class LoopParams:
    """``--param`` overrides split between plant, ECU and the scenario itself."""

    plant: dict[str, float]
    ecu: dict[str, float]
    ecu_period_s: float | None
    scenario: dict[str, float]
    ecu_phase_s: float | None = None

    def ecu_kwargs(self) -> dict[str, Any]:
        """The ECU node's timing keywords the user set (``period_s`` always, ``phase_s`` if given)."""
        kw: dict[str, Any] = {"period_s": self.ecu_period_s}
        if self.ecu_phase_s is not None:
            kw["phase_s"] = self.ecu_phase_s
        return kw


def route_params(loop: str, params: Mapping[str, float], *, scenario_names: Iterable[str] = (),
                 plant_defaults: Mapping[str, float] | None = None,
                 ecu_defaults: Mapping[str, float] | None = None,
                 vehicle: Mapping[str, float] | None = None) -> LoopParams:
    """Split ``params`` (the user's, over the scenario's defaults) by who knows each name.

    ``vehicle`` (a vehicle instance of :data:`plant_emulator.tolerances.BOXES` ``[loop]``) then
    multiplies the plant values so formed; its scenario dimensions (a stimulus parameter) go to
    ``scenario`` and must be among ``scenario_names``. The ECU is never told.
    """
    plant_names = {f.name for f in fields(_plant_params(loop))}
    ecu_names = {f.name for obj in _ecu_objects(loop) for f in fields(obj)}
    own = set(scenario_names)
    plant: dict[str, float] = dict(plant_defaults or {})
    ecu: dict[str, float] = dict(ecu_defaults or {})
    period: float | None = None
    phase: float | None = None
    scenario: dict[str, float] = {}
    unknown = []
    for name, value in params.items():
        side, dot, bare = name.partition(".")
        if dot and side == "plant" and bare in plant_names:
            plant[bare] = value
        elif dot and side == "ecu" and bare in ecu_names:
            ecu[bare] = value
        elif name == ECU_PERIOD_PARAM:
            period = value
        elif name == ECU_PHASE_PARAM:
            phase = value
        elif name in own:
            scenario[name] = value
        elif name in plant_names or name in ecu_names:
            if name in plant_names:
                plant[name] = value
            if name in ecu_names:
                ecu[name] = value
        else:
            unknown.append(name)
    if unknown:
        valid = sorted(plant_names | ecu_names | own | {ECU_PERIOD_PARAM, ECU_PHASE_PARAM})
        raise UserError(f"{loop} scenario: unknown --param {', '.join(sorted(unknown))}; valid names: "
                        f"{', '.join(valid)} (prefix plant. or ecu. to set one side only)")
    if vehicle:
        plant, scenario = _apply_vehicle(loop, vehicle, plant, scenario, own)
    from ecu.node import DEFAULT_PERIOD_S

    if phase is not None and not (0.0 <= phase < (period or DEFAULT_PERIOD_S[loop])):
        raise UserError(f"{loop} scenario: --param {ECU_PHASE_PARAM}={phase:g} must be at least 0 and shorter "
                        f"than the ECU's period ({period or DEFAULT_PERIOD_S[loop]:g} s)")
    return LoopParams(plant, ecu, period, scenario, phase)


def _apply_vehicle(loop: str, vehicle: Mapping[str, float], plant: dict[str, float],
                   scenario: dict[str, float], own: set[str]) -> tuple[dict[str, float], dict[str, float]]:
    from dataclasses import asdict

    from plant_emulator import with_overrides
    from plant_emulator.tolerances import BOXES

    box = BOXES[loop]
    base = asdict(with_overrides(_plant_params(loop), plant))
    v_plant, v_scenario = box.apply(vehicle, base)
    stray = sorted(set(v_scenario) - own)
    if stray:
        raise UserError(f"{loop} vehicle: {', '.join(stray)} is a stimulus this scenario does not have")
    return {**plant, **v_plant}, {**v_scenario, **scenario}


def controller_of(config: RunConfig, default: str) -> str:
    return config.controller or default


# -- the stimulus, from the log --------------------------------------------------

@dataclass(frozen=True)
class Step:
    """A setpoint step as the tester sent it: from ``start`` to ``target`` at ``t`` until ``t_end``."""

    t: float
    t_end: float
    start: float
    target: float


def setpoint_steps(log: LogData, *, min_jump: float = 1e-6, signal: str = "ThrottleSetpoint") -> list[Step]:
    """The steps of ``Driver_Cmd.<signal>``: every change of value, held until the next one."""
    drv = log["Driver_Cmd"]
    if drv.t.size == 0:
        return []
    values = drv[signal]
    change = np.nonzero(np.abs(np.diff(values)) > min_jump)[0] + 1
    out = []
    for k, i in enumerate(change):
        end = float(drv.t[change[k + 1]]) if k + 1 < len(change) else log.duration
        out.append(Step(float(drv.t[i]), end, float(values[i - 1]), float(values[i])))
    return out


def fused_throttle(log: LogData) -> tuple[np.ndarray, np.ndarray]:
    """Times and the mean of the two throttle position sensors of ``ETC_Sensor`` (deg).

    The mean halves the noise variance; a frame whose sensors disagree by more
    than 3 degrees keeps only the first one.
    """
    s = log["ETC_Sensor"]
    if s.t.size == 0:
        return s.t, s.t
    tps1 = s["ThrottlePosition"]
    tps2 = (s["ThrottleSensor2"] - TPS2_OFFSET_V) / TPS2_GAIN_V_PER_DEG
    fused = np.where(np.abs(tps1 - tps2) < 3.0, 0.5 * (tps1 + tps2), tps1)
    return s.t, fused


def first_after(t: np.ndarray, at: float, condition: np.ndarray | None = None) -> float:
    """The first time in ``t`` at or after ``at`` (where ``condition`` holds); inf if none."""
    sel = t >= at
    if condition is not None:
        sel &= condition
    idx = np.nonzero(sel)[0]
    return float(t[idx[0]]) if idx.size else math.inf


def settled_from(t: np.ndarray, y: np.ndarray, target: float, band: float, after: float,
                 until: float) -> float:
    """First time after ``after`` from which ``y`` stays within ``band`` of ``target`` until ``until``."""
    sel = (t >= after) & (t < until)
    ts, ys = t[sel], y[sel]
    if ts.size == 0:
        return math.inf
    outside = np.abs(ys - target) > band
    if not outside.any():
        return float(ts[0])
    last = int(np.nonzero(outside)[0][-1])
    return float(ts[last + 1]) if last + 1 < ts.size else math.inf


# -- faults ----------------------------------------------------------------------

def fault_plan(scenario_faults: str, config: RunConfig) -> FaultPlan:
    """The faults of a run: the scenario's and the user's."""
    return parse_faults(scenario_faults, config.net()).extend(config.faults)


def faulted_messages(plan: FaultPlan, config: RunConfig) -> set[str]:
    """Messages whose frames a fault may remove or damage (their counter gaps and errors are expected)."""
    net = config.net()
    out: set[str] = set()
    for f in plan.faults:
        if isinstance(f, Silence):
            out |= {m.name for m in net.sent_by(f.node)}
        elif isinstance(f, Drop | Delay | Corrupt | ErrorFrames | Freeze):
            ids = f.ids
            out |= {m.name for m in net.messages.values() if ids is None or m.frame_id in ids}
        else:  # babble, bus-off: everything may be late or lost
            out |= set(net.messages)
    return out


# -- verdicts every loop has -----------------------------------------------------------

def bus_verdicts(log: LogData, config: RunConfig, loop_messages: Sequence[str], *,
                 faulted: Iterable[str] = (), load_limit_pct: float = BUS_LOAD_LIMIT_PCT,
                 check_load: bool = True,
                 late_explained: Callable[[float, float], bool] | None = None,
                 ) -> tuple[list[Verdict], dict[str, float]]:
    """Cycle-time violations, E2E errors, frames lost and bus load.

    Messages in ``faulted`` (a fault removes or damages their frames on
    purpose) are left out of the violation, error and loss counts; their
    numbers go to the metrics. ``late_explained(release, t)``: a violation
    whose late frame (logged at ``t``, due at ``release``, one cycle after the
    frame before it) the fault explains is left out too (counted in the
    metric ``cycle_violations_explained``).
    """
    faulted = set(faulted)
    clean = [n for n in loop_messages if n not in faulted]
    frames = sum(log[n].t.size for n in clean)
    violations = sum(log.cycle_violations(n) for n in clean)
    explained = 0
    if late_explained is not None:
        for n in clean:
            m, cycle = log[n], log.cycle_s.get(n)
            if cycle is None or m.t.size < 2:
                continue
            for k in np.nonzero(m.periods > 1.5 * cycle)[0].tolist():
                explained += late_explained(float(m.t[k]) + cycle, float(m.t[k + 1]))
    violations -= explained
    e2e = sum(log[n].crc_errors + log[n].counter_errors + log[n].dlc_errors for n in log.messages
              if n not in faulted)
    lost = sum(log[n].lost_frames for n in log.messages if n not in faulted)
    optional = dut_optional(config)
    missing = [n for n in loop_messages if log[n].t.size == 0 and n not in optional]
    pct_limit = REALTIME_VIOLATION_PCT if config.realtime else 0.0
    verdicts = [
        Verdict("loop messages missing from the log", len(missing), "<=", 0),
        Verdict("cycle-time violations (> 1.5 cycles)", 100.0 * violations / max(frames, 1), "<=",
                pct_limit, "%"),
        Verdict("counter/CRC errors (unfaulted messages)", e2e, "<=", 0),
        Verdict("frames lost from the log (counter gaps)", lost, "<=", 0),
    ]
    load = 100.0 * log.bus_load(config.bitrate)
    if check_load and not config.realtime:
        verdicts.append(Verdict("bus load", load, "<=", load_limit_pct, "%"))
    metrics = {"bus_load_pct": load, "frames": float(log.frames), "unknown_frames": float(log.unknown_frames)}
    if late_explained is not None:
        metrics["cycle_violations_explained"] = float(explained)
    for n in sorted(faulted & set(log.messages)):
        m = log[n]
        metrics[f"crc_errors[{n}]"] = float(m.crc_errors)
        metrics[f"counter_errors[{n}]"] = float(m.counter_errors)
        metrics[f"lost_frames[{n}]"] = float(m.lost_frames)
    return verdicts, metrics


def dut_optional(config: RunConfig) -> set[str]:
    """Messages a device under test (``config.dut``) may leave out (:mod:`canhil.dut.contract`): their
    absence is not a missing loop message; the verdicts computed from them are not judged."""
    if config.dut is None:
        return set()
    from canhil.dut.contract import LOOPS

    return {m for lp in LOOPS.values() for m in (lp.ecu_tester if config.dut == "ecu" else lp.plant_tester)}


def nearest_truth(truth_t: np.ndarray, t: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """For each estimate time ``t``, the index of the truth frame nearest in time (``truth_t`` sorted,
    at least 2 frames) and whether it lies within :func:`pairing_gap`."""
    j = np.clip(np.searchsorted(truth_t, t), 1, truth_t.size - 1)
    j = np.where(np.abs(truth_t[j - 1] - t) <= np.abs(truth_t[j] - t), j - 1, j)
    return j, np.abs(truth_t[j] - t) <= pairing_gap(truth_t)


def pairing_gap(truth_t: np.ndarray) -> float:
    """How far in time an estimate frame may be from the truth frame it is judged against: half the
    truth frames' median period and 1 ms of jitter (an ECU may send its estimates at any phase of the
    plant's truth frames; before, a fixed 4 ms left an ECU running 4-6 ms after the truth unjudged)."""
    period = float(np.median(np.diff(truth_t))) if truth_t.size > 1 else 0.0
    return 0.5 * period + 1e-3


def estimator_error(log: LogData, estimate: tuple[str, str], truth: tuple[str, str],
                    after: float = 0.05, scale: float | None = None) -> tuple[float, float]:
    """RMS of ``estimate - truth`` and that RMS over ``scale``.

    Each estimate frame is paired with the truth frame nearest in time (both
    come every 10 ms, at whatever phase the ECU sends its estimates); pairs
    further apart than :func:`pairing_gap` (half the truth period and a
    millisecond, so every estimate has a partner whatever the ECU's phase, and
    only a truth frame lost from the log leaves one out) are left out.
    ``scale`` defaults to the RMS of the truth itself (a relative error).
    """
    est, tru = log[estimate[0]], log[truth[0]]
    if est.t.size == 0 or tru.t.size < 2:
        return math.nan, math.nan
    sel = est.t >= after
    t = est.t[sel]
    j, ok = nearest_truth(tru.t, t)
    truth_at = tru[truth[1]][j][ok]
    err = est[estimate[1]][sel][ok] - truth_at
    if err.size == 0:
        return math.nan, math.nan
    rms_err = float(np.sqrt(np.mean(err * err)))
    ref = scale if scale is not None else float(np.sqrt(np.mean(truth_at ** 2)))
    return rms_err, rms_err / ref if ref > 0 else math.nan


def ecu_fallback_intervals(log: LogData) -> list[tuple[float, float]]:
    """``(first, last)`` times of runs of ``ECU_Status`` frames reporting FALLBACK (Mode 2)."""
    st = log["ECU_Status"]
    if st.t.size == 0:
        return []
    fb = st["Mode"] == 2
    out = []
    k = 0
    while k < fb.size:
        if fb[k]:
            j = k
            while j + 1 < fb.size and fb[j + 1]:
                j += 1
            out.append((float(st.t[k]), float(st.t[j])))
            k = j + 1
        else:
            k += 1
    return out


# -- comparing with the baselines ---------------------------------------------------

def metric_of(result: RunResult, name: str) -> float:
    """A verdict's measured value or a metric of a result, by name (NaN when absent)."""
    for v in result.verdicts:
        if v.name == name:
            return v.measured
    return result.metrics.get(name, math.nan)


def ratio(a: float, b: float) -> float:
    """``a / b`` for non-negative numbers that may be 0 or inf (0/0 = 1, x/0 = inf)."""
    if math.isnan(a) or math.isnan(b):
        return math.nan
    if b == 0.0:
        return 1.0 if a == 0.0 else math.inf
    if math.isinf(b):
        return 1.0 if math.isinf(a) else 0.0
    return a / b


def better_than(main: RunResult, baselines: Sequence[RunResult], names: Sequence[str], *,
                against: str | None = None, margin: float = 1.0) -> Verdict:
    """``main`` beats a baseline on at least one of ``names`` (smaller is better).

    The measured number is the best ratio ``main / baseline`` over ``names``;
    it must be below ``margin`` (1: strictly better on one of them).
    """
    base = next((b for b in baselines if against is None or b.controller == against), None)
    label = " or ".join(names)
    if base is None:
        return Verdict(f"better than {against or 'baseline'} ({label}): ratio", math.nan, "<", margin)
    best = min((ratio(metric_of(main, n), metric_of(base, n)) for n in names),
               key=lambda x: x if x == x else math.inf)
    return Verdict(f"better than {base.controller} on {label}: best ratio", best, "<", margin)


def no_worse_than(main: RunResult, baselines: Sequence[RunResult], name: str, *, against: str,
                  higher_is_better: bool = True, tolerance: float = 0.0, unit: str = "",
                  label: str | None = None) -> Verdict:
    """``main``'s ``name`` minus the ``against`` baseline's: at least ``-tolerance`` (higher is better)
    or at most ``tolerance``. A negative tolerance asks for a strict improvement."""
    base = next((b for b in baselines if b.controller == against), None)
    other = metric_of(base, name) if base is not None else math.nan
    mine = metric_of(main, name)
    title = f"{label or name} minus {against}'s"
    if higher_is_better:
        return Verdict(title, mine - other, ">=", -tolerance, unit)
    return Verdict(title, mine - other, "<=", tolerance, unit)


_LOG_CACHE: dict[tuple[str, int, int], LogData] = {}


def log_of(path: Any, config: RunConfig) -> LogData:
    """:func:`~hil_tests.logdata.load_log`, cached by file and modification time (judge and plot share it)."""
    import os

    from hil_tests.logdata import load_log

    st = os.stat(path)
    key = (str(path), st.st_mtime_ns, st.st_size)
    log = _LOG_CACHE.get(key)
    if log is None:
        if len(_LOG_CACHE) > 4:
            _LOG_CACHE.clear()
        log = _LOG_CACHE[key] = load_log(path, config.net())
    return log
