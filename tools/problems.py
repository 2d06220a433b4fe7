"""The bad-input contract of the log tools.

A log tool never stops on a bad frame or line: it records a *problem*, goes
on, decodes and writes what it can, and at the end prints the first problems
with file and line (or object) and a summary that counts all of them. A
*fatal* problem (no DBC, a log that cannot be opened at all) is raised as a
:class:`~canhil.errors.UserError` instead and ends the command with exit 2.

Exit codes of ``canhil decode | stats | plot``:

* 0: done (problems, if any, printed as warnings);
* 1: done, but there were problems and ``--strict`` was given;
* 2: a user error (missing or malformed DBC, log missing or unreadable,
  unknown format, bad option; a log from which not one CAN frame can be read,
  whatever its suffix; for ``decode``, a log none of whose frames is a message
  of the DBC);
* 130: interrupted.
"""

from __future__ import annotations

import sys
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TextIO

import numpy as np

DEFAULT_MAX_SHOWN = 10
"""How many problems are named one by one before the rest are only counted."""

# problem kinds (the keys of the summary)
PARSE = "unparsable line"
GARBAGE = "garbage bytes"
TRUNCATED = "truncated file"
EMPTY = "empty log"
SHORT = "frame shorter than its message"
LONG = "frame longer than its message"
FD_CLASSIC = "CAN FD frame of a classic message"
UNKNOWN_ID = "unknown id"
ERROR_FRAME = "error frame"
REMOTE_FRAME = "remote frame"
MUX = "unknown multiplexer value"
UNSUPPORTED = "unsupported object"


@dataclass(frozen=True)
class Problem:
    """One problem, where it is and what it is."""

    kind: str
    file: str
    where: str
    """``"line 12"``, ``"object 7"``, ``"offset 0x90"`` or ``""`` (the whole file)."""
    message: str

    def __str__(self) -> str:
        loc = f"{self.file}:{self.where}" if self.where else self.file
        return f"{loc}: {self.message}"


@dataclass
class Problems:
    """Collects the problems of one run: the first ``max_shown`` in full, all counted.

    Parameters
    ----------
    max_shown
        Problems named one by one (the rest only counted).
    stream
        Where :meth:`report` prints (default ``sys.stderr``).
    """

    max_shown: int = DEFAULT_MAX_SHOWN
    stream: TextIO | None = None
    shown: list[Problem] = field(default_factory=list)
    counts: dict[str, int] = field(default_factory=dict)
    details: dict[str, dict[str, int]] = field(default_factory=dict)
    """Per kind, a count per detail key (e.g. per unknown id)."""

    @property
    def total(self) -> int:
        return sum(self.counts.values())

    def __bool__(self) -> bool:
        return self.total > 0

    def add(self, kind: str, file: str, where: str, message: str, detail: str | None = None,
            count: int = 1) -> None:
        """Record ``count`` problems of ``kind`` (the first one described by ``message``)."""
        if count <= 0:
            return
        self.counts[kind] = self.counts.get(kind, 0) + count
        if detail is not None:
            per = self.details.setdefault(kind, {})
            per[detail] = per.get(detail, 0) + count
        if len(self.shown) < self.max_shown:
            self.shown.append(Problem(kind, file, where, message))

    def add_many(
        self, kind: str, file: str, wheres: Sequence[str] | np.ndarray, message: Callable[[int], str],
        detail: str | None = None, count: int | None = None,
    ) -> None:
        """Record one problem per element of ``wheres`` cheaply.

        Parameters
        ----------
        wheres
            Location strings (or integers, shown as given) of the problems,
            in order; only the first few are formatted.
        message
            ``message(i)`` describes the ``i``-th problem (called only for the
            ones shown).
        count
            Number of problems, when ``wheres`` is a prefix of them.
        """
        room = max(0, self.max_shown - len(self.shown))
        items = list(wheres[:room])
        n = count if count is not None else len(wheres)
        if n <= 0:
            return
        for i, where in enumerate(items[:n]):
            self.shown.append(Problem(kind, file, str(where), message(i)))
        self.counts[kind] = self.counts.get(kind, 0) + n
        if detail is not None:
            per = self.details.setdefault(kind, {})
            per[detail] = per.get(detail, 0) + n

    def summary_lines(self) -> list[str]:
        """The counts by kind, one line each (with details, e.g. the unknown ids)."""
        out = []
        for kind, n in self.counts.items():
            line = f"{n} × {kind}"
            per = self.details.get(kind)
            if per:
                top = sorted(per.items(), key=lambda kv: (-kv[1], kv[0]))
                listed = ", ".join(f"{k}: {v}" for k, v in top[:8])
                more = f", … {len(top) - 8} more" if len(top) > 8 else ""
                line += f" ({listed}{more})"
            out.append(line)
        return out

    def report(self, stream: TextIO | None = None) -> None:
        """Print the problems shown and the summary as ``warning:`` lines."""
        out = stream or self.stream or sys.stderr
        if not self.total:
            return
        for p in self.shown:
            print(f"warning: {p}", file=out)
        hidden = self.total - len(self.shown)
        if hidden > 0:
            print(f"warning: … and {hidden} more problem{'s' if hidden != 1 else ''} not shown",
                  file=out)
        print(f"warning: {self.total} problem{'s' if self.total != 1 else ''} in all: "
              + "; ".join(self.summary_lines()), file=out)

    def as_dict(self) -> dict[str, object]:
        """Machine-readable form (for ``--json``)."""
        return {
            "total": self.total,
            "counts": dict(self.counts),
            "details": {k: dict(v) for k, v in self.details.items()},
            "first": [
                {"kind": p.kind, "file": p.file, "where": p.where, "message": p.message}
                for p in self.shown
            ],
        }


def exit_code(problems: Problems, strict: bool) -> int:
    """0, or 1 when ``strict`` and there was any problem."""
    return 1 if strict and problems.total else 0
