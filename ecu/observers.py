"""State observers of §2.3 and §5: pure numerics.

* :class:`DeadbeatObserver`: the discrete equivalent-control sliding-mode
  observer (28)–(34) for any observable (Φ, C), with L placed so that
  Φ22 + L·Φ12 is nilpotent (eigenvalues at the origin, or any poles asked).
  The unmeasured states are exact after at most n − m + 1 samples.
* :class:`PlateSpeedObserver`: the same observer specialized to n = 2, m = 1
  with plain floats (the ETC hot path); it matches :class:`DeadbeatObserver`.
* :class:`StepByStepObserver`: the continuous step-by-step observer (23)–(26)
  discretized: one sgn injection per stage, its equivalent value (25) by a
  low-pass filter feeding the next stage as its output.
* :class:`SwitchedKalmanFilter`: a linear Kalman filter with one affine
  second-order model per valve mode (§5), switched with the valve input.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Final, TypeAlias

import numpy as np
import numpy.typing as npt
import scipy.linalg

FloatArray: TypeAlias = npt.NDArray[np.float64]
"""Float arrays (an explicit alias: still a type where numpy is missing, as in the isolated build
environment of ``setup.py``, where mypyc sees numpy as ``Any``)."""


# -- pole placement --------------------------------------------------------------


def _ctrb(a: FloatArray, b: FloatArray) -> FloatArray:
    n = a.shape[0]
    blocks = [b]
    for _ in range(n - 1):
        blocks.append(a @ blocks[-1])
    return np.hstack(blocks)


def _ackermann(a: FloatArray, b: FloatArray, poles: Sequence[complex]) -> FloatArray:
    """K (1 × n) with eig(a − b·K) = poles for a single input ``b`` (n × 1)."""
    n = a.shape[0]
    coeffs = np.real(np.poly(np.asarray(poles, dtype=complex))) if n else np.ones(1)
    char = np.zeros_like(a)
    power = np.eye(n)
    for c in coeffs[::-1]:
        char = char + c * power
        power = power @ a
    ctrb = _ctrb(a, b)
    last = np.zeros((1, n))
    last[0, -1] = 1.0
    return np.asarray(last @ np.linalg.solve(ctrb, char))


def place_gain(a: FloatArray, b: FloatArray, poles: Sequence[complex],
               seed: int = 20240611) -> FloatArray:
    """State feedback K with eig(a − b·K) = ``poles``, repeated poles allowed.

    Single input: Ackermann's formula. Several inputs: Heymann's construction
    (a seeded random feedback K0 makes a − b·K0 cyclic so that one random
    combination of the inputs controls it; Ackermann on that input).
    """
    a = np.asarray(a, dtype=float)
    b = np.asarray(b, dtype=float).reshape(a.shape[0], -1)
    n, m = b.shape
    if len(poles) != n:
        raise ValueError(f"place_gain: {len(poles)} poles for {n} states")
    if n == 0:
        return np.zeros((m, 0))
    if np.linalg.matrix_rank(_ctrb(a, b)) < n:
        raise ValueError("place_gain: the pair is not controllable (the plant is not observable)")
    if m == 1:
        return _ackermann(a, b, poles)
    rng = np.random.default_rng(seed)
    best: FloatArray | None = None
    best_cond = math.inf
    for _ in range(50):
        k0 = rng.standard_normal((m, n)) * (0.0 if best is None and _ == 0 else 1.0)
        f = rng.standard_normal((m, 1))
        a0 = a - b @ k0
        ctrb = _ctrb(a0, b @ f)
        cond = np.linalg.cond(ctrb)
        if cond < best_cond:
            best_cond = cond
            best = k0 + f @ _ackermann(a0, b @ f, poles)
        if cond < 1e6:
            break
    assert best is not None
    return best


# -- discrete equivalent-control observer (28)-(34) -------------------------------


class DeadbeatObserver:
    """Discrete equivalent-control sliding-mode observer (28)–(34).

    Parameters
    ----------
    phi, gamma, c
        x_{k+1} = Φ·x_k + Γ·u_k, y_k = C·x_k (27), (Φ, C) observable, C of full rank.
    poles
        Eigenvalues of Φ22 + L·Φ12 (32); default all at the origin (deadbeat).
    complement
        Rows N completing C to the coordinates P = [C; N] (default: an
        orthonormal basis of the null space of C). Give them to keep physical
        coordinates, e.g. the unit rows when C picks states.

    Notes
    -----
    Coordinates q = P·x = [y; x1] with P = [C; N], N an orthonormal basis of the
    null space of C, give the partition (28). The observer (29) is
    ``ŷ_{k+1} = Φ11·ŷ + Φ12·x̂1 + Γ1·u − v̂``, ``x̂1_{k+1} = Φ21·ŷ + Φ22·x̂1 + Γ2·u + L·v̂``.
    The equivalent injection (31), v_eq = −Φ11·e_y − Φ12·e_x, needs the unknown
    e_x. It is built from e_y alone through the auxiliary state w of (33)–(34),
    in a re-derived form **(inferred)**: ζ = e_x + L·e_y obeys
    ``ζ_{k+1} = p·ζ_k + [(Φ21 + L·Φ11) − p·L]·e_y,k`` with p = Φ22 + L·Φ12, whatever
    v is; w copies that recursion, so ζ − w = p^k·(ζ_0 − w_0), which vanishes
    after ν ≤ n − m steps when p is nilpotent. Then
    ``v̂ = −(Φ11 − Φ12·L)·e_y − Φ12·w`` equals v_eq, and the estimate
    ``x̂1 + w − L·e_y`` is exact: after ν + 1 ≤ n − m + 1 samples y_0 … y_ν.

    With measurement noise n_k the unmeasured-state error is
    ``(ζ − w) + L·n_k``, a finite impulse response in the noise of length ν + 1
    (:meth:`noise_gain` is its ℓ1 norm: the bound per unit of |n|).
    """

    def __init__(self, phi: npt.ArrayLike, gamma: npt.ArrayLike, c: npt.ArrayLike,
                 poles: Sequence[complex] | None = None,
                 complement: npt.ArrayLike | None = None) -> None:
        phi_a = np.atleast_2d(np.asarray(phi, dtype=float))
        n = phi_a.shape[0]
        c_a = np.atleast_2d(np.asarray(c, dtype=float))
        gamma_a = np.asarray(gamma, dtype=float).reshape(n, -1)
        m = c_a.shape[0]
        if c_a.shape[1] != n or phi_a.shape != (n, n):
            raise ValueError(f"DeadbeatObserver: Φ is {phi_a.shape}, C is {c_a.shape}")
        if np.linalg.matrix_rank(c_a) != m:
            raise ValueError("DeadbeatObserver: C must have full row rank")
        null = (scipy.linalg.null_space(c_a).T if complement is None
                else np.atleast_2d(np.asarray(complement, dtype=float)).reshape(n - m, n))
        self.transform = np.vstack([c_a, null])
        if np.linalg.matrix_rank(self.transform) < n:
            raise ValueError("DeadbeatObserver: [C; complement] is singular")
        self.inverse_transform = np.linalg.inv(self.transform)
        phi_q = self.transform @ phi_a @ self.inverse_transform
        gamma_q = self.transform @ gamma_a
        self.n, self.m = n, m
        self.phi11 = phi_q[:m, :m]
        self.phi12 = phi_q[:m, m:]
        self.phi21 = phi_q[m:, :m]
        self.phi22 = phi_q[m:, m:]
        self.gamma1 = gamma_q[:m]
        self.gamma2 = gamma_q[m:]
        r = n - m
        if poles is None:
            poles = [0.0] * r
        if r:
            # eig(Φ22 + L·Φ12) = eig(Φ22ᵀ − Φ12ᵀ·K) with L = −Kᵀ
            k = place_gain(self.phi22.T, self.phi12.T, poles)
            self.gain = -k.T
        else:
            self.gain = np.zeros((0, m))
        self.p = self.phi22 + self.gain @ self.phi12
        self._w_input = (self.phi21 + self.gain @ self.phi11) - self.p @ self.gain
        self._v_ey = -(self.phi11 - self.phi12 @ self.gain)
        self.y_hat = np.zeros(m)
        self.x1_hat = np.zeros(r)
        self.w = np.zeros(r)
        self.steps = 0

    @property
    def exact_after(self) -> int:
        """Samples after which the estimate is exact (ν + 1, ν the nilpotency index of p)."""
        r = self.n - self.m
        power = np.eye(r)
        scale = max(1.0, float(np.abs(self.p).max())) if r else 1.0
        for k in range(r + 1):
            if not r or np.abs(power).max() <= 1e-9 * scale**k:
                return k + 1
            power = power @ self.p
        return r + 1

    def reset(self, y0: npt.ArrayLike | None = None) -> None:
        self.y_hat = np.zeros(self.m) if y0 is None else np.asarray(y0, dtype=float).copy()
        self.x1_hat = np.zeros(self.n - self.m)
        self.w = np.zeros(self.n - self.m)
        self.steps = 0

    def update(self, y: npt.ArrayLike, u: npt.ArrayLike) -> FloatArray:
        """Take y_k, return the estimate x̂_k, then propagate with u_k to step k + 1."""
        y_a = np.atleast_1d(np.asarray(y, dtype=float))
        u_a = np.atleast_1d(np.asarray(u, dtype=float))
        e_y = y_a - self.y_hat
        x1 = self.x1_hat + self.w - self.gain @ e_y
        estimate = self.inverse_transform @ np.concatenate([y_a, x1])
        v_hat = self._v_ey @ e_y - self.phi12 @ self.w
        y_next = self.phi11 @ self.y_hat + self.phi12 @ self.x1_hat + self.gamma1 @ u_a - v_hat
        x1_next = (self.phi21 @ self.y_hat + self.phi22 @ self.x1_hat + self.gamma2 @ u_a
                   + self.gain @ v_hat)
        self.w = self.p @ self.w + self._w_input @ e_y
        self.y_hat, self.x1_hat = y_next, x1_next
        self.steps += 1
        return estimate

    def noise_gain(self, horizon: int | None = None) -> FloatArray:
        """ℓ1 norm of the response of each state estimate to measurement noise.

        Entry ``[i, j]``: Σ_k |∂x̂_i / ∂n_{j,k}|, so that with |n_j| ≤ q_j the
        error of state i stays below Σ_j noise_gain[i, j]·q_j once the
        initial error has died out.
        """
        horizon = horizon or 4 * (self.n + 1)
        gains = np.zeros((self.n, self.m))
        saved = (self.y_hat, self.x1_hat, self.w, self.steps)
        zero_u = np.zeros(self.gamma1.shape[1])
        for j in range(self.m):
            self.reset()
            for k in range(horizon):
                y = np.zeros(self.m)
                if k == 0:
                    y[j] = 1.0
                gains[:, j] += np.abs(self.update(y, zero_u))
        self.y_hat, self.x1_hat, self.w, self.steps = saved
        return gains


_EXPM_CACHE: Final[dict[tuple[tuple[int, ...], bytes], FloatArray]] = {}


def expm_cached(m: FloatArray) -> FloatArray:
    """``scipy.linalg.expm(m)``, remembered per matrix (the same bits give the same result).

    Every ECU built for a scenario, a sweep point or a baseline designs the same
    filters: the matrix exponentials are computed once per process. Returns a copy.
    """
    key = (tuple(m.shape), np.ascontiguousarray(m, dtype=float).tobytes())
    found = _EXPM_CACHE.get(key)
    if found is None:
        if len(_EXPM_CACHE) >= 256:
            _EXPM_CACHE.clear()
        found = _EXPM_CACHE[key] = scipy.linalg.expm(m)
    return found.copy()


def zoh(a: npt.ArrayLike, b: npt.ArrayLike, period_s: float) -> tuple[FloatArray, FloatArray]:
    """Exact zero-order-hold discretization (Φ, Γ) of ẋ = A·x + B·u."""
    a_a = np.atleast_2d(np.asarray(a, dtype=float))
    n = a_a.shape[0]
    b_a = np.asarray(b, dtype=float).reshape(n, -1)
    m = b_a.shape[1]
    block = np.zeros((n + m, n + m))
    block[:n, :n] = a_a
    block[:n, n:] = b_a
    e = expm_cached(block * period_s)
    return e[:n, :n], e[:n, n:]


class PlateSpeedObserver:
    """:class:`DeadbeatObserver` for one measured position, in plain floats (the ETC hot path).

    States [x, v] (``disturbance=False``) or [x, v, d] with a constant unknown
    acceleration d (``disturbance=True``): ẋ = v, v̇ = spring·x + viscous·v + d + a,
    ḋ = 0, a the known acceleration input held over the period. x is measured.
    The observer is exactly (29)–(34) with the partition y = x,
    x1 = [v] or [v, d] (unit complement rows, so the coordinates stay physical).

    Parameters
    ----------
    spring, viscous
        Linear part of the plate model (a12·a21 and a22 of (63)).
    period_s
        T.
    poles
        Eigenvalues of Φ22 + L·Φ12 (default all 0: deadbeat, exact after n samples).
    disturbance
        Also estimate d (n = 3).
    """

    __slots__ = ("f11", "f12", "f13", "f21", "f22", "f23", "f31", "f32", "f33",
                 "g1", "g2", "g3", "l2", "l3", "p22", "p23", "p32", "p33", "w2_in", "w3_in",
                 "v_ey", "y_hat", "v_hat", "d_hat", "w2", "w3", "e_y", "speed", "disturbance",
                 "reference")

    def __init__(self, spring: float, viscous: float, period_s: float,
                 poles: Sequence[float] | None = None, disturbance: bool = False) -> None:
        n = 3 if disturbance else 2
        a = np.zeros((n, n))
        a[0, 1] = 1.0
        a[1, 0] = spring
        a[1, 1] = viscous
        if disturbance:
            a[1, 2] = 1.0
        b = np.zeros((n, 1))
        b[1, 0] = 1.0
        phi, gamma = zoh(a, b, period_s)
        c = np.zeros((1, n))
        c[0, 0] = 1.0
        ref = DeadbeatObserver(phi, gamma, c, poles, complement=np.eye(n)[1:])
        self.reference = ref
        pad = np.zeros((3, 3))
        pad[:n, :n] = phi
        gpad = np.zeros(3)
        gpad[:n] = gamma[:, 0]
        (self.f11, self.f12, self.f13), (self.f21, self.f22, self.f23), \
            (self.f31, self.f32, self.f33) = (tuple(float(v) for v in row) for row in pad)
        self.g1, self.g2, self.g3 = (float(v) for v in gpad)
        lg = np.zeros(2)
        lg[: n - 1] = ref.gain[:, 0]
        self.l2, self.l3 = float(lg[0]), float(lg[1])
        pp = np.zeros((2, 2))
        pp[: n - 1, : n - 1] = ref.p
        (self.p22, self.p23), (self.p32, self.p33) = (tuple(float(v) for v in row) for row in pp)
        win = np.zeros(2)
        win[: n - 1] = ref._w_input[:, 0]
        self.w2_in, self.w3_in = float(win[0]), float(win[1])
        self.v_ey = float(ref._v_ey[0, 0])
        self.disturbance = 0.0
        self.speed = 0.0
        self.reset(0.0)

    def reset(self, position: float, speed: float = 0.0, disturbance: float = 0.0) -> None:
        self.y_hat = position
        self.v_hat = speed
        self.d_hat = disturbance
        self.w2 = self.w3 = 0.0
        self.e_y = 0.0
        self.speed = speed
        self.disturbance = disturbance

    def propagate(self, accel: float) -> None:
        """Advance the observer from k to k + 1 with the known input held over the period."""
        e_y = self.e_y
        w2, w3 = self.w2, self.w3
        v_inj = self.v_ey * e_y - self.f12 * w2 - self.f13 * w3
        y, v, d = self.y_hat, self.v_hat, self.d_hat
        self.y_hat = self.f11 * y + self.f12 * v + self.f13 * d + self.g1 * accel - v_inj
        self.v_hat = self.f21 * y + self.f22 * v + self.f23 * d + self.g2 * accel + self.l2 * v_inj
        self.d_hat = self.f31 * y + self.f32 * v + self.f33 * d + self.g3 * accel + self.l3 * v_inj
        self.w2 = self.p22 * w2 + self.p23 * w3 + self.w2_in * e_y
        self.w3 = self.p32 * w2 + self.p33 * w3 + self.w3_in * e_y

    def shift_disturbance(self, delta: float) -> None:
        """Move ``delta`` into the lumped disturbance d (state and estimate), the rest unchanged.

        For a caller that moves a part of the modelled known input a into d (or out of it): with
        a − δ and d + δ the prediction (29) of the next sample is the same.
        """
        self.d_hat += delta
        self.disturbance += delta

    def correct(self, position: float) -> float:
        """Take the measured position y_k; return the speed estimate at k (d in ``disturbance``)."""
        e_y = position - self.y_hat
        self.e_y = e_y
        self.speed = self.v_hat + self.w2 - self.l2 * e_y
        self.disturbance = self.d_hat + self.w3 - self.l3 * e_y
        return self.speed


# -- step-by-step observer (23)-(26) --------------------------------------------


@dataclass
class _Stage:
    rows: FloatArray
    """Output rows O_i: η_i = O_i·x."""
    own: FloatArray
    """A11 of the stage: coefficient of η_i in η̇_i."""
    earlier: list[FloatArray]
    """Coefficients of η_0 … η_{i−1} in η̇_i (known from earlier stages)."""
    drive: FloatArray
    """O_i·B: coefficient of u."""
    unmeasured: FloatArray
    """A12 of the stage: η̇_i = … + A12·ξ_i."""
    to_next: FloatArray
    """Maps the equivalent injection (≈ A12·ξ_i) to the next output η_{i+1}."""


class StepByStepObserver:
    """Continuous step-by-step sliding-mode observer (23)–(26), discretized.

    Parameters
    ----------
    a, b, c
        ẋ = A·x + B·u, y = C·x, (A, C) observable.
    gains
        Injection gain L_i of each stage (one for all, or one per stage), larger
        than the bound on that stage's unmeasured term A12·ξ_i.
    tau_s
        Time constant of the equivalent-value filters (25).
    period_s
        Discretization step T (explicit Euler of the injected copies, exact
        first-order filters).

    Notes
    -----
    Stage i has an output η_i = O_i·x (η_0 = y, measured) and a remainder
    ξ_i = R_i·x (orthonormal rows orthogonal to O_0 … O_i), with
    ``η̇_i = A11·η_i + Σ_{j<i} F_ij·η_j + A12·ξ_i + O_i·B·u``. The copy (23),
    ``η̂̇_i = A11·η̂_i + Σ_{j<i} F_ij·η_j + O_i·B·u + L_i·sgn(η_i − η̂_i)``, slides on
    η̂_i = η_i; the filtered injection is ≈ A12·ξ_i (25), which "measures" the
    next output η_{i+1} = V_rᵀ·ξ_i (A12 = U·S·Vᵀ of rank r) (26). The lags of the
    filters add up stage by stage, so the estimate converges up to O(τ)
    errors (and a chattering residue of order L·T/τ).
    """

    def __init__(self, a: npt.ArrayLike, b: npt.ArrayLike, c: npt.ArrayLike,
                 gains: float | Sequence[float], tau_s: float, period_s: float) -> None:
        a_a = np.atleast_2d(np.asarray(a, dtype=float))
        n = a_a.shape[0]
        b_a = np.asarray(b, dtype=float).reshape(n, -1)
        c_a = np.atleast_2d(np.asarray(c, dtype=float))
        self.n = n
        self.period_s = period_s
        self.filter_gain = -math.expm1(-period_s / tau_s)
        outputs: list[FloatArray] = [c_a]
        remainder = scipy.linalg.null_space(c_a).T
        self.stages: list[_Stage] = []
        while True:
            i = len(outputs) - 1
            known = np.vstack(outputs)
            frame = np.vstack([known, remainder]) if remainder.size else known
            inv = np.linalg.inv(frame)
            coeff = outputs[i] @ a_a @ inv          # η̇_i in terms of [η_0 … η_i, ξ_i]
            sizes = [o.shape[0] for o in outputs]
            offsets = np.cumsum([0, *sizes])
            earlier = [coeff[:, offsets[j]:offsets[j + 1]] for j in range(i)]
            own = coeff[:, offsets[i]:offsets[i + 1]]
            unmeasured = coeff[:, offsets[-1]:]
            if remainder.size:
                u_svd, s_svd, vt = np.linalg.svd(unmeasured)
                rank = int(np.sum(s_svd > 1e-10 * max(1.0, float(s_svd.max()))))
                if rank == 0:
                    raise ValueError("StepByStepObserver: (A, C) is not observable")
                to_next = (u_svd[:, :rank] / s_svd[:rank]).T
                next_rows = vt[:rank] @ remainder
                new_remainder = vt[rank:] @ remainder
            else:
                to_next = np.zeros((0, outputs[i].shape[0]))
            self.stages.append(_Stage(outputs[i], own, earlier, outputs[i] @ b_a,
                                      unmeasured, to_next))
            if not remainder.size:
                break
            outputs.append(next_rows)
            remainder = new_remainder
            if len(outputs) > n:
                raise ValueError("StepByStepObserver: decomposition did not terminate")
        k = len(self.stages)
        if isinstance(gains, Sequence):
            if len(gains) != k:
                raise ValueError(f"StepByStepObserver: {len(gains)} gains for {k} stages")
            self.gains = [float(g) for g in gains]
        else:
            self.gains = [float(gains)] * k
        self.reconstruct = np.linalg.inv(np.vstack(outputs))
        self.eta_hat = [np.zeros(s.rows.shape[0]) for s in self.stages]
        self.equivalent = [np.zeros(s.rows.shape[0]) for s in self.stages]
        self._started = False

    @property
    def stage_count(self) -> int:
        return len(self.stages)

    def update(self, y: npt.ArrayLike, u: npt.ArrayLike) -> FloatArray:
        """Take y(t_k), return the current estimate of x, advance by one period."""
        y_a = np.atleast_1d(np.asarray(y, dtype=float))
        u_a = np.atleast_1d(np.asarray(u, dtype=float))
        etas = [y_a]
        for i in range(1, len(self.stages)):
            etas.append(self.stages[i - 1].to_next @ self.equivalent[i - 1])
        if not self._started:
            self.eta_hat = [e.copy() for e in etas]
            self._started = True
        estimate = self.reconstruct @ np.concatenate(etas)
        for i, stage in enumerate(self.stages):
            rate = stage.own @ self.eta_hat[i] + stage.drive @ u_a
            for j, f in enumerate(stage.earlier):
                rate = rate + f @ etas[j]
            injection = self.gains[i] * np.sign(etas[i] - self.eta_hat[i])
            self.eta_hat[i] = self.eta_hat[i] + self.period_s * (rate + injection)
            self.equivalent[i] = self.equivalent[i] + self.filter_gain * (
                injection - self.equivalent[i])
        return np.asarray(estimate)


# -- switched Kalman filter (§5) --------------------------------------------------


@dataclass(frozen=True)
class AffineModel:
    """θ̈ = −2ζ·ω_n·θ̇ + ω_n²·(target − θ), or with ``stiffness=False`` θ̈ = −2ζ·ω_n·θ̇."""

    wn: float
    zeta: float
    target: float = 0.0
    stiffness: bool = True


class SwitchedKalmanFilter:
    """Linear Kalman filter on [θ, θ̇] with one discretized model per mode (§5).

    Parameters
    ----------
    models
        Mode name → :class:`AffineModel` (continuous time).
    period_s
        Filter period T (the models are discretized exactly over T).
    measurement_sigma
        σ of the angle measurement.
    process_density
        Spectral density of a white acceleration disturbance, (unit/s²)²·s.

    Notes
    -----
    Prediction with the model of the input held over the last period
    (x⁻ = Φ_m·x + c_m, P⁻ = Φ_m·P·Φ_mᵀ + Q_m, Q_m by Van Loan's method), then
    the update with the new angle. Scalar 2 × 2 arithmetic in plain floats.
    """

    def __init__(self, models: Mapping[str, AffineModel], period_s: float,
                 measurement_sigma: float, process_density: float) -> None:
        self.period_s = period_s
        self.r = measurement_sigma**2
        self.discrete: dict[str, tuple[float, ...]] = {}
        for name, model in models.items():
            k2 = model.wn**2 if model.stiffness else 0.0
            a = np.array([[0.0, 1.0], [-k2, -2.0 * model.zeta * model.wn]])
            b = np.array([[0.0], [k2 * model.target]])
            phi, gam = zoh(a, b, period_s)
            g = np.array([[0.0], [1.0]])
            # Van Loan: Q = ∫ e^{As} G q Gᵀ e^{Aᵀs} ds
            block = np.zeros((4, 4))
            block[:2, :2] = -a
            block[:2, 2:] = g @ g.T * process_density
            block[2:, 2:] = a.T
            e = expm_cached(block * period_s)
            q = e[2:, 2:].T @ e[:2, 2:]
            q = 0.5 * (q + q.T)
            self.discrete[name] = (
                float(phi[0, 0]), float(phi[0, 1]), float(phi[1, 0]), float(phi[1, 1]),
                float(gam[0, 0]), float(gam[1, 0]),
                float(q[0, 0]), float(q[0, 1]), float(q[1, 1]),
            )
        self.angle = 0.0
        self.rate = 0.0
        self.p00 = self.p11 = 1e6
        self.p01 = 0.0
        self._started = False

    def reset(self, angle: float, rate: float = 0.0, angle_var: float | None = None,
              rate_var: float = 1e4) -> None:
        self.angle = angle
        self.rate = rate
        self.p00 = self.r if angle_var is None else angle_var
        self.p01 = 0.0
        self.p11 = rate_var
        self._started = True

    def predict(self, mode: str) -> None:
        """Propagate over one period with the model of ``mode`` (the input held meanwhile)."""
        f00, f01, f10, f11, c0, c1, q00, q01, q11 = self.discrete[mode]
        x0, x1 = self.angle, self.rate
        self.angle = f00 * x0 + f01 * x1 + c0
        self.rate = f10 * x0 + f11 * x1 + c1
        p00, p01, p11 = self.p00, self.p01, self.p11
        # F P Fᵀ
        a00 = f00 * p00 + f01 * p01
        a01 = f00 * p01 + f01 * p11
        a10 = f10 * p00 + f11 * p01
        a11 = f10 * p01 + f11 * p11
        self.p00 = a00 * f00 + a01 * f01 + q00
        self.p01 = a00 * f10 + a01 * f11 + q01
        self.p11 = a10 * f10 + a11 * f11 + q11

    def correct(self, angle: float) -> tuple[float, float]:
        """Measurement update with the angle; returns (angle, rate) estimates."""
        if not self._started:
            self.reset(angle)
            return self.angle, self.rate
        s = self.p00 + self.r
        k0 = self.p00 / s
        k1 = self.p01 / s
        innovation = angle - self.angle
        self.angle += k0 * innovation
        self.rate += k1 * innovation
        p00, p01, p11 = self.p00, self.p01, self.p11
        self.p00 = (1.0 - k0) * p00
        self.p01 = (1.0 - k0) * p01
        self.p11 = p11 - k1 * p01
        return self.angle, self.rate
