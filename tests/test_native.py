"""The compiled bench modules are used only while they match their sources."""

from __future__ import annotations

import hashlib
import json
import subprocess
import sys
from pathlib import Path

import pytest

from canhil import _native


def test_stale_or_missing_builds_are_detected(tmp_path: Path, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(_native, "_HERE", tmp_path / "canhil")
    monkeypatch.setattr(_native, "_ROOT", tmp_path)
    assert _native._compiled_is_current() == (False, "not compiled")
    (tmp_path / "canhil").mkdir()
    (tmp_path / "plant_emulator").mkdir()
    src = tmp_path / "canhil" / "frames.py"
    src.write_text("x = 1\n")
    model = tmp_path / "plant_emulator" / "etc.py"
    model.write_text("y = 1\n")
    (tmp_path / "canhil" / "_native.json").write_text(json.dumps({
        "canhil.frames": hashlib.sha256(src.read_bytes()).hexdigest(),
        "plant_emulator.etc": hashlib.sha256(model.read_bytes()).hexdigest()}))
    assert _native._compiled_is_current() == (True, "compiled")
    src.write_text("x = 2\n")
    current, reason = _native._compiled_is_current()
    assert not current and "canhil/frames.py changed since it was compiled" in reason
    src.write_text("x = 1\n")
    model.write_text("y = 2\n")  # a compiled plant or ECU module is covered as well
    current, reason = _native._compiled_is_current()
    assert not current and "plant_emulator/etc.py changed since it was compiled" in reason
    model.unlink()
    assert _native._compiled_is_current() == (False, "plant_emulator/etc.py missing")


def test_source_finder_loads_the_py_file() -> None:
    finder = _native._SourceFinder({"canhil.frames"})
    spec = finder.find_spec("canhil.frames", None)
    assert spec is not None and spec.origin is not None and spec.origin.endswith("frames.py")
    assert finder.find_spec("canhil.codec", None) is None
    spec = _native._SourceFinder({"ecu.node"}).find_spec("ecu.node", None)
    assert spec is not None and spec.origin is not None
    assert Path(spec.origin).parts[-2:] == ("ecu", "node.py")


def test_model_packages_decide_before_their_modules_load() -> None:
    """``plant_emulator`` and ``ecu`` import ``canhil`` first, so a stale build of their
    compiled modules is never loaded (the source finder is in place before they are)."""
    code = ("import sys, ecu.node, plant_emulator.etc, canhil\n"
            "import canhil.simbus as s, ecu.node as e, plant_emulator.etc as p\n"
            "print(canhil.NATIVE, s.__file__, e.__file__, p.__file__)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**__import__("os").environ, "CANHIL_PURE_PYTHON": "1"}).stdout.split()
    assert out[0] == "CANHIL_PURE_PYTHON=1" and all(f.endswith(".py") for f in out[1:])


def test_pure_python_can_be_forced() -> None:
    code = "import canhil, canhil.simbus as s; print(canhil.NATIVE, s.__file__)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**__import__("os").environ, "CANHIL_PURE_PYTHON": "1"}).stdout
    assert out.startswith("CANHIL_PURE_PYTHON=1") and out.strip().endswith("simbus.py")


def test_the_build_manifest_covers_every_compiled_module() -> None:
    """``_native.json`` (written by ``setup.py``) lists exactly the modules ``setup.py`` compiles,
    plants and ECU included, and while the build is current each of them loads compiled."""
    import ast
    import importlib

    setup = (_native._ROOT / "setup.py").read_text()
    tree = ast.parse(setup)
    compiled = next(ast.literal_eval(node.value) for node in tree.body
                    if isinstance(node, ast.Assign) and getattr(node.targets[0], "id", "") == "COMPILED")
    names = {path[:-3].replace("/", ".") for path in compiled}
    assert {"plant_emulator.etc", "ecu.node", "canhil.virtual"} <= names
    assert all(_native._source(name).is_file() for name in names)
    manifest = _native._HERE / "_native.json"
    if not manifest.is_file() or _native.STATUS != "compiled":
        pytest.skip(f"no current compiled build ({_native.STATUS})")
    assert set(json.loads(manifest.read_text())) == names
    for name in sorted(names):
        assert not (importlib.import_module(name).__file__ or "").endswith(".py"), name
