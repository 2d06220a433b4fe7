"""The bad-input corpus: every file in ``tests/data/bad_input`` with the message it must produce.

Each ``NAME.expected`` holds the command (``args``, with ``{file}`` for
``NAME`` and ``{tmp}`` for a scratch directory), the exit code without and
with ``--strict``, substrings stderr must contain, and for ``decode`` the
number of frames that must still be decoded and written. Never a traceback.
"""

from __future__ import annotations

import shlex
from pathlib import Path

import numpy as np
import pytest
from test_tools_support import synthetic_messages

from canhil.cli import main
from tools.problems import Problems
from tools.readers import read_all

DATA = Path(__file__).parent / "data" / "bad_input"
CASES = sorted(p.name.removesuffix(".expected") for p in DATA.glob("*.expected"))


def _expected(name: str) -> dict[str, list[str]]:
    out: dict[str, list[str]] = {}
    for line in (DATA / f"{name}.expected").read_text(encoding="utf-8").splitlines():
        if not line.strip() or line.startswith("#"):
            continue
        key, _, value = line.partition(": ")
        out.setdefault(key.strip(), []).append(value)
    return out


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(argv)
    captured = capsys.readouterr()
    return code, captured.out, captured.err


def test_corpus_is_complete() -> None:
    """Item 5 of the issue: each kind of bad input has a case."""
    names = set(CASES)
    for required in ("malformed.dbc", "missing_dbc", "missing_log", "directory.log", "not_gzip.log.gz",
                     "empty.log", "garbage.log", "garbage.blf", "truncated.blf", "bad_lines.log",
                     "bad_line.asc", "short_frames.log", "unknown_ids.log", "error_remote.log",
                     "garbage.asc", "unknown_only.log", "truncated.log.gz"):
        assert required in names


@pytest.mark.parametrize("name", CASES)
@pytest.mark.parametrize("strict", [False, True], ids=["lenient", "strict"])
def test_bad_input(name: str, strict: bool, tmp_path: Path, monkeypatch: pytest.MonkeyPatch,
                   capsys: pytest.CaptureFixture[str]) -> None:
    exp = _expected(name)
    monkeypatch.chdir(DATA)
    argv = shlex.split(exp["args"][0].format(file=name, tmp=tmp_path))
    if argv[0] == "decode" and "-o" not in argv:
        argv += ["-o", str(tmp_path / "out.csv")]
    if strict:
        argv.append("--strict")
    code, out, err = _run(argv, capsys)
    assert "Traceback" not in err
    assert code == int(exp["strict_exit" if strict else "exit"][0]), err
    for needle in exp.get("stderr", []):
        assert needle in err, f"{needle!r} not in stderr:\n{err}"
    if code == 2:
        assert err.startswith("error: ") or "\nerror: " in err
    if "decoded" in exp:
        n = int(exp["decoded"][0])
        assert f"decoded {n} of " in err, err
        csv = (tmp_path / "out.csv").read_text().splitlines()
        assert csv[0] == "timestamp,message,signal,value"
        assert (len(csv) > 1) == (n > 0)


@pytest.mark.parametrize(("name", "source"), [("truncated.blf", None), ("truncated.log.gz", "good.log")])
def test_truncated_logs_recover_every_frame_before_the_cut(name: str, source: str | None) -> None:
    """Recovered frames are exactly the first N frames written, N as the corpus states it."""
    n = int(_expected(name)["decoded"][0])
    problems = Problems()
    got = read_all(DATA / name, problems)
    assert got.n == n and problems.counts.get("truncated file", 0) >= 1
    if source is None:  # the corpus wrote synthetic_messages(3000, seed=2) into the full BLF
        want = synthetic_messages(3000, seed=2)[:n]
        assert got.arbitration_id.tolist() == [m.arbitration_id for m in want]
        assert [got.payload(i) for i in range(n)] == [bytes(m.data) for m in want]
        assert np.allclose(got.timestamp, [m.timestamp for m in want], rtol=0, atol=1e-5)
    else:
        full = read_all(DATA / source, Problems())
        assert n < full.n
        assert got.arbitration_id.tolist() == full.arbitration_id[:n].tolist()
        assert np.array_equal(got.data, full.data[:n]) and np.array_equal(got.timestamp, full.timestamp[:n])
