"""Robustness campaigns: one scenario over a grid of parameters, seeds or controllers.

``canhil run SCENARIO --sweep name=v1,v2 --sweep other=a,b --jobs N`` runs
every combination in local worker processes (``concurrent.futures``) with a
progress bar; ``--dask ADDRESS`` submits the same cases to a Dask distributed
scheduler instead (workers need only ``pip install canhil``). Either way the
results come back as one table and ``sweep.csv``.

Sweep names: ``seed`` and ``controller`` set those; ``faults`` adds a fault
specification; ``drop_rate`` adds ``drop:p=VALUE`` on every frame;
``vehicle.NAME`` sets one dimension of the vehicle instance (a factor of the
scenario's tolerance box, the other dimensions staying at the run's vehicle:
the scenario's default vehicle unless ``--vehicle`` says otherwise); any other
name is a ``--param`` override of the scenario. ``canhil campaign`` runs its
vehicle instances through the same functions (:func:`run_local`,
:func:`run_dask`), one case per instance.
"""

from __future__ import annotations

import csv
import itertools
import os
import sys
import tempfile
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from canhil.campaign.box import ToleranceBox
from canhil.errors import UserError

Case = dict[str, str]


@dataclass(frozen=True)
class SweepAxis:
    name: str
    values: tuple[str, ...]


def parse_sweep(items: Sequence[str]) -> list[SweepAxis]:
    """``name=v1,v2,...`` options as axes; ranges ``a:b:n`` give n evenly spaced values."""
    axes = []
    for item in items:
        name, eq, rest = item.partition("=")
        if not eq or not name or not rest:
            raise UserError(f"--sweep {item!r}: expected name=v1,v2,...")
        values: list[str] = []
        for part in rest.split(","):
            part = part.strip()
            if part.count(":") == 2:
                try:
                    a, b, n = part.split(":")
                    lo, hi, count = float(a), float(b), int(n)
                except ValueError:
                    raise UserError(f"--sweep {item!r}: range {part!r} is not start:stop:count") from None
                values += [repr(lo + (hi - lo) * k / max(count - 1, 1)) for k in range(count)]
            elif part:
                values.append(part)
        axes.append(SweepAxis(name.strip(), tuple(values)))
    return axes


def cases(axes: Sequence[SweepAxis]) -> list[Case]:
    """The cartesian product of the axes, in a fixed order."""
    return [dict(zip([a.name for a in axes], combo, strict=True))
            for combo in itertools.product(*[a.values for a in axes])]


VEHICLE_PREFIX = "vehicle."
"""Case names with this prefix set one dimension of the vehicle instance."""


def case_vehicle(scenario_box: ToleranceBox | None, case: Case, base_vehicle: dict[str, float]) -> dict[str, float]:
    """The vehicle of a case: ``base_vehicle`` with the case's ``vehicle.NAME`` values over it."""
    vehicle = dict(base_vehicle)
    for name, value in case.items():
        if not name.startswith(VEHICLE_PREFIX):
            continue
        if scenario_box is None:
            raise UserError(f"sweep {name}: this scenario has no tolerance box (no vehicle dimensions)")
        try:
            vehicle[name.removeprefix(VEHICLE_PREFIX)] = float(value)
        except ValueError:
            raise UserError(f"sweep {name}={value!r}: not a number") from None
    if scenario_box is not None:
        scenario_box.check(vehicle)
    return vehicle


def run_case(scenario_name: str, case: Case, base: dict[str, Any], out_dir: str | None = None) -> dict[str, Any]:
    """Run one case (in a worker process); returns a plain summary.

    ``base`` holds what every case shares: ``seed``, ``params``, ``bitrate``,
    ``faults``, ``controller`` (None: the scenario's controller under test),
    ``vehicle`` (a dict; None: the scenario's default vehicle), ``baselines``
    (run the scenario's baselines too and add its comparison verdicts, as
    ``canhil run`` does), ``plots`` (draw the scenario's plots; only with
    ``out_dir``) and ``catch_errors`` (an exception of the run is a failed run
    whose ``failed`` names it, instead of ending the whole sweep). Without
    ``out_dir`` the log goes to a temporary folder and is deleted after judging.
    """
    from dataclasses import replace

    from canhil.faults import parse_faults
    from canhil.runner.scenario import RunConfig, select

    scenario = select([scenario_name])[0]
    if not (base.get("plots") and out_dir):
        scenario = replace(scenario, plot=None)
    params: dict[str, float] = dict(base.get("params", {}))
    seed = int(base.get("seed", 0))
    controller = base.get("controller")
    fault_spec = base.get("faults", "")
    base_vehicle = base.get("vehicle")
    vehicle = case_vehicle(scenario.box, case, dict(scenario.vehicle if base_vehicle is None else base_vehicle))
    for name, value in case.items():
        if name.startswith(VEHICLE_PREFIX) or name == "instance":
            continue
        if name == "seed":
            seed = int(value)
        elif name == "controller":
            controller = value
        elif name == "faults":
            fault_spec = ";".join(x for x in (fault_spec, value) if x)
        elif name == "drop_rate":
            fault_spec = ";".join(x for x in (fault_spec, f"drop:p={value}") if x)
        else:
            try:
                params[name] = float(value)
            except ValueError:
                raise UserError(f"sweep {name}={value!r}: not a number") from None
    config = RunConfig(seed=seed, controller=controller, params=params, vehicle=vehicle,
                       bitrate=int(base.get("bitrate", 500_000)))
    config.faults = parse_faults(fault_spec, config.net())
    if "instance" in case:
        tag = f"instance-{case['instance']}"
    else:
        tag = "_".join(f"{k}={v}" for k, v in case.items()) or "case"
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(out_dir) / tag if out_dir else Path(tmp)
        try:
            if base.get("baselines") and not controller:
                group = scenario.run_group(config, folder)
            else:
                group = [scenario.run(replace(config, controller=controller or scenario.controllers[0]), folder)]
        except Exception as exc:  # a vehicle far outside the box may break the model: that is a failure
            if not base.get("catch_errors"):
                raise
            return {"case": case, "passed": False, "wall_s": 0.0, "controller": controller or "",
                    "vehicle": vehicle, "verdicts": {}, "limits": {},
                    "failed": [f"error: {type(exc).__name__}: {exc}"], "worker": os.getpid()}
    result = group[0]
    return {
        "case": case, "passed": result.passed, "wall_s": sum(r.wall_s for r in group),
        "controller": result.controller, "vehicle": vehicle,
        "verdicts": {v.name: v.measured for v in result.verdicts},
        "limits": {v.name: [v.comparison, v.limit, v.unit] for v in result.verdicts},
        "failed": [v.name for v in result.verdicts if not v.passed],
        "worker": os.getpid(),
    }


def _progress(total: int, desc: str) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, file=sys.stderr, disable=not sys.stderr.isatty())


Task = tuple[str, Case]
"""One run: a scenario name and its case."""


def run_local(scenario: str, all_cases: Sequence[Case], base: dict[str, Any], jobs: int,
              out_dir: str | None = None) -> list[dict[str, Any]]:
    """Every case in ``jobs`` local processes, results in case order."""
    return run_tasks_local([(scenario, c) for c in all_cases], base, jobs, out_dir, desc=scenario, by_scenario=False)


def _folder(out_dir: str | None, scenario: str, by_scenario: bool) -> str | None:
    return str(Path(out_dir) / scenario) if out_dir and by_scenario else out_dir


Events = Callable[[dict[str, Any]], None]
"""Progress of a local run of tasks: ``{"event": "start", "k", "scenario", "case", "worker", "t"}`` when a worker
process takes task ``k``, ``{"event": "done", "k", "scenario", "result"}`` when its result is back."""


def _tracked_case(queue: Any, k: int, name: str, case: Case, base: dict[str, Any],
                  out_dir: str | None) -> dict[str, Any]:
    queue.put({"event": "start", "k": k, "scenario": name, "case": case, "worker": os.getpid(), "t": time.time()})
    return run_case(name, case, base, out_dir)


def run_tasks_local(tasks: Sequence[Task], base: dict[str, Any], jobs: int, out_dir: str | None = None,
                    desc: str = "runs", by_scenario: bool = True, events: Events | None = None) -> list[dict[str, Any]]:
    """Every ``(scenario, case)`` in ``jobs`` local processes (one pool for all), results in task order.

    With ``out_dir`` each run's folder is ``out_dir/<scenario>/<case tag>`` (``out_dir/<case tag>``
    unless ``by_scenario``). ``events`` (``canhil campaign --monitor``) is told when a worker starts a task
    and when its result is back (:data:`Events`)."""
    results: list[dict[str, Any] | None] = [None] * len(tasks)

    def where(name: str) -> str | None:
        return _folder(out_dir, name, by_scenario)

    def done(k: int, result: dict[str, Any]) -> None:
        results[k] = result
        bar.update()
        if events is not None:
            events({"event": "done", "k": k, "scenario": tasks[k][0], "result": result})

    bar = _progress(len(tasks), desc)
    if jobs <= 1:
        for k, (name, case) in enumerate(tasks):
            if events is not None:
                events({"event": "start", "k": k, "scenario": name, "case": case, "worker": os.getpid(),
                        "t": time.time()})
            done(k, run_case(name, case, base, where(name)))
    elif events is None:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = {pool.submit(run_case, name, case, base, where(name)): k
                       for k, (name, case) in enumerate(tasks)}
            for fut in as_completed(futures):
                done(futures[fut], fut.result())
    else:
        import multiprocessing
        import queue as queue_mod
        import threading

        with multiprocessing.Manager() as manager:
            q = manager.Queue()
            stop = threading.Event()

            def relay() -> None:
                while not stop.is_set():
                    try:
                        events(q.get(timeout=0.2))
                    except queue_mod.Empty:
                        continue
                    except (EOFError, OSError):
                        return

            relay_thread = threading.Thread(target=relay, name="canhil-campaign-events", daemon=True)
            relay_thread.start()
            try:
                with ProcessPoolExecutor(max_workers=jobs) as pool:
                    futures = {pool.submit(_tracked_case, q, k, name, case, base, where(name)): k
                               for k, (name, case) in enumerate(tasks)}
                    for fut in as_completed(futures):
                        done(futures[fut], fut.result())
            finally:
                stop.set()
                relay_thread.join(5)
    bar.close()
    return [r for r in results if r is not None]


def run_dask(scenario: str, all_cases: Sequence[Case], base: dict[str, Any], address: str | Any,
             out_dir: str | None = None) -> list[dict[str, Any]]:
    """Every case as a task on a Dask distributed scheduler (an address or a ``Client``)."""
    return run_tasks_dask([(scenario, c) for c in all_cases], base, address, out_dir, desc=f"{scenario} (dask)",
                          by_scenario=False)


def run_tasks_dask(tasks: Sequence[Task], base: dict[str, Any], address: str | Any, out_dir: str | None = None,
                   desc: str = "runs (dask)", by_scenario: bool = True) -> list[dict[str, Any]]:
    """Every ``(scenario, case)`` as a task on a Dask distributed scheduler, results in task order."""
    try:
        from distributed import Client
        from distributed import as_completed as dask_completed
    except ImportError:
        raise UserError("--dask needs Dask distributed: pip install 'canhil[dask]'") from None
    try:
        client = address if isinstance(address, Client) else Client(address, timeout=30)
    except OSError as exc:
        raise UserError(f"--dask {address}: cannot reach the scheduler ({exc})") from None
    try:
        futures = [client.submit(run_case, name, case, base, _folder(out_dir, name, by_scenario), pure=False)
                   for name, case in tasks]
        index = {f.key: k for k, f in enumerate(futures)}
        results: list[dict[str, Any] | None] = [None] * len(tasks)
        bar = _progress(len(tasks), desc)
        for fut in dask_completed(futures):
            results[index[fut.key]] = fut.result()
            bar.update()
        bar.close()
    finally:
        if client is not address:
            client.close()
    return [r for r in results if r is not None]


def table(results: Iterable[dict[str, Any]], columns: Sequence[str] | None = None) -> str:
    """One row per case: its values, the verdict, the measured numbers."""
    rows = list(results)
    if not rows:
        return "(no cases)"
    case_cols = list(rows[0]["case"])
    verdict_cols = list(columns or rows[0]["verdicts"])
    head = [*case_cols, "verdict", *verdict_cols]
    body = [[*[r["case"][c] for c in case_cols], "PASS" if r["passed"] else "FAIL",
             *[f"{r['verdicts'].get(c, float('nan')):.4g}" for c in verdict_cols]] for r in rows]
    widths = [max(len(str(x)) for x in col) for col in zip(head, *body, strict=True)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(head, widths, strict=True)),
             "  ".join("-" * w for w in widths)]
    lines += ["  ".join(str(x).ljust(w) for x, w in zip(row, widths, strict=True)) for row in body]
    return "\n".join(lines)


def write_csv(results: Sequence[dict[str, Any]], path: Path) -> None:
    if not results:
        return
    case_cols = list(results[0]["case"])
    verdict_cols = list(results[0]["verdicts"])
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow([*case_cols, "passed", *verdict_cols, "wall_s"])
        for r in results:
            w.writerow([*[r["case"][c] for c in case_cols], int(r["passed"]),
                        *[r["verdicts"].get(c) for c in verdict_cols], f"{r['wall_s']:.3f}"])


def timed(fn: Callable[[], list[dict[str, Any]]]) -> tuple[list[dict[str, Any]], float]:
    t0 = time.perf_counter()
    out = fn()
    return out, time.perf_counter() - t0
