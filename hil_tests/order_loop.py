"""The O(T²) claim of (15)–(20) in closed loop over the bus (issue #13).

The traction plant (dry road, constant pedal, engine-speed and throttle sensor noise off so
the deterministic error shows; the 0.25 rpm quantization of ``Engine_Status``
stays) and :class:`~ecu.speed_regulator.SpeedRegulatorNode` regulating the
engine speed to a ramp with the spark multiplier. Every message keeps its DBC
cycle; the regulator's sample period is T = ``hold_periods`` × 10 ms. The
regulation error is read from the log (``ECU_Debug``, the error the ECU
computed at each of its samples from the ``Engine_Status`` value it received).
"""

from __future__ import annotations

import tempfile
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from canhil.codec import default_network
from canhil.runner.scenario import RunConfig
from canhil.virtual import VirtualRuntime
from ecu.speed_regulator import EngineSpeedRegulator, SpeedRegulatorGains, SpeedRegulatorNode
from hil_tests.common import log_of
from hil_tests.plots import debug_signals
from hil_tests.tester import Tester

PEDAL_PCT = 23.53
"""Throttle 20 deg (the plant's linear pedal map, 0-85 deg)."""
DURATION_S = 3.0
JUDGED_FROM_S = 1.0
"""The error after the reference start (0.5 s) and its first transient."""


@dataclass(frozen=True)
class OrderRun:
    sample_s: float
    compensate: bool
    max_error_rad_s: float
    rms_error_rad_s: float
    bus_load: float
    cycle_violations: int


def run_speed_loop(hold_periods: int, compensate: bool, *, seed: int = 0, log_dir: Path | None = None) -> OrderRun:
    """One closed-loop run on the virtual bus; the regulation error from its log."""
    from plant_emulator import SurfaceSchedule, TractionParams, TractionPlantNode

    net = default_network()
    params = replace(TractionParams(), engine_speed_noise_rpm=0.0, throttle_noise_deg=0.0)
    plant = TractionPlantNode(net, params, seed=seed, schedule=SurfaceSchedule.parse("DRY"))
    regulator = EngineSpeedRegulator(period_s=0.01, gains=SpeedRegulatorGains(hold_periods=hold_periods,
                                                                               compensate=compensate))
    ecu = SpeedRegulatorNode(net, regulator)
    tester = Tester(net, pedal=lambda t: PEDAL_PCT)
    with tempfile.TemporaryDirectory(prefix="order-loop-") as tmp:
        path = (log_dir or Path(tmp)) / f"order-T{hold_periods * 10}ms-{'with' if compensate else 'without'}.blf"
        with VirtualRuntime([plant, ecu, tester], seed=seed, log=path) as rt:
            rt.run(DURATION_S)
        log = log_of(path, RunConfig())
        dbg = debug_signals(log)
        sel = (dbg.t >= JUDGED_FROM_S) & np.isfinite(dbg.surface)
        err = np.abs(dbg.surface[sel])
        violations = sum(log.cycle_violations(name) for name in ("Spark_Cmd", "Engine_Status", "ECU_Debug"))
        return OrderRun(regulator.sample_s, compensate, float(np.max(err)), float(np.sqrt(np.mean(err**2))),
                        log.bus_load(), violations)


def order_table(hold_periods: tuple[int, ...] = (8, 4, 2, 1)) -> list[OrderRun]:
    """Both laws at each sample period (T = 80, 40, 20, 10 ms by default)."""
    return [run_speed_loop(n, c) for c in (True, False) for n in hold_periods]


def render_order_table(runs: list[OrderRun] | None = None) -> str:
    """Markdown table of :func:`order_table`: RMS error and ratio per halving, without and with δ̃
    (``docs/ecu.md`` section ``ecu-order-closed-loop``; ``bench/plots_order.py`` prints it)."""
    runs = runs if runs is not None else order_table()
    without = [r for r in runs if not r.compensate]
    with_ = [r for r in runs if r.compensate]
    lines = ["| T (ms) | RMS error without δ̃ (rad/s) | ratio | RMS error with δ̃ (rad/s) | ratio |",
             "|---|---|---|---|---|"]
    for k, (a, b) in enumerate(zip(without, with_, strict=True)):
        ra = f"{without[k - 1].rms_error_rad_s / a.rms_error_rad_s:.2f}" if k else "-"
        rb = f"{with_[k - 1].rms_error_rad_s / b.rms_error_rad_s:.2f}" if k else "-"
        lines.append(f"| {a.sample_s * 1e3:g} | {a.rms_error_rad_s:.3g} | {ra} | {b.rms_error_rad_s:.3g} | {rb} |")
    return "\n".join(lines) + "\n"
