"""``canhil run --vehicle``: the vehicle reaches the plant, the table, ``report.json``, JUnit, sweeps and the
real-time role processes."""

from __future__ import annotations

import csv
import json
import xml.etree.ElementTree as ET
from pathlib import Path
from typing import Any

import pytest

from canhil.campaign.box import resolve_vehicle
from canhil.cli import main
from canhil.runner import rtrun
from canhil.runner.scenario import RunConfig, load_scenarios


def test_run_vehicle_reaches_report_junit_and_table(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    junit = tmp_path / "j.xml"
    code = main(["run", "traction_wet", "bus_timing", "--controller", "smc", "--out", str(tmp_path / "a"),
                 "--junit", str(junit), "--vehicle", "default,wheel_radius=1.03"])
    assert code == 2  # bus_timing has no box: a named factor is a user error naming the scenario
    assert "bus_timing: --vehicle" in capsys.readouterr().err
    main(["run", "traction_wet", "--controller", "smc", "--out", str(tmp_path / "a"), "--junit", str(junit),
          "--vehicle", "default,wheel_radius=1.03"])
    out = capsys.readouterr().out
    default = load_scenarios()["traction_wet"].vehicle
    assert "vehicle custom (" in out and "wheel_radius=1.03" in out and out.count("traction_wet") >= 2
    report = json.loads((tmp_path / "a" / "traction_wet" / "report.json").read_text())
    assert report["vehicle"] == {"name": "custom", "factors": {**default, "wheel_radius": 1.03}}
    props = {p.get("name"): p.get("value") for p in ET.parse(junit).iter("property")}
    assert props["vehicle"] == "custom" and props["vehicle.wheel_radius"] == "1.03"
    assert props["vehicle.vehicle_mass"] == f"{default['vehicle_mass']:.6g}"
    main(["run", "traction_wet", "bus_timing", "--controller", "smc", "--out", str(tmp_path / "b")])
    out = capsys.readouterr().out
    assert "vehicle default (vehicle_mass=" in out and "vehicle nominal: bus_timing" in out


def test_vehicle_changes_the_run(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The plant gets the vehicle: nominal, default and a far-off instance measure differently."""
    measured = {}
    for spec in ("nominal", "default", "wheel_radius=1.1,engine_torque=1.3"):
        main(["run", "traction_wet", "--controller", "none", "--out", str(tmp_path / spec), "--vehicle", spec])
        report = json.loads((tmp_path / spec / "traction_wet" / "report.json").read_text())
        measured[spec] = report["runs"][0]["verdicts"][0]["measured"]
    capsys.readouterr()
    assert len(set(measured.values())) == 3
    assert main(["run", "traction_wet", "--vehicle", "coulomb_friction=2"]) == 2
    assert "unknown dimension 'coulomb_friction'" in capsys.readouterr().err


def test_sweep_over_a_vehicle_dimension(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    main(["run", "traction_wet", "--sweep", "vehicle.wheel_radius=0.97,1.03", "--jobs", "1",
          "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert "vehicle default (" in out and "sweep's vehicle.* axes over it" in out
    rows = list(csv.DictReader((tmp_path / "traction_wet" / "sweep.csv").open()))
    assert [r["vehicle.wheel_radius"] for r in rows] == ["0.97", "1.03"]
    first = [k for k in rows[0] if k not in ("vehicle.wheel_radius", "passed", "wall_s")][0]
    assert rows[0][first] != rows[1][first]
    assert main(["run", "bus_timing", "--sweep", "vehicle.drag=1,2", "--jobs", "1", "--out", str(tmp_path)]) == 2
    assert "no tolerance box" in capsys.readouterr().err


def test_realtime_roles_get_the_exact_vehicle(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    scenario = load_scenarios()["etc_step"]
    commands: list[list[str]] = []

    class Stop(Exception):
        pass

    def fake_popen(cmd: list[str], **_: Any) -> None:
        commands.append(cmd)
        raise Stop

    monkeypatch.setattr(rtrun.subprocess, "Popen", fake_popen)
    odd = {"coulomb_friction": 1.0 / 3.0, "plate_inertia": 1.2}
    for vehicle, expected in ((None, dict(scenario.vehicle)), ({}, {}), (odd, odd)):
        commands.clear()
        with pytest.raises(Stop):
            rtrun.run_realtime(scenario, RunConfig(vehicle=vehicle), tmp_path, interface="virtual", channel="x")
        arg = commands[0][commands[0].index("--vehicle") + 1]
        assert resolve_vehicle(arg, scenario.box, scenario.vehicle) == expected  # bit for bit
