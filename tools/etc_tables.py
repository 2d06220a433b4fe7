"""Tables of the ETC loop for the docs (``tools.docsync`` section ``ecu-etc-table``).

SMC (under test) against the tuned PID baseline on the nominal plant and on the stated
default vehicle ``DEFAULT_VEHICLES["etc"]``: the key numbers of ``etc_step``,
``etc_tracking`` and ``etc_stiction`` (virtual time, seed 0), with each verdict's limit
for that vehicle (the settle and tracking-max limits are per instance: max(nominal limit,
the instance's physical bound + margin)).
"""

from __future__ import annotations

import math
import tempfile
from pathlib import Path

ROWS = (
    ("etc_step", "settle time +-0.5 deg (worst step)", "s", 1e3, "ms"),
    ("etc_step", "steady error (worst step)", "deg", 1.0, "°"),
    ("etc_step", "overshoot (worst step)", "deg", 1.0, "°"),
    ("etc_step", "motor-current ripple at the held angle (worst hold, rms)", "A", 1.0, "A"),
    ("etc_step", "voltage total variation at the held angle (worst hold)", "V/s", 1.0, "V/s"),
    ("etc_tracking", "tracking error RMS", "deg", 1.0, "°"),
    ("etc_tracking", "tracking error max", "deg", 1.0, "°"),
    ("etc_stiction", "settle time +-0.1 deg (worst step, truth)", "s", 1e3, "ms"),
    ("etc_stiction", "steady error (worst step)", "deg", 1.0, "°"),
    ("etc_stiction", "motor-current ripple at the held angle (worst hold, rms)", "A", 1.0, "A"),
)


def _fmt(x: float, scale: float) -> str:
    if not math.isfinite(x):
        return "∞" if x > 0 else "n/a"
    v = x * scale
    return f"{v:.0f}" if abs(v) >= 100 else f"{v:.3g}"


def render() -> str:
    from canhil.runner.scenario import RunConfig, load_scenarios
    from plant_emulator.tolerances import DEFAULT_VEHICLES

    reg = load_scenarios()
    vehicles: tuple[tuple[str, dict[str, float]], ...] = (
        ("nominal", {}), ("default vehicle", dict(DEFAULT_VEHICLES["etc"])))
    results: dict[tuple[str, str, str], tuple[float, float, bool]] = {}
    with tempfile.TemporaryDirectory() as tmp:
        for vname, vehicle in vehicles:
            for name in dict.fromkeys(r[0] for r in ROWS):
                group = reg[name].run_group(RunConfig(vehicle=vehicle), Path(tmp) / vname / name)
                for res in group:
                    for v in res.verdicts:
                        results[(vname, name, f"{res.controller}:{v.name}")] = (v.measured, v.limit, v.passed)
    head = "| scenario | number | limit (nominal / default) | SMC nominal | PID nominal | SMC default | PID default |"
    lines = [head, "|---|---|---|---|---|---|---|"]
    for name, number, _unit, scale, shown in ROWS:
        cells = []
        limits = []
        for vname, _ in vehicles:
            for ctl in ("smc", "pid"):
                m, lim, ok = results.get((vname, name, f"{ctl}:{number}"), (math.nan, math.nan, False))
                cells.append(_fmt(m, scale) + ("" if ok or ctl == "pid" else " **fail**"))
                if ctl == "smc":
                    limits.append(_fmt(lim, scale))
        label = number.replace(" (worst step)", "").replace(" (worst hold, rms)", " rms").replace(
            " (worst hold)", "")
        lines.append(f"| {name} | {label} ({shown}) | {limits[0]} / {limits[1]} | " + " | ".join(cells) + " |")
    return "\n".join(lines) + "\n"


if __name__ == "__main__":
    print(render())
