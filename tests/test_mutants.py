"""Mutation tests of the bench: every defective ECU or plant of ``hil_tests.mutants`` is caught by the named
verdict it breaks, and the unmutated nodes pass the same runs (virtual time, default vehicles)."""

from __future__ import annotations

from pathlib import Path

import pytest

from canhil.runner.report import failures, verdict_table
from canhil.runner.scenario import load_scenarios
from hil_tests import mutants as mt

PAIRS = [(m.name, s) for m in mt.MUTANTS for s in m.catches]


@pytest.mark.parametrize(("mutant", "scenario"), PAIRS, ids=[f"{m}-{s}" for m, s in PAIRS])
def test_mutant_is_caught_by_the_verdict_it_breaks(mutant: str, scenario: str, tmp_path: Path) -> None:
    m = mt.mutant(mutant)
    result = mt.run_mutant(load_scenarios()[scenario], m, tmp_path)
    by_name = {v.name: v for v in result.verdicts}
    for name in m.catches[scenario]:
        assert name in by_name, f"{scenario} has no verdict {name!r}: {sorted(by_name)}"
        assert not by_name[name].passed, (
            f"mutant {mutant!r} passed {scenario}'s {by_name[name]}\n" + verdict_table([[result]]))


@pytest.mark.parametrize("scenario", mt.table_scenarios())
def test_unmutated_nodes_pass_the_same_runs(scenario: str, tmp_path: Path) -> None:
    result = mt.run_mutant(load_scenarios()[scenario], None, tmp_path)
    assert result.passed, verdict_table([[result]]) + "\n" + failures([[result]])


def test_every_listed_defect_has_a_mutant_and_a_bus_scenario_catches_one() -> None:
    names = {m.name for m in mt.MUTANTS}
    assert {"no fallback", "6-cycle timeout", "no recovery", "CRC not checked", "counter not checked",
            "stuck counter", "ECU safe output +2 V", "ECU safe output HOLD", "plant no safe state"} <= names
    scenarios = set(mt.table_scenarios())
    assert {"etc_cmd_timeout", "etc_sensor_fault", "pta_timeout", "bus_stress", "bus_timing"} <= scenarios
    assert scenarios & {"etc_busoff_ecu", "etc_busoff_plant"}


def test_frame_surgery_keeps_the_crc_right(network: object) -> None:
    from canhil.codec import Network

    assert isinstance(network, Network)
    codec = network["ETC_Cmd"]
    data = codec.encode({"MotorVoltage": 1.5}, 7)
    for k in range(16):
        moved = mt.with_counter(codec, data, k)
        assert codec.check(moved) is None
        assert (moved[codec.counter_byte] >> codec.counter_bit) & 15 == k
    broken = bytearray(data)
    broken[0] ^= 0x10
    assert codec.check(bytes(broken)) == "crc"
    assert codec.check(mt.reseal(codec, broken)) is None


def test_mutation_table_renders_every_pair() -> None:
    rows = mt.mutation_table(mt.cached_catches())
    assert all(f"`{s}`" in rows for _, s in PAIRS)
    assert "**no**" not in rows
    assert f"{len(mt.MUTANTS)} of {len(mt.MUTANTS)} mutants caught" in rows
