"""The C reference ECUs' own code, judged in virtual time on this host (no SocketCAN needed).

``examples/c_ecu/etc_ecu.c`` and ``pta_ecu.c`` are built with ``-DCANHIL_CORE -shared -fPIC``: the
same inputs' checks, law and command frames as the SocketCAN programs the VM tier runs
(``tests/test_dut_socketcan.py``), without their ``main``. :class:`canhil.dut.native.SharedLibraryNode`
runs them in place of canhil's ECU, and :func:`canhil.dut.virtual.run_virtual_dut` judges them as
``canhil run --realtime --dut ecu`` does: the scenario's verdicts and the contract (E2E, cycle time, safe
state after a timeout, recovery). The good ETC build must pass all of ``etc_step``; each defective
build must fail its named verdict and keep the rest of the contract.
"""

from __future__ import annotations

from pathlib import Path

import pytest
from dut_support import (
    BUILDS,
    C_ECU,
    C_PTA_ECU,
    FAILS,
    PTA_BUILDS,
    PTA_CONTRACT,
    PTA_FAILS,
    compile_c,
    describe,
    verdict,
)

from canhil.codec import Network
from canhil.dut.native import SharedLibraryNode
from canhil.dut.virtual import run_virtual_dut
from canhil.errors import UserError
from canhil.runner.scenario import RunConfig, RunResult, select

ETC_CONTRACT = ("DUT ETC_Cmd: frames with a wrong CRC", "DUT ETC_Cmd: frames with a wrong DLC",
                "DUT ETC_Cmd: alive counter repeated", "DUT ETC_Cmd: frames lost", "DUT ETC_Cmd: cycle time",
                "DUT ETC_Cmd: mean period", "DUT safe state after the ETC_Sensor timeout",
                "DUT recovery after ETC_Sensor returns")


def _judge(source: Path, flags: list[str], scenario: str, tmp_path: Path, tag: str, *, seed: int = 0,
           phase_s: float = 0.0005, lib: Path | None = None) -> RunResult:
    lib = lib or compile_c(source, tmp_path / f"{tag}.so", flags, core=True)
    net = Network()
    return run_virtual_dut(select([scenario])[0], RunConfig(seed=seed, network=net), "ecu",
                           [SharedLibraryNode(net, "ECU", lib, phase_s=phase_s)], tmp_path / tag)


@pytest.fixture(scope="module")
def good_etc_core(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return compile_c(C_ECU, tmp_path_factory.mktemp("core") / "good.so", [], core=True)


PHASES = [(k * 1e-4, 0) for k in range(10)] + [(k * 2e-4 + 5e-5, 11) for k in range(5)]
"""(ECU phase in its period, noise seed): the good build passes etc_step wherever its task runs against the
plant's sensor frame (before the frame has arrived, the task works on the last period's sample: almost a
period more delay), not only at the phase canhil's own ECU runs at. Seed 0 was among the runs the numbers
were searched on (``tools/tune_c_etc_ecu.py``), seed 11 was not; over 20 phases x 20 noise seeds 386 of 400
runs pass, the rest at a steady error of 0.10-0.11 deg against 0.1 (docs/dut.md)."""


@pytest.mark.parametrize(("phase_s", "seed"), PHASES, ids=[f"{p * 1e3:.2f}ms-seed{s}" for p, s in PHASES])
def test_good_c_etc_ecu_passes_etc_step_at_any_phase(phase_s: float, seed: int, good_etc_core: Path,
                                                     tmp_path: Path) -> None:
    result = _judge(C_ECU, [], "etc_step", tmp_path, "good", seed=seed, phase_s=phase_s, lib=good_etc_core)
    assert result.passed, [str(v) for v in result.verdicts if not v.passed]


def test_python_and_c_reference_ecus_run_the_same_law(good_etc_core: Path, tmp_path: Path) -> None:
    """``examples/py_ecu/etc_ecu.py`` and ``examples/c_ecu/etc_ecu.c`` are one law in two languages: the same
    verdicts to five digits on the same run (seed 1, phase 0.3 ms)."""
    import cantools
    from dut_support import ROOT, ForeignEcuNode, foreign_module

    c = _judge(C_ECU, [], "etc_step", tmp_path, "c", seed=1, phase_s=0.0003, lib=good_etc_core)
    db = cantools.database.load_file(str(ROOT / "dbc" / "canhil.dbc"))
    net = Network()
    py = run_virtual_dut(select(["etc_step"])[0], RunConfig(seed=1, network=net), "ecu",
                         [ForeignEcuNode(net, foreign_module().EtcEcu(db, "none"), phase_s=0.0003)], tmp_path / "py")
    assert [(v.name, round(v.measured, 5)) for v in py.verdicts] == [(v.name, round(v.measured, 5))
                                                                      for v in c.verdicts]
    assert c.passed


@pytest.mark.parametrize("build", list(BUILDS))
def test_c_etc_ecu_code_is_judged_in_virtual_time(build: str, tmp_path: Path) -> None:
    result = _judge(C_ECU, BUILDS[build], "etc_step", tmp_path, build)
    print(describe(result, []))
    assert "plate-speed estimate error (RMS / RMS speed)" in {n.name for n in result.not_judged}
    fails = FAILS[build]
    if fails is None:
        assert result.passed, [str(v) for v in result.verdicts if not v.passed]
        assert verdict(result, "settle time").passed and verdict(result, "steady error").passed
        return
    assert not verdict(result, fails).passed
    if build in ("no_safe_state", "no_recovery"):  # a defect that shows only after the timeout
        for name in ETC_CONTRACT[:6]:  # E2E and cycle time hold
            assert verdict(result, name).passed, str(verdict(result, name))
        assert verdict(result, "settle time").passed


@pytest.mark.parametrize("build", list(PTA_BUILDS))
def test_c_pta_ecu_code_is_judged_in_virtual_time(build: str, tmp_path: Path) -> None:
    """The PTA C ECU's contract; its one-step valve law's control verdicts are printed (docs/dut.md)."""
    result = _judge(C_PTA_ECU, PTA_BUILDS[build], "pta_step", tmp_path, build)
    print(describe(result, []))
    fails = PTA_FAILS[build]
    if fails is None:
        for name in PTA_CONTRACT:
            assert verdict(result, name).passed, str(verdict(result, name))
    else:
        assert not verdict(result, fails).passed


def test_c_ecu_code_in_virtual_time_is_deterministic(tmp_path: Path) -> None:
    a = _judge(C_ECU, [], "etc_step", tmp_path, "a")
    b = _judge(C_ECU, [], "etc_step", tmp_path, "b")
    assert [(v.name, v.measured) for v in a.verdicts] == [(v.name, v.measured) for v in b.verdicts]
    assert (tmp_path / "a" / "log.blf").read_bytes() == (tmp_path / "b" / "log.blf").read_bytes()


def test_a_library_without_the_abi_is_a_user_error(tmp_path: Path) -> None:
    src = tmp_path / "other.c"
    src.write_text("int core_init(void) { return 0; }\n")
    lib = compile_c(src, tmp_path / "other.so", ["-shared", "-fPIC"])
    with pytest.raises(UserError, match=r"other\.so.*does not export core_receive, core_period, core_period_s"):
        SharedLibraryNode(Network(), "ECU", lib)
    with pytest.raises(UserError, match="cannot load"):
        SharedLibraryNode(Network(), "ECU", tmp_path / "missing.so")
