"""The pytest plugin: the hil fixture, its JUnit properties and report.json, in a pytest of its own;
the example test in virtual time and, unchanged, in real time on udp_multicast."""

from __future__ import annotations

import json
import re
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from conftest import RecordRealtime

ROOT = Path(__file__).resolve().parent.parent
EXAMPLE = ROOT / "examples" / "test_my_throttle.py"


def _pytest(args: list[str], cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess[str]:
    return subprocess.run([sys.executable, "-m", "pytest", "-p", "no:cacheprovider", "-q", *args], cwd=cwd,
                          capture_output=True, text=True, timeout=timeout)


def _properties(junit: Path) -> dict[str, dict[str, str]]:
    out: dict[str, dict[str, str]] = {}
    for case in ET.parse(junit).getroot().iter("testcase"):
        out[case.get("name", "")] = {p.get("name", ""): p.get("value", "") for p in case.iter("property")}
    return out


def test_the_example_runs_in_virtual_time(tmp_path: Path) -> None:
    junit = tmp_path / "junit.xml"
    proc = _pytest([str(EXAMPLE), f"--junitxml={junit}", f"--canhil-out={tmp_path / 'out'}"], ROOT)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    props = _properties(junit)
    assert set(props) == {"test_step_settles_and_holds", "test_ramp_is_tracked", "test_sensor_dropout_falls_back"}
    for name, verdicts in props.items():
        judged = {k: v for k, v in verdicts.items() if k.startswith("verdict:")}
        assert judged and all(v.endswith(" PASS") for v in judged.values()), (name, verdicts)
        report = json.loads(next((tmp_path / "out").glob(f"*{name}/report.json")).read_text())
        run = report["runs"][0]
        assert run["passed"] and report["clock"] == "virtual"
        assert [f"verdict:{v['name']}" for v in run["verdicts"]] == list(judged)
        assert Path(run["log"]).exists()


def test_the_examples_of_writing_tests_md_pass(tmp_path: Path) -> None:
    """Every ``python`` block of docs/writing-tests.md, as one test file."""
    text = (ROOT / "docs" / "writing-tests.md").read_text()
    blocks = re.findall(r"```python\n(.*?)```", text, flags=re.S)
    assert len(blocks) >= 4
    (tmp_path / "test_doc_examples.py").write_text("\n\n".join(blocks))
    junit = tmp_path / "junit.xml"
    proc = _pytest([f"--junitxml={junit}", "-o", "junit_family=xunit1", "-W", "error"], tmp_path)
    assert proc.returncode == 0, proc.stdout + proc.stderr
    assert len(_properties(junit)) == len(re.findall(r"^def test_", "\n".join(blocks), flags=re.M))


USER_TEST = '''
def test_too_fast(hil):
    bench = hil.bench("etc")
    step = bench.set("Driver_Cmd.ThrottleSetpoint", 80.0)
    bench.run(0.3)
    bench.expect("Plant_TruthThrottle.PlateAngle", within=(80.0, 0.5), after=0.01, since=step)


def test_never_there(hil):
    bench = hil.bench("etc")
    bench.set("Driver_Cmd.ThrottleSetpoint", 30.0)
    bench.wait_until("ETC_Sensor.ThrottlePosition", above=70.0, timeout=0.1)
    bench.run(0.1)
    assert bench.log.duration > 0.19


def test_mistake(hil):
    bench = hil.bench("etc")
    bench.wait_until("ETC_Sensor.ThrottlePosition", above=70.0, timeout=0.1)
    bench.set("Driver_Cmd.Setpoint", 30.0)
'''


def test_failed_verdicts_fail_the_test_with_their_numbers(tmp_path: Path) -> None:
    (tmp_path / "test_user.py").write_text(USER_TEST)
    junit = tmp_path / "junit.xml"
    proc = _pytest([f"--junitxml={junit}", "-o", "junit_family=xunit1", f"--canhil-out={tmp_path / 'out'}"],
                   tmp_path)
    assert proc.returncode == 1, proc.stdout + proc.stderr
    assert "FAIL Plant_TruthThrottle.PlateAngle in [79.5, 80.5] from 0.01 s after set " in proc.stdout
    assert "failed verdicts: wait until ETC_Sensor.ThrottlePosition >= 70 = inf s (<= 0.1)" in proc.stdout
    # a test that failed before its bench ran: one failure (the mistake), its bench not run at teardown
    assert "Driver_Cmd has no signal 'Setpoint'" in proc.stdout
    assert proc.stdout.strip().splitlines()[-1].startswith("2 failed, 1 passed, 1 error")
    mistake = json.loads(next((tmp_path / "out").glob("*test_mistake/report.json")).read_text())
    assert mistake["runs"][0]["verdicts"] == [] and not Path(mistake["runs"][0]["log"]).exists()
    props = _properties(junit)
    fast = props["test_too_fast"]
    (value,) = [v for k, v in fast.items() if k.startswith("verdict:")]
    assert value.endswith(" FAIL") and "<= 0.5 deg" in value
    report = json.loads(next((tmp_path / "out").glob("*test_never_there/report.json")).read_text())
    wait = report["runs"][0]["verdicts"][0]
    assert (wait["passed"], wait["limit"], wait["unit"]) == (False, 0.1, "s")


@pytest.mark.realtime
def test_the_example_runs_unchanged_in_real_time(tmp_path: Path, record_realtime: RecordRealtime) -> None:
    junit = tmp_path / "junit.xml"
    proc = _pytest([str(EXAMPLE), "--canhil-clock", "real", "--canhil-interface", "udp_multicast",
                    "--canhil-time-scale", "auto", f"--junitxml={junit}", f"--canhil-out={tmp_path / 'out'}"],
                   ROOT, timeout=1800)
    props = _properties(junit) if junit.exists() else {}
    scales = [float(p["time_scale"]) for p in props.values() if "time_scale" in p]
    runs = [int(float(p["time_scale_runs"])) for p in props.values() if "time_scale_runs" in p]
    held = [float(p["schedule_held"]) == 1.0 for p in props.values() if "schedule_held" in p]
    notes = [f.read_text().strip() for f in sorted((tmp_path / "out").glob("*/realtime-time-scale.txt"))]
    if scales:
        record_realtime(max(scales), runs=max(runs, default=1), held=all(held), notes=notes)
    assert proc.returncode == 0, proc.stdout[-4000:] + proc.stderr[-2000:] + "\n".join(notes)
    assert len(props) == 3 and all(p.get("canhil_clock") == "real" for p in props.values())
    for name in props:
        report = json.loads(next((tmp_path / "out").glob(f"*{name}/report.json")).read_text())
        assert report["clock"] == "real" and report["runs"][0]["passed"]
        assert report["runs"][0]["metrics"]["time_scale"] >= 1
