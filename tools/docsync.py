"""Generated sections of the docs: tables a run prints, kept equal to what the code prints now.

A generated section in a Markdown file sits between two marker lines::

    <!-- BEGIN GENERATED: name -->
    ...
    <!-- END GENERATED: name -->

:data:`SECTIONS` maps each name to the file it lives in and the function that
renders its body (text, without the markers). ``python -m tools.docsync``
rewrites every section (``--check`` only compares, exit 1 when one is stale;
``NAME...`` limits it to some); ``tests/test_docsync.py`` runs the check, so a
table in the docs that a run no longer prints fails the test suite.

Register a section by adding it to :data:`SECTIONS` (keep generators cheap:
a virtual-time run of a few scenarios is fine, a campaign is not; mark a
section ``slow=True`` when it needs more than about 30 s). ``--fast`` leaves
the slow sections out (writing and checking); the test checks them only with
``CANHIL_DOCSYNC_SLOW=1``. The slow ones here are ``canhil campaign
--instances 50`` (seed 0, and seeds 1 and 2 for ``hil-campaign-seeds``), the traction
campaigns of seeds 0-4 with and without the box fusion (``ecu-traction-fusion``) and the
margin search (minutes on two cores).
"""

from __future__ import annotations

import argparse
import functools
import re
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parent.parent


@dataclass(frozen=True)
class Section:
    """One generated section: where it lives and what renders it."""

    path: str
    """File relative to the repository root."""
    render: Callable[[], str]
    slow: bool = False


def _begin(name: str) -> str:
    return f"<!-- BEGIN GENERATED: {name} -->"


def _end(name: str) -> str:
    return f"<!-- END GENERATED: {name} -->"


def read_section(text: str, name: str) -> str | None:
    """The body of section ``name`` in ``text`` (None when the markers are absent)."""
    m = re.search(re.escape(_begin(name)) + r"\n(.*?)" + re.escape(_end(name)), text, flags=re.S)
    return None if m is None else m.group(1)


def replace_section(text: str, name: str, body: str) -> str:
    """``text`` with section ``name``'s body replaced (the markers must exist)."""
    if read_section(text, name) is None:
        raise KeyError(f"no generated section {name!r} (markers {_begin(name)!r} ... {_end(name)!r})")
    body = body if body.endswith("\n") else body + "\n"
    pattern = re.escape(_begin(name)) + r"\n.*?" + re.escape(_end(name))
    return re.sub(pattern, lambda _: f"{_begin(name)}\n{body}{_end(name)}", text, count=1, flags=re.S)


@functools.lru_cache(maxsize=1)
def _default_run() -> tuple[list[Any], list[Any]]:
    """Every scenario as ``canhil run`` runs it (virtual time, seed 0, the default vehicles): the groups
    and each scenario's ``(label, vehicle)``; once per process (two sections print it)."""
    import tempfile

    from canhil.campaign.box import vehicle_label
    from canhil.runner.scenario import RunConfig, load_scenarios

    groups, vehicles = [], []
    with tempfile.TemporaryDirectory() as tmp:
        for name, scenario in load_scenarios().items():
            groups.append(scenario.run_group(RunConfig(), Path(tmp) / name))
            vehicles.append((vehicle_label(scenario.vehicle, scenario.vehicle), dict(scenario.vehicle)))
    return groups, vehicles


def _render_verdict_table() -> str:
    """``canhil run``'s verdict table, its vehicle lines and summary line (virtual time, seed 0, the default
    vehicles)."""
    from canhil.runner.report import vehicle_lines, verdict_table

    groups, vehicles = _default_run()
    passed = sum(1 for g in groups if g[0].passed)
    names = [g[0].scenario for g in groups]
    return (f"```\n{verdict_table(groups)}\n{vehicle_lines(names, vehicles)}\n\n"
            f"{passed} passed, {len(groups) - passed} failed\n```\n")


def _render_failures() -> str:
    """``canhil run``'s failed verdicts (the lines after the table), or a sentence saying there are none."""
    from canhil.runner.report import failures

    groups, _ = _default_run()
    text = failures(groups)
    return f"```\n{text}\n```\n" if text else "No verdict fails.\n"


def _tolerance_table(plant: str) -> str:
    """The tolerance box of one plant: dimension, parameters, nominal value, range, why, default vehicle."""
    from dataclasses import asdict

    from plant_emulator import EtcParams, PtaParams, TractionParams
    from plant_emulator.tolerances import BOXES, DEFAULT_VEHICLES

    params = {"etc": EtcParams, "pta": PtaParams, "traction": TractionParams}[plant]()
    box, default = BOXES[plant], DEFAULT_VEHICLES[plant]
    base = {**asdict(params), **{d.fields[0]: d.nominal for d in box.dimensions if d.target == "scenario"}}
    lines = ["| dimension | parameters | nominal | range | default vehicle | why |", "|---|---|---|---|---|---|"]
    for (name, fields, nominal, rng, why), d in zip(box.table_rows(base), box.dimensions, strict=True):
        dv = f"x{default[name]:g}" if name in default and d.kind != "value" else (
            f"{default[name]:g}" if name in default else "nominal")
        lines.append(f"| {name} | `{fields.replace(', ', '`, `')}` | {nominal} | {rng} | {dv} | {why} |")
    if box.known:
        lines.append(f"\nKnown exactly (hardware, not spread): `{'`, `'.join(box.known)}`.")
    return "\n".join(lines) + "\n"


def _render_scenario_vehicles() -> str:
    """Which box and default vehicle each scenario is judged on."""
    from canhil.campaign.box import format_vehicle
    from canhil.runner.scenario import load_scenarios
    from plant_emulator.tolerances import BOXES, DEFAULT_VEHICLES

    lines = ["| scenario | tolerance box | default vehicle |", "|---|---|---|"]
    for name, s in load_scenarios().items():
        if s.box is None:
            lines.append(f"| `{name}` | none | nominal |")
            continue
        full = BOXES[s.box.plant]
        missing = [n for n in full.names if n not in s.box.names]
        box = f"{s.box.plant}" + (f" without {', '.join(missing)}" if missing else "")
        vehicle = (f"the {s.box.plant} default vehicle" if dict(s.vehicle) == DEFAULT_VEHICLES[s.box.plant]
                   else format_vehicle(s.vehicle).replace(",", ", "))
        lines.append(f"| `{name}` | {box} ({len(s.box.dimensions)} dimensions) | {vehicle} |")
    return "\n".join(lines) + "\n"


CAMPAIGN_INSTANCES = 50
OTHER_SEEDS = (1, 2)
"""Seeds of the campaigns beside seed 0's in ``hil-campaign-seeds`` (other vehicles, other noise)."""


@functools.cache
def _campaign_summaries(seed: int = 0, names: tuple[str, ...] = (),
                        params: tuple[tuple[str, float], ...] = ()) -> list[Any]:
    """``canhil campaign [NAMES...] --instances 50 --seed SEED [--param NAME=VALUE...]`` (every scenario with
    a box when ``names`` is empty), run once per process for the sections that show it."""
    import os

    from canhil.campaign.runner import campaign_base, campaign_scenarios, execute, plan, summarize

    scenarios = campaign_scenarios(list(names))
    results = execute(plan(scenarios, CAMPAIGN_INSTANCES, seed), campaign_base(seed, dict(params)),
                      jobs=os.cpu_count() or 1, desc=f"campaign seed {seed}")
    return list(summarize(scenarios, results))


def _render_campaign_seeds() -> str:
    """Pass counts per scenario of the seed-0 campaign and of the same campaign drawn with ``OTHER_SEEDS``."""
    seeds = (0, *OTHER_SEEDS)
    runs = {seed: {s.scenario: s for s in _campaign_summaries(seed)} for seed in seeds}
    names = [s.scenario for s in _campaign_summaries(0)]
    head = "| scenario | " + " | ".join(f"seed {k}" for k in seeds) + " |\n|---|" + "---|" * len(seeds) + "\n"
    rows = [f"| `{n}` | " + " | ".join(f"{runs[k][n].passed} / {runs[k][n].runs}" for k in seeds) + " |"
            for n in names]
    total = "| all | " + " | ".join(
        f"{sum(s.passed for s in runs[k].values())} / {sum(s.runs for s in runs[k].values())}" for k in seeds) + " |"
    return head + "\n".join(rows) + "\n" + total + "\n"


def _render_campaign() -> str:
    """``canhil campaign --instances 50`` (seed 0): the summary table, influence ranking, worst vehicles."""
    from canhil.campaign.report import summary_table, worst_vehicle

    summaries = _campaign_summaries()
    total, passed = sum(s.runs for s in summaries), sum(s.passed for s in summaries)
    worst = "\n".join(f"{s.scenario}: worst vehicle {worst_vehicle(s)}" for s in summaries)
    return f"```\n{summary_table(summaries)}\n{worst}\n\n{passed} passed, {total - passed} failed\n```\n"


def _render_campaign_rates() -> str:
    """One line per scenario with a box: its pass count over the campaign of :func:`_render_campaign`."""
    summaries = _campaign_summaries()
    rows = [f"| `{s.scenario}` | {s.passed} / {s.runs} | {100 * s.passed / s.runs:.0f} % |" for s in summaries]
    total, passed = sum(s.runs for s in summaries), sum(s.passed for s in summaries)
    return ("| scenario | vehicles passed | pass rate |\n|---|---|---|\n" + "\n".join(rows)
            + f"\n| all | {passed} / {total} | {100 * passed / total:.0f} % |\n")


def _render_ecu_campaign(prefix: str) -> str:
    """The campaign of :func:`_render_campaign`, the scenarios of one loop (``prefix``): pass count and
    every failed verdict with its number of runs."""
    rows = []
    for s in _campaign_summaries():
        if not s.scenario.startswith(prefix):
            continue
        failed = "; ".join(f"{name} ({n})" for name, n in s.failed_counts()) or "none"
        rows.append(f"| `{s.scenario}` | {s.passed} / {s.runs} | {failed} |")
    return "| scenario | vehicles passed | failed verdicts (runs) |\n|---|---|---|\n" + "\n".join(rows) + "\n"


TRACTION_SEEDS = (0, 1, 2, 3, 4)
"""Seeds of the traction campaigns of ``ecu-traction-fusion``."""
FORCE_VERDICT = "force estimate error (RMS / TireForceMax)"
TRACTION_SCENARIOS = ("traction_snow", "traction_wet", "traction_mu_jump", "traction_dry")


def _force_failures(summaries: list[Any]) -> int:
    """Runs failing the force-estimate verdict."""
    return sum(dict(s.failed_counts()).get(FORCE_VERDICT, 0) for s in summaries)


def _render_traction_fusion() -> str:
    """The traction campaigns of ``TRACTION_SEEDS`` with the force estimate's box fusion and without it
    (``--param box_fusion=0``): pass counts and the runs failing the force-estimate verdict."""
    head = ("| seed | snow | wet | mu_jump | dry | all | force-estimate failures | "
            "all, `box_fusion=0` | force-estimate failures, `box_fusion=0` |\n"
            "|---|---|---|---|---|---|---|---|---|\n")
    rows, totals = [], [0, 0, 0, 0, 0]
    for seed in TRACTION_SEEDS:
        on = _campaign_summaries(seed, TRACTION_SCENARIOS)
        off = _campaign_summaries(seed, TRACTION_SCENARIOS, (("box_fusion", 0.0),))
        n_on, n_off = sum(s.passed for s in on), sum(s.passed for s in off)
        runs = sum(s.runs for s in on)
        f_on, f_off = _force_failures(on), _force_failures(off)
        for i, v in enumerate((n_on, f_on, n_off, f_off, runs)):
            totals[i] += v
        rows.append(f"| {seed} | " + " | ".join(str(s.passed) for s in on)
                    + f" | {n_on} / {runs} | {f_on} | {n_off} / {runs} | {f_off} |")
    rows.append(f"| all | | | | | {totals[0]} / {totals[4]} | {totals[1]} | {totals[2]} / {totals[4]} | {totals[3]} |")
    return head + "\n".join(rows) + "\n"


MARGIN_TOLERANCE = 0.03
MARGIN_STEPS = 8


def _render_margins() -> str:
    """``canhil campaign --margin --tolerance 0.03 --max-steps 8`` over every scenario with a box."""
    import os

    from canhil.campaign.runner import campaign_base, campaign_scenarios, execute, margin_table, margins

    base = campaign_base(0)
    rows = []
    for s in campaign_scenarios([]):
        found, _ = margins(s, lambda tasks: execute(tasks, base, jobs=os.cpu_count() or 1, desc="margin"),
                           rel_tol=MARGIN_TOLERANCE, max_steps=MARGIN_STEPS)
        rows.extend(found)
    return (margin_table(rows) + f"\n\nTolerance {100 * MARGIN_TOLERANCE:g} % of the box's width, at most "
            f"{MARGIN_STEPS} probes per search: `canhil campaign SCENARIO --margin --tolerance {MARGIN_TOLERANCE:g} "
            f"--max-steps {MARGIN_STEPS}` prints a scenario's rows.\n")


def _render_faults_and_mutants() -> str:
    """``docs/hil.md``'s faults survived and mutation table (``hil_tests.mutants``), virtual time, seed 0."""
    from hil_tests.mutants import render_faults_section

    return render_faults_section()


def _render_traction_controllers() -> str:
    from tools.traction_campaign import render_controller_table

    return render_controller_table()


def _render_dtc_table() -> str:
    from tools.uds import dtc_table_markdown

    return dtc_table_markdown()


def _render_did_table() -> str:
    from tools.uds import did_table_markdown

    return did_table_markdown()


def _render_pta_step() -> str:
    from hil_tests.pta_scenarios import render_pta_table

    return render_pta_table()


def _render_order_closed_loop() -> str:
    from hil_tests.order_loop import render_order_table

    return render_order_table()


def _render_etc_table() -> str:
    from tools.etc_tables import render

    return render()


def _render_dut_contract(role: str, loop: str) -> str:
    from canhil.codec import default_network
    from canhil.dut.contract import contract_text

    return "```\n" + contract_text(role, loop, default_network()) + "\n```"


SECTIONS: dict[str, Section] = {
    "readme-verdict-table": Section("README.md", _render_verdict_table),
    "faults-and-mutants": Section("docs/hil.md", _render_faults_and_mutants, slow=True),
    "hil-verdict-table": Section("docs/hil.md", _render_verdict_table),
    "hil-failures": Section("docs/hil.md", _render_failures),
    "hil-scenario-vehicles": Section("docs/hil.md", _render_scenario_vehicles),
    "hil-campaign": Section("docs/hil.md", _render_campaign, slow=True),
    "readme-campaign-rates": Section("README.md", _render_campaign_rates, slow=True),
    "hil-campaign-seeds": Section("docs/hil.md", _render_campaign_seeds, slow=True),
    "hil-margins": Section("docs/hil.md", _render_margins, slow=True),
    "plants-tolerance-etc": Section("docs/plants.md", lambda: _tolerance_table("etc")),
    "plants-tolerance-pta": Section("docs/plants.md", lambda: _tolerance_table("pta")),
    "plants-tolerance-traction": Section("docs/plants.md", lambda: _tolerance_table("traction")),
    "ecu-traction-controllers": Section("docs/ecu.md", _render_traction_controllers),
    "diagnostics-dtc-table": Section("docs/diagnostics.md", _render_dtc_table),
    "diagnostics-did-table": Section("docs/diagnostics.md", _render_did_table),
    "ecu-pta-step": Section("docs/ecu.md", _render_pta_step),
    "ecu-order-closed-loop": Section("docs/ecu.md", _render_order_closed_loop),
    "ecu-etc-table": Section("docs/ecu.md", _render_etc_table),
    "ecu-etc-campaign": Section("docs/ecu.md", lambda: _render_ecu_campaign("etc_"), slow=True),
    "ecu-pta-campaign": Section("docs/ecu.md", lambda: _render_ecu_campaign("pta_"), slow=True),
    "ecu-traction-campaign": Section("docs/ecu.md", lambda: _render_ecu_campaign("traction_"), slow=True),
    "ecu-traction-fusion": Section("docs/ecu.md", _render_traction_fusion, slow=True),
    "dut-contract-ecu-etc": Section("docs/dut.md", lambda: _render_dut_contract("ecu", "etc")),
    "dut-contract-plant-etc": Section("docs/dut.md", lambda: _render_dut_contract("plant", "etc")),
}
"""Every generated section by name."""


def stale(names: list[str] | None = None, *, include_slow: bool = True) -> list[str]:
    """Names of the sections whose file differs from what they render now."""
    out = []
    for name, sec in SECTIONS.items():
        if (names and name not in names) or (sec.slow and not include_slow and not names):
            continue
        text = (ROOT / sec.path).read_text()
        if read_section(text, name) != _with_newline(sec.render()):
            out.append(name)
    return out


def _with_newline(body: str) -> str:
    return body if body.endswith("\n") else body + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m tools.docsync", description=__doc__.splitlines()[0])
    parser.add_argument("names", nargs="*", help="sections (default: all)")
    parser.add_argument("--check", action="store_true", help="only compare; exit 1 when a section is stale")
    parser.add_argument("--fast", action="store_true", help="leave out the slow=True sections (unless named)")
    args = parser.parse_args(argv)
    unknown = [n for n in args.names if n not in SECTIONS]
    if unknown:
        print(f"error: unknown section {', '.join(unknown)}; known: {', '.join(SECTIONS)}", file=sys.stderr)
        return 2
    if args.check:
        bad = stale(args.names or None, include_slow=not args.fast)
        for name in bad:
            print(f"stale: {name} in {SECTIONS[name].path} (python -m tools.docsync {name})")
        return 1 if bad else 0
    for name, sec in SECTIONS.items():
        if (args.names and name not in args.names) or (not args.names and args.fast and sec.slow):
            continue
        path = ROOT / sec.path
        path.write_text(replace_section(path.read_text(), name, sec.render()))
        print(f"wrote {name} in {sec.path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
