"""``canhil monitor --tui``: the message table, the ECU state and sparklines in a terminal (rich).

For SSH sessions: the same :class:`~canhil.monitor.core.MonitorCore` as the page, redrawn twice a second
with ``rich.live.Live``; a sparkline is the last :data:`SPARK_WIDTH` bins of a signal's ring buffer (the
mean of each bin), scaled to its own range.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np

from canhil.monitor.core import MonitorCore
from canhil.monitor.sources import RESET

BLOCKS = "▁▂▃▄▅▆▇█"
SPARK_WIDTH = 60
SPARK_SECONDS = 10.0
REDRAW_S = 0.5


def sparkline(t: np.ndarray, v: np.ndarray, t_end: float, seconds: float = SPARK_SECONDS,
              width: int = SPARK_WIDTH) -> str:
    """``width`` block characters: the mean of ``v`` in each of ``width`` bins of the last ``seconds`` before
    ``t_end`` (a blank where a bin has no sample), scaled from the minimum to the maximum shown."""
    sel = t > t_end - seconds
    t, v = t[sel], v[sel]
    if not t.size:
        return " " * width
    bins = np.clip(((t - (t_end - seconds)) / seconds * width).astype(np.int64), 0, width - 1)
    counts = np.bincount(bins, minlength=width)
    sums = np.bincount(bins, weights=v, minlength=width)
    means = np.divide(sums, counts, out=np.full(width, np.nan), where=counts > 0)
    lo, hi = np.nanmin(means), np.nanmax(means)
    span = hi - lo if hi > lo else 1.0
    out = []
    for m in means.tolist():
        out.append(" " if m != m else BLOCKS[min(int((m - lo) / span * (len(BLOCKS) - 1) + 0.5), len(BLOCKS) - 1)])
    return "".join(out)


def render(core: MonitorCore, source: Any) -> Any:
    """One frame of the view (a rich renderable)."""
    from rich.console import Group
    from rich.table import Table
    from rich.text import Text

    res = core.table()
    head = Text(f"canhil monitor: {source.kind} {source.name}  t = {core.span():.2f} s  {core.frames} frames"
                + (f"  bus load {100 * res['load_now']:.1f} %" if res.get("load_now") is not None else ""),
                style="bold")
    table = Table(box=None, pad_edge=False, header_style="bold")
    for col in ("message", "id", "count", "cycle", "period ms", "p99", "jitter", "viol", "tmo", "crc", "lost",
                "last values"):
        table.add_column(col, justify="left" if col in ("message", "last values") else "right")

    def f(x: Any) -> str:
        return "-" if x is None else f"{x:.3f}"

    for m in res["messages"]:
        last = " ".join(f"{k}={v:.6g}" if isinstance(v, float) else f"{k}={v}"
                        for k, v in m.get("last", {}).items() if k not in ("CRC", "Counter"))
        bad = "red" if m["cycle_violations"] or m["crc_errors"] or m["lost_frames"] else ""
        table.add_row(m["message"], f"0x{m['id']:X}", str(m["count"]), str(m["cycle_ms"] or "-"),
                      f(m["period_mean_ms"]), f(m["period_p99_ms"]), f(m["jitter_ms"]), str(m["cycle_violations"]),
                      str(m["timeouts"]), str(m["crc_errors"]) if m["e2e"] else "-",
                      str(m["lost_frames"]) if m["e2e"] else "-", last[:60], style=bad)
    ecu = core.ecu_state()["status"]
    ecu_line = Text("ECU: " + ("  ".join(f"{k} {v}" for k, v in ecu.items() if k != "t") if ecu else "no ECU_Status"))
    sparks = Table(box=None, pad_edge=False, show_header=False)
    sparks.add_column("signal")
    sparks.add_column("last", justify="right")
    sparks.add_column(f"last {SPARK_SECONDS:g} s")
    t_end = core.span()
    for key, ring in core.rings.items():
        t, v = ring.since(0)
        if t.size:
            sparks.add_row(key, f"{v[-1]:.4g}", sparkline(t, v, t_end), style="cyan")
    lt, lv = core.load.since(0)
    if lt.size:
        sparks.add_row("bus load %", f"{100 * lv[-1]:.1f}", sparkline(lt, 100 * lv, t_end), style="magenta")
    return Group(head, ecu_line, table, sparks)


def run_tui(core: MonitorCore, source: Any, duration: float | None = None, console: Any = None) -> None:
    """Drain ``source`` into ``core`` and redraw until ``duration`` seconds passed (or Ctrl-C)."""
    from rich.live import Live

    end = None if duration is None else time.monotonic() + duration
    with Live(render(core, source), console=console, refresh_per_second=4, screen=False) as live:
        try:
            while end is None or time.monotonic() < end:
                for item in source.drain():
                    if isinstance(item, str) and item == RESET:
                        core.reset()
                    else:
                        core.add(item)
                live.update(render(core, source))
                time.sleep(REDRAW_S)
        except KeyboardInterrupt:
            pass
