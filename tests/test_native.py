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
    monkeypatch.setattr(_native, "_HERE", tmp_path)
    assert _native._compiled_is_current() == (False, "not compiled")
    src = tmp_path / "frames.py"
    src.write_text("x = 1\n")
    (tmp_path / "_native.json").write_text(json.dumps({"canhil.frames": hashlib.sha256(src.read_bytes()).hexdigest()}))
    assert _native._compiled_is_current() == (True, "compiled")
    src.write_text("x = 2\n")
    current, reason = _native._compiled_is_current()
    assert not current and "frames.py changed since it was compiled" in reason


def test_source_finder_loads_the_py_file() -> None:
    finder = _native._SourceFinder({"canhil.frames"})
    spec = finder.find_spec("canhil.frames", None)
    assert spec is not None and spec.origin is not None and spec.origin.endswith("frames.py")
    assert finder.find_spec("canhil.codec", None) is None


def test_pure_python_can_be_forced() -> None:
    code = "import canhil, canhil.simbus as s; print(canhil.NATIVE, s.__file__)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True,
                         env={**__import__("os").environ, "CANHIL_PURE_PYTHON": "1"}).stdout
    assert out.startswith("CANHIL_PURE_PYTHON=1") and out.strip().endswith("simbus.py")
