"""What the device-under-test tests share: the foreign ECUs, and a real-time run against one.

The foreign ECUs (``examples/py_ecu/etc_ecu.py``, ``examples/c_ecu/etc_ecu.c``) are separate programs;
:func:`run_against_dut` starts one at a time scale, runs ``canhil.runner.rtrun.run_realtime`` with
``dut="ecu"`` at the same scale, and stops it.

- A try that failed a verdict while the bench's processes did not hold their schedule
  (:func:`canhil.runner.rtrun.kept_up`), or while the DUT missed its own cycle (the DUT's cycle-time
  verdict; no defect under test is about timing), is repeated at twice the scale, with the DUT restarted
  at that scale too, up to ``max_tries`` tries and ``canhil.runner.rtrun.MAX_TIME_SCALE``.
- With ``rerun_failed`` (a good DUT), a try that held its schedule and still failed a verdict is run once
  more at the same scale. The reference ECUs' law passes 386 of 400 virtual-time runs of ``etc_step`` over
  ECU phases and noise seeds (docs/dut.md); a real-time run's phase and noise are whatever they are.
- Every try is returned for the test's report (``record_realtime``, whose summary counts the slower
  retries and the reruns): none is silent.
"""

from __future__ import annotations

import importlib.util
import subprocess
from collections.abc import Callable
from pathlib import Path
from types import ModuleType
from typing import Any

import pytest

from canhil.node import Frame, Node
from canhil.runner.rtrun import MAX_TIME_SCALE, choose_time_scale, kept_up, run_realtime, task_periods_ns
from canhil.runner.scenario import RunConfig, RunResult, select

ROOT = Path(__file__).resolve().parents[1]
PY_ECU = ROOT / "examples" / "py_ecu" / "etc_ecu.py"
C_ECU = ROOT / "examples" / "c_ecu" / "etc_ecu.c"
C_PTA_ECU = ROOT / "examples" / "c_ecu" / "pta_ecu.c"
DUT_WAIT_S = 120.0
"""Generous: the DUT's own start-up (Python importing cantools; minutes in the emulated VM)."""
MAX_TRIES = 2
"""Tries of a good DUT on the host (the first at the ``auto`` scale, then doubled)."""
VM_MAX_TRIES = 4
"""In the emulated VM: the guest's ``auto`` choice is optimistic (its timer probe runs alone; three processes
and the DUT then share two emulated CPUs), so a good DUT gets up to x8 -> x16 -> x32 (a measured run: x8 and x16
skipped 144 and 60 of 1500 plant activations)."""

BUILDS = {"good": [], "no_safe_state": ["-DDEFECT_NO_SAFE_STATE"], "bad_crc": ["-DDEFECT_BAD_CRC"],
          "no_recovery": ["-DDEFECT_NO_RECOVERY"], "repeat_counter": ["-DDEFECT_REPEAT_COUNTER"]}
"""The C ETC ECU's builds: ``cc`` flags of each (compile-time defects)."""
FAILS = {"good": None, "no_safe_state": "DUT safe state after the ETC_Sensor timeout",
         "bad_crc": "DUT ETC_Cmd: frames with a wrong CRC", "no_recovery": "DUT recovery after ETC_Sensor returns",
         "repeat_counter": "DUT ETC_Cmd: alive counter repeated"}
"""The named verdict each build must fail (None: the good build)."""
PTA_BUILDS = {"good": [], "no_safe_state": ["-DDEFECT_NO_SAFE_STATE"], "no_recovery": ["-DDEFECT_NO_RECOVERY"],
              "repeat_counter": ["-DDEFECT_REPEAT_COUNTER"]}
PTA_FAILS = {"good": None, "no_safe_state": "DUT safe state after the PTA_Sensor timeout",
             "no_recovery": "DUT recovery after PTA_Sensor returns",
             "repeat_counter": "DUT PTA_ValveCmd: alive counter repeated"}
PTA_CONTRACT = ("DUT PTA_ValveCmd: frames with a wrong CRC", "DUT PTA_ValveCmd: frames with a wrong DLC",
                "DUT PTA_ValveCmd: alive counter repeated", "DUT PTA_ValveCmd: frames lost",
                "DUT PTA_ValveCmd: cycle time", "DUT PTA_ValveCmd: mean period",
                "DUT safe state after the PTA_Sensor timeout", "DUT recovery after PTA_Sensor returns")
"""Every contract verdict of the PTA ECU (the 10 ms cycle holds at the chosen scale)."""


def compile_c(source: Path, out: Path, flags: list[str], *, core: bool = False) -> Path:
    """``cc -O2 -std=c11 -Wall -Wextra -Werror`` of a C ECU: the SocketCAN program, or with ``core`` the
    shared library of its logic for virtual time (``-DCANHIL_CORE -shared -fPIC``, :mod:`canhil.dut.native`);
    skipped with the reason where there is no C compiler."""
    import shutil

    cc = shutil.which("cc")
    if cc is None:
        pytest.skip("no C compiler (cc) on this host")
    extra = ["-DCANHIL_CORE", "-shared", "-fPIC"] if core else []
    subprocess.run([cc, "-O2", "-std=c11", "-Wall", "-Wextra", "-Werror", *flags, *extra, "-o", str(out),
                    str(source), "-lm"], check=True, capture_output=True, text=True)
    return out


def foreign_module() -> ModuleType:
    """``examples/py_ecu/etc_ecu.py`` as a module (its logic, for virtual time)."""
    spec = importlib.util.spec_from_file_location("foreign_etc_ecu", PY_ECU)
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class ForeignEcuNode(Node):
    """The foreign ECU's logic (:class:`examples.py_ecu.etc_ecu.EtcEcu`) as a node: it sees raw frames and
    sends the bytes it made itself (its own counter and CRC), every 1 ms."""

    def __init__(self, network: Any, ecu: Any, *, phase_s: float = 0.0005) -> None:
        super().__init__(network, "ECU")
        self.ecu = ecu
        self.on_any(self._receive)
        self.every(0.001, self._tick, phase_s=phase_s, name="foreign_etc")

    def _receive(self, t_ns: int, frame: Frame) -> None:
        self.ecu.receive(t_ns * 1e-9, frame.arbitration_id, frame.data)

    def _tick(self, t_ns: int) -> None:
        self.send_frame(Frame(self.ecu.cmd.frame_id, self.ecu.frame(t_ns * 1e-9), sender="ECU"))


def first_scale(scenario: str) -> tuple[int, str]:
    """The bench's ``--time-scale auto`` choice for ``scenario`` (measured now)."""
    sc = select([scenario])[0]
    return choose_time_scale(sc, sc.config_for(RunConfig(realtime=True)), None)


def _dut_late(result: RunResult) -> bool:
    return any(v.name.startswith("DUT ") and "cycle time" in v.name and not v.passed for v in result.verdicts)


def run_against_dut(start: Callable[[float], subprocess.Popen[bytes]], scenario: str, out: Path, *,
                    interface: str, channel: str | None, bus_options: tuple[str, ...] = (),
                    scale: float, role: str = "ecu", retry: bool = True, rerun_failed: bool = False,
                    max_tries: int = MAX_TRIES) -> tuple[RunResult, list[dict[str, Any]]]:
    """Run ``scenario`` against the DUT ``start(scale)`` launches (as ``role``); see the module docstring.
    ``retry=False``: one try only (a defect whose verdict does not depend on timing); ``max_tries``: how
    many doublings of the scale a good DUT gets (the emulated VM starts at x8 and may need x32);
    ``rerun_failed``: one rerun at the same scale of a try that held its schedule and failed a verdict."""
    sc = select([scenario])[0]
    config = RunConfig(seed=0)
    periods = task_periods_ns(sc, sc.config_for(RunConfig(realtime=True)))
    tries: list[dict[str, Any]] = []

    def one(scale: float, rerun: bool) -> tuple[RunResult, bool]:
        proc = start(scale)
        name = f"x{scale:g}" + ("-rerun" if rerun else "")
        try:
            result, timing = run_realtime(sc, config, out / name, interface=interface, channel=channel,
                                          bus_options=bus_options, time_scale=scale, dut=role,
                                          dut_wait_s=DUT_WAIT_S, plot=False)
        finally:
            proc.terminate()
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait()
        held, worst = kept_up(timing, periods)
        late = _dut_late(result)
        tries.append({"time_scale": scale, "passed": result.passed, "bench_kept_up": held, "worst": worst,
                      "dut_cycle_late": late, "rerun": rerun,
                      "failed": [str(v) for v in result.verdicts if not v.passed]})
        return result, held and not late

    while True:
        result, on_time = one(scale, False)
        # every verdict passed on a schedule worse than the keep-up rule: nothing a slower try could change
        if on_time or result.passed or not retry or len(tries) >= max_tries or scale >= MAX_TIME_SCALE:
            break
        scale *= 2
    if rerun_failed and on_time and not result.passed:
        result, on_time = one(scale, True)
    result.metrics["time_scale_runs"] = float(len(tries) - reruns(tries))
    result.metrics["schedule_held"] = 1.0 if tries[-1]["bench_kept_up"] else 0.0
    return result, tries


CONTRACT = ("DUT ETC_Cmd: frames with a wrong CRC", "DUT ETC_Cmd: frames with a wrong DLC",
            "DUT ETC_Cmd: alive counter repeated", "DUT ETC_Cmd: frames lost", "DUT safe state after the ETC_Sensor",
            "DUT recovery after ETC_Sensor")
"""The contract verdicts a good ECU passes even on a schedule not held (E2E; safe state and recovery: limits
of several ms of scenario time, generous in slow motion)."""


def reruns(tries: list[dict[str, Any]]) -> int:
    """How many of ``tries`` were reruns at the same scale after a failed verdict (for ``record_realtime``)."""
    return sum(1 for t in tries if t.get("rerun"))


def assert_good(result: RunResult, tries: list[dict[str, Any]]) -> None:
    """A good DUT: its contract verdicts pass (CRC, counter, cycle, safe state, recovery), whatever the machine
    did; if the last try held its schedule (bench and DUT), every verdict passes, the scenario's control
    verdicts (settle, overshoot, steady error, ripple) included: the reference ECUs' law holds ``etc_step`` on
    its default vehicle at any ECU phase (docs/dut.md). A schedule not held is a skip with the reason (the
    machine, not the DUT: as ``hil_tests/test_socketcan.py`` does at the largest time scale), unless every
    verdict passed on it anyway: then it is a pass, and the test log says the schedule was not held (the VM
    tier's x32 run: 2 of 1500 plant activations skipped, p99 lateness 0.36 periods, nothing failed)."""
    for name in CONTRACT:
        assert verdict(result, name).passed, str(verdict(result, name))
    failed = [str(v) for v in result.verdicts if not v.passed]
    for t in tries[:-1]:
        if t.get("failed"):
            print(f"try at x{t['time_scale']:g}{' (rerun)' if t.get('rerun') else ''} failed: "
                  + "; ".join(t["failed"]))
    last = tries[-1]
    held = last["bench_kept_up"] and not last["dut_cycle_late"]
    if not held and not failed:  # every verdict passed on a schedule worse than the keep-up rule's: a pass
        print(f"every verdict passed at x{last['time_scale']:g} although the schedule was not held "
              f"(bench: {last['worst']}; DUT cycle late: {last['dut_cycle_late']})")
    elif not held:
        pytest.skip(f"schedule not held at x{last['time_scale']:g} (bench: {last['worst']}; DUT cycle late: "
                    f"{last['dut_cycle_late']}); failed on it: {'; '.join(failed) or 'nothing'}")
    assert not failed, failed


def verdict(result: RunResult, start: str) -> Any:
    """The verdict whose name starts with ``start`` (exactly one)."""
    found = [v for v in result.verdicts if v.name.startswith(start)]
    assert len(found) == 1, (start, [v.name for v in result.verdicts])
    return found[0]


def describe(result: RunResult, tries: list[dict[str, Any]]) -> str:
    """What a run measured, for the test log (``-rP``)."""
    lines = [f"{result.scenario} against the DUT: {'PASS' if result.passed else 'FAIL'}; tries {tries}"]
    lines += [("  PASS " if v.passed else "  FAIL ") + str(v) for v in result.verdicts]
    lines += [f"  NOT JUDGED {n.name} ({n.reason})" for n in result.not_judged]
    return "\n".join(lines)
