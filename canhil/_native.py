"""Use the mypyc-compiled bench modules only while they match their sources.

``setup.py`` compiles the hot modules and records their source hashes in
``_native.json``. If any compiled source changed since (an edited checkout),
all of them load from their ``.py`` files instead, since compiled modules of
one group call each other directly. ``CANHIL_PURE_PYTHON=1`` forces pure
Python at run time.
"""

from __future__ import annotations

import hashlib
import importlib.abc
import importlib.machinery
import importlib.util
import json
import os
import sys
from collections.abc import Sequence
from pathlib import Path
from types import ModuleType

_HERE = Path(__file__).parent
"""Where ``_native.json`` is (the ``canhil`` package)."""
_ROOT = _HERE.parent
"""Where the compiled packages are (``canhil``, ``plant_emulator``, ``ecu``, side by side)."""
GROUP_LIBRARY = "canhil_native__mypyc"
"""The shared library of the mypyc group (``setup.py``'s ``group_name``)."""


class _SourceFinder(importlib.abc.MetaPathFinder):
    """Finds the listed modules as source files, ahead of their extension modules."""

    def __init__(self, names: set[str]) -> None:
        self.names = names

    def find_spec(self, fullname: str, path: Sequence[str] | None, target: ModuleType | None = None,
                  ) -> importlib.machinery.ModuleSpec | None:
        if fullname not in self.names:
            return None
        return importlib.util.spec_from_file_location(fullname, _source(fullname))


def _source(module: str) -> Path:
    """The source file of a dotted module name (``plant_emulator.etc``: ``plant_emulator/etc.py``)."""
    return _ROOT.joinpath(*module.split(".")).with_suffix(".py")


def _compiled_is_current() -> tuple[bool, str]:
    manifest = _HERE / "_native.json"
    if not manifest.is_file():
        return False, "not compiled"
    try:
        hashes: dict[str, str] = json.loads(manifest.read_text())
    except (OSError, ValueError):
        return False, "unreadable _native.json"
    for module, digest in hashes.items():
        source = _source(module)
        try:
            if hashlib.sha256(source.read_bytes()).hexdigest() != digest:
                return False, (f"{source.relative_to(_ROOT)} changed since it was compiled "
                               "(pip install -e . rebuilds)")
        except OSError:
            return False, f"{source.relative_to(_ROOT)} missing"
    return True, "compiled"


def install() -> str:
    """Decide between compiled and source modules; returns the reason."""
    manifest = _HERE / "_native.json"
    names: set[str] = set()
    if manifest.is_file():
        try:
            names = set(json.loads(manifest.read_text()))
        except (OSError, ValueError):
            names = set()
    current, reason = _compiled_is_current()
    if current and importlib.util.find_spec(GROUP_LIBRARY) is None:
        current, reason = False, "the compiled library was not built"
    if os.environ.get("CANHIL_PURE_PYTHON") == "1":
        current, reason = False, "CANHIL_PURE_PYTHON=1"
    if not current and names:
        sys.meta_path.insert(0, _SourceFinder(names))
    return reason


STATUS = install()
"""``"compiled"`` when the mypyc extensions are in use, else why not."""
