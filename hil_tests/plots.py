"""Scenario plots from the bus log (PNG, matplotlib's Agg canvas, no pyplot state).

* :func:`throttle_plot` - setpoint vs plate angle (sensor and truth), motor
  voltage, ECU mode (electronic throttle);
* :func:`pta_plot` - setpoint vs throttle angle, valve states (pneumatic);
* :func:`traction_plot` - tire force vs ``TireForceMax``, slip, spark
  multiplier, wheel speeds (traction);
* :func:`sliding_plot` - the sliding variable s(t) from ``ECU_Debug`` and the
  existence condition s·ṡ < 0 away from s = 0 (each of the above adds it when the
  log carries a sliding variable).

:func:`debug_signals` decodes ``ECU_Debug`` to SI units (:mod:`ecu.debug`).

Each returns the paths it wrote; a scenario's ``plot`` hook calls one.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from canhil.runner.scenario import RunConfig
from ecu.debug import DEBUG_LAYOUTS, SOURCES, from_raw
from hil_tests.common import ecu_fallback_intervals, fused_throttle, log_of
from hil_tests.logdata import LogData

DPI = 90


def _figure(rows: int, height: float = 2.1, heights: list[float] | None = None) -> tuple[Any, list[Any]]:
    from matplotlib.figure import Figure

    fig = Figure(figsize=(9.0, 0.8 + height * rows), dpi=DPI, layout="constrained")
    axes = fig.subplots(rows, 1, sharex=True, gridspec_kw={"height_ratios": heights} if heights else None)
    return fig, list(np.atleast_1d(axes))


def _shade_fallback(ax: Any, log: LogData) -> None:
    for k, (a, b) in enumerate(ecu_fallback_intervals(log)):
        ax.axvspan(a - 0.005, b + 0.005, color="tab:red", alpha=0.12, lw=0,
                   label="ECU FALLBACK" if k == 0 else None)


def _save(fig: Any, path: Path) -> Path:
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path)
    return path


def _title(config: RunConfig, scenario: str) -> str:
    return f"{scenario} - controller {config.controller}" + (" (real time)" if config.realtime else "")


def throttle_plot(log_path: Path, config: RunConfig, out_dir: Path, scenario: str) -> list[Path]:
    """Setpoint vs position (sensors and truth), motor voltage, fallbacks shaded."""
    log = log_of(log_path, config)
    fig, (ax, ax_u) = _figure(2, heights=[2.2, 1.0])
    drv, truth, cmd = log["Driver_Cmd"], log["Plant_TruthThrottle"], log["ETC_Cmd"]
    t_s, fused = fused_throttle(log)
    if drv.t.size:
        ax.step(drv.t, drv["ThrottleSetpoint"], where="post", color="k", lw=1.0, label="setpoint")
    ax.plot(t_s, fused, color="tab:blue", lw=0.7, label="angle (ETC_Sensor, mean of TPS1/2)")
    if truth.t.size:
        ax.plot(truth.t, truth["PlateAngle"], ".", ms=2.5, color="tab:orange", label="truth (10 ms)")
    _shade_fallback(ax, log)
    ax.set_ylabel("plate angle (deg)")
    ax.legend(loc="best", fontsize=7)
    ax.set_title(_title(config, scenario), fontsize=9)
    ax.grid(alpha=0.3)
    if cmd.t.size:
        ax_u.plot(cmd.t, cmd["MotorVoltage"], color="tab:green", lw=0.6)
    _shade_fallback(ax_u, log)
    ax_u.set_ylabel("motor (V)")
    ax_u.set_xlabel("time (s)")
    ax_u.grid(alpha=0.3)
    return [_save(fig, out_dir / f"{scenario}-{config.controller}-throttle.png"),
            *sliding_plot(log_path, config, out_dir, scenario)]


VALVES = ("HOLD", "VACUUM", "VENT", "RESERVED")


@dataclass(frozen=True)
class DebugSignals:
    """``ECU_Debug`` in SI units: the sliding variable and two estimator states per frame."""

    t: np.ndarray
    source: np.ndarray
    surface: np.ndarray
    state1: np.ndarray
    state2: np.ndarray
    labels: tuple[str, str, str]
    """What the three are (units), for the most frequent source."""


def debug_signals(log: LogData) -> DebugSignals:
    """Decode ``ECU_Debug`` with the scale of each frame's ``Source`` (NaN where not available)."""
    msg = log["ECU_Debug"]
    n = msg.t.size
    out = [np.full(n, np.nan) for _ in range(3)]
    labels = ("s", "state 1", "state 2")
    if n == 0:
        return DebugSignals(msg.t, np.zeros(0), out[0], out[1], out[2], labels)
    source = msg["Source"].astype(int)
    raws = (msg["DebugSurface"], msg["DebugState1"], msg["DebugState2"])
    codes, counts = np.unique(source, return_counts=True)
    for code in codes:
        key = SOURCES.get(int(code))
        if key is None:
            continue
        scales = DEBUG_LAYOUTS[key][1]
        sel = source == code
        for k in range(3):
            out[k][sel] = [from_raw(float(r), scales[k]) for r in raws[k][sel]]
    main = SOURCES.get(int(codes[int(np.argmax(counts))]))
    if main is not None:
        labels = DEBUG_LAYOUTS[main][2]
    return DebugSignals(msg.t, source, out[0], out[1], out[2], labels)


def existence_share(t: np.ndarray, s: np.ndarray, band: float) -> tuple[np.ndarray, np.ndarray, float]:
    """ṡ by central differences, the product s·ṡ, and the share of samples with |s| > ``band``
    (away from the surface) where the reaching condition s·ṡ < 0 holds (NaN: none away)."""
    if t.size < 3:
        return np.zeros(t.size), np.zeros(t.size), float("nan")
    ds = np.gradient(s, t)
    product = s * ds
    away = np.isfinite(product) & (np.abs(s) > band)
    share = float(np.mean(product[away] < 0.0)) if away.any() else float("nan")
    return ds, product, share


def sliding_plot(log_path: Path, config: RunConfig, out_dir: Path, scenario: str) -> list[Path]:
    """s(t) from ``ECU_Debug`` and the existence condition s·ṡ < 0 away from s = 0.

    The band |s| ≤ 5 % of the largest |s| counts as "on the surface"; outside it the frames
    where s·ṡ ≥ 0 (moving away from the surface, or not approaching it) are marked. Nothing
    is written when the log has no finite sliding variable (a PID, no controller)."""
    log = log_of(log_path, config)
    dbg = debug_signals(log)
    finite = np.isfinite(dbg.surface)
    if finite.sum() < 3:
        return []
    t, s = dbg.t[finite], dbg.surface[finite]
    band = 0.05 * float(np.max(np.abs(s)))
    _, product, share = existence_share(t, s, band)
    fig, (ax, ax_p) = _figure(2, heights=[1.6, 1.2])
    ax.plot(t, s, color="tab:blue", lw=0.8, label=f"s ({dbg.labels[0]})")
    ax.axhspan(-band, band, color="tab:green", alpha=0.12, lw=0, label="|s| <= 5 % of max")
    bad = (np.abs(s) > band) & ~(product < 0.0)
    ax.plot(t[bad], s[bad], "x", ms=3, color="tab:red", label="s*ds/dt >= 0 away from s = 0")
    ax.set_ylabel("s (ECU_Debug)")
    ax.legend(loc="best", fontsize=7)
    ax.set_title(f"{_title(config, scenario)}: sliding variable; reaching condition holds on "
                 f"{100 * share:.0f} % of the frames away from the surface", fontsize=9)
    ax.grid(alpha=0.3)
    ax_p.plot(t, product, color="tab:purple", lw=0.7)
    ax_p.axhline(0.0, color="k", lw=0.6)
    ax_p.set_yscale("symlog", linthresh=max(band * band, 1e-12))
    ax_p.set_ylabel("s * ds/dt")
    ax_p.set_xlabel("time (s)")
    ax_p.grid(alpha=0.3)
    return [_save(fig, out_dir / f"{scenario}-{config.controller}-sliding.png")]


def pta_plot(log_path: Path, config: RunConfig, out_dir: Path, scenario: str) -> list[Path]:
    """Setpoint vs throttle angle, and the valve states."""
    log = log_of(log_path, config)
    fig, (ax, ax_v) = _figure(2, heights=[2.2, 0.9])
    drv, sensor, truth, cmd = log["Driver_Cmd"], log["PTA_Sensor"], log["Plant_TruthThrottle"], log["PTA_ValveCmd"]
    if drv.t.size:
        ax.step(drv.t, drv["ThrottleSetpoint"], where="post", color="k", lw=1.0, label="setpoint")
    if sensor.t.size:
        ax.plot(sensor.t, sensor["ThrottleAngle"], color="tab:blue", lw=0.7, label="angle (PTA_Sensor)")
    if truth.t.size:
        ax.plot(truth.t, truth["PlateAngle"], color="tab:orange", lw=1.0, alpha=0.8, label="truth")
    _shade_fallback(ax, log)
    ax.set_ylabel("throttle angle (deg)")
    ax.legend(loc="best", fontsize=7)
    ax.set_title(_title(config, scenario), fontsize=9)
    ax.grid(alpha=0.3)
    if cmd.t.size:
        ax_v.step(cmd.t, cmd["Valve"], where="post", color="tab:purple", lw=0.8)
    ax_v.set_yticks(range(3), VALVES[:3])
    ax_v.set_ylim(-0.4, 2.4)
    _shade_fallback(ax_v, log)
    ax_v.set_ylabel("valve")
    ax_v.set_xlabel("time (s)")
    ax_v.grid(alpha=0.3)
    return [_save(fig, out_dir / f"{scenario}-{config.controller}-valve.png"),
            *sliding_plot(log_path, config, out_dir, scenario)]


def traction_plot(log_path: Path, config: RunConfig, out_dir: Path, scenario: str) -> list[Path]:
    """Tire force vs the peak (truth), the ECU's force estimate, slip, multiplier, speeds."""
    log = log_of(log_path, config)
    fig, (ax_f, ax_s, ax_u, ax_v) = _figure(4, height=1.6, heights=[2.0, 1.1, 1.0, 1.1])
    truth, est, spark, wheels = log["Plant_Truth"], log["ECU_Estimates"], log["Spark_Cmd"], log["Wheel_Speeds"]
    if truth.t.size:
        ax_f.plot(truth.t, truth["TireForceMax"], color="k", lw=1.0, label="TireForceMax (peak)")
        ax_f.plot(truth.t, 0.9 * truth["TireForceMax"], color="k", lw=0.6, ls=":", label="90 % of peak")
        ax_f.plot(truth.t, truth["TireForce"], color="tab:blue", lw=1.0, label="tire force (truth)")
        ax_s.plot(truth.t, truth["Slip"], color="tab:blue", lw=0.8)
    if est.t.size and config.controller in ("smc", "optimal-dofsac"):
        ax_f.plot(est.t, est["TireForceEstimate"], color="tab:orange", lw=0.7, alpha=0.8, label="ECU estimate")
    ax_f.set_ylabel("force (N)")
    ax_f.legend(loc="best", fontsize=7)
    ax_f.set_title(_title(config, scenario), fontsize=9)
    ax_s.set_ylabel("slip")
    if spark.t.size:
        ax_u.step(spark.t, spark["SparkTorqueMultiplier"], where="post", color="tab:green", lw=0.8)
    ax_u.set_ylabel("spark mult.")
    ax_u.set_ylim(0, 1.05)
    if wheels.t.size:
        ax_v.plot(wheels.t, wheels["DrivenWheelSpeed"] / 3.6, color="tab:red", lw=0.8, label="driven wheel")
        ax_v.plot(wheels.t, wheels["UndrivenWheelSpeed"] / 3.6, color="tab:gray", lw=0.8, label="vehicle")
        ax_v.legend(loc="best", fontsize=7)
    ax_v.set_ylabel("speed (m/s)")
    ax_v.set_xlabel("time (s)")
    for a in (ax_f, ax_s, ax_u, ax_v):
        a.grid(alpha=0.3)
    return [_save(fig, out_dir / f"{scenario}-{config.controller}-force.png"),
            *sliding_plot(log_path, config, out_dir, scenario)]
