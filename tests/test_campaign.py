"""``canhil campaign``: instances from the box, the same results in 1 or 2 processes, the reports, margins."""

from __future__ import annotations

import csv
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import pytest

from canhil.campaign.box import Dimension, ToleranceBox, format_vehicle, resolve_vehicle, vehicle_label
from canhil.campaign.runner import (
    Summary,
    campaign_base,
    campaign_scenarios,
    execute,
    margin_table,
    margins,
    plan,
    rank_correlation,
    run_margin,
    summarize,
    verdict_margin,
)
from canhil.cli import main
from canhil.errors import UserError
from canhil.runner.scenario import Scenario, load_scenarios
from canhil.runner.sweep import Task


def comparable(results: Sequence[dict[str, Any]]) -> list[tuple[str, str, bool, str]]:
    """What must not depend on where a run ran (repr: NaN equals NaN)."""
    return [(r["scenario"], repr(sorted(r["case"].items())), r["passed"], repr(sorted(r["verdicts"].items())))
            for r in results]


def test_plan_draws_exact_seeded_instances_of_each_box() -> None:
    scenarios = campaign_scenarios(["etc_step", "traction_wet"])
    tasks = plan(scenarios, 5, seed=3)
    assert [t[0] for t in tasks] == ["etc_step"] * 5 + ["traction_wet"] * 5
    assert tasks == plan(scenarios, 5, seed=3) and tasks != plan(scenarios, 5, seed=4)
    box = scenarios[0].box
    assert box is not None
    expected = box.sample(5, seed=3)
    def factors(case: dict[str, str]) -> dict[str, float]:
        return {k.removeprefix("vehicle."): float(v) for k, v in case.items() if k not in ("instance", "seed")}

    for (_, case), vehicle in zip(tasks[:5], expected, strict=True):
        assert factors(case) == vehicle
    assert all(box.contains(factors(c)) for _, c in tasks[:5])
    # each instance its own noise realization, seeded from the campaign's seed
    assert [c["seed"] for _, c in tasks[:5]] == ["3", "4", "5", "6", "7"] == [c["seed"] for _, c in tasks[5:]]
    with pytest.raises(UserError, match="no tolerance box"):
        campaign_scenarios(["bus_timing"])
    assert "bus_timing" not in [s.name for s in campaign_scenarios([])]


def test_margin_and_rank_correlation() -> None:
    assert verdict_margin(0.08, "<=", 0.1, True) == pytest.approx(0.2)
    assert verdict_margin(0.2, "<=", 0.1, False) == pytest.approx(-0.5)
    assert verdict_margin(0.95, ">=", 0.9, True) == pytest.approx(0.05 / 0.95)
    assert verdict_margin(math.inf, "<=", 0.05, False) == -math.inf
    assert verdict_margin(0.0, "<=", 0.0, True) == math.inf  # a count that must be zero
    assert verdict_margin(4.0, ">=", 4.0, True) == math.inf  # a count at its required value
    result = {"verdicts": {"a": 0.05, "b": 3.0}, "limits": {"a": ["<=", 0.1, "s"], "b": [">=", 2.0, ""]},
              "failed": []}
    assert run_margin(result) == (pytest.approx(1 / 3), "b")
    assert rank_correlation([1, 2, 3, 4], [10, 20, 30, 1e9]) == pytest.approx(1.0)
    assert rank_correlation([1, 2, 3, 4], [4, 3, 2, -math.inf]) == pytest.approx(-1.0)
    assert rank_correlation([1, 1, 1], [1, 2, 3]) == 0.0


def test_jobs_2_gives_the_same_results_as_one_process() -> None:
    scenarios = campaign_scenarios(["etc_step", "traction_wet"])
    tasks = plan(scenarios, 3, seed=1)
    base = campaign_base(seed=1)
    one = execute(tasks, base, jobs=1)
    two = execute(tasks, base, jobs=2)
    assert comparable(one) == comparable(two)
    assert len({r["worker"] for r in two}) == 2
    # each run used its instance: the vehicles differ, and the worst one is among them
    summaries = summarize(scenarios, two)
    assert [s.runs for s in summaries] == [3, 3]
    assert all(s.worst() in s.results for s in summaries)
    assert sorted(d for d, _ in summaries[0].influence) == sorted(scenarios[0].box.names)  # type: ignore[union-attr]


def test_cli_campaign_writes_csv_plot_and_index(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["campaign", "traction_wet", "--instances", "4", "--jobs", "1", "--seed", "2", "--out", str(tmp_path)])
    out = capsys.readouterr().out
    rows = list(csv.DictReader((tmp_path / "campaign.csv").open()))
    assert len(rows) == 4 and {r["scenario"] for r in rows} == {"traction_wet"}
    assert [r["instance"] for r in rows] == ["0", "1", "2", "3"]
    passed = sum(int(r["passed"]) for r in rows)
    assert code == (0 if passed == 4 else 1)
    assert f"{passed} passed, {4 - passed} failed" in out
    assert "(1 scenario x 4 instances, seed 2)" in out  # the sample drawn is named
    assert "traction_wet: most influential" in out and "worst instance" in out
    for r in rows:  # the failed verdicts are those of a failing run only
        assert (r["failed"] == "") == (r["passed"] == "1")
        assert float(r["wheel_radius"]) > 0 and "plate_inertia" not in r
    assert (tmp_path / "traction_wet" / "robustness.png").stat().st_size > 1000
    html = (tmp_path / "index.html").read_text()
    assert "traction_wet/robustness.png" in html and "Spearman" in html
    assert not list(tmp_path.rglob("*.blf"))  # no logs unless --keep-logs


def test_cli_campaign_keep_logs_and_user_errors(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    main(["campaign", "traction_wet", "--instances", "1", "--jobs", "1", "--keep-logs", "--controller", "smc",
          "--out", str(tmp_path)])
    assert (tmp_path / "traction_wet" / "instance-0" / "log.blf").exists()
    assert not (tmp_path / "traction_wet" / "instance-0" / "baseline-none").exists()
    capsys.readouterr()
    assert main(["campaign", "nonesuch"]) == 2
    assert main(["campaign", "etc_step", "--instances", "0"]) == 2
    assert "at least 1" in capsys.readouterr().err


def fake_scenario() -> Scenario:
    box = ToleranceBox("x", (Dimension("k", 0.5, 2.0, "test", ("k",)), Dimension("j", 0.8, 1.2, "test", ("j",))))
    base = load_scenarios()["etc_step"]
    return Scenario("fake", "", base.duration_s, base.build, base.judge, box=box, vehicle={"k": 1.2})


def test_margin_bisection_finds_the_boundary_within_tolerance() -> None:
    calls: list[int] = []

    def runner(tasks: Sequence[Task]) -> list[dict[str, Any]]:
        calls.append(len(tasks))
        out = []
        for _, case in tasks:
            k, j = float(case["vehicle.k"]), float(case["vehicle.j"])
            ok = 0.3 < k < 3.1 and j < 1.9
            out.append({"passed": ok, "failed": [] if ok else ["v"], "verdicts": {"v": k},
                        "limits": {"v": ["<=", 3.1, ""]}})
        return out

    rows, first = margins(fake_scenario(), runner, rel_tol=0.01, max_steps=12)
    assert first["passed"]
    by = {r.dimension: r for r in rows}
    k, j = by["k"], by["j"]
    assert k.default == 1.2 and j.default == 1.0  # j: not in the default vehicle, its nominal
    assert k.high_pass < 3.1 <= k.high_fail <= k.high_pass + 0.015  # type: ignore[operator]  # 1 % of 1.5
    assert k.low_fail is not None and k.low_fail <= 0.3 < k.low_pass <= k.low_fail + 0.015
    assert j.high_pass < 1.9 <= j.high_fail <= j.high_pass + 0.004  # type: ignore[operator]  # 1 % of 0.4
    assert j.low_fail is None and j.low_pass == pytest.approx(0.08)  # passes down to the search floor
    assert calls[0] == 1 and len(calls) <= 13
    capped, _ = margins(fake_scenario(), runner, rel_tol=1e-9, max_steps=3)
    assert all(r.high_fail is None or r.high_fail - r.high_pass > 0.1 for r in capped)  # stopped after 3 probes
    table = margin_table(rows)
    assert "| `fake` | k | 0.5 to 2 | 1.2 |" in table and "no failure within reach" in table
    rows, first = margins(fake_scenario(), lambda tasks: [{"passed": False, "failed": ["v"], "verdicts": {},
                                                           "limits": {}} for _ in tasks])
    assert not first["passed"]
    expected = "| `fake` | all | | default vehicle | fails on its default vehicle (v) | |"
    assert margin_table(rows).splitlines()[2:] == [expected]


def test_cli_margin_on_a_real_scenario(capsys: pytest.CaptureFixture[str]) -> None:
    code = main(["campaign", "traction_wet", "--margin", "--dimension", "wheel_radius", "--max-steps", "2",
                 "--jobs", "1"])
    out = capsys.readouterr().out
    assert "| `traction_wet` | wheel_radius | 0.97 to 1.03 | 0.985 |" in out
    assert "at most 2 probes per search" in out
    assert code in (0, 1) and (code == 1) == ("fails on its default vehicle" in out)


def test_vehicle_specs() -> None:
    box = ToleranceBox("x", (Dimension("k", 0.5, 2.0, "test", ("k",)), Dimension("j", 0.8, 1.2, "test", ("j",))))
    default = {"k": 1.2, "j": 0.9}
    assert resolve_vehicle("default", box, default) == default
    assert resolve_vehicle("nominal", box, default) == {}
    assert resolve_vehicle("k=2", box, default) == {"k": 2.0}
    assert resolve_vehicle("default,k=2", box, default) == {"k": 2.0, "j": 0.9}
    assert vehicle_label(default, default) == "default" and vehicle_label({}, default) == "nominal"
    assert vehicle_label({"k": 2.0}, default) == "custom"
    assert format_vehicle({"k": 2.0}) == "k=2" and format_vehicle({}) == "nominal"
    with pytest.raises(UserError, match="unknown dimension 'q'"):
        resolve_vehicle("q=1", box, default)
    with pytest.raises(UserError, match="no tolerance box"):
        resolve_vehicle("k=1", None, {})


def test_summary_worst_is_the_smallest_margin() -> None:
    def r(k: int, measured: float) -> dict[str, Any]:
        return {"case": {"instance": str(k)}, "passed": measured <= 1.0, "failed": [] if measured <= 1.0 else ["a"],
                "verdicts": {"a": measured}, "limits": {"a": ["<=", 1.0, "s"]}, "vehicle": {"k": float(k)},
                "wall_s": 0.0}
    s = Summary("x", [r(0, 0.5), r(1, 1.5), r(2, 0.9)])
    assert s.passed == 2 and s.worst()["case"]["instance"] == "1"
    assert s.worst_line() == "instance 1 (FAIL): a = 1.5 s (<= 1), margin -33 %"


def test_a_campaign_run_is_judged_as_canhil_run_judges_it() -> None:
    """With baselines: the comparison verdicts too (as ``canhil run``); ``--controller``: without them."""
    scenarios = campaign_scenarios(["traction_wet"])
    tasks = plan(scenarios, 1, seed=0)
    full, = execute(tasks, campaign_base(0))
    alone, = execute(tasks, campaign_base(0, controller="smc"))
    compared = [n for n in full["verdicts"] if n not in alone["verdicts"]]
    assert compared and all("dofsac" in n or "none" in n for n in compared)
    assert repr({n: full["verdicts"][n] for n in alone["verdicts"]}) == repr(alone["verdicts"])
    assert full["vehicle"] == alone["vehicle"] == {k.removeprefix("vehicle."): float(v)
                                                     for k, v in tasks[0][1].items() if k not in ("instance", "seed")}


def test_failed_counts_and_summary_table() -> None:
    from canhil.campaign.report import summary_table

    def r(k: int, failed: list[str]) -> dict[str, Any]:
        return {"case": {"instance": str(k)}, "passed": not failed, "failed": failed,
                "verdicts": {"a": 1.0, "b": 1.0}, "limits": {"a": ["<=", 2.0, ""], "b": ["<=", 2.0, ""]},
                "vehicle": {"k": float(k)}, "wall_s": 0.0}
    s = Summary("x", [r(0, ["a", "b"]), r(1, ["b"]), r(2, [])], influence=[("k", 0.5)])
    assert s.failed_counts() == [("b", 2), ("a", 1)]
    text = summary_table([s])
    assert "x: failed verdicts (runs): b (2); a (1)" in text and "x: most influential" in text
    assert text.splitlines()[2].split()[:4] == ["x", "3", "1", "33"]
