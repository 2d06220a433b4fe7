"""Figures of the ECU README section (docs/readme-ecu.md) and the ECU's per-step cost.

Each figure reproduces one claim of the paper with the ECU's own code:

* ``ecu_disturbance_order.png``: (17)–(20), peak regulation error vs T on log axes,
  O(T²) with the discrete disturbance estimate, O(T) without;
* ``ecu_eqcontrol_tradeoff.png``: (9), equivalent-control estimate error vs τ;
* ``ecu_observer_convergence.png``: (28)–(34), deadbeat reconstruction in n − m + 1
  samples, the quantized-measurement bound, and the step-by-step observer (23)–(26);
* ``ecu_optimizer_trajectory.png``: (1)–(3), the periodic-switching optimizer on the dry
  Burckhardt curve, into the band |∂f/∂x| < ġ/M;
* ``ecu_etc_step.png``: §4, SMC vs PID on the plant emulator over the virtual bus;
* ``ecu_traction.png``: §3, force / peak for SMC, DOFSAC, optimal DOFSAC and no control;
* ``ecu_pta.png``: §5, the switching controller and its valve states.

Run: ``.venv/bin/python bench/plots_ecu.py`` (about a minute; writes docs/img/).
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "tests"))

from ecu_sim_plants import (  # noqa: E402
    DriverNode,
    TractionPhysics,
    calibrated_map,
    engine_torque,
    peak_coefficient,
    run_pta,
    run_traction,
    staircase,
)

from canhil.codec import Network  # noqa: E402
from canhil.virtual import VirtualRuntime  # noqa: E402
from ecu.estimators import DiscreteDisturbanceEstimator, EquivalentControlEstimator  # noqa: E402
from ecu.etc_controller import EtcPidController, EtcSlidingModeController  # noqa: E402
from ecu.node import EtcEcuNode  # noqa: E402
from ecu.nominal import TractionNominal  # noqa: E402
from ecu.observers import DeadbeatObserver, StepByStepObserver, zoh  # noqa: E402
from ecu.optimizer import PeriodicSwitchingOptimizer  # noqa: E402
from ecu.pta_controller import PtaPidController, PtaSlidingModeController  # noqa: E402
from ecu.traction_controller import (  # noqa: E402
    DofsacController,
    OptimalDofsacController,
    TractionSlidingModeController,
)

OUT = ROOT / "docs" / "img"


def _disturbance_integral(a: float, b: float) -> float:
    def prim(t: float) -> float:
        return -math.cos(2 * math.pi * t) / (2 * math.pi) + 0.3 * math.sin(7 * t) / 7
    return prim(b) - prim(a)


def _peak_error(period: float, compensate: bool) -> float:
    est = DiscreteDisturbanceEstimator(period)
    x, peak = 0.3, 0.0
    for k in range(round(3.0 / period)):
        t = k * period
        u = est.regulate(x, compensate=compensate)
        x = x + period * u + _disturbance_integral(t, t + period)
        if t >= 1.0:
            peak = max(peak, abs(x))
    return peak


def disturbance_order() -> dict[str, float]:
    periods = np.array([16e-3, 8e-3, 4e-3, 2e-3, 1e-3, 0.5e-3])
    with_est = np.array([_peak_error(p, True) for p in periods])
    without = np.array([_peak_error(p, False) for p in periods])
    fig, ax = plt.subplots(figsize=(6, 4.2))
    ax.loglog(periods * 1e3, without, "o-", label="u = −x/T (no estimate): O(T)")
    ax.loglog(periods * 1e3, with_est, "s-", label="u = −x/T − δ̃ (17), (19): O(T²)")
    ax.loglog(periods * 1e3, without[0] * (periods / periods[0]), ":", color="gray", label="slope 1")
    ax.loglog(periods * 1e3, with_est[0] * (periods / periods[0]) ** 2, "--", color="gray",
              label="slope 2")
    ax.set_xlabel("sampling period T (ms)")
    ax.set_ylabel("peak |x_k| after 1 s")
    ax.set_title("Discrete disturbance estimator: ẋ = u + δ(t)")
    ax.legend(fontsize=8)
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(OUT / "ecu_disturbance_order.png", dpi=110)
    plt.close(fig)
    return {"ratio_with": float(np.min(with_est[:-1] / with_est[1:])),
            "ratio_without_max": float(np.max(without[:-1] / without[1:]))}


def eqcontrol_tradeoff() -> None:
    taus = np.logspace(-4, -1, 13)
    errors = []
    period = 1e-4
    for tau in taus:
        est = EquivalentControlEstimator(3.0, float(tau), period)
        x, sq, n = 0.0, 0.0, 0
        for k in range(30000):
            t = k * period
            d = math.sin(2 * math.pi * t) + 0.3 * math.cos(7 * t)
            v = est.update(x, 0.0)
            x += period * d
            if t > 1.0:
                sq += (v - d) ** 2
                n += 1
        errors.append(math.sqrt(sq / n))
    fig, ax = plt.subplots(figsize=(6, 4.2))
    ax.loglog(taus * 1e3, errors, "o-")
    ax.set_xlabel("equivalent-value filter τ (ms)")
    ax.set_ylabel("rms error of v vs δ")
    ax.set_title("(9): v = δ + O(τ) + O(ε/τ), T = 0.1 ms, ρ + η = 3")
    ax.grid(True, which="both", alpha=0.3)
    fig.tight_layout()
    fig.savefig(OUT / "ecu_eqcontrol_tradeoff.png", dpi=110)
    plt.close(fig)


def observer_convergence() -> dict[str, float]:
    rng = np.random.default_rng(2)
    n, m = 5, 1
    phi = rng.standard_normal((n, n)) * 0.5
    phi *= 0.95 / max(1.0, np.abs(np.linalg.eigvals(phi)).max())
    gamma = rng.standard_normal((n, 1))
    c = rng.standard_normal((m, n))
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    for quantum, style in ((0.0, "o-"), (1e-3, "s--")):
        obs = DeadbeatObserver(phi, gamma, c)
        x = rng.standard_normal(n) * 2.0
        errs = []
        for _ in range(15):
            u = rng.standard_normal(1)
            y = c @ x
            if quantum:
                y = np.round(y / quantum) * quantum
            est = obs.update(y, u)
            errs.append(max(np.linalg.norm(est - x) / np.linalg.norm(x), 1e-17))
            x = phi @ x + gamma @ u
        label = "exact y" if not quantum else f"y quantized, q = {quantum:g}"
        axes[0].semilogy(range(1, 16), errs, style, label=label)
        if quantum:
            bound = float(np.linalg.norm(obs.noise_gain() @ np.array([quantum / 2])))
            axes[0].axhline(bound / np.linalg.norm(x), color="gray", ls=":",
                            label="bound Σ|FIR|·q/2 (relative)")
    axes[0].axvline(n - m + 1, color="k", lw=0.8)
    axes[0].text(n - m + 1.2, 1e-3, "n − m + 1", fontsize=8)
    axes[0].set_xlabel("samples")
    axes[0].set_ylabel("‖x̂ − x‖ / ‖x‖")
    axes[0].set_title("Deadbeat equivalent-control observer (28)–(34), n = 5, m = 1")
    axes[0].legend(fontsize=8)
    axes[0].grid(True, which="both", alpha=0.3)
    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-6.0, -11.0, -6.0]])
    b = np.array([[0.0], [0.0], [1.0]])
    cc = np.array([[1.0, 0.0, 0.0]])
    period = 2e-5
    phi_c, gamma_c = zoh(a, b, period)
    sbs = StepByStepObserver(a, b, cc, gains=[2.0, 4.0, 50.0], tau_s=4e-3, period_s=period)
    x = np.array([0.3, 0.0, 0.0])
    ts, e1, e2 = [], [], []
    for k in range(round(1.0 / period)):
        u = np.array([20.0 * math.sin(2.0 * k * period)])
        est = sbs.update(cc @ x, u)
        if k % 50 == 0:
            ts.append(k * period)
            e1.append(est[1] - x[1])
            e2.append(est[2] - x[2])
        x = phi_c @ x + gamma_c @ u
    axes[1].plot(ts, e1, label="ẋ error (stage 1)")
    axes[1].plot(ts, e2, label="ẍ error (stage 2)")
    axes[1].set_ylim(-1.5, 1.5)
    axes[1].set_xlabel("time (s)")
    axes[1].set_ylabel("estimation error")
    axes[1].set_title("Step-by-step observer (23)–(26), τ = 4 ms")
    axes[1].legend(fontsize=8)
    axes[1].grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(OUT / "ecu_observer_convergence.png", dpi=110)
    plt.close(fig)
    return {"exact_after": float(DeadbeatObserver(phi, gamma, c).exact_after)}


def optimizer_trajectory() -> dict[str, float]:
    c1, c2, c3 = 1.2801, 23.99, 0.52

    def mu(lam: float) -> float:
        return c1 * (1 - math.exp(-c2 * lam)) - c3 * lam

    opt = PeriodicSwitchingOptimizer(5.0, 2.0, 0.02, 1e-4, 0.02, 0.0, 1.0)
    ts, xs, ys = [], [], []
    for k in range(40000):
        if k % 20 == 0:
            ts.append(k * 1e-4)
            xs.append(opt.x)
            ys.append(mu(opt.x))
        opt.step(mu(opt.x))
    band = [lam for lam in np.linspace(0.0, 0.5, 50001)
            if abs(c1 * c2 * math.exp(-c2 * lam) - c3) < 2.0 / 5.0]
    fig, axes = plt.subplots(1, 2, figsize=(11, 4.2))
    axes[0].plot(ts, xs, lw=0.8)
    axes[0].axhspan(min(band), max(band), color="tab:green", alpha=0.2,
                    label="band |∂f/∂x| < ġ/M")
    axes[0].set_xlabel("time (s)")
    axes[0].set_ylabel("slip λ (the optimized x)")
    axes[0].set_title("Periodic switching (1)–(3): M = 5/s, ġ = 2/s, α = 0.02")
    axes[0].legend(fontsize=8)
    axes[0].grid(True, alpha=0.3)
    grid = np.linspace(0, 0.6, 400)
    axes[1].plot(grid, [mu(v) for v in grid], color="gray", label="dry Burckhardt μ(λ)")
    axes[1].plot(xs, ys, ".", ms=2, label="trajectory")
    axes[1].set_xlabel("λ")
    axes[1].set_ylabel("μ")
    axes[1].legend(fontsize=8)
    axes[1].grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(OUT / "ecu_optimizer_trajectory.png", dpi=110)
    plt.close(fig)
    tail = np.array(xs[len(xs) // 2:])
    return {"band_lo": min(band), "band_hi": max(band), "x_min": float(tail.min()),
            "x_max": float(tail.max())}


def etc_step() -> dict[str, float]:
    try:
        from plant_emulator.node import EtcPlantNode
    except ImportError:  # the plant emulator is optional for this script
        return {}
    network = Network()
    times, values = [0.0, 0.05, 0.35, 0.65], [11.0, 80.0, 20.0, 50.0]
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    speeds = {}
    for controller in ("smc", "pid"):
        plant = EtcPlantNode(network, seed=1)
        ecu = EtcEcuNode(network, controller)
        runtime = VirtualRuntime([plant, ecu, DriverNode(network, staircase(times, values))])
        t, angle, volts = [], [], []
        start = time.perf_counter()
        for k in range(950):
            runtime.run(1e-3)
            t.append((k + 1) * 1e-3)
            angle.append(plant.plant.sample()[0])
            volts.append(ecu.control_output)
        speeds[controller] = 0.95 / (time.perf_counter() - start)
        axes[0].plot(t, angle, label=f"{controller.upper()} (plate angle, truth)")
        axes[1].plot(t, volts, lw=0.7, label=controller.upper())
    axes[0].step(times + [0.95], values + [values[-1]], where="post", color="k", ls=":",
                 label="setpoint")
    axes[0].set_ylabel("deg")
    axes[0].legend(fontsize=8)
    axes[0].grid(True, alpha=0.3)
    axes[1].set_ylabel("motor voltage (V)")
    axes[1].set_xlabel("time (s)")
    axes[1].legend(fontsize=8)
    axes[1].grid(True, alpha=0.3)
    axes[0].set_title("ETC over the virtual bus: plant_emulator (Karnopp friction, limp-home "
                      "preload), ECU 1 ms")
    fig.tight_layout()
    fig.savefig(OUT / "ecu_etc_step.png", dpi=110)
    plt.close(fig)
    return {f"loop_speed_{k}": v for k, v in speeds.items()}


class _NoControl:
    force_estimate = math.nan

    def step(self, *args: float) -> float:
        return 1.0


def traction() -> dict[str, float]:
    physics = TractionPhysics(torque_scale=1.75)
    ecu_map = calibrated_map(physics)
    nominal = TractionNominal()
    need = physics.normal_load * peak_coefficient("wet") * physics.radius / physics.gear
    throttle = next(th for th in np.arange(0.5, 90, 0.25)
                    if engine_torque(physics, 2500 * 2 * math.pi / 60, th) >= need / 0.65)

    def surface(t: float) -> str:
        return "wet" if t < 1.5 else ("ice" if t < 2.5 else "dry")

    makers = {
        "SMC (§3.2)": lambda: TractionSlidingModeController(nominal, torque_map=ecu_map),
        "optimal DOFSAC (§3.3)": lambda: OptimalDofsacController(nominal, torque_map=ecu_map),
        "DOFSAC, fixed threshold": lambda: DofsacController(nominal),
        "no control": _NoControl,
    }
    fig, axes = plt.subplots(2, 1, figsize=(9, 6), sharex=True)
    scores = {}
    for name, make in makers.items():
        ctl: Any = make()
        run = run_traction(ctl.step, surface, lambda t: throttle, 4.0, physics=physics)
        ratio = run["force"] / run["peak"]
        scores[name] = float(np.mean(ratio[run["t"] >= 1.0]))
        axes[0].plot(run["t"], ratio, lw=0.9, label=f"{name}: mean {scores[name]:.3f}")
        axes[1].plot(run["t"], run["slip"], lw=0.9, label=name)
    axes[0].axhline(0.9, color="k", ls=":", lw=0.8)
    axes[0].set_ylabel("tire force / peak")
    axes[0].set_ylim(0.3, 1.05)
    axes[0].legend(fontsize=8)
    axes[0].set_title("Traction, wet → ice (1.5 s) → dry (2.5 s), in-test model (48)")
    axes[1].set_ylabel("slip λ")
    axes[1].set_xlabel("time (s)")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(OUT / "ecu_traction.png", dpi=110)
    plt.close(fig)
    return scores


def pta() -> None:
    times, values = [0.0, 0.2, 2.2, 4.2, 6.2], [7.0, 40.0, 70.0, 20.0, 50.0]
    fig, axes = plt.subplots(2, 1, figsize=(9, 5.5), sharex=True,
                             gridspec_kw={"height_ratios": [3, 1]})
    code = {"HOLD": 0, "VACUUM": 1, "VENT": -1}
    for name, ctl in (("SMC", PtaSlidingModeController()), ("PID", PtaPidController())):
        run = run_pta(ctl.step, staircase(times, values), 8.2)
        axes[0].plot(run["t"], run["angle"], label=name)
        axes[1].step(run["t"], [code[v] for v in run["valve"]], where="post", lw=0.8,
                     label=name)
    axes[0].step(times + [8.2], values + [values[-1]], where="post", color="k", ls=":",
                 label="setpoint")
    axes[0].set_ylabel("throttle angle (deg)")
    axes[0].legend(fontsize=8)
    axes[0].set_title("Pneumatic actuator (§5): s = ė + k·e, VACUUM / HOLD / VENT, 10 ms")
    axes[1].set_yticks([-1, 0, 1], ["VENT", "HOLD", "VACUUM"])
    axes[1].set_xlabel("time (s)")
    axes[1].legend(fontsize=8)
    for ax in axes:
        ax.grid(True, alpha=0.3)
    fig.tight_layout()
    fig.savefig(OUT / "ecu_pta.png", dpi=110)
    plt.close(fig)


def step_costs() -> dict[str, float]:
    def best(step: Callable[..., object], args: tuple, n: int = 20000) -> float:
        fastest = math.inf
        for _ in range(5):
            t0 = time.perf_counter()
            for _k in range(n):
                step(*args)
            fastest = min(fastest, (time.perf_counter() - t0) / n)
        return fastest * 1e6

    return {
        "etc_smc_us": best(EtcSlidingModeController().step, (30.0, 1.2, 30.0, 0.00075)),
        "etc_pid_us": best(EtcPidController().step, (30.0, 1.2, 30.0, 0.00075)),
        "traction_smc_us": best(TractionSlidingModeController().step, (3000.0, 40.0, 40.0, 36.0)),
        "pta_smc_us": best(PtaSlidingModeController().step, (30.0, 40.0)),
    }


def main() -> int:
    OUT.mkdir(parents=True, exist_ok=True)
    results: dict[str, object] = {}
    for name, fn in (("disturbance", disturbance_order), ("eqcontrol", eqcontrol_tradeoff),
                     ("observer", observer_convergence), ("optimizer", optimizer_trajectory),
                     ("etc", etc_step), ("traction", traction), ("pta", pta),
                     ("cost", step_costs)):
        results[name] = fn()
        print(f"{name}: {results[name]}", flush=True)
    return 0


if __name__ == "__main__":
    sys.exit(main())
