"""The O(T²) claim (15)–(20) in closed loop over the bus: engine-speed regulation by the spark
multiplier at T = 40, 20, 10 ms with every message at its DBC cycle (``hil_tests.order_loop``)."""

from __future__ import annotations

import pytest

from hil_tests.order_loop import OrderRun, run_speed_loop

PERIODS = (4, 2, 1)
"""hold_periods: T = 40, 20, 10 ms."""


@pytest.fixture(scope="module")
def runs() -> dict[tuple[int, bool], OrderRun]:
    return {(n, c): run_speed_loop(n, c) for c in (True, False) for n in PERIODS}


def test_with_the_estimate_halving_t_divides_the_error_by_about_four(runs: dict[tuple[int, bool], OrderRun]) -> None:
    for slow, fast in zip(PERIODS, PERIODS[1:], strict=False):
        ratio = runs[(slow, True)].rms_error_rad_s / runs[(fast, True)].rms_error_rad_s
        assert ratio >= 3.5, f"T {slow * 10} -> {fast * 10} ms: RMS error ratio {ratio:.2f} < 3.5"


def test_without_the_estimate_halving_t_halves_the_error(runs: dict[tuple[int, bool], OrderRun]) -> None:
    for slow, fast in zip(PERIODS, PERIODS[1:], strict=False):
        ratio = runs[(slow, False)].rms_error_rad_s / runs[(fast, False)].rms_error_rad_s
        assert 1.8 <= ratio <= 2.2, f"T {slow * 10} -> {fast * 10} ms: RMS error ratio {ratio:.2f}"


def test_the_estimate_wins_and_no_bus_contract_breaks(runs: dict[tuple[int, bool], OrderRun]) -> None:
    for n in PERIODS:
        assert runs[(n, True)].rms_error_rad_s < 0.1 * runs[(n, False)].rms_error_rad_s
    for run in runs.values():
        assert run.cycle_violations == 0
        assert run.bus_load < 0.7
