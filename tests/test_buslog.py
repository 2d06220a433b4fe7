"""Log files: the fast BLF path writes what python-can's writer writes, and others read it."""

from __future__ import annotations

from pathlib import Path

import can
import pytest

from canhil.buslog import VIRTUAL_EPOCH, BusLog, to_message
from canhil.errors import UserError
from canhil.node import Frame


def _frames() -> list[tuple[int, Frame]]:
    return [(k * 1_000_000 + 123, Frame(0x100 + k % 3, bytes([k % 256] * (k % 9)), is_extended=k % 5 == 0))
            for k in range(3000)]


def test_fast_blf_equals_python_can_writer(tmp_path: Path) -> None:
    frames = _frames()
    with BusLog(tmp_path / "fast.blf") as log:
        for t, f in frames:
            log.write(t, f)
    writer = can.BLFWriter(str(tmp_path / "ref.blf"), channel=1)
    for t, f in frames:
        writer.on_message_received(to_message(VIRTUAL_EPOCH + t * 1e-9, f, 0))
    writer.stop()
    fast = list(can.BLFReader(str(tmp_path / "fast.blf")))
    ref = list(can.BLFReader(str(tmp_path / "ref.blf")))
    assert len(fast) == len(ref) == len(frames)
    for a, b, (t, _frame) in zip(fast, ref, frames, strict=True):
        assert (a.arbitration_id, bytes(a.data), a.is_extended_id, a.channel, a.dlc) == \
               (b.arbitration_id, bytes(b.data), b.is_extended_id, b.channel, b.dlc)
        # the fast path stores the exact virtual nanoseconds
        assert a.timestamp == pytest.approx(VIRTUAL_EPOCH + t * 1e-9, abs=1e-6)


@pytest.mark.parametrize("suffix", [".asc", ".log", ".blf", ".trc", ".csv", ".log.gz"])
def test_every_suffix_reads_back(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"x{suffix}"
    with BusLog(path) as log:
        for t, f in _frames()[:50]:
            log.write(t, f)
    back = list(can.LogReader(str(path)))
    assert [m.arbitration_id for m in back] == [f.arbitration_id for _, f in _frames()[:50]]


def test_unknown_suffix_is_a_user_error(tmp_path: Path) -> None:
    with pytest.raises(UserError, match="unknown log format '.xyz'"):
        BusLog(tmp_path / "x.xyz")


@pytest.mark.parametrize("suffix", [".blf", ".asc"])
def test_frames_counts_data_and_error_frames(tmp_path: Path, suffix: str) -> None:
    path = tmp_path / f"x{suffix}"
    with BusLog(path) as log:
        for t, f in _frames()[:20]:
            log.write(t, f)
        log.write(30_000_000, Frame(0x100, b"", is_error=True))
        log.write(31_000_000, Frame(0x101, b"\x01"))
        assert log.frames == 22
    back = list(can.LogReader(str(path)))
    assert len(back) == 22 and back[20].is_error_frame and not back[21].is_error_frame
