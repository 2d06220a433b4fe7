"""§2.3 observers (deadbeat equivalent-control, step-by-step) and the §5 switched Kalman filter."""

from __future__ import annotations

import math

import numpy as np
import pytest
from ecu_sim_plants import PtaPlant, quantize

from ecu.nominal import PtaNominal
from ecu.observers import (
    DeadbeatObserver,
    PlateSpeedObserver,
    StepByStepObserver,
    place_gain,
    zoh,
)
from ecu.pta_controller import pta_kalman_filter

CASES = [(2, 1), (3, 1), (4, 1), (4, 2), (5, 2), (6, 3), (6, 1), (5, 4)]


def random_system(n: int, m: int, seed: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    while True:
        phi = rng.standard_normal((n, n)) * 0.7
        gamma = rng.standard_normal((n, 2))
        c = rng.standard_normal((m, n))
        obs = np.vstack([c @ np.linalg.matrix_power(phi, k) for k in range(n)])
        if np.linalg.matrix_rank(obs) == n and np.linalg.cond(obs) < 1e4:
            return phi, gamma, c


@pytest.mark.parametrize("n, m", CASES)
@pytest.mark.parametrize("seed", [1, 2, 3])
def test_deadbeat_exact_after_n_minus_m_plus_one_samples(n: int, m: int, seed: int) -> None:
    """(32)–(34) with Φ22 + L·Φ12 nilpotent: the unmeasured states are exact from sample n − m."""
    phi, gamma, c = random_system(n, m, seed)
    observer = DeadbeatObserver(phi, gamma, c)
    assert observer.exact_after <= n - m + 1
    rng = np.random.default_rng(100 + seed)
    x = rng.standard_normal(n) * 3.0
    errors = []
    for _ in range(n - m + 6):
        u = rng.standard_normal(2)
        estimate = observer.update(c @ x, u)
        errors.append(np.linalg.norm(estimate - x) / np.linalg.norm(x))
        x = phi @ x + gamma @ u
    assert max(errors[n - m:]) < 1e-9
    # not trivially exact before: the first sample cannot know the unmeasured states
    assert errors[0] > 1e-3


def test_deadbeat_poles_are_placed() -> None:
    phi, gamma, c = random_system(5, 2, 7)
    observer = DeadbeatObserver(phi, gamma, c, poles=[0.5, 0.2, -0.3])
    assert np.sort(np.linalg.eigvals(observer.p).real) == pytest.approx([-0.3, 0.2, 0.5], abs=1e-8)


@pytest.mark.parametrize("n, m", [(2, 1), (3, 1), (4, 2)])
def test_quantized_measurement_error_is_bounded(n: int, m: int) -> None:
    """With y quantized to q, the error stays below Σ_j noise_gain[i, j]·q/2 (a FIR in the noise)."""
    phi, gamma, c = random_system(n, m, 11)
    phi = phi * (0.95 / max(1.0, np.abs(np.linalg.eigvals(phi)).max()))  # a stable plant
    observer = DeadbeatObserver(phi, gamma, c)
    q = 1e-2
    bound = observer.noise_gain() @ np.full(m, q / 2)
    rng = np.random.default_rng(5)
    x = rng.standard_normal(n)
    worst = np.zeros(n)
    for k in range(400):
        u = rng.standard_normal(2) * 0.2
        y = np.round((c @ x) / q) * q
        estimate = observer.update(y, u)
        if k >= n - m + 1:
            worst = np.maximum(worst, np.abs(estimate - x))
        x = phi @ x + gamma @ u
        x = np.clip(x, -50, 50)
    assert np.all(worst <= bound * (1 + 1e-9) + 1e-12)
    assert np.all(worst > 0.05 * bound)  # the bound is not vacuous


def test_plate_observer_noise_multiple() -> None:
    """The ETC speed observer at 1 ms: deadbeat speed error ≤ ≈ 2000·q/2 per second; the
    default pole 0.9 cuts the multiple ten-fold (≈ 192)."""
    deadbeat = PlateSpeedObserver(-41.45, -4.2, 1e-3, [0.0]).reference.noise_gain(200)
    slow = PlateSpeedObserver(-41.45, -4.2, 1e-3, [0.9]).reference.noise_gain(200)
    assert deadbeat[1, 0] == pytest.approx(2.0 / 1e-3, rel=0.01)
    assert slow[1, 0] < 0.11 * deadbeat[1, 0]


@pytest.mark.parametrize("disturbance", [False, True])
@pytest.mark.parametrize("pole", [0.0, 0.7])
def test_plate_observer_matches_general_observer(disturbance: bool, pole: float) -> None:
    fast = PlateSpeedObserver(-41.45, -4.2, 1e-3, [pole] * (2 if disturbance else 1), disturbance)
    ref = fast.reference
    n = 3 if disturbance else 2
    a = np.zeros((n, n))
    a[0, 1], a[1, 0], a[1, 1] = 1.0, -41.45, -4.2
    if disturbance:
        a[1, 2] = 1.0
    b = np.zeros((n, 1))
    b[1, 0] = 1.0
    phi, gamma = zoh(a, b, 1e-3)
    rng = np.random.default_rng(3)
    x = np.array([0.4, 3.0, 80.0][:n])
    fast.reset(0.0)
    ref.reset()
    for k in range(12):
        accel = float(rng.standard_normal() * 50)
        est = ref.update([x[0]], [accel])
        speed = fast.correct(float(x[0]))
        fast.propagate(accel)
        assert speed == pytest.approx(est[1], rel=1e-9, abs=1e-9)
        if disturbance:
            assert fast.disturbance == pytest.approx(est[2], rel=1e-9, abs=1e-6)
        if pole == 0.0 and k >= n - 1:
            assert speed == pytest.approx(x[1], rel=1e-9)
        x = phi @ x + gamma[:, 0] * accel


def test_unobservable_pair_is_rejected() -> None:
    phi = np.diag([0.5, 0.7])
    with pytest.raises(ValueError, match="not controllable"):
        DeadbeatObserver(phi, np.ones((2, 1)), np.array([[1.0, 0.0]]))


def test_place_gain_repeated_poles_multi_input() -> None:
    rng = np.random.default_rng(4)
    a = rng.standard_normal((4, 4))
    b = rng.standard_normal((4, 2))
    k = place_gain(a, b, [0.0] * 4)
    closed = a - b @ k
    assert np.abs(np.linalg.matrix_power(closed, 4)).max() < 1e-8 * max(1.0, np.abs(closed).max())


def test_step_by_step_observer_converges_with_filter_lag() -> None:
    """(23)–(26) on a 3-state chain: every state reconstructed through the cascade of
    equivalent-value filters, with the same τ trade-off as (9): lag O(τ) vs ripple O(L·T/τ)."""
    a = np.array([[0.0, 1.0, 0.0], [0.0, 0.0, 1.0], [-6.0, -11.0, -6.0]])
    b = np.array([[0.0], [0.0], [1.0]])
    c = np.array([[1.0, 0.0, 0.0]])
    period = 2e-5
    phi, gamma = zoh(a, b, period)
    relative = {}
    for tau in (1e-3, 4e-3, 16e-3):
        obs = StepByStepObserver(a, b, c, gains=[2.0, 4.0, 50.0], tau_s=tau, period_s=period)
        assert obs.stage_count == 3
        x = np.array([0.3, 0.0, 0.0])
        errs, states = [], []
        for k in range(round(1.5 / period)):
            u = np.array([20.0 * math.sin(2.0 * k * period)])
            est = obs.update(c @ x, u)
            if k * period > 0.75:
                errs.append(est - x)
                states.append(x)
            x = phi @ x + gamma @ u
        relative[tau] = (np.sqrt(np.mean(np.square(errs), axis=0))
                         / np.sqrt(np.mean(np.square(states), axis=0)))
    assert relative[4e-3][0] == pytest.approx(0.0, abs=1e-12)   # the measured state
    assert np.all(relative[4e-3][1:] < 0.08)
    assert np.all(relative[4e-3][1:] < relative[1e-3][1:])     # ripple branch
    assert np.all(relative[4e-3][1:] < relative[16e-3][1:])    # lag branch


def test_switched_kalman_filter_estimates_rate() -> None:
    """§5: the filter switched with the valve beats a finite difference of the angle."""
    nominal = PtaNominal()
    period = 0.01
    kf = pta_kalman_filter(nominal, period)
    plant = PtaPlant(angle_deg=7.0)
    rng = np.random.default_rng(2)
    sequence = ["VACUUM"] * 25 + ["HOLD"] * 30 + ["VENT"] * 12 + ["HOLD"] * 30 + ["VACUUM"] * 8
    errs_kf, errs_fd = [], []
    last = None
    mode = None
    for valve in sequence * 2:
        meas = quantize(plant.angle + nominal.angle_noise_deg * rng.standard_normal(), 0.01)
        if mode is not None:
            kf.predict(mode)
        _, rate = kf.correct(meas)
        if last is not None:
            errs_kf.append(rate - plant.rate)
            errs_fd.append((meas - last) / period - plant.rate)
        last = meas
        plant.advance(valve, period)
        mode = valve
    rms_kf = float(np.sqrt(np.mean(np.square(errs_kf))))
    rms_fd = float(np.sqrt(np.mean(np.square(errs_fd))))
    assert rms_kf < 9.0
    assert rms_kf < 0.35 * rms_fd
