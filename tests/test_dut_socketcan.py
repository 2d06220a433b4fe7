"""The C reference ECUs (``examples/c_ecu/etc_ecu.c``, ``examples/c_ecu/pta_ecu.c``, raw SocketCAN, no canhil
code) as the device under test.

Built here with the system C compiler (``cc``), good and with compile-time defects; each build runs
as its own process on ``vcan0`` while ``canhil run etc_step --realtime --dut ecu --interface
socketcan --channel vcan0`` (the same code path, :func:`canhil.runner.rtrun.run_realtime` with
``dut="ecu"``) starts the plant and the tester only and judges it. The time scale is the bench's
``--time-scale auto`` choice, measured now (:func:`canhil.runner.rtrun.choose_time_scale`; 16-32 in the
emulated VM); the ECU gets the same ``--time-scale``, and the test reports it. The good build may
be tried again at twice the scale, and run once more at the same scale after a failed verdict on a held
schedule, reported (``tests/dut_support.py``); it must then pass every verdict of ``etc_step``, its law's
control verdicts included. A defective build is tried once (its named verdict does not depend on timing).

The PTA ECU runs ``pta_step`` the same way. Its 10 ms loop needs far less slow motion than the 1 ms
throttle loop: the bench's ``auto`` choice for ``pta_step`` is measured now too. Its good build must
pass every contract verdict (E2E, cycle time, VENT after the PTA_Sensor timeout, recovery); the
scenario's own verdicts (settle time, overshoot, valve switching) judge its simple one-step valve law,
are reported and not asserted: the law is a reference for the contract, not a tuned controller
(docs/dut.md says what it measured).
"""

from __future__ import annotations

import shutil
import subprocess
from collections.abc import Callable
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
    VM_MAX_TRIES,
    assert_good,
    describe,
    first_scale,
    reruns,
    run_against_dut,
    verdict,
)

from hil_tests.socketcan_support import require_vcan, unavailable

VM_BUILDS = ("good", "no_safe_state", "bad_crc")
"""The ETC builds the VM tier judges (each run takes minutes there; every build is judged in virtual time by
``tests/test_dut_native.py``)."""


@pytest.fixture(scope="module")
def vcan0() -> str:
    return require_vcan()


@pytest.fixture(scope="module")
def c_ecus(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """Every build of the C ECU, compiled with ``cc -O2 -Wall -Wextra -Werror``."""
    cc = shutil.which("cc")
    if cc is None:
        unavailable("no C compiler (cc) on this host")
    assert cc is not None
    out = tmp_path_factory.mktemp("c_ecu")
    binaries = {}
    for prefix, source, builds in (("etc", C_ECU, BUILDS), ("pta", C_PTA_ECU, PTA_BUILDS)):
        for name, flags in builds.items():
            binary = out / f"{prefix}_ecu_{name}"
            subprocess.run([cc, "-O2", "-std=c11", "-Wall", "-Wextra", "-Werror", *flags, "-o", str(binary),
                            str(source), "-lm"], check=True, capture_output=True, text=True)
            binaries[name if prefix == "etc" else f"pta_{name}"] = binary
    return binaries


def test_c_ecu_builds_with_the_system_compiler(c_ecus: dict[str, Path]) -> None:
    """Compiling needs no SocketCAN: every build is there and says its defects."""
    for name, binary in c_ecus.items():
        proc = subprocess.run([str(binary), "--bogus"], capture_output=True, text=True)
        assert proc.returncode == 2 and "usage" in proc.stderr, name


@pytest.mark.socketcan
@pytest.mark.realtime
@pytest.mark.parametrize("build", VM_BUILDS)
def test_c_ecu_is_judged_on_vcan0(build: str, vcan0: str, c_ecus: dict[str, Path], tmp_path: Path,
                                  record_realtime: Callable[..., None]) -> None:
    scale, why = first_scale("etc_step")

    def start(k: float) -> subprocess.Popen[bytes]:
        return subprocess.Popen([str(c_ecus[build]), "--interface", vcan0, "--time-scale", repr(k)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    result, tries = run_against_dut(start, "etc_step", tmp_path, interface="socketcan", channel=vcan0,
                                    scale=float(scale), retry=FAILS[build] is None,
                                    rerun_failed=FAILS[build] is None, max_tries=VM_MAX_TRIES)
    print(f"C ECU build {build}: {why}")
    print(describe(result, tries))
    record_realtime(result.metrics["time_scale"], int(result.metrics["time_scale_runs"]),
                    bool(result.metrics["schedule_held"]), [why, *(str(t) for t in tries)], reruns=reruns(tries))
    assert "plate-speed estimate error (RMS / RMS speed)" in {n.name for n in result.not_judged}
    fails = FAILS[build]
    if fails is None:
        assert_good(result, tries)
    else:
        assert not verdict(result, fails).passed


@pytest.mark.socketcan
@pytest.mark.realtime
@pytest.mark.parametrize("build", list(PTA_BUILDS))
def test_pta_c_ecu_is_judged_on_vcan0(build: str, vcan0: str, c_ecus: dict[str, Path], tmp_path: Path,
                                      record_realtime: Callable[..., None]) -> None:
    """``canhil run pta_step --realtime --dut ecu --interface socketcan --channel vcan0`` judges the PTA C ECU."""
    scale, why = first_scale("pta_step")

    def start(k: float) -> subprocess.Popen[bytes]:
        return subprocess.Popen([str(c_ecus[f"pta_{build}"]), "--interface", vcan0, "--time-scale", repr(k)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    result, tries = run_against_dut(start, "pta_step", tmp_path, interface="socketcan", channel=vcan0,
                                    scale=float(scale), retry=PTA_FAILS[build] is None, max_tries=VM_MAX_TRIES)
    print(f"PTA C ECU build {build}: {why}")
    print(describe(result, tries))
    record_realtime(result.metrics["time_scale"], int(result.metrics["time_scale_runs"]),
                    bool(result.metrics["schedule_held"]), [why, *(str(t) for t in tries)], reruns=reruns(tries))
    assert "DUT ECU_Status: E2E and cycle time" in {n.name for n in result.not_judged}
    fails = PTA_FAILS[build]
    if fails is not None:
        assert not verdict(result, fails).passed
        return
    last = tries[-1]
    late = [str(verdict(result, name)) for name in PTA_CONTRACT[4:6] if not verdict(result, name).passed]
    if late and not last["bench_kept_up"]:
        pytest.skip(f"schedule not held at x{last['time_scale']:g} (bench: {last['worst']}): {'; '.join(late)}")
    for name in PTA_CONTRACT:
        assert verdict(result, name).passed, str(verdict(result, name))
