"""Build script: compiles the bench's hot modules with mypyc where it can.

The virtual-time loop (frame lengths, the simulated bus, the scheduler, the
node API and the codec) runs about twice as fast compiled, and so do the
per-step models of the closed loops (the plants, the ECU nodes and their
controllers), which are compiled in the same group. Compilation is
optional: set ``CANHIL_PURE_PYTHON=1`` to skip it, and a failed compilation
falls back to pure Python with a warning. ``canhil/_native.json`` records
the hash of every compiled source; at import, ``canhil._native`` loads the
pure-Python sources instead when they changed since the build (so an edited
module is never shadowed by a stale extension).
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from pathlib import Path

from setuptools import setup

COMPILED = [
    "canhil/e2e.py",
    "canhil/frames.py",
    "canhil/faults.py",
    "canhil/node.py",
    "canhil/codec.py",
    "canhil/simbus.py",
    "canhil/virtual.py",
    "canhil/logsink.py",
    # the closed loops' per-step code: plants and sensors, ECU nodes, controllers, observers
    "plant_emulator/etc.py",
    "plant_emulator/sensors.py",
    "plant_emulator/node.py",
    "plant_emulator/pneumatic.py",
    "plant_emulator/traction.py",
    "ecu/node.py",
    "ecu/etc_controller.py",
    "ecu/observers.py",
    "ecu/pta_controller.py",
    "ecu/traction_controller.py",
    "ecu/estimators.py",
    "ecu/debug.py",
    "ecu/optimizer.py",
]


def _ext_modules() -> list:
    manifest = Path(__file__).parent / "canhil" / "_native.json"
    if os.environ.get("CANHIL_PURE_PYTHON") == "1":
        manifest.unlink(missing_ok=True)
        return []
    try:
        from mypyc.build import mypycify

        # the build environment has no python-can or cantools: their types are Any there
        flags = ["--ignore-missing-imports", "--no-warn-unused-ignores"]
        modules = mypycify([*flags, *COMPILED], opt_level="3", group_name="canhil_native")
        for ext in modules:
            ext.optional = True  # a C compiler failure leaves the pure-Python modules in charge
    except (Exception, SystemExit) as exc:  # compilation is an optimisation, never a requirement
        print(f"canhil: mypyc compilation unavailable ({exc}); installing pure Python", file=sys.stderr)
        manifest.unlink(missing_ok=True)
        return []
    hashes = {p[:-3].replace("/", "."): hashlib.sha256(Path(p).read_bytes()).hexdigest() for p in COMPILED}
    manifest.write_text(json.dumps(hashes, indent=1, sort_keys=True) + "\n")
    return modules


setup(ext_modules=_ext_modules())
