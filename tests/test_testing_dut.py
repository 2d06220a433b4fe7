"""The pytest plugin with a device under test (``--canhil-dut ecu``): the example test file, unchanged,
judges the foreign python-can/cantools ECU (``examples/py_ecu/etc_ecu.py``) on udp_multicast; its
usage errors; the bounded wait for a DUT that is not there."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest
from dut_support import CONTRACT, MAX_TRIES, PY_ECU, first_scale

from conftest import RecordRealtime

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "test_my_throttle.py"
SELECT = "step_settles or ramp"
"""The example's tests that judge only frames the bench and the ECU's command carry (the third waits for
``ECU_Status`` frames, which the foreign ECU does not send, and asserts they came)."""
GROUP = "239.74.163.2"
SAFE_STATE = "verdict:DUT safe state after the ETC_Sensor timeout"
BAD_CRC = "verdict:DUT ETC_Cmd: frames with a wrong CRC"


def _pytest(args: list[str], cwd: Path, timeout: float = 900) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-q", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)


def _properties(junit: Path) -> dict[str, dict[str, str]]:
    out: dict[str, dict[str, str]] = {}
    for case in ET.parse(junit).getroot().iter("testcase"):
        out[case.get("name", "")] = {p.get("name", ""): p.get("value", "") for p in case.iter("property")}
    return out


def _example_against_the_ecu(defect: str, port: int, scale: float,
                             out: Path) -> tuple[subprocess.CompletedProcess[str], str, dict[str, dict[str, str]]]:
    """The example's selected tests against the foreign ECU (``--defect defect``), both at ``scale``."""
    ecu = subprocess.Popen([sys.executable, str(PY_ECU), "--interface", "udp_multicast", "--channel", GROUP,
                            "--bus-option", f"port={port}", "--time-scale", repr(float(scale)), "--defect", defect],
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    junit = out / "junit.xml"
    try:
        proc = _pytest([str(EXAMPLE), "-k", SELECT, "--canhil-clock", "real", "--canhil-interface", "udp_multicast",
                        "--canhil-channel", GROUP, "--canhil-bus-option", f"port={port}", "--canhil-time-scale",
                        str(scale), "--canhil-dut", "ecu", "--canhil-dut-wait", "60", f"--junitxml={junit}",
                        f"--canhil-out={out}"], ROOT, timeout=1200)
    finally:
        ecu.terminate()
        try:
            _, ecu_err = ecu.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            ecu.kill()
            _, ecu_err = ecu.communicate()
    return proc, ecu_err, _properties(junit) if junit.exists() else {}


@pytest.mark.parametrize(("args", "words"), [
    (["--canhil-dut", "ecu"], "add --canhil-clock real"),
    (["--canhil-dut", "ecu", "--canhil-clock", "real", "--canhil-time-scale", "auto"],
     "--canhil-time-scale auto cannot be used"),
    (["--canhil-dut", "plant", "--canhil-clock", "real", "--canhil-dut-wait", "0"], "--canhil-dut-wait S"),
])
def test_canhil_dut_usage_errors(args: list[str], words: str, tmp_path: Path) -> None:
    proc = _pytest([str(EXAMPLE), *args], tmp_path)
    assert proc.returncode == 4, proc.stdout + proc.stderr  # pytest's usage error
    assert words in proc.stderr


def test_a_dut_that_is_not_there_is_waited_for_then_named(tmp_path: Path) -> None:
    port = 45000 + os.getpid() % 1000
    proc = _pytest([str(EXAMPLE), "-k", "step_settles", "--canhil-clock", "real", "--canhil-interface",
                    "udp_multicast", "--canhil-channel", GROUP, "--canhil-bus-option", f"port={port}",
                    "--canhil-dut", "ecu", "--canhil-dut-wait", "0.5"], ROOT, timeout=300)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "the ECU under test did not appear on udp_multicast" in proc.stdout
    assert "ETC_Cmd (0x" in proc.stdout and "within 0.5 s" in proc.stdout


@pytest.mark.realtime
@pytest.mark.parametrize(("defect", "fails"), [("none", None), ("no-safe-state", SAFE_STATE), ("bad-crc", BAD_CRC)])
def test_the_example_judges_a_foreign_ecu_unchanged(defect: str, fails: str | None, tmp_path: Path,
                                                    record_realtime: RecordRealtime) -> None:
    """``pytest examples/test_my_throttle.py --canhil-clock real --canhil-dut ecu`` against the python-can ECU."""
    port = 44000 + (os.getpid() * 7 + len(defect)) % 1000
    scale, why = first_scale("etc_step")
    # the good ECU on a schedule not held is tried once more at twice the scale (reported, as every
    # real-time test's slower retry); a defect's verdict does not depend on timing: one try
    tries = 1 if fails is not None else MAX_TRIES
    decisions = [why]
    for k in range(tries):
        out = tmp_path / f"x{scale:g}"
        proc, ecu_err, props = _example_against_the_ecu(defect, port, scale, out)
        for name, p in props.items():
            print(name, json.dumps(p, indent=1))
        assert set(props) == {"test_step_settles_and_holds", "test_ramp_is_tracked"}, proc.stdout[-6000:]
        held = [p.get("schedule_held") == "1.0" for p in props.values()]
        notes = [f.read_text().strip() for f in sorted(out.glob("*/realtime-time-scale.txt"))]
        decisions += notes
        if proc.returncode == 0 or all(held) or k == tries - 1:
            break
        decisions.append(f"x{scale:g}: failed on a schedule not held: time scale {2 * scale:g}")
        scale *= 2
    print("\n".join(decisions))
    output = proc.stdout[-6000:] + proc.stderr[-2000:] + ecu_err[-1000:]
    record_realtime(float(scale), runs=k + 1, held=all(held), notes=decisions)
    if fails is None and proc.returncode != 0 and not all(held):
        pytest.skip(f"schedule not held at x{scale:g} (tries: {' | '.join(decisions)}): {output[-1500:]}")
    for name, p in props.items():
        assert float(p["time_scale"]) == float(scale)
        report = json.loads(next(out.glob(f"*{name}/report.json")).read_text())
        assert report["dut"] == "ecu"
        run = report["runs"][0]
        # the foreign ECU sends ETC_Cmd only: what needs its other frames is reported as not judged, not passed
        not_judged = {n["name"]: n["reason"] for n in run["not_judged"]}
        assert any("ECU_Status" in r or "ECU_Estimates" in r for r in not_judged.values()), not_judged
        assert not any(v["name"] in not_judged for v in run["verdicts"])
        if name == "test_step_settles_and_holds" and fails is None:  # a defect fails an earlier expectation
            assert "ECU in closed loop" in not_judged
            assert "not_judged:ECU in closed loop" in p
        if fails is None:
            for start in CONTRACT:
                hits = [v for k, v in p.items() if k.startswith(f"verdict:{start}")]
                assert len(hits) == 1 and hits[0].endswith(" PASS"), (start, p)
        else:
            hits = [v for k, v in p.items() if k.startswith(fails)]
            assert len(hits) == 1 and hits[0].endswith(" FAIL"), (fails, p)
    if fails is not None:
        assert proc.returncode == 1, output
        return
    assert proc.returncode == 0, output
