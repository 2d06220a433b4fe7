"""What a campaign writes: the text summary, ``campaign.csv``, a robustness plot per scenario, ``index.html``."""

from __future__ import annotations

import csv
import html
import math
from collections.abc import Sequence
from pathlib import Path

from canhil.campaign.runner import Summary, describe_verdict, run_margin


def summary_table(summaries: Sequence[Summary]) -> str:
    """One row per scenario: runs, passed, pass rate, the worst instance; then the influence ranking."""
    head = ("scenario", "runs", "passed", "pass rate", "worst instance")
    rows = [(s.scenario, str(s.runs), str(s.passed), f"{100 * s.pass_rate:.0f} %", s.worst_line())
            for s in summaries]
    widths = [max(len(r[i]) for r in [head, *rows]) for i in range(4)]
    lines = ["  ".join(h.ljust(w) for h, w in zip(head[:4], widths, strict=True)) + "  " + head[4],
             "  ".join("-" * w for w in widths) + "  " + "-" * max(len(r[4]) for r in [head, *rows])]
    lines += ["  ".join(c.ljust(w) for c, w in zip(r[:4], widths, strict=True)) + "  " + r[4] for r in rows]
    lines.append("")
    for s in summaries:
        top = ", ".join(f"{d} ({rho:+.2f})" for d, rho in s.influence[:3])
        lines.append(f"{s.scenario}: most influential (Spearman rho of factor vs margin): {top}")
    for s in summaries:
        failed = s.failed_counts()
        if failed:
            shown = "; ".join(f"{name} ({n})" for name, n in failed[:4])
            lines.append(f"{s.scenario}: failed verdicts (runs): {shown}{'; ...' if len(failed) > 4 else ''}")
    return "\n".join(lines)


def worst_vehicle(summary: Summary) -> str:
    r = summary.worst()
    return ", ".join(f"{k}={v:.4g}" for k, v in r["vehicle"].items())


def _key_names(summary: Summary, k: int = 2) -> list[str]:
    for r in summary.results:
        if r["limits"]:
            return list(r["limits"])[:k]
    return []


def write_csv(summaries: Sequence[Summary], path: Path) -> None:
    """``campaign.csv``: one row per run; the instance, its noise seed, its factors (empty where a
    scenario's box lacks the dimension), pass, margin and the verdict that sets it, the first two verdicts' values (the
    scenario's key numbers), the failed verdicts."""
    dims: list[str] = []
    for s in summaries:
        for r in s.results:
            dims += [d for d in r["vehicle"] if d not in dims]
    path.parent.mkdir(parents=True, exist_ok=True)
    with path.open("w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["scenario", "instance", "seed", *dims, "passed", "margin", "margin_verdict",
                    "key1", "key1_value", "key2", "key2_value", "failed", "wall_s"])
        for s in summaries:
            keys = _key_names(s)
            for r in s.results:
                margin, name = run_margin(r)
                values = []
                for k in range(2):
                    key = keys[k] if k < len(keys) else ""
                    values += [key, repr(r["verdicts"][key]) if key in r["verdicts"] else ""]
                factors = [repr(r["vehicle"][d]) if d in r["vehicle"] else "" for d in dims]
                w.writerow([s.scenario, r["case"]["instance"], r["case"].get("seed", ""), *factors,
                            int(r["passed"]), repr(margin), name, *values, ";".join(r["failed"]),
                            f"{r['wall_s']:.3f}"])


def plot(summary: Summary, path: Path) -> Path:
    """Pass (o) / fail (x) of every instance over the two most influential dimensions, coloured by the
    run's margin (the colour scale clipped at the 90th percentile of the finite |margins|, 5 % to 100 %)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    dims = [d for d, _ in summary.influence[:2]]
    if len(dims) < 2:
        dims = (dims * 2)[:2]
    fig, ax = plt.subplots(figsize=(6.4, 4.8))
    finite = sorted(abs(m) for m in summary.margins() if math.isfinite(m))
    scale = min(1.0, max(0.05, finite[int(0.9 * (len(finite) - 1))] if finite else 1.0))
    margins = [max(-scale, min(scale, m)) if not math.isnan(m) else -scale for m in summary.margins()]
    for passed, marker in ((True, "o"), (False, "X")):
        pts = [(r["vehicle"][dims[0]], r["vehicle"][dims[1]], m)
               for r, m in zip(summary.results, margins, strict=True) if r["passed"] == passed]
        if pts:
            sc = ax.scatter([p[0] for p in pts], [p[1] for p in pts], c=[p[2] for p in pts], cmap="RdYlGn",
                            vmin=-scale, vmax=scale, marker=marker, s=60 if passed else 80, edgecolors="k",
                            linewidths=0.5, label="pass" if passed else "fail")
    fig.colorbar(sc, ax=ax, label=f"margin to the nearest limit (relative, clipped to +-{scale:.2g})")
    rho = dict(summary.influence)
    ax.set_xlabel(f"{dims[0]} (rho {rho.get(dims[0], 0):+.2f})")
    ax.set_ylabel(f"{dims[1]} (rho {rho.get(dims[1], 0):+.2f})")
    ax.set_title(f"{summary.scenario}: {summary.passed}/{summary.runs} passed")
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=90)
    plt.close(fig)
    return path


def write_index(summaries: Sequence[Summary], out_dir: Path, *, command: str, plots: Sequence[Path],
                wall_s: float, where: str) -> Path:
    """``out_dir/index.html``: the summary table, per scenario its plot, influence ranking and worst runs."""
    def esc(x: object) -> str:
        return html.escape(str(x))

    total = sum(s.runs for s in summaries)
    passed = sum(s.passed for s in summaries)
    parts = [
        "<!doctype html><html><head><meta charset='utf-8'><title>canhil campaign</title>",
        "<style>body{font-family:system-ui,sans-serif;margin:2em;max-width:1200px}"
        "table{border-collapse:collapse;margin:1em 0}td,th{border:1px solid #ccc;padding:4px 8px;text-align:left}"
        "th{background:#f3f3f3}.PASS{color:#060;font-weight:bold}.FAIL{color:#b00;font-weight:bold}"
        "img{max-width:100%;border:1px solid #ddd}code{background:#f6f6f6}</style></head><body>",
        f"<h1>canhil campaign</h1><p><code>{esc(command)}</code>: {passed} of {total} runs passed "
        f"({total} runs on {esc(where)} in {wall_s:.1f} s).</p>",
        "<table><tr><th>scenario</th><th>runs</th><th>passed</th><th>pass rate</th><th>worst instance</th></tr>",
    ]
    for s in summaries:
        cls = "PASS" if s.passed == s.runs else "FAIL"
        parts.append(f"<tr><td><a href='#{esc(s.scenario)}'>{esc(s.scenario)}</a></td><td>{s.runs}</td>"
                     f"<td class='{cls}'>{s.passed}</td><td>{100 * s.pass_rate:.0f} %</td>"
                     f"<td>{esc(s.worst_line())}</td></tr>")
    parts.append("</table>")
    for s, png in zip(summaries, plots, strict=True):
        parts.append(f"<h2 id='{esc(s.scenario)}'>{esc(s.scenario)}</h2>")
        parts.append(f"<img src='{esc(png.relative_to(out_dir))}' alt='robustness of {esc(s.scenario)}'>")
        parts.append("<p>Influence: Spearman rank correlation of each factor with the runs' margin.</p>"
                     "<table><tr><th>dimension</th><th>rho</th></tr>")
        parts += [f"<tr><td>{esc(d)}</td><td>{rho:+.2f}</td></tr>" for d, rho in s.influence]
        parts.append("</table><p>The five worst runs:</p><table><tr><th>instance</th><th>verdict</th>"
                     "<th>nearest limit</th><th>failed</th><th>vehicle</th></tr>")
        margins = s.margins()
        order = sorted(range(s.runs), key=lambda k: margins[k])[:5]
        for k in order:
            r = s.results[k]
            cls = "PASS" if r["passed"] else "FAIL"
            vehicle = ", ".join(f"{d}={v:.3g}" for d, v in r["vehicle"].items())
            parts.append(f"<tr><td>{esc(r['case']['instance'])}</td><td class='{cls}'>{cls}</td>"
                         f"<td>{esc(describe_verdict(r, run_margin(r)[1]))}</td>"
                         f"<td>{esc('; '.join(r['failed']) or '-')}</td><td>{esc(vehicle)}</td></tr>")
        parts.append("</table>")
    parts.append("</body></html>")
    path = out_dir / "index.html"
    out_dir.mkdir(parents=True, exist_ok=True)
    path.write_text("\n".join(parts))
    return path
