"""The column readers give python-can's messages, field by field, for every format."""

from __future__ import annotations

import gzip
from pathlib import Path

import can
import numpy as np
import pytest
from test_tools_support import run_canhil, synthetic_messages, write_log

from tools.problems import Problems
from tools.readers import (
    BlfReader,
    CandumpReader,
    FrameChunk,
    concat_chunks,
    parse_candump_line,
    read_all,
    read_log,
)


def _python_can(path: Path) -> list[can.Message]:
    with can.LogReader(str(path)) as reader:
        return list(reader)


def assert_same_frames(chunk: FrameChunk, messages: list[can.Message]) -> None:
    assert chunk.n == len(messages)
    for i, m in enumerate(messages):
        assert chunk.timestamp[i] == m.timestamp, i
        assert int(chunk.arbitration_id[i]) == m.arbitration_id, i
        assert bool(chunk.is_extended[i]) == m.is_extended_id, i
        assert int(chunk.dlc[i]) == m.dlc, i
        assert chunk.payload(i) == bytes(m.data or b""), i
        assert bool(chunk.is_error[i]) == m.is_error_frame, i
        assert bool(chunk.is_remote[i]) == m.is_remote_frame, i
        assert bool(chunk.is_fd[i]) == m.is_fd, i


def _mixed_messages() -> list[can.Message]:
    """Standard and extended ids, every DLC, remote and error frames, odd timestamps."""
    rng = np.random.default_rng(11)
    out = []
    t = 1767225600.0
    for i in range(400):
        t += float(rng.integers(1, 5000)) * 1e-6
        kind = i % 23
        if kind == 5:
            out.append(can.Message(timestamp=t, is_error_frame=True, channel=0))
        elif kind == 9:
            out.append(can.Message(timestamp=t, arbitration_id=0x123, is_remote_frame=True,
                                   is_extended_id=False, dlc=0, channel=0))
        else:
            ext = bool(i % 3 == 0)
            ident = int(rng.integers(0, 1 << 29)) if ext else int(rng.integers(0, 1 << 11))
            n = int(rng.integers(0, 9))
            data = rng.integers(0, 256, n, dtype=np.uint8).tobytes()
            out.append(can.Message(timestamp=t, arbitration_id=ident, is_extended_id=ext, data=data,
                                   dlc=n, channel=0))
    return out


FORMATS = [".log", ".blf", ".asc", ".trc", ".csv", ".log.gz", ".asc.gz", ".trc.gz", ".csv.gz"]


@pytest.mark.parametrize("suffix", FORMATS)
def test_canhil_frames_equal_python_can(suffix: str, tmp_path: Path) -> None:
    path = write_log(tmp_path / f"net{suffix}", synthetic_messages(600, seed=3, extras=True))
    problems = Problems()
    assert_same_frames(read_all(path, problems), _python_can(path))
    assert problems.total == 0


@pytest.mark.parametrize("suffix", [".log", ".blf", ".asc"])
def test_mixed_frames_equal_python_can(suffix: str, tmp_path: Path) -> None:
    path = write_log(tmp_path / f"mixed{suffix}", _mixed_messages())
    problems = Problems()
    assert_same_frames(read_all(path, problems), _python_can(path))
    assert problems.total == 0


def test_runtime_log_equal_python_can(tmp_path: Path) -> None:
    """A log written by the virtual runtime itself (``canhil run`` writes these)."""
    for suffix in (".blf", ".log"):
        path = tmp_path / f"run{suffix}"
        run_canhil(path, 0.05)
        assert_same_frames(read_all(path, Problems()), _python_can(path))


@pytest.mark.parametrize("chunk_frames", [1, 7, 100, 1 << 17])
def test_chunking_does_not_change_frames(chunk_frames: int, tmp_path: Path) -> None:
    messages = synthetic_messages(900, seed=4, extras=True)
    for suffix in (".log", ".blf"):
        path = write_log(tmp_path / f"c{suffix}", messages)
        chunks = list(read_log(path, Problems(), chunk_frames=chunk_frames))
        assert_same_frames(concat_chunks(chunks), _python_can(path))
        where = concat_chunks(chunks).where
        assert (np.diff(where) > 0).all()


def test_blf_with_small_containers_and_split_objects(tmp_path: Path) -> None:
    """Objects that straddle two log containers are joined as python-can joins them."""
    path = tmp_path / "small.blf"
    writer = can.BLFWriter(str(path), max_container_size=100)  # every object crosses a boundary
    messages = synthetic_messages(50, seed=6)
    for m in messages:
        writer.on_message_received(m)
    writer.stop()
    assert_same_frames(read_all(path, Problems()), _python_can(path))


def test_blf_fd_frames(tmp_path: Path) -> None:
    path = tmp_path / "fd.blf"
    writer = can.BLFWriter(str(path))
    messages = [can.Message(timestamp=1767225600.0 + i * 1e-3, arbitration_id=0x100 + i, is_fd=True,
                            data=bytes(range(n)), bitrate_switch=bool(i % 2), channel=0)
                for i, n in enumerate((0, 8, 12, 64, 32))]
    for m in messages:
        writer.on_message_received(m)
    writer.stop()
    chunk = read_all(path, Problems())
    assert chunk.data.shape[1] == 64
    assert_same_frames(chunk, _python_can(path))


def test_candump_lines_like_python_can(tmp_path: Path) -> None:
    """Layouts the matrix parser must route to the line parser, or read identically."""
    text = "\n".join([
        "(1767225600.000100) can0 080#0011223344556677 R",
        "(1767225600.000200) vcan12 12345678#00 T",
        "(0.5) can0 7FF#",
        "(1767225600.000300) can0 123#R",
        "(1767225600.000400) can0 123#R8 R",
        "(1767225600.000500) can0 456##1001122",
        "(1767225600.000600) can0 20000080#0000000000000000",
        "   (1767225600.000700) can0 111#AA   ",
        "(1767225600.000800123) can0 080#0011223344556677",
        "(1767225600.000900) can0 080#aabbccddeeff0011",
        "",
        "(1767225600.001000) can0 080#0011223344556677 R\r",
    ] + [f"(1767225601.{i:06d}) can1 0AB#{i:02X}00 R" for i in range(40)]
      + [f"(1767225602.{i:06d}) can0 20000080#0000000000000000" for i in range(20)]  # error frames
      + [f"(1767225602.{i:06d}) can0 20000001#0000000000000000" for i in range(20)]  # ERR flag only
      + [f"(1767225603.{i:06d}) can0 123#R T" for i in range(20)]
      + [f"(1767225604.{i:06d}) can0 456##3{i:02x}" for i in range(20)]) + "\n"
    path = tmp_path / "lines.log"
    path.write_text(text)
    assert_same_frames(read_all(path, Problems()), _python_can(path))


def test_candump_without_final_newline(tmp_path: Path) -> None:
    path = tmp_path / "nonl.log"
    path.write_text("(1.000000) can0 080#00\n(2.000000) can0 080#01")
    chunk = read_all(path, Problems())
    assert chunk.n == 2
    assert chunk.payload(1) == b"\x01"


def test_candump_long_timestamp_fraction_is_exact(tmp_path: Path) -> None:
    path = tmp_path / "ts.log"
    stamps = ["1767225600.123456", "0.000001", "12345678901.5", "1767225600.123456789",
              "99999999999999999.9"]
    path.write_text("".join(f"({s}) can0 080#00\n" for s in stamps) * 20)
    chunk = read_all(path, Problems())
    assert [float(x) for x in chunk.timestamp[:5]] == [float(s) for s in stamps]


@pytest.mark.parametrize("line, message", [
    ("(1.0) can0 080#0G", "not hexadecimal"),
    ("(1.0) can0 080#000", "odd number of hex digits"),
    ("(1.0) can0 080", "has no '#'"),
    ("(x) can0 080#00", "not a number"),
    ("1.0 can0 080#00", "is not '(seconds)'"),
    ("(1.0) can0 XYZ#00", "not hexadecimal"),
    ("(1.0) can0 080#00112233445566778899", "more than a classic CAN frame holds"),
    ("(1.0) can0", "expected '(TIME) CHANNEL ID#DATA'"),
])
def test_parse_candump_line_errors(line: str, message: str) -> None:
    with pytest.raises(ValueError, match=message.replace("(", r"\(").replace(")", r"\)")):
        parse_candump_line(line)


def test_readers_report_problems_with_line_and_object(tmp_path: Path) -> None:
    path = tmp_path / "two_bad.log"
    path.write_text("(1.0) can0 080#00\nbad line\n(2.0) can0 080#01\n(3.0) can0 080#0\n")
    problems = Problems()
    chunk = read_all(path, problems)
    assert chunk.n == 2
    assert [p.where for p in problems.shown] == ["line 2", "line 4"]
    assert list(chunk.where) == [1, 3]


def test_gzip_of_blf(tmp_path: Path) -> None:
    src = write_log(tmp_path / "x.blf", synthetic_messages(300, seed=8))
    gz = tmp_path / "x.blf.gz"
    gz.write_bytes(gzip.compress(src.read_bytes()))
    assert_same_frames(read_all(gz, Problems()), _python_can(src))


def test_unknown_suffix_is_sniffed(tmp_path: Path) -> None:
    src = write_log(tmp_path / "x.log", synthetic_messages(30, seed=9))
    other = tmp_path / "capture.txt"
    other.write_bytes(src.read_bytes())
    assert_same_frames(read_all(other, Problems()), _python_can(src))
    forced = read_all(other, Problems(), fmt="log")
    assert forced.n == 30


def test_reader_classes_exported() -> None:
    assert CandumpReader.__doc__ and BlfReader.__doc__


def test_mf4_log_through_python_can(tmp_path: Path) -> None:
    pytest.importorskip("asammdf")
    path = write_log(tmp_path / "in.mf4", synthetic_messages(80, seed=12))
    problems = Problems()
    assert_same_frames(read_all(path, problems), _python_can(path))
    assert problems.total == 0
