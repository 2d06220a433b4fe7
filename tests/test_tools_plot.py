"""``canhil plot``: a PNG with a time axis and the DBC units."""

from __future__ import annotations

from pathlib import Path

import cantools
import numpy as np
import pytest
from test_tools_support import run_canhil, synthetic_messages, write_log

from canhil.cli import main
from canhil.errors import UserError
from dbc import DBC_PATH
from tools.plot import collect, plot_traces, resolve_signals
from tools.problems import Problems

PNG = b"\x89PNG\r\n\x1a\n"


@pytest.fixture(scope="module")
def run_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("plot") / "run.blf"
    run_canhil(path, 0.2)
    return path


@pytest.fixture(scope="module")
def db() -> object:
    return cantools.database.load_file(str(DBC_PATH))


def test_plot_cli_writes_a_png(run_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "p.png"
    assert main(["plot", str(run_log), "ThrottlePosition", "ETC_Cmd.MotorVoltage", "Valve", "-o", str(out)]) == 0
    assert out.read_bytes().startswith(PNG)
    assert "plotted 3 signals (" in capsys.readouterr().err


def test_plot_overlay_and_default_name(run_log: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = tmp_path / "copy.blf"
    log.write_bytes(run_log.read_bytes())
    assert main(["plot", str(log), "Wheel_Speeds.*WheelSpeed", "--overlay"]) == 0
    assert (tmp_path / "copy.png").read_bytes().startswith(PNG)
    assert "plotted 2 signals" in capsys.readouterr().err


def test_axes_carry_time_and_units(run_log: Path, db: object, tmp_path: Path,
                                   monkeypatch: pytest.MonkeyPatch) -> None:
    from matplotlib.figure import Figure

    saved: list[Figure] = []
    monkeypatch.setattr(Figure, "savefig", lambda self, *a, **k: saved.append(self))
    pairs = resolve_signals(db, ["ThrottlePosition", "MotorCurrent", "Surface"])
    traces = collect(run_log, db, pairs, Problems())
    t0, samples = plot_traces(traces, tmp_path / "x.png")
    fig = saved[0]
    axes = fig.axes
    assert [a.get_title(loc="left") for a in axes] == [
        "ETC_Sensor.ThrottlePosition", "ETC_Sensor.MotorCurrent", "Plant_Truth.Surface"]
    assert [a.get_ylabel() for a in axes] == ["[deg]", "[A]", ""]
    assert axes[-1].get_xlabel() == "time [s] since 2026-01-01 00:00:00.000 UTC"
    assert [t.get_text() for t in axes[2].get_yticklabels()] == ["DRY", "WET", "SNOW", "ICE", "CONCRETE"]
    t, v = traces[0].arrays()
    assert samples == sum(tr.arrays()[1].size for tr in traces)
    assert t0 == t[0]
    np.testing.assert_allclose(np.asarray(axes[0].lines[0].get_xdata(), float), np.asarray(t - t0))


def test_signal_names_resolve(db: object) -> None:
    assert resolve_signals(db, ["ETC_Cmd.MotorVoltage", "Slip"]) == [
        ("ETC_Cmd", "MotorVoltage"), ("Plant_Truth", "Slip")]
    assert resolve_signals(db, ["ThrottleAngle"], ["Engine_*"]) == [("Engine_Status", "ThrottleAngle")]
    with pytest.raises(UserError, match="is in several messages"):
        resolve_signals(db, ["ThrottleAngle"])
    with pytest.raises(UserError, match="did you mean MotorVoltage"):
        resolve_signals(db, ["MotorVoltag"])


def test_plot_of_a_candump_capture(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    log = write_log(tmp_path / "cap.log", synthetic_messages(240, seed=5))
    out = tmp_path / "cap.png"
    assert main(["plot", str(log), "EngineSpeed", "-o", str(out)]) == 0
    assert out.read_bytes().startswith(PNG)
    assert main(["plot", str(log), "EngineSpeed", "-o", str(tmp_path / "cap.jpg")]) == 2
    assert "give a .png name" in capsys.readouterr().err
