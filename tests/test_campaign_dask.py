"""``canhil campaign --dask ADDRESS`` on a real ``dask scheduler`` with two ``dask worker`` processes.

The scheduler and the workers are the ``dask`` command line of the environment, started here on
127.0.0.1 (a scheduler file gives the address), and always torn down. The campaign through them
must give exactly the results of the same campaign in two local processes.
"""

from __future__ import annotations

import csv
import json
import os
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import pytest

from canhil.campaign.runner import campaign_base, campaign_scenarios, execute, plan
from canhil.cli import main

pytest.importorskip("distributed")

START_TIMEOUT_S = 90.0


def _dask_command() -> list[str]:
    exe = Path(sys.executable).with_name("dask")
    if exe.exists():
        return [str(exe)]
    found = shutil.which("dask")
    if found is None:
        pytest.skip("no `dask` command (pip install 'canhil[dask]')")
    return [found]


def _stop(procs: list[subprocess.Popen[bytes]]) -> None:
    for p in reversed(procs):
        if p.poll() is None:
            p.terminate()
    for p in reversed(procs):
        try:
            p.wait(timeout=15)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=15)


@pytest.fixture(scope="module")
def scheduler(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """The address of a scheduler with two single-threaded workers (their own processes)."""
    folder = tmp_path_factory.mktemp("dask")
    info = folder / "scheduler.json"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join([str(Path(__file__).resolve().parent.parent),
                                                         os.environ.get("PYTHONPATH", "")])}
    dask = _dask_command()
    procs: list[subprocess.Popen[bytes]] = []
    logs = [open(folder / f"{name}.log", "wb") for name in ("scheduler", "worker-1", "worker-2")]  # noqa: SIM115
    try:
        procs.append(subprocess.Popen([*dask, "scheduler", "--host", "127.0.0.1", "--port", "0", "--no-dashboard",
                                       "--scheduler-file", str(info)], stdout=logs[0], stderr=subprocess.STDOUT,
                                      env=env, cwd=folder))
        deadline = time.monotonic() + START_TIMEOUT_S
        while not info.exists() or not info.read_text().strip():
            if procs[0].poll() is not None or time.monotonic() > deadline:
                pytest.fail(f"dask scheduler did not start: {(folder / 'scheduler.log').read_text()[-2000:]}")
            time.sleep(0.2)
        address = json.loads(info.read_text())["address"]
        for k in (1, 2):
            procs.append(subprocess.Popen([*dask, "worker", address, "--nworkers", "1", "--nthreads", "1",
                                           "--no-dashboard", "--host", "127.0.0.1", "--name", f"w{k}"],
                                          stdout=logs[k], stderr=subprocess.STDOUT, env=env, cwd=folder))
        from distributed import Client

        with Client(address, timeout=START_TIMEOUT_S) as client:
            client.wait_for_workers(2, timeout=START_TIMEOUT_S)
        yield address
    finally:
        _stop(procs)
        for fh in logs:
            fh.close()


def test_campaign_through_a_dask_scheduler_equals_two_local_processes(scheduler: str) -> None:
    scenarios = campaign_scenarios(["etc_step", "traction_wet"])
    tasks = plan(scenarios, 3, seed=5)
    base = campaign_base(seed=5)
    local = execute(tasks, base, jobs=2)
    remote = execute(tasks, base, dask=scheduler)

    def key(rs: list[dict[str, object]]) -> list[tuple[object, ...]]:
        return [(r["scenario"], r["case"], r["passed"], repr(r["verdicts"]), repr(r["limits"])) for r in rs]

    assert key(local) == key(remote)
    assert len({r["worker"] for r in remote}) == 2  # both worker processes ran some


def test_cli_campaign_dask_writes_the_same_csv_as_jobs_2(scheduler: str, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    args = ["campaign", "traction_wet", "etc_step", "--instances", "2", "--seed", "1"]
    code_local = main([*args, "--jobs", "2", "--out", str(tmp_path / "local")])
    code_dask = main([*args, "--dask", scheduler, "--out", str(tmp_path / "dask")])
    out = capsys.readouterr().out
    assert f"on dask {scheduler}" in out and code_local == code_dask

    def rows(path: Path) -> list[dict[str, str]]:
        return [{k: v for k, v in r.items() if k != "wall_s"} for r in csv.DictReader(path.open())]

    assert rows(tmp_path / "local" / "campaign.csv") == rows(tmp_path / "dask" / "campaign.csv")
    assert len(rows(tmp_path / "dask" / "campaign.csv")) == 4
