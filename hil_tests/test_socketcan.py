"""The real-time closed loop on a real ``vcan0`` (the ``socketcan`` tier).

``canhil run SCENARIO --realtime --interface socketcan --channel vcan0
--time-scale auto``, plant, ECU and tester as three processes, judged with the
scenario's real-time verdicts, for the 1 ms electronic throttle (``etc_step``)
and the 10 ms pneumatic throttle (``pta_step``).

``--time-scale auto`` runs at real time where the machine holds the schedule
and in slow motion where it cannot (see :func:`canhil.rtrun.run_realtime_auto`).
Under the CI tier's software emulation Python runs 20-30x slower than on the
host and every frame sent or received costs 0.5-1 ms: at real time the three
processes saturate the VM's two CPUs and the ECU ran 213-383 of its 1000
``etc_step`` activations (measured in ``.ci/vm-tier.sh``'s VM on an idle 2-CPU
host). The factor chosen, why, and every process's lateness, overruns and CPU
go to the CI log (``-rP``).
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest

from canhil.cli import main
from hil_tests.socketcan_support import require_vcan

CHANNEL = "vcan0"
ROLES = ("plant", "ecu", "tester")


@pytest.fixture(scope="module")
def vcan0() -> str:
    return require_vcan(CHANNEL)


def timing_lines(label: str, reports: dict[str, dict[str, Any]]) -> list[str]:
    """Per process: late start, CPU, frames; per task: activations, overruns, lateness."""
    lines = []
    for role, report in reports.items():
        cpu = 100 * report["cpu_s"] / max(report["wall_s"], 1e-9)
        lines.append(f"{label} {role}: time scale {report.get('time_scale', 1.0):g}, late start "
                     f"{1e3 * report['late_start_s']:.1f} ms, CPU {cpu:.0f} %, {report['tx_frames']} frames sent, "
                     f"{report['rx_frames']} received")
        for task in report["lateness"]:
            lines.append(f"    {task['task']:<26s} {task['count']:5d} activations + {task['overruns']:4d} skipped, "
                         f"lateness p50 {task['p50_us'] / 1e3:6.2f} ms, p99 {task['p99_us'] / 1e3:6.2f} ms, "
                         f"max {task['max_us'] / 1e3:6.2f} ms (scenario time)")
    return lines


def run_three_processes(scenario: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """``canhil run SCENARIO --realtime --interface socketcan --channel vcan0 --controller smc
    --time-scale auto``; the verdict table, the time-scale decisions and the timing go to the log."""
    capsys.readouterr()
    code = main(["run", scenario, "--realtime", "--interface", "socketcan", "--channel", CHANNEL,
                 "--controller", "smc", "--time-scale", "auto", "--out", str(tmp_path)])
    captured = capsys.readouterr()
    reports = {role: json.loads((tmp_path / scenario / f"realtime-{role}.json").read_text()) for role in ROLES}
    decisions = [line for line in captured.err.splitlines() if line.startswith(f"{scenario} (")]
    text = "\n".join([captured.out, *decisions, *timing_lines(f"{scenario} smc", reports)])
    print(text)
    assert code == 0, text


@pytest.mark.socketcan
def test_etc_step_three_processes_on_vcan0(vcan0: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The 1 ms electronic throttle loop passes its real-time verdicts over vcan0."""
    run_three_processes("etc_step", tmp_path, capsys)


@pytest.mark.socketcan
def test_pta_step_three_processes_on_vcan0(vcan0: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The 10 ms pneumatic throttle loop passes its real-time verdicts over vcan0."""
    run_three_processes("pta_step", tmp_path, capsys)
