"""The per-process caches of node construction: same results as computing afresh."""

from __future__ import annotations

import numpy as np
import scipy.linalg

from ecu import nominal as nominal_mod
from ecu.nominal import TractionNominal, engine_torque_map
from ecu.observers import expm_cached


def test_expm_cached_is_expm_and_returns_a_copy() -> None:
    m = np.array([[0.0, 1.0], [-400.0, -20.0]]) * 1e-3
    first = expm_cached(m)
    assert np.array_equal(first, scipy.linalg.expm(m))
    first[0, 0] = 99.0  # the caller's copy: the cache is not changed
    again = expm_cached(m.copy())
    assert np.array_equal(again, scipy.linalg.expm(m))
    assert np.array_equal(expm_cached(2 * m), scipy.linalg.expm(2 * m))


def test_torque_map_built_once_per_nominal() -> None:
    nominal = TractionNominal()
    a = engine_torque_map(nominal)
    assert engine_torque_map(TractionNominal()) is a
    fresh = nominal_mod._build_torque_map(nominal, max_rpm=7000.0, rpm_step=100.0, deg_step=1.0)
    assert fresh == a
    other = engine_torque_map(nominal, rpm_step=200.0)
    assert other is not a and other.rpm_step == 200.0
