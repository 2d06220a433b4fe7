"""Sweeps: the grid, local processes and a Dask LocalCluster give the same table."""

from __future__ import annotations

from pathlib import Path

import pytest

from canhil.cli import main
from canhil.errors import UserError
from canhil.runner.sweep import cases, parse_sweep, run_dask, run_local


def test_grid_and_ranges() -> None:
    axes = parse_sweep(["seed=1,2", "ecu_period=0.5:5:3"])
    assert [a.values for a in axes] == [("1", "2"), ("0.5", "2.75", "5.0")]
    grid = cases(axes)
    assert len(grid) == 6 and grid[0] == {"seed": "1", "ecu_period": "0.5"}
    with pytest.raises(UserError, match="expected name=v1,v2"):
        parse_sweep(["seed"])


def test_local_processes_and_dask_agree() -> None:
    distributed = pytest.importorskip("distributed")
    grid = cases(parse_sweep(["seed=1,2", "drop_rate=0,0.02"]))
    base = {"seed": 0, "params": {}, "bitrate": 500_000, "faults": ""}
    local = run_local("bus_timing", grid, base, jobs=2)
    with distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                                  dashboard_address=None) as cluster, distributed.Client(cluster) as client:
        remote = run_dask("bus_timing", grid, base, client)
    assert [r["case"] for r in local] == grid == [r["case"] for r in remote]
    assert [r["verdicts"] for r in local] == [r["verdicts"] for r in remote]
    # drops show up as E2E counter errors; without drops the run is clean
    assert [r["passed"] for r in local] == [True, False, True, False]
    assert len({r["worker"] for r in remote}) >= 1


def test_cli_sweep_writes_csv(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["run", "bus_timing", "--sweep", "seed=3,4", "--jobs", "1", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    assert code == 0
    assert "2 cases on 1 local processes" in out
    lines = (tmp_path / "bus_timing" / "sweep.csv").read_text().splitlines()
    assert lines[0].startswith("seed,passed,") and len(lines) == 3
