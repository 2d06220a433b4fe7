"""Run reports: the verdict table, ``report.json`` and JUnit XML."""

from __future__ import annotations

import json
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path

from canhil.scenario import RunResult


def _key_numbers(result: RunResult, limit: int = 3) -> str:
    return "; ".join(f"{v.name}={v.measured:.4g}{(' ' + v.unit) if v.unit else ''}"
                     for v in result.verdicts[:limit])


def verdict_table(groups: Sequence[Sequence[RunResult]]) -> str:
    """A plain-text table: one row per scenario, its verdict, key numbers, baselines."""
    rows = [("scenario", "verdict", "controller", "key numbers", "baseline")]
    for results in groups:
        main, baselines = results[0], results[1:]
        verdict = "PASS" if main.passed else "FAIL"
        base = " | ".join(f"{b.controller}: {_key_numbers(b, 2)}" for b in baselines) or "-"
        rows.append((main.scenario, verdict, main.controller, _key_numbers(main), base))
    widths = [max(len(r[i]) for r in rows) for i in range(4)]
    lines = []
    for k, row in enumerate(rows):
        cells = [row[i].ljust(widths[i]) for i in range(4)] + [row[4]]
        lines.append("  ".join(cells).rstrip())
        if k == 0:
            lines.append("  ".join("-" * w for w in widths) + "  --------")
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
