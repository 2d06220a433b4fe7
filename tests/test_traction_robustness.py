"""Traction loop over vehicles it does not know (issue 13): plant-only mismatch inside TRACTION_BOX."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import pytest

from canhil.runner.scenario import RunConfig, RunResult, load_scenarios
from ecu.nominal import TractionNominal, engine_torque_map
from ecu.traction_controller import TractionSmcGains, WheelForceEstimator
from hil_tests.traction_scenarios import ACTIVITY_LIMIT
from plant_emulator.tolerances import DEFAULT_VEHICLES, TRACTION_BOX


def run(name: str, vehicle: dict[str, float], tmp_path: Path, controller: str = "smc",
        params: dict[str, float] | None = None, seed: int = 0) -> RunResult:
    scenario = dataclasses.replace(load_scenarios()[name], plot=None)
    return scenario.run(RunConfig(seed=seed, vehicle=vehicle, controller=controller, params=params or {}),
                        tmp_path)


def verdict(result: RunResult, prefix: str) -> float:
    return next(v.measured for v in result.verdicts if v.name.startswith(prefix))


LOW, HIGH = TRACTION_BOX.corners(2)


@pytest.mark.parametrize(("name", "vehicle"), [
    ("traction_snow", {"wheel_radius": 1.03}),     # issue 13: force ratio 0.760 before
    ("traction_wet", {"wheel_radius": 1.017}),     # 0.828 before
    ("traction_wet", {"engine_torque": 1.1}),
    ("traction_snow", LOW), ("traction_snow", HIGH),
    ("traction_wet", LOW), ("traction_wet", HIGH),
    ("traction_dry", LOW), ("traction_dry", HIGH),
])
def test_smc_passes_off_nominal_vehicles(name: str, vehicle: dict[str, float], tmp_path: Path) -> None:
    result = run(name, vehicle, tmp_path)
    assert result.passed, [str(v) for v in result.verdicts if not v.passed]


def test_force_estimate_follows_the_twist_drift_of_a_radius_error(tmp_path: Path) -> None:
    """Radius +3 %: the twist from n/K_g − v_wheel/r_nominal drifts at 3 % of w; the type-2 offset
    loop follows it, the first-order one (``drift_tau_s=0``) lags it and the law sees a biased B̂."""
    vehicle = {"wheel_radius": 1.03}
    type2 = run("traction_snow", vehicle, tmp_path / "type2")
    type1 = run("traction_snow", vehicle, tmp_path / "type1", params={"drift_tau_s": 0.0, "vehicle_weight": 1.0})
    assert type2.metrics["force_ratio"] >= 0.9
    assert type1.metrics["force_ratio"] < 0.9
    assert verdict(type2, "force estimate") < 0.15


def test_optimal_dofsac_chatter_shows_in_the_activity(tmp_path: Path) -> None:
    """The §3.3 threshold law flips the multiplier between u_min and 1; the SMC moves it smoothly."""
    smc = run("traction_wet", {}, tmp_path / "smc")
    optimal = run("traction_wet", {}, tmp_path / "opt", controller="optimal-dofsac")
    assert smc.metrics["multiplier_activity"] <= ACTIVITY_LIMIT
    assert optimal.metrics["multiplier_activity"] > 2 * ACTIVITY_LIMIT


def test_vehicle_slope_fits_a_line_exactly_and_forgets_on_restart() -> None:
    """The exponentially weighted line fit returns a noise-free line's slope and value (to rounding),
    and after :meth:`restart` only the samples since then count."""
    from ecu.traction_controller import VehicleSlope

    fit = VehicleSlope(0.01, 0.3)
    for k in range(50):
        fit.update(3.0 + 2.0 * 0.01 * k)      # V̇ = 2 m/s²
    assert fit.slope == pytest.approx(2.0, rel=1e-9)
    assert fit.value == pytest.approx(3.0 + 2.0 * 0.49, rel=1e-12)
    fit.restart()
    for k in range(10):
        fit.update(10.0 - 0.5 * 0.01 * k)     # a new acceleration: the old line is gone
    assert fit.slope == pytest.approx(-0.5, rel=1e-9)


def test_vehicle_slope_noise_is_the_line_fit_bound() -> None:
    """An expanding window of n noisy samples: σ(V̇) = σ_V·(12/(n(n²−1)))^½/T, the bound that
    :func:`hil_tests.traction_scenarios.observable_after` turns into a time."""
    import numpy as np

    from ecu.traction_controller import VehicleSlope

    rng = np.random.default_rng(1)
    sigma, period, n = 0.05 / 3.6, 0.01, 23
    slopes = []
    for _ in range(2000):
        fit = VehicleSlope(period, 0.0)       # no forgetting: the plain least-squares line
        for v in rng.normal(0.0, sigma, n):
            fit.update(float(v))
        slopes.append(fit.slope)
    bound = sigma * (12.0 / (n * (n * n - 1))) ** 0.5 / period
    assert np.std(slopes) == pytest.approx(bound, rel=0.06)


def test_observable_after_is_long_only_for_a_small_peak() -> None:
    """Ice on the default vehicle (m = 1624 kg, peak 476 N) needs 0.23 s of undriven-wheel samples
    before any estimator knows its force to 0.15 of the peak; wet and dry are below the 0.1 s floor."""
    from hil_tests.traction_scenarios import ESTIMATE_SETTLE_S, observable_after

    noise = 0.05 / 3.6
    ice = observable_after(476.0, 1624.0, noise)
    assert 0.2 <= ice <= 0.25
    assert observable_after(7600.0, 1624.0, noise) < ESTIMATE_SETTLE_S
    assert observable_after(11138.0, 1624.0, noise) < ESTIMATE_SETTLE_S
    assert observable_after(476.0, 1624.0, 2 * noise) > ice          # a noisier sensor waits longer
    assert observable_after(476.0, 1624.0, 0.0) == 0.0


def test_mu_jump_line_fit_hold_beats_the_held_blend(tmp_path: Path) -> None:
    """A radius −3 %, strong-engine car already rides the rev limiter on wet: the jump to ice comes
    while the blend is held. The held blend keeps the wet force for seconds; the vehicle-speed line
    fit, restarted by the shaft equation's step, finds the ice force."""
    vehicle = {"vehicle_mass": 1.0, "wheel_radius": 0.97, "wheel_inertia": 0.8, "engine_inertia": 0.85,
               "shaft_stiffness": 0.7, "shaft_damping": 1.5, "drag": 1.3, "engine_torque": 1.1}
    fit = run("traction_mu_jump", vehicle, tmp_path / "fit")
    held = run("traction_mu_jump", vehicle, tmp_path / "held", params={"hold_fit_tau_s": 0.0})
    assert verdict(fit, "force estimate") <= 0.15
    assert verdict(held, "force estimate") > 2 * verdict(fit, "force estimate")


def test_band_reachable_follows_the_instance_authority(tmp_path: Path) -> None:
    """A heavy car with a weak engine on big tyres cannot take the snow tire to its peak (u* > 1):
    its slip band is never reachable and the comparison with no control is the no-worse rule; the
    default vehicle can reach it all the time."""
    heavy = {"vehicle_mass": 1.25, "wheel_radius": 1.03, "wheel_inertia": 1.2, "engine_inertia": 0.85,
             "shaft_stiffness": 0.7, "shaft_damping": 0.5, "drag": 0.7, "engine_torque": 0.9}
    limited = run("traction_snow", heavy, tmp_path / "heavy")
    default = run("traction_snow", dict(DEFAULT_VEHICLES["traction"]), tmp_path / "default")
    assert limited.metrics["band_reachable_share"] == 0.0
    assert default.metrics["band_reachable_share"] == 1.0
    assert limited.passed, [str(v) for v in limited.verdicts if not v.passed]


WET_SPIN_CORNER = {"vehicle_mass": 1.0, "wheel_radius": 1.03, "wheel_inertia": 1.2, "engine_inertia": 0.85,
                   "shaft_stiffness": 0.7, "shaft_damping": 1.5, "drag": 1.3, "engine_torque": 1.1}
"""Instance 8 of ``canhil campaign traction_wet --instances 50`` (seed 0): a light car with a strong
engine, whose tip-in spin u_min cannot pull back before the engine speed has risen."""


def test_slip_band_limit_is_the_instance_bound_where_u_min_cannot_hold_a_spin(tmp_path: Path) -> None:
    """The strong, light wet corner spins past the peak at the tip-in and even full retard only brings
    the slip back after ~1.1 s: its own bound (its plant under the earliest full cut the bus allows)
    is below the 0.8 limit, so its limit is that bound minus the margin, and the SMC meets it. On the
    default vehicle the bound is 1 and the limit stays 0.8."""
    from hil_tests.traction_scenarios import SLIP_BAND_BOUND_MARGIN, SLIP_BAND_SHARE

    corner = run("traction_wet", WET_SPIN_CORNER, tmp_path / "corner")
    default = run("traction_wet", dict(DEFAULT_VEHICLES["traction"]), tmp_path / "default")
    bound = corner.metrics["slip_band_share_bound"]
    assert 0.5 < bound < SLIP_BAND_SHARE
    assert corner.metrics["slip_band_share_limit"] == pytest.approx(bound - SLIP_BAND_BOUND_MARGIN)
    assert corner.metrics["slip_band_share_reachable"] <= bound          # an upper bound indeed
    assert corner.passed, [str(v) for v in corner.verdicts if not v.passed]
    assert default.metrics["slip_band_share_bound"] == 1.0
    assert default.metrics["slip_band_share_limit"] == SLIP_BAND_SHARE


def test_spin_gate_leaves_a_torque_limited_launch_uncut(tmp_path: Path) -> None:
    """traction_dry instance 30: a drive-line shuffle after the tip-in looks like a knee (the force stops
    rising with the slip) where u_eq = −Â/B̂ is 1.66: full torque cannot carry the tire past that force.
    With the gate the SMC never cuts and equals no control; without it (and without the knee
    confirmation, which since instance 31 also stops this knee) the cut pumps the shuffle and costs more
    than the 1 % the dry verdict allows."""
    vehicle = TRACTION_BOX.sample(50, 0)[30]
    gated = run("traction_dry", vehicle, tmp_path / "gated")
    ungated = run("traction_dry", vehicle, tmp_path / "ungated", params={"spin_gate": 0.0, "knee_confirm": 0.0})
    none = run("traction_dry", vehicle, tmp_path / "none", controller="none")
    assert gated.metrics["multiplier_mean"] == 1.0
    assert gated.metrics["force_ratio"] == pytest.approx(none.metrics["force_ratio"], abs=1e-3)
    assert ungated.metrics["force_ratio"] < none.metrics["force_ratio"] - 0.01


def test_knee_confirmation_ignores_a_slip_spike_in_the_tip_in(tmp_path: Path) -> None:
    """traction_dry instance 31 (noise seed 31 as in the campaign): two samples of slip noise (0.007 to
    0.030, the true slip 0.016 to 0.021) during the tip-in read as a bent curve. Confirmed on the next
    sample, the knee is not taken and the SMC equals no control; unconfirmed it cuts and stays cut (unless
    ``grip_release_from_low`` ends the cut once the force has risen 3× above the tip-in's: mean
    multiplier 0.992 with it, 0.959 without; or ``knee_slide_rate`` reads the spike's two samples as a
    creeping slip and starts the law, which lets go: 1.0)."""
    vehicle = TRACTION_BOX.sample(50, 0)[31]
    confirmed = run("traction_dry", vehicle, tmp_path / "confirmed", seed=31)
    unconfirmed = run("traction_dry", vehicle, tmp_path / "unconfirmed",
                      params={"knee_confirm": 0.0, "grip_release_from_low": 0.0, "knee_slide_rate": 0.0},
                      seed=31)
    none = run("traction_dry", vehicle, tmp_path / "none", controller="none", seed=31)
    assert confirmed.metrics["multiplier_mean"] == 1.0
    assert confirmed.metrics["force_ratio"] == pytest.approx(none.metrics["force_ratio"], abs=1e-3)
    assert unconfirmed.metrics["multiplier_mean"] < 0.98


def test_measured_vehicle_acceleration_holds_the_slip_at_the_peak(tmp_path: Path) -> None:
    """traction_wet instance 4 (mass +25 %, engine -10 %, radius +3 %, the inertias high): with the
    model's V̇ = F̂/m - drag in Â the equivalent control asks for too much torque (V̇ 35 % high), the slip
    walks from 0.09 to 0.25 while sliding and the force ratio falls below the tuned DOFSAC's; with the
    measured V̇ it beats it."""
    vehicle = TRACTION_BOX.sample(50, 0)[4]
    measured = run("traction_wet", vehicle, tmp_path / "measured", seed=4)
    modelled = run("traction_wet", vehicle, tmp_path / "modelled", params={"accel_fit_tau_s": 0.0}, seed=4)
    dofsac = run("traction_wet", vehicle, tmp_path / "dofsac", controller="dofsac", seed=4)
    assert measured.metrics["force_ratio"] > dofsac.metrics["force_ratio"] + 0.001
    assert modelled.metrics["force_ratio"] < dofsac.metrics["force_ratio"]


def test_spin_up_on_ice_is_held_not_read_from_the_torque_equation(tmp_path: Path) -> None:
    """traction_mu_jump instance 9 (engine inertia +15 %, map -10 %, radius +3 %): on ice the wheel spins
    up to the rev limit in about 0.22 s, where the torque equation reads about 1.5 kN for the true 425 N;
    held from the start of the reaching phase (the line fit), the estimate error passes the limit."""
    vehicle = TRACTION_BOX.sample(50, 0)[9]
    held = run("traction_mu_jump", vehicle, tmp_path / "held", seed=9)
    read = run("traction_mu_jump", vehicle, tmp_path / "read", params={"spin_inertia_uncertainty": 0.0}, seed=9)
    assert verdict(held, "force estimate error") <= 0.15
    assert verdict(read, "force estimate error") > 0.15


# the heavy car with a strong engine and small tires (seed 4 instance 9 of ``canhil campaign traction_wet``):
# the routes' ratio k/(μ·ρ_r) = 0.907 is also that of a light car with a weak engine (torque over radius
# 0.907), so no estimator can tell the two apart
HEAVY_STRONG = {"vehicle_mass": 1.25, "wheel_radius": 0.97, "wheel_inertia": 0.8, "engine_inertia": 0.85,
                "shaft_stiffness": 0.7, "shaft_damping": 1.5, "drag": 1.3, "engine_torque": 1.1}


def test_box_fusion_reads_the_heavy_strong_car_inside_the_limit(tmp_path: Path) -> None:
    """Without the fusion the estimate is 0.7 of the torque route (F·ρ_r/k = 0.88 F) and 0.3 of the
    vehicle route (F/μ = 0.8 F): 14 % low by that arithmetic (0.82–0.86 of the force measured), and the
    verdict fails; with it the two routes' ratio
    and the box put the estimate in the middle of what the ratio allows."""
    fused = run("traction_wet", HEAVY_STRONG, tmp_path / "fused", seed=13)
    blend = run("traction_wet", HEAVY_STRONG, tmp_path / "blend", seed=13, params={"box_fusion": 0.0})
    assert verdict(blend, "force estimate") > 0.15
    assert verdict(fused, "force estimate") < 0.14
    assert fused.passed, [str(v) for v in fused.verdicts if not v.passed]


def test_box_fusion_takes_the_middle_of_what_the_route_ratio_allows() -> None:
    """:meth:`WheelForceEstimator._fuse`: twins at the two ends of the interval the fitted ratio leaves
    err by the same factor in opposite directions, and the hold's mass scale stays in [1, μ_max]."""
    g = TractionSmcGains()
    nominal = TractionNominal()
    est = WheelForceEstimator(nominal, engine_torque_map(nominal), 0.01, vehicle_weight=g.vehicle_weight,
                              box_fusion=True, route_range=(0.9 / 1.03, 1.1 / 0.97), mass_max=1.25,
                              hold_mass_share=1.0)
    w = g.vehicle_weight
    for k, r, mu in [(1.1, 0.97, 1.25), (1.0, 1.0, 1.0), (0.9, 1.03, 1.0), (1.06, 0.985, 1.12)]:
        rho = k / (mu * r)
        est._s_vt, est._s_tt = rho, 1.0
        est._fuse()
        torque_route, vehicle_route = r / k, 1.0 / mu          # each over the true force
        published = est.route_scale * (torque_route * (1.0 - w) + w * vehicle_route)
        held = est.mass_scale * vehicle_route
        assert published == pytest.approx(held, rel=1e-9)      # one estimate of one force
        assert 1.0 <= est.mass_scale <= 1.25
        lo = max(math.log(rho), math.log(0.9 / 1.03))
        hi = min(math.log(rho * 1.25), math.log(1.1 / 0.97))
        # the middle of [lo, hi]: the worst relative error over the twins, e^(±(hi − lo)/2)
        assert math.log(published * k / r) == pytest.approx(0.5 * (lo + hi), abs=1e-9)
        assert abs(math.log(published)) <= 0.5 * (hi - lo) + 1e-9


def test_the_ecus_design_tolerances_are_the_vehicle_box() -> None:
    """The fusion assumes the specification's spread (the ECU cannot import the plant's box)."""
    g = TractionSmcGains()
    dims = {d.name: d for d in TRACTION_BOX.dimensions}
    assert (dims["engine_torque"].lo, dims["engine_torque"].hi) == g.torque_scale_range
    assert (dims["wheel_radius"].lo, dims["wheel_radius"].hi) == g.radius_scale_range
    assert (dims["vehicle_mass"].lo, dims["vehicle_mass"].hi) == (1.0, g.mass_scale_max)
