"""Run reports: the verdict table, ``report.json`` and JUnit XML."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path

from canhil.scenario import RunResult, Verdict


def _value(v: Verdict) -> str:
    return f"{v.measured:.3g}{(' ' + v.unit) if v.unit else ''}"


def _key_numbers(result: RunResult, limit: int = 2) -> str:
    return "; ".join(f"{v.name} {_value(v)}" for v in result.verdicts[:limit])


def _baseline_numbers(main: RunResult, baseline: RunResult, limit: int = 2) -> str:
    """The baseline's values of the main result's key verdicts (by name), numbers only."""
    by_name = {v.name: v for v in baseline.verdicts}
    values = [_value(by_name[v.name]) if v.name in by_name else "-" for v in main.verdicts[:limit]]
    return f"{baseline.controller}: {'; '.join(values)}"


def verdict_table(groups: Sequence[Sequence[RunResult]]) -> str:
    """A plain-text table: one row per scenario, its verdict, key numbers, the baselines' same numbers."""
    rows = [("scenario", "verdict", "controller", "key numbers", "baselines (same numbers)")]
    for results in groups:
        main, baselines = results[0], results[1:]
        verdict = "PASS" if main.passed else "FAIL"
        scale = main.metrics.get("time_scale", 1.0)
        if scale != 1.0:
            verdict += f" (x{scale:g} slow)"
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


def failures(groups: Sequence[Sequence[RunResult]]) -> str:
    """The failed verdicts, one per line."""
    out = []
    for results in groups:
        for v in results[0].verdicts:
            if not v.passed:
                out.append(f"{results[0].scenario}: FAIL {v}")
    return "\n".join(out)


def write_json(results: Sequence[RunResult], path: Path, extra: dict | None = None) -> None:
    payload = {"runs": [r.as_dict() for r in results], **(extra or {})}
    path.write_text(json.dumps(payload, indent=2, default=str) + "\n")


def write_junit(groups: Sequence[Sequence[RunResult]], path: Path) -> None:
    """JUnit XML with one test case per scenario (baselines as properties)."""
    suite = ET.Element("testsuite", name="canhil", tests=str(len(groups)),
                       failures=str(sum(1 for g in groups if not g[0].passed)))
    for results in groups:
        main = results[0]
        case = ET.SubElement(suite, "testcase", classname="canhil.hil", name=main.scenario,
                             time=f"{main.wall_s:.3f}")
        props = ET.SubElement(case, "properties")
        for r in results:
            for v in r.verdicts:
                ET.SubElement(props, "property", name=f"{r.controller}:{v.name}", value=f"{v.measured:.6g}")
        if not main.passed:
            failed = [str(v) for v in main.verdicts if not v.passed]
            fail = ET.SubElement(case, "failure", message="; ".join(failed))
            fail.text = "\n".join(failed)
    path.parent.mkdir(parents=True, exist_ok=True)
    ET.ElementTree(suite).write(path, encoding="unicode", xml_declaration=True)


def write_index(groups: Sequence[Sequence[RunResult]], out_dir: Path, descriptions: dict[str, str],
                title: str = "canhil run") -> Path:
    """One static page for the whole run: the verdict table, each scenario beside its baselines, plots inline."""
    import html
    import os

    def esc(x: object) -> str:
        return html.escape(str(x))

    passed = sum(1 for g in groups if g[0].passed)
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'>",
        f"<title>{esc(title)}</title>",
        "<style>body{font-family:system-ui,sans-serif;margin:2em;max-width:1200px}"
        "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:4px 8px;text-align:left}"
        "th{background:#f3f3f3}.PASS{color:#060;font-weight:bold}.FAIL{color:#b00;font-weight:bold}"
        "img{max-width:100%;border:1px solid #ddd;margin:4px 0}code{background:#f6f6f6}</style></head><body>",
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
    for g in groups:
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
