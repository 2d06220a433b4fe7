"""The command line: entry point, errors, run reports."""

from __future__ import annotations

import json
import subprocess
import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import pytest

from canhil.cli import main


def test_help_lists_the_commands(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for cmd in ("run", "scenarios", "test", "vcan"):
        assert cmd in out


def test_no_command_prints_help_and_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main([]) == 2
    assert "usage: canhil" in capsys.readouterr().out


def test_user_error_is_one_line_without_traceback(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["run", "no_such_scenario"]) == 2
    err = capsys.readouterr().err
    assert err.strip() == "error: unknown scenario no_such_scenario; `canhil scenarios` lists them"
    assert "Traceback" not in err


def test_debug_shows_the_traceback() -> None:
    proc = subprocess.run([sys.executable, "-m", "canhil.cli", "--debug", "run", "--faults", "explode:p=1"],
                          capture_output=True, text=True)
    assert proc.returncode == 2
    assert "Traceback" in proc.stderr and "error: fault spec: unknown fault 'explode'" in proc.stderr


def test_run_writes_log_report_junit_and_index(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    junit = tmp_path / "junit.xml"
    assert main(["run", "bus_timing", "--out", str(tmp_path), "--junit", str(junit)]) == 0
    out = capsys.readouterr().out
    assert "bus_timing  PASS" in out and "1 passed, 0 failed" in out
    report = json.loads((tmp_path / "bus_timing" / "report.json").read_text())
    assert report["runs"][0]["passed"] is True
    assert (tmp_path / "bus_timing" / "log.blf").stat().st_size > 1000
    suite = ET.parse(junit).getroot()
    assert suite.get("tests") == "1" and suite.get("failures") == "0"
    assert "bus_timing" in (tmp_path / "index.html").read_text()


def test_failing_verdict_exits_1(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["run", "bus_timing", "--out", str(tmp_path), "--faults", "corrupt:id=ETC_Cmd,p=0.5"])
    out = capsys.readouterr().out
    assert code == 1
    assert "bus_timing: FAIL counter/CRC/DLC errors" in out


def test_scenarios_lists_descriptions(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["scenarios"]) == 0
    assert "bus_timing" in capsys.readouterr().out


def test_node_time_scale_comes_from_the_option_or_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    import argparse

    from canhil.cli.common import TIME_SCALE_ENV, time_scale
    from canhil.errors import UserError

    monkeypatch.delenv(TIME_SCALE_ENV, raising=False)
    assert time_scale(argparse.Namespace(time_scale=None)) == 1.0
    assert time_scale(argparse.Namespace(time_scale=4.0)) == 4.0
    monkeypatch.setenv(TIME_SCALE_ENV, "8")
    assert time_scale(argparse.Namespace(time_scale=None)) == 8.0
    assert time_scale(argparse.Namespace(time_scale=2.0)) == 2.0  # the option wins
    monkeypatch.setenv(TIME_SCALE_ENV, "fast")
    with pytest.raises(UserError, match=TIME_SCALE_ENV):
        time_scale(argparse.Namespace(time_scale=None))
    with pytest.raises(UserError, match="--time-scale must be >= 1"):
        time_scale(argparse.Namespace(time_scale=0.5))


def test_run_time_scale_rejects_below_one(capsys: pytest.CaptureFixture[str]) -> None:
    with pytest.raises(SystemExit) as exc:
        main(["run", "etc_step", "--realtime", "--time-scale", "0.5"])
    assert exc.value.code == 2
    assert "expected a number >= 1 or 'auto'" in capsys.readouterr().err
