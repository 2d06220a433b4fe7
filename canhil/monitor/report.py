"""Interactive plots for the run report (``DIR/index.html`` of ``canhil run``).

Each scenario's key signals are the monitor's panels (:data:`canhil.monitor.core.DEFAULT_PANELS`) whose loop
signal is in its log: decoded with the vectorized decoder, every k-th sample kept (at most
:data:`MAX_POINTS` a trace), the run under test drawn solid and each baseline dashed on the same axes (the
tester's commands, ``Driver_Cmd``, once, from the run under test). plotly.js is inlined into the page once
(from the ``plotly`` wheel's package data): the file works offline and on its own.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path
from typing import Any

import numpy as np

from canhil.monitor.core import DEFAULT_ANCHORS, DEFAULT_PANELS

MAX_POINTS = 4000
"""Samples per trace in the page."""
SHARED_MESSAGES = ("Driver_Cmd",)
"""Messages the tester sends: the same for the run under test and its baselines, drawn once."""
DASHES = ("solid", "dash", "dot", "dashdot", "longdash")


def log_signals(path: Path, keys: Sequence[str], db: Any) -> dict[str, tuple[np.ndarray, np.ndarray]]:
    """``Message.Signal`` -> ``(t, values)`` from the log (``t`` in seconds from its first frame)."""
    from tools.problems import Problems
    from tools.readers import read_log
    from tools.vdecode import Decoder

    wanted: dict[str, set[str]] = {}
    for key in keys:
        message, _, signal = key.partition(".")
        wanted.setdefault(message, set()).add(signal)
    decoder = Decoder(db, messages=list(wanted), signals=sorted({s for v in wanted.values() for s in v}))
    parts: dict[str, list[tuple[np.ndarray, np.ndarray]]] = {}
    t0: float | None = None
    for chunk in read_log(path, Problems(max_shown=0)):
        if not chunk.n:
            continue
        t0 = float(chunk.timestamp[0]) if t0 is None else t0
        for block in decoder.decode(chunk, Problems(max_shown=0), str(path)):
            for signal in wanted.get(block.plan.name, ()):
                col = block.columns.get(signal)
                if col is None:
                    continue
                sel = col.present if col.present is not None else slice(None)
                parts.setdefault(f"{block.plan.name}.{signal}", []).append(
                    (block.timestamp[sel] - t0, col.values[sel].astype(np.float64)))
    return {k: (np.concatenate([p[0] for p in v]), np.concatenate([p[1] for p in v])) for k, v in parts.items()}


def _thin(t: np.ndarray, v: np.ndarray) -> tuple[list[float], list[float | None]]:
    if t.size > MAX_POINTS:
        k = -(-t.size // MAX_POINTS)
        keep = np.arange(t.size - 1, -1, -k)[::-1]
        t, v = t[keep], v[keep]
    return [round(x, 6) for x in t.tolist()], [None if x != x else x for x in v.tolist()]


def scenario_figures(runs: Sequence[tuple[str, Path]], db: Any) -> list[dict[str, Any]]:
    """Plotly figures (``{"data": [...], "layout": {...}}``) of one scenario: its ``(controller, log)``
    runs, the first under test, the others its baselines."""
    keys = sorted({k for _, sigs in DEFAULT_PANELS for k in sigs})
    decoded = []
    for controller, path in runs:
        try:
            decoded.append((controller, log_signals(path, keys, db)))
        except Exception:  # a log the readers cannot take: no plot of it (the verdicts say why)
            decoded.append((controller, {}))
    if not decoded:
        return []
    main = decoded[0][1]
    figures = []
    for title, sigs in DEFAULT_PANELS:
        anchor = DEFAULT_ANCHORS.get(title)
        if (anchor is not None and anchor not in main) or not any(k in main for k in sigs):
            continue
        traces = []
        for color, key in enumerate(sigs):
            for n, (controller, signals) in enumerate(decoded):
                if key not in signals or (n > 0 and key.split(".")[0] in SHARED_MESSAGES):
                    continue
                t, v = _thin(*signals[key])
                label = key if key.split(".")[0] in SHARED_MESSAGES else f"{key} ({controller}"
                label += "" if key.split(".")[0] in SHARED_MESSAGES else (" under test)" if n == 0 else " baseline)")
                traces.append({"x": t, "y": v, "name": label, "type": "scatter", "mode": "lines",
                               "line": {"width": 1.5 if n == 0 else 1.2, "dash": DASHES[n % len(DASHES)],
                                        "shape": "hv" if key == "PTA_ValveCmd.Valve" else "linear"},
                               "legendgroup": key, "marker": {"color": None},
                               "colorway_index": color})
        layout = {"title": {"text": title, "font": {"size": 14}}, "height": 320,
                  "margin": {"l": 60, "r": 10, "t": 40, "b": 40}, "xaxis": {"title": {"text": "s"}},
                  "legend": {"orientation": "h", "y": -0.25}}
        figures.append({"data": traces, "layout": layout})
    return figures


def plot_section(figures: list[dict[str, Any]], prefix: str) -> str:
    """``<div>``s and a script that draws ``figures`` (the page must include :func:`plotly_script` once)."""
    if not figures:
        return ""
    divs = "".join(f"<div class='iplot' id='{prefix}-{i}'></div>" for i in range(len(figures)))
    data = json.dumps(figures, separators=(",", ":")).replace("</", "<\\/")
    return (f"<div class='iplots'>{divs}</div><script>canhilPlots('{prefix}', {data});</script>")


def plotly_script() -> str:
    """plotly.js inlined, and the page's tiny drawing function."""
    from canhil.monitor.server import plotly_js_path

    js = plotly_js_path().read_text(encoding="utf-8").replace("</script", "<\\/script")
    helper = """
window.canhilPlotsDrawn = 0;
function canhilPlots(prefix, figures) {
  const colors = ['#1f77b4', '#ff7f0e', '#2ca02c', '#d62728', '#9467bd'];
  figures.forEach((fig, i) => {
    fig.data.forEach((tr) => { tr.line.color = colors[tr.colorway_index % colors.length];
                               delete tr.colorway_index; delete tr.marker; });
    Plotly.newPlot(`${prefix}-${i}`, fig.data, fig.layout, {responsive: true, displaylogo: false})
      .then(() => { window.canhilPlotsDrawn += 1; });
  });
}
"""
    return f"<script>{js}</script><script>{helper}</script>"
