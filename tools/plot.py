"""Plot decoded signals of a CAN log to a PNG (matplotlib, Agg backend).

Signals are named ``Signal`` (when one message of the DBC has it, or
``--messages`` narrows it to one), ``Message.Signal``, or globs of either
(``ETC_*.Motor*``). Each signal gets its own subplot sharing the time axis,
or all share one with ``overlay``; axes are labelled with the DBC units, and
signals with a value table are drawn as steps with the names on the axis.
"""

from __future__ import annotations

import difflib
import fnmatch
from collections.abc import Sequence
from dataclasses import dataclass, field
from datetime import datetime, timezone
from pathlib import Path
from typing import Any

import numpy as np

from canhil.errors import UserError
from tools.problems import Problems
from tools.readers import read_log
from tools.vdecode import Decoder, SignalPlan


@dataclass
class Trace:
    """The samples of one signal."""

    message: str
    signal: SignalPlan
    times: list[np.ndarray] = field(default_factory=list)
    values: list[np.ndarray] = field(default_factory=list)

    @property
    def label(self) -> str:
        return f"{self.message}.{self.signal.name}"

    def arrays(self) -> tuple[np.ndarray, np.ndarray]:
        if not self.times:
            return np.zeros(0), np.zeros(0)
        return np.concatenate(self.times), np.concatenate(self.values)


def resolve_signals(db: Any, specs: Sequence[str], messages: Sequence[str] | None = None
                    ) -> list[tuple[str, str]]:
    """``(message, signal)`` pairs the ``specs`` name, in the order given.

    Raises
    ------
    UserError
        A spec matches nothing, or a plain signal name is in several messages.
    """
    candidates = [(m.name, s.name) for m in db.messages
                  if messages is None or any(fnmatch.fnmatchcase(m.name, p) for p in messages)
                  for s in m.signals]
    out: list[tuple[str, str]] = []
    for spec in specs:
        wildcard = any(c in spec for c in "*?[")
        if "." in spec:
            mpat, _, spat = spec.partition(".")
            found = [(m, s) for m, s in candidates
                     if fnmatch.fnmatchcase(m, mpat) and fnmatch.fnmatchcase(s, spat)]
        else:
            found = [(m, s) for m, s in candidates if fnmatch.fnmatchcase(s, spec)]
        if not found:
            names = sorted({s for _, s in candidates} | {f"{m}.{s}" for m, s in candidates})
            close = difflib.get_close_matches(spec, names, n=3)
            hint = f"; did you mean {', '.join(close)}?" if close else ""
            raise UserError(f"no signal {spec!r} in the DBC{' among --messages' if messages else ''}{hint}")
        if len(found) > 1 and not wildcard:
            listed = ", ".join(f"{m}.{s}" for m, s in found)
            raise UserError(f"signal {spec!r} is in several messages ({listed}); "
                            "name it Message.Signal or narrow with --messages")
        for pair in found:
            if pair not in out:
                out.append(pair)
    return out


def collect(log: str | Path, db: Any, pairs: Sequence[tuple[str, str]], problems: Problems,
            fmt: str | None = None) -> list[Trace]:
    """Decode only the signals of ``pairs`` from ``log``."""
    wanted_messages = sorted({m for m, _ in pairs})
    decoder = Decoder(db, wanted_messages, [f"{m}.{s}" for m, s in pairs])
    traces: dict[tuple[str, str], Trace] = {}
    for plan in decoder.plans.values():
        for sp in plan.signals:
            if (plan.name, sp.name) in pairs:
                traces[(plan.name, sp.name)] = Trace(plan.name, sp)
    for chunk in read_log(log, problems, fmt=fmt):
        for blk in decoder.decode(chunk, problems, str(log)):
            for name, col in blk.columns.items():
                tr = traces.get((blk.plan.name, name))
                if tr is None:
                    continue
                values = col.values
                if values.dtype == object:
                    values = np.array([float(v) for v in values.tolist()])
                t = blk.timestamp
                if col.present is not None:
                    t, values = t[col.present], values[col.present]
                tr.times.append(t)
                tr.values.append(values.astype(np.float64))
    return [traces[p] for p in pairs if p in traces]


def _axis_label(tr: Trace, with_message: bool) -> str:
    name = tr.label if with_message else tr.signal.name
    return f"{name} [{tr.signal.unit}]" if tr.signal.unit else name


def plot_traces(traces: Sequence[Trace], output: str | Path, *, overlay: bool = False,
                title: str | None = None, width_in: float = 10.0) -> tuple[float | None, int]:
    """Draw the traces into a PNG; returns the time origin (POSIX s) and the samples drawn."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    data = [(tr, *tr.arrays()) for tr in traces]
    starts = [t[0] for _, t, _ in data if t.size]
    t0 = float(min(starts)) if starts else None
    n_axes = 1 if overlay else max(1, len(data))
    fig = Figure(figsize=(width_in, 1.0 + (4.0 if overlay else 1.9 * n_axes)), layout="constrained")
    FigureCanvasAgg(fig)
    axes = fig.subplots(n_axes, 1, sharex=True, squeeze=False)[:, 0]
    samples = 0
    for i, (tr, t, v) in enumerate(data):
        ax = axes[0 if overlay else i]
        x = t - t0 if t0 is not None else t
        samples += int(v.size)
        choices = tr.signal.choices
        if choices:
            ax.step(x, v, where="post", label=tr.label, linewidth=1.0)
            ticks = sorted(choices)
            if not overlay:
                ax.set_yticks(ticks, [choices[k] for k in ticks])
        else:
            ax.plot(x, v, label=tr.label, linewidth=0.8, marker="." if v.size < 200 else None,
                    markersize=3)
        if not v.size:
            ax.text(0.5, 0.5, "no frames", transform=ax.transAxes, ha="center", va="center")
        if not overlay:
            ax.set_title(tr.label, loc="left", fontsize="medium")
            ax.set_ylabel(f"[{tr.signal.unit}]" if tr.signal.unit else "")
        ax.grid(True, alpha=0.3)
    if overlay:
        units = sorted({tr.signal.unit for tr in traces if tr.signal.unit})
        axes[0].set_ylabel(" / ".join(units) if units else "value")
        axes[0].legend(labels=[_axis_label(tr, True) for tr in traces], loc="best", fontsize="small")
    origin = (datetime.fromtimestamp(t0, tz=timezone.utc).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3] + " UTC"
              if t0 is not None else "")
    axes[-1].set_xlabel(f"time [s] since {origin}" if origin else "time [s]")
    if title:
        fig.suptitle(title)
    try:
        fig.savefig(str(output), dpi=100)
    except OSError as exc:
        raise UserError(f"{output}: cannot write: {exc.strerror or exc}") from None
    return t0, samples
