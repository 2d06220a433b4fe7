"""Stimulus profiles: a signal's value as a function of time (s since the profile starts).

A profile is any ``Callable[[float], float]``. These build the usual ones: a
constant, steps, ramps, linear interpolation through points, a column of a CSV
file, a signal of a recorded bus log. They are what :meth:`canhil.testing.Bench.profile`
plays into a tester-side signal.
"""

from __future__ import annotations

import bisect
import csv
from collections.abc import Callable, Sequence
from pathlib import Path

from canhil.errors import UserError

Profile = Callable[[float], float]


def constant(value: float) -> Profile:
    """``value`` at every time."""
    v = float(value)

    def profile(time_s: float) -> float:
        return v

    return profile


def steps(times: Sequence[float], values: Sequence[float]) -> Profile:
    """Piecewise-constant profile: ``values[k]`` from ``times[k]`` on (``values[0]`` before)."""
    t = [float(x) for x in times]
    v = [float(x) for x in values]
    if len(t) != len(v) or not t:
        raise ValueError(f"steps: {len(t)} times and {len(v)} values")

    def profile(time_s: float) -> float:
        return v[max(bisect.bisect_right(t, time_s) - 1, 0)]

    return profile


def piecewise_linear(times: Sequence[float], values: Sequence[float]) -> Profile:
    """Linear interpolation between ``(times[k], values[k])``, held at the ends."""
    t = [float(x) for x in times]
    v = [float(x) for x in values]
    if len(t) != len(v) or not t:
        raise ValueError(f"piecewise_linear: {len(t)} times and {len(v)} values")

    def profile(time_s: float) -> float:
        k = bisect.bisect_right(t, time_s)
        if k == 0:
            return v[0]
        if k == len(t):
            return v[-1]
        t0, t1 = t[k - 1], t[k]
        return v[k - 1] + (v[k] - v[k - 1]) * (time_s - t0) / (t1 - t0)

    return profile


def ramp(start: float, end: float, duration_s: float) -> Profile:
    """From ``start`` to ``end`` linearly over ``duration_s``, then held at ``end``."""
    if not duration_s > 0:
        raise ValueError(f"ramp: duration {duration_s!r} s must be positive")
    return piecewise_linear([0.0, duration_s], [start, end])


def _column(header: list[str] | None, column: int | str, path: Path) -> int:
    if isinstance(column, int):
        return column
    if header is None or column not in header:
        found = ", ".join(header or [])
        raise UserError(f"{path}: no column {column!r} (header: {found or 'none'})")
    return header.index(column)


def from_csv(path: str | Path, time_column: int | str = 0, value_column: int | str = 1, *,
             hold: bool = False) -> Profile:
    """A profile from two columns of a CSV file (time in s, value), linearly interpolated
    (``hold=True``: each value held until the next time). A first line that is not numeric is the
    header, and columns may then be named."""
    path = Path(path)
    try:
        text = path.read_text()
    except OSError as exc:
        raise UserError(f"{path}: cannot read the stimulus CSV: {exc.strerror or exc}") from None
    rows = [r for r in csv.reader(text.splitlines()) if r and any(c.strip() for c in r)]
    if not rows:
        raise UserError(f"{path}: the stimulus CSV has no rows")
    header: list[str] | None = None
    try:
        float(rows[0][0])
    except (ValueError, IndexError):
        header = [c.strip() for c in rows[0]]
        rows = rows[1:]
    ti, vi = _column(header, time_column, path), _column(header, value_column, path)
    times: list[float] = []
    values: list[float] = []
    for line, row in enumerate(rows, start=2 if header else 1):
        try:
            t, v = float(row[ti]), float(row[vi])
        except IndexError:
            raise UserError(f"{path}:{line}: {len(row)} columns, the stimulus needs columns {ti} and {vi}") from None
        except ValueError:
            raise UserError(f"{path}:{line}: {row!r} is not a number in the time or value column") from None
        if times and t < times[-1]:
            raise UserError(f"{path}:{line}: time {t:g} s goes back (after {times[-1]:g} s)")
        times.append(t)
        values.append(v)
    if not times:
        raise UserError(f"{path}: the stimulus CSV has a header but no rows")
    return steps(times, values) if hold else piecewise_linear(times, values)


def from_log(path: str | Path, signal: str, network: object | None = None) -> Profile:
    """A recorded signal (``"Message.Signal"``) of a bus log (any format the log tools read) as a
    profile: each good frame's value held until the next, times from the log's first frame."""
    from canhil.codec import Network, default_network
    from canhil.logdata import load_log

    net = network if isinstance(network, Network) else default_network()
    message, name = split_signal(signal, net)
    log = load_log(path, net)
    m = log[message]
    if m.t.size == 0:
        raise UserError(f"{path}: no good {message} frame in the log: no {signal} to play")
    return steps(m.t.tolist(), m[name].tolist())


def split_signal(signal: str, network: object) -> tuple[str, str]:
    """``"Message.Signal"`` checked against the DBC: ``(message, signal)``."""
    from canhil.codec import Network

    assert isinstance(network, Network)
    message, dot, name = signal.partition(".")
    if not dot:
        raise UserError(f"signal {signal!r}: write it as Message.Signal (e.g. Driver_Cmd.ThrottleSetpoint)")
    if message not in network.messages:
        raise UserError(f"signal {signal!r}: no message {message!r} in the DBC")
    names = network[message].signal_names
    if name not in names:
        raise UserError(f"signal {signal!r}: {message} has no signal {name!r} (it has {', '.join(names)})")
    return message, name
