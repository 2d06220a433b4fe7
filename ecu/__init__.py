"""The ECU: control loops as bus nodes (DBC node ``ECU``); never imports ``plant_emulator``.

The hot modules are compiled with the bench core (``setup.py``); ``canhil`` is
imported first so that :mod:`canhil._native` decides between the compiled and
the source modules before any of them loads.
"""

import canhil  # noqa: F401  (first: compiled or source modules, see canhil._native)
