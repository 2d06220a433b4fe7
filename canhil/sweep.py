"""Robustness campaigns: one scenario over a grid of parameters, seeds or controllers.

``canhil run SCENARIO --sweep name=v1,v2 --sweep other=a,b --jobs N`` runs
every combination in local worker processes (``concurrent.futures``) with a
progress bar; ``--dask ADDRESS`` submits the same cases to a Dask distributed
scheduler instead (workers need only ``pip install canhil``). Either way the
results come back as one table and ``sweep.csv``.

Sweep names: ``seed`` and ``controller`` set those; ``faults`` adds a fault
specification; ``drop_rate`` adds ``drop:p=VALUE`` on every frame; any other
name is a ``--param`` override of the scenario.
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


def run_case(scenario_name: str, case: Case, base: dict[str, Any], out_dir: str | None = None) -> dict[str, Any]:
    """Run one case (in a worker process); returns a plain summary."""
    from canhil.faults import parse_faults
    from canhil.scenario import RunConfig, select

    scenario = select([scenario_name])[0]
    params: dict[str, float] = dict(base.get("params", {}))
    seed = int(base.get("seed", 0))
    controller = base.get("controller")
    fault_spec = base.get("faults", "")
    for name, value in case.items():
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
    config = RunConfig(seed=seed, controller=controller or scenario.controllers[0], params=params,
                       bitrate=int(base.get("bitrate", 500_000)))
    config.faults = parse_faults(fault_spec, config.net())
    tag = "_".join(f"{k}={v}" for k, v in case.items()) or "case"
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(out_dir) / tag if out_dir else Path(tmp)
        result = scenario.run(config, folder)
    return {
        "case": case, "passed": result.passed, "wall_s": result.wall_s,
        "verdicts": {v.name: v.measured for v in result.verdicts},
        "failed": [v.name for v in result.verdicts if not v.passed],
        "worker": os.getpid(),
    }


def _progress(total: int, desc: str) -> Any:
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, file=sys.stderr, disable=not sys.stderr.isatty())


def run_local(scenario: str, all_cases: Sequence[Case], base: dict[str, Any], jobs: int,
              out_dir: str | None = None) -> list[dict[str, Any]]:
    """Every case in ``jobs`` local processes, results in case order."""
    results: list[dict[str, Any] | None] = [None] * len(all_cases)
    if jobs <= 1:
        bar = _progress(len(all_cases), scenario)
        for k, case in enumerate(all_cases):
            results[k] = run_case(scenario, case, base, out_dir)
            bar.update()
        bar.close()
        return [r for r in results if r is not None]
    with ProcessPoolExecutor(max_workers=jobs) as pool:
        futures = {pool.submit(run_case, scenario, case, base, out_dir): k for k, case in enumerate(all_cases)}
        bar = _progress(len(all_cases), scenario)
        for fut in as_completed(futures):
            results[futures[fut]] = fut.result()
            bar.update()
        bar.close()
    return [r for r in results if r is not None]


def run_dask(scenario: str, all_cases: Sequence[Case], base: dict[str, Any], address: str | Any,
             out_dir: str | None = None) -> list[dict[str, Any]]:
    """Every case as a task on a Dask distributed scheduler (an address or a ``Client``)."""
    try:
        from distributed import Client
        from distributed import as_completed as dask_completed
    except ImportError:
        raise UserError("--dask needs Dask distributed: pip install 'canhil[dask]'") from None
    client = address if isinstance(address, Client) else Client(address)
    try:
        futures = [client.submit(run_case, scenario, case, base, out_dir, pure=False) for case in all_cases]
        index = {f.key: k for k, f in enumerate(futures)}
        results: list[dict[str, Any] | None] = [None] * len(all_cases)
        bar = _progress(len(all_cases), f"{scenario} (dask)")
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
