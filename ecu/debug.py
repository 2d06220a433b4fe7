"""The ``ECU_Debug`` layout: whose values a frame holds, and the scale of each.

``ECU_Debug`` (0x320, 10 ms, sender ECU) carries the running controller's
``debug_values()`` — the sliding variable s and two estimator states, in SI
units — as three signed 16-bit raw counts. The controllers' values span five
orders of magnitude (the pneumatic s in rad/s, the traction s in newtons, a
slip ratio), so one DBC scaling cannot serve them all: the ``Source`` signal
(loop and controller) says whose values the frame holds and
:data:`DEBUG_LAYOUTS` gives, for each source, the SI value of one count of
``DebugSurface``, ``DebugState1``, ``DebugState2`` (also stated in the DBC
comment). ``RAW_NOT_AVAILABLE`` (-32768) stands for NaN: a controller without
``debug_values``, or a value that is not finite; values beyond the range are
clamped to ±32767 counts.
"""

from __future__ import annotations

import math
from typing import Final

RAW_NOT_AVAILABLE: Final = -32768
RAW_MAX: Final = 32767
SOURCE_NONE: Final = 15
"""``Source`` of a loop without a controller (or without ``debug_values``)."""

DEBUG_LAYOUTS: Final[dict[tuple[str, str], tuple[int, tuple[float, float, float], tuple[str, str, str]]]] = {
    # (loop, controller): (Source code, SI per count of (s, state1, state2), what they are)
    ("etc", "smc"): (0, (0.01, 0.01, 0.5), ("s_w rad/s", "plate speed estimate rad/s",
                                            "lumped disturbance rad/s^2")),
    ("etc", "pid"): (1, (0.0001, 0.01, 0.001), ("tracking error rad", "plate speed estimate rad/s",
                                                "integrator V")),
    ("pta", "smc"): (2, (0.001, 0.001, 0.001), ("s rad/s", "throttle rate estimate rad/s",
                                                "HOLD damping estimate 1/s")),
    ("pta", "pid"): (3, (0.001, 0.001, 0.0001), ("none (NaN)", "throttle rate estimate rad/s",
                                                 "integral term rad")),
    ("traction", "smc"): (4, (1.0, 1.0, 0.0001), ("s N", "tire force estimate N", "traction slip")),
    ("traction", "dofsac"): (5, (0.1, 0.1, 0.1), ("s rad/s^2", "filtered engine acceleration rad/s^2",
                                                  "threshold rad/s^2")),
    ("traction", "optimal-dofsac"): (6, (1.0, 1.0, 0.1), ("s N", "tire force estimate N",
                                                          "threshold rad/s^2")),
    # the O(T²) experiment of ecu.speed_regulator (not a canhil run controller)
    ("traction", "speed-regulator"): (7, (0.002, 0.1, 0.02), ("regulation error rad/s",
                                                              "disturbance estimate rad/s^2",
                                                              "reference rad/s")),
}
"""Per (loop, controller): the ``Source`` code, the SI value of one count of each signal, and
what the controller's ``debug_values()`` puts there."""

NO_SCALES: tuple[float, float, float] = (1.0, 1.0, 1.0)
SOURCES: Final = {code: key for key, (code, _, _) in DEBUG_LAYOUTS.items()}
"""``Source`` code → (loop, controller)."""


def layout(loop: str, controller: str) -> tuple[int, tuple[float, float, float]]:
    """``(Source code, scales)`` of a loop's controller (``SOURCE_NONE`` when it has no layout)."""
    entry = DEBUG_LAYOUTS.get((loop, controller))
    if entry is None:
        return SOURCE_NONE, NO_SCALES
    return entry[0], entry[1]


def to_raw(value: float, scale: float) -> float:
    """Counts for ``value`` (``RAW_NOT_AVAILABLE`` for NaN or ±inf; clamped to ±32767)."""
    if not math.isfinite(value):
        return float(RAW_NOT_AVAILABLE)
    raw = round(value / scale)
    return float(min(max(raw, -RAW_MAX), RAW_MAX))


def from_raw(raw: float, scale: float) -> float:
    """SI value of ``raw`` counts (NaN for ``RAW_NOT_AVAILABLE``)."""
    return math.nan if raw <= RAW_NOT_AVAILABLE else raw * scale
