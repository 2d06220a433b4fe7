"""The O(T²) claim in closed loop: regulation error against the sample period T, with and without
the disturbance estimate (17), on the bus (``hil_tests.order_loop``). Writes
``docs/img/ecu_order_closed_loop.png`` and prints the table and the ratios per halving::

    python bench/plots_order.py            # about 20 s
"""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hil_tests.order_loop import order_table, render_order_table  # noqa: E402

OUT = ROOT / "docs" / "img" / "ecu_order_closed_loop.png"


def main() -> int:
    from matplotlib.figure import Figure

    runs = order_table((8, 4, 2, 1))
    print(render_order_table(runs), end="")
    without = [r for r in runs if not r.compensate]
    with_ = [r for r in runs if r.compensate]
    fig = Figure(figsize=(6.0, 4.0), dpi=90, layout="constrained")
    ax = fig.subplots()
    t = [r.sample_s * 1e3 for r in with_]
    ax.loglog(t, [r.rms_error_rad_s for r in without], "o-", label="without δ̃ (O(T))")
    ax.loglog(t, [r.rms_error_rad_s for r in with_], "s-", label="with δ̃ (17) (O(T²))")
    ref = with_[-1]
    ax.loglog(t, [ref.rms_error_rad_s * (x / t[-1]) ** 2 for x in t], "k:", lw=0.8, label="slope 2")
    ax.loglog(t, [without[-1].rms_error_rad_s * (x / t[-1]) for x in t], "k--", lw=0.8, label="slope 1")
    ax.set_xlabel("sample period T (ms); every message at its DBC cycle")
    ax.set_ylabel("engine-speed regulation error, RMS (rad/s)")
    ax.set_title("closed loop over the bus: traction plant, deadbeat law (19)", fontsize=9)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    OUT.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(OUT)
    print(f"wrote {OUT.relative_to(ROOT)}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
