"""Run reports: the verdict table, ``report.json`` and JUnit XML."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from collections.abc import Mapping, Sequence
from pathlib import Path

from canhil.runner.scenario import RunResult, Verdict


def _value(v: Verdict) -> str:
    return f"{v.measured:.3g}{(' ' + v.unit) if v.unit else ''}"


def _key_numbers(result: RunResult, limit: int = 2) -> str:
    return "; ".join(f"{v.name} {_value(v)}" for v in result.verdicts[:limit])


def _baseline_numbers(main: RunResult, baseline: RunResult, limit: int = 2) -> str:
    """The baseline's values of the main result's key verdicts (by name), numbers only."""
    by_name = {v.name: v for v in baseline.verdicts}
    values = [_value(by_name[v.name]) if v.name in by_name else "-" for v in main.verdicts[:limit]]
    return f"{baseline.controller}: {'; '.join(values)}"


def time_scale_note(result: RunResult) -> str:
    """How a real-time result ran: ``x1 real time``, ``x4 slow``, with the runs ``--time-scale auto``
    needed and a schedule not held; empty for a virtual-time result (no ``time_scale`` metric)."""
    if "time_scale" not in result.metrics:
        return ""
    scale = result.metrics["time_scale"]
    parts = [f"x{scale:g} {'real time' if scale == 1.0 else 'slow'}"]
    runs = int(result.metrics.get("time_scale_runs", 1))
    if runs > 1:
        parts.append(f"{runs} runs from x{result.metrics.get('time_scale_first', 1.0):g}")
    if result.metrics.get("schedule_held", 1.0) != 1.0:
        parts.append("schedule not held")
    return ", ".join(parts)


def verdict_table(groups: Sequence[Sequence[RunResult]]) -> str:
    """A plain-text table: one row per scenario, its verdict, key numbers, the baselines' same numbers."""
    rows = [("scenario", "verdict", "controller", "key numbers", "baselines (same numbers)")]
    for results in groups:
        main, baselines = results[0], results[1:]
        verdict = "PASS" if main.passed else "FAIL"
        note = ", ".join(x for x in (time_scale_note(main),
                                     f"{len(main.not_judged)} not judged" if main.not_judged else "") if x)
        if note:
            verdict += f" ({note})"
        base = " | ".join(_baseline_numbers(main, b) for b in baselines) or "-"
        rows.append((main.scenario, verdict, main.controller, _key_numbers(main), base))
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    lines = []
    for k, row in enumerate(rows):
        cells = [row[i].ljust(widths[i]) for i in range(4)] + [row[4]]
        lines.append("  ".join(cells).rstrip())
        if k == 0:
            lines.append("  ".join("-" * w for w in widths) + "  " + "-" * len(row[4]))
    return "\n".join(lines)


VehicleInfo = tuple[str, Mapping[str, float]]
"""Which vehicle a scenario ran on: its label (``default``, ``nominal``, ``custom``) and factors."""


def vehicle_lines(scenarios: Sequence[str], vehicles: Sequence[VehicleInfo]) -> str:
    """One line per distinct vehicle: which scenarios ran on it (``vehicle default (a=1.1, ...): s1, s2``)."""
    from canhil.campaign.box import format_vehicle

    seen: dict[tuple[str, str], list[str]] = {}
    for name, (label, factors) in zip(scenarios, vehicles, strict=True):
        seen.setdefault((label, format_vehicle(factors)), []).append(name)
    return "\n".join(f"vehicle {label}" + (f" ({factors.replace(',', ', ')})" if factors != "nominal" else "")
                     + f": {', '.join(names)}" for (label, factors), names in seen.items())


def vehicle_json(vehicle: VehicleInfo) -> dict[str, object]:
    """The vehicle as ``report.json`` holds it."""
    return {"name": vehicle[0], "factors": dict(vehicle[1])}


def failures(groups: Sequence[Sequence[RunResult]]) -> str:
    """The failed verdicts, one per line."""
    out = []
    for results in groups:
        for v in results[0].verdicts:
            if not v.passed:
                out.append(f"{results[0].scenario}: FAIL {v}")
    return "\n".join(out)


def not_judged_lines(groups: Sequence[Sequence[RunResult]]) -> str:
    """The verdicts a run could not judge, one per line with the reason (neither passed nor failed)."""
    return "\n".join(f"{results[0].scenario}: NOT JUDGED {n.name} ({n.reason})"
                     for results in groups for n in results[0].not_judged)


def write_json(results: Sequence[RunResult], path: Path, extra: dict | None = None) -> None:
    payload = {"runs": [r.as_dict() for r in results], **(extra or {})}
    path.write_text(json.dumps(payload, indent=2, default=str) + "\n")


def write_junit(groups: Sequence[Sequence[RunResult]], path: Path,
                vehicles: Sequence[VehicleInfo] | None = None) -> None:
    """JUnit XML with one test case per scenario (baselines and the vehicle as properties)."""
    suite = ET.Element("testsuite", name="canhil", tests=str(len(groups)),
                       failures=str(sum(1 for g in groups if not g[0].passed)))
    for k, results in enumerate(groups):
        main = results[0]
        case = ET.SubElement(suite, "testcase", classname="canhil.hil", name=main.scenario,
                             time=f"{main.wall_s:.3f}")
        props = ET.SubElement(case, "properties")
        for key in ("time_scale", "time_scale_first", "time_scale_runs", "schedule_held"):
            if key in main.metrics:
                ET.SubElement(props, "property", name=key, value=f"{main.metrics[key]:g}")
        if vehicles is not None:
            label, factors = vehicles[k]
            ET.SubElement(props, "property", name="vehicle", value=label)
            for dim, factor in factors.items():
                ET.SubElement(props, "property", name=f"vehicle.{dim}", value=f"{factor:.6g}")
        for r in results:
            for v in r.verdicts:
                ET.SubElement(props, "property", name=f"{r.controller}:{v.name}", value=f"{v.measured:.6g}")
            for n in r.not_judged:
                ET.SubElement(props, "property", name=f"{r.controller}:{n.name}", value=f"not judged: {n.reason}")
        if main.not_judged:
            out = ET.SubElement(case, "system-out")
            out.text = "\n".join(str(n) for n in main.not_judged)
        if not main.passed:
            failed = [str(v) for v in main.verdicts if not v.passed]
            fail = ET.SubElement(case, "failure", message="; ".join(failed))
            fail.text = "\n".join(failed)
    path.parent.mkdir(parents=True, exist_ok=True)
    ET.ElementTree(suite).write(path, encoding="unicode", xml_declaration=True)


def _interactive(groups: Sequence[Sequence[RunResult]]) -> tuple[str, list[str]]:
    """plotly.js (inlined) and each scenario's interactive plots (:mod:`canhil.monitor.report`); empty
    when the plotting package is missing (the page keeps its PNG plots)."""
    try:
        from canhil.monitor.report import plot_section, plotly_script, scenario_figures
        from tools.decode import load_dbc

        script = plotly_script()
        db = load_dbc(None)
    except Exception:
        return "", ["" for _ in groups]
    sections = [plot_section(scenario_figures([(r.controller, r.log_path) for r in g], db), f"plot-{k}")
                for k, g in enumerate(groups)]
    return (script if any(sections) else ""), sections


def write_index(groups: Sequence[Sequence[RunResult]], out_dir: Path, descriptions: dict[str, str],
                title: str = "canhil run", interactive: bool = True) -> Path:
    """One page for the whole run: the verdict table, each scenario beside its baselines, interactive
    zoomable plots of its key signals (baselines overlaid; plotly.js inlined, so the page works offline and
    alone) and its PNG plots."""
    import html
    import os

    def esc(x: object) -> str:
        return html.escape(str(x))

    script, sections = _interactive(groups) if interactive else ("", ["" for _ in groups])

    passed = sum(1 for g in groups if g[0].passed)
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'>",
        f"<title>{esc(title)}</title>",
        "<style>body{font-family:system-ui,sans-serif;margin:2em;max-width:1200px}"
        "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:4px 8px;text-align:left}"
        "th{background:#f3f3f3}.PASS{color:#060;font-weight:bold}.FAIL{color:#b00;font-weight:bold}"
        "img{max-width:100%;border:1px solid #ddd;margin:4px 0}code{background:#f6f6f6}"
        ".iplot{width:100%;min-height:320px}</style>",
        script,
        "</head><body>",
        f"<h1>{esc(title)}</h1><p>{passed} of {len(groups)} scenarios passed.</p>",
        "<table><tr><th>scenario</th><th>verdict</th><th>controller</th><th>description</th></tr>",
    ]
    for g in groups:
        m = g[0]
        verdict = "PASS" if m.passed else "FAIL"
        parts.append(f"<tr><td><a href='#{esc(m.scenario)}'>{esc(m.scenario)}</a></td>"
                     f"<td class='{verdict}'>{verdict}</td><td>{esc(m.controller)}</td>"
                     f"<td>{esc(descriptions.get(m.scenario, ''))}</td></tr>")
    parts.append("</table>")
    for g, section in zip(groups, sections, strict=True):
        m = g[0]
        parts.append(f"<h2 id='{esc(m.scenario)}'>{esc(m.scenario)}</h2>")
        parts.append(f"<p>{esc(descriptions.get(m.scenario, ''))}</p>")
        header = "".join(f"<th>{esc(r.controller)}{' (under test)' if k == 0 else ' (baseline)'}</th>"
                         for k, r in enumerate(g))
        parts.append(f"<table><tr><th>verdict</th><th>limit</th>{header}</tr>")
        # rows by verdict name: a baseline may lack a verdict (or have its own)
        by_name = [{v.name: v for v in r.verdicts} for r in g]
        names = list(dict.fromkeys(v.name for r in g for v in r.verdicts))
        for name in names:
            v = next(d[name] for d in by_name if name in d)
            cells = []
            for d in by_name:
                rv = d.get(name)
                if rv is None:
                    cells.append("<td>-</td>")
                else:
                    cls = "PASS" if rv.passed else "FAIL"
                    cells.append(f"<td class='{cls}'>{rv.measured:.4g} {esc(rv.unit)}</td>")
            parts.append(f"<tr><td>{esc(v.name)}</td><td>{esc(v.comparison)} {v.limit:.4g} {esc(v.unit)}</td>"
                         f"{''.join(cells)}</tr>")
        for n in m.not_judged:
            parts.append(f"<tr><td>{esc(n.name)}</td><td>-</td><td colspan='{len(g)}'>not judged: "
                         f"{esc(n.reason)}</td></tr>")
        parts.append("</table>")
        metric_names = list(dict.fromkeys(k for r in g for k in r.metrics))
        if metric_names:
            parts.append("<details><summary>metrics</summary><table><tr><th>metric</th>"
                         + "".join(f"<th>{esc(r.controller)}</th>" for r in g) + "</tr>")
            for key in metric_names:
                row = "".join(f"<td>{r.metrics[key]:.4g}</td>" if key in r.metrics else "<td>-</td>"
                              for r in g)
                parts.append(f"<tr><td>{esc(key)}</td>{row}</tr>")
            parts.append("</table></details>")
        parts.append(section)
        for r in g:
            log = os.path.relpath(r.log_path, out_dir)
            parts.append(f"<p>{esc(r.controller)}: log <code>{esc(log)}</code>, "
                         f"{r.sim_s:g} s simulated in {r.wall_s:.2f} s</p>")
            for plot in r.plots:
                parts.append(f"<img src='{esc(os.path.relpath(plot, out_dir))}' alt='{esc(plot.name)}'>")
    parts.append("</body></html>")
    path = out_dir / "index.html"
    out_dir.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(parts))
    return path
