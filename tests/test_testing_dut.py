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
from dut_support import CONTRACT, PY_ECU, first_scale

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
    ecu = subprocess.Popen([sys.executable, str(PY_ECU), "--interface", "udp_multicast", "--channel", GROUP,
                            "--bus-option", f"port={port}", "--time-scale", repr(float(scale)), "--defect", defect],
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    junit = tmp_path / "junit.xml"
    try:
        proc = _pytest([str(EXAMPLE), "-k", SELECT, "--canhil-clock", "real", "--canhil-interface", "udp_multicast",
                        "--canhil-channel", GROUP, "--canhil-bus-option", f"port={port}", "--canhil-time-scale",
                        str(scale), "--canhil-dut", "ecu", "--canhil-dut-wait", "60", f"--junitxml={junit}",
                        f"--canhil-out={tmp_path / 'out'}"], ROOT, timeout=1200)
    finally:
        ecu.terminate()
        try:
            _, ecu_err = ecu.communicate(timeout=10)
        except subprocess.TimeoutExpired:
            ecu.kill()
            _, ecu_err = ecu.communicate()
    output = proc.stdout[-6000:] + proc.stderr[-2000:] + ecu_err[-1000:]
    props = _properties(junit)
    print(why)
    for name, p in props.items():
        print(name, json.dumps(p, indent=1))
    assert set(props) == {"test_step_settles_and_holds", "test_ramp_is_tracked"}, output
    held = [p.get("schedule_held") == "1.0" for p in props.values()]
    notes = [f.read_text().strip() for f in sorted((tmp_path / "out").glob("*/realtime-time-scale.txt"))]
    print("\n".join(notes))
    record_realtime(float(scale), held=all(held), notes=[why, *notes])
    for name, p in props.items():
        assert float(p["time_scale"]) == float(scale)
        report = json.loads(next((tmp_path / "out").glob(f"*{name}/report.json")).read_text())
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
    if proc.returncode != 0 and not all(held):
        pytest.skip(f"schedule not held at x{scale} (the contract verdicts passed): {output[-1500:]}")
    assert proc.returncode == 0, output
