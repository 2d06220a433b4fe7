"""The docs' generated sections say what the code prints now (``python -m tools.docsync`` rewrites them)."""

from __future__ import annotations

import os

import pytest

from tools import docsync


def test_replace_and_read_section_round_trip() -> None:
    text = "a\n<!-- BEGIN GENERATED: x -->\nold\n<!-- END GENERATED: x -->\nb\n"
    new = docsync.replace_section(text, "x", "new body")
    assert docsync.read_section(new, "x") == "new body\n"
    assert new.startswith("a\n") and new.endswith("b\n")
    with pytest.raises(KeyError, match="no generated section 'y'"):
        docsync.replace_section(text, "y", "z")


SLOW_ENV = "CANHIL_DOCSYNC_SLOW"
"""Set to 1 to check the ``slow=True`` sections too (a campaign, a margin search: minutes)."""


def _sections() -> list[object]:
    return [pytest.param(n, marks=[pytest.mark.slow, pytest.mark.skipif(
        os.environ.get(SLOW_ENV) != "1", reason=f"slow section: set {SLOW_ENV}=1 to check it")])
            if docsync.SECTIONS[n].slow else n for n in sorted(docsync.SECTIONS)]


@pytest.mark.parametrize("name", sorted(docsync.SECTIONS))
def test_section_markers_exist(name: str) -> None:
    sec = docsync.SECTIONS[name]
    assert docsync.read_section((docsync.ROOT / sec.path).read_text(), name) is not None, (
        f"{sec.path} has no markers for {name}")


@pytest.mark.parametrize("name", _sections())
def test_generated_section_is_current(name: str) -> None:
    sec = docsync.SECTIONS[name]
    text = (docsync.ROOT / sec.path).read_text()
    body = docsync.read_section(text, name)
    assert body is not None, f"{sec.path} has no markers for {name}"
    assert body == docsync._with_newline(sec.render()), (
        f"{sec.path}: section {name} is stale; run `python -m tools.docsync {name}`")
