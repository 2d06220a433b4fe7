"""Frames that look like a DBC message but are not quite: the log tools name them, never guess.

* A CAN FD frame with the id of a classic message (a classic controller would
  never receive it): not decoded, not counted in the message's statistics,
  reported as a problem, in every log format that carries FD frames.
* A frame longer than its message's DLC: decoded from its first bytes (as
  cantools' ``allow_excess``) and reported; the E2E check counts it as a DLC
  mismatch.
* 0x100 standard and 0x100 extended are two identifiers: a DBC that defines
  both gets each frame decoded as its own message; a DBC that defines only one
  never decodes the other as it.
"""

from __future__ import annotations

import json
from pathlib import Path

import can
import pytest

from canhil.cli import main
from canhil.codec import Network
from tools.problems import Problems
from tools.readers import read_all

NET = Network()
SENSOR = NET["ETC_Sensor"]
GOOD = SENSOR.encode({"ThrottlePosition": 10.0, "ThrottleSensor2": 4.0, "MotorCurrent": 1.0}, 3)
GOOD2 = SENSOR.encode({"ThrottlePosition": 11.0, "ThrottleSensor2": 4.0, "MotorCurrent": 1.0}, 4)

CLASH_DBC = '''VERSION ""

NS_ :

BS_:

BU_: A B

BO_ 256 Std: 4 A
 SG_ X : 0|16@1+ (1,0) [0|65535] "" B

BO_ 2147483904 Ext: 8 A
 SG_ Y : 8|8@1+ (1,0) [0|255] "" B
'''


def _messages() -> list[can.Message]:
    return [
        can.Message(timestamp=1.000, arbitration_id=0x100, is_extended_id=False, data=GOOD),
        can.Message(timestamp=1.001, arbitration_id=0x100, is_extended_id=False, is_fd=True,
                    data=GOOD + bytes(56)),  # FD, 64 bytes
        can.Message(timestamp=1.002, arbitration_id=0x100, is_extended_id=True, data=GOOD),  # extended
        can.Message(timestamp=1.003, arbitration_id=0x100, is_extended_id=False, is_fd=True, data=GOOD),
        can.Message(timestamp=1.004, arbitration_id=0x100, is_extended_id=False, data=GOOD2),
    ]


def _write(path: Path, msgs: list[can.Message]) -> Path:
    with can.Logger(str(path)) as log:
        for m in msgs:
            log.on_message_received(m)
    return path


def _run(argv: list[str], capsys: pytest.CaptureFixture[str]) -> tuple[int, str, str]:
    code = main(argv)
    out = capsys.readouterr()
    return code, out.out, out.err


@pytest.mark.parametrize("suffix", [".log", ".blf", ".asc"])
def test_readers_keep_fd_flag_length_and_id_format(suffix: str, tmp_path: Path) -> None:
    path = _write(tmp_path / f"edge{suffix}", _messages())
    chunk = read_all(path, Problems())
    assert chunk.n == 5
    assert chunk.is_fd.tolist() == [False, True, False, True, False]
    assert chunk.is_extended.tolist() == [False, False, True, False, False]
    assert chunk.length.tolist() == [8, 64, 8, 8, 8]
    assert chunk.payload(1) == GOOD + bytes(56)


@pytest.mark.parametrize("suffix", [".log", ".blf", ".asc"])
def test_decode_skips_fd_and_extended_frames_of_a_classic_standard_message(
        suffix: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = _write(tmp_path / f"edge{suffix}", _messages())
    out_csv = tmp_path / "out.csv"
    code, _, err = _run(["decode", str(path), "-o", str(out_csv)], capsys)
    assert code == 0
    assert "decoded 2 of 5 frames" in err
    assert "CAN FD frame (64 bytes) with the id of ETC_Sensor (0x100)" in err
    assert "CAN FD frame (8 bytes) with the id of ETC_Sensor (0x100)" in err
    assert "id 0x00000100 is not in the DBC" in err
    rows = [r.split(",") for r in out_csv.read_text().splitlines()[1:]]
    positions = sorted({(r[0], r[2], r[3]) for r in rows if r[2] == "ThrottlePosition"})
    assert [p[2] for p in positions] == ["10.0", "11.0"]
    code, _, _ = _run(["decode", str(path), "-o", str(out_csv), "--strict"], capsys)
    assert code == 1


def test_stats_leaves_fd_frames_out_of_the_classic_message(tmp_path: Path,
                                                           capsys: pytest.CaptureFixture[str]) -> None:
    path = _write(tmp_path / "edge.log", _messages())
    code, out, err = _run(["stats", str(path), "--json"], capsys)
    assert code == 0
    res = json.loads(out)
    assert res["fd_frames_of_classic_messages"] == {"ETC_Sensor": 2}
    assert res["unknown_ids"] == {"0x00000100": 1}
    sensor = next(m for m in res["messages"] if m["message"] == "ETC_Sensor")
    assert sensor["count"] == 2
    # counters 3 then 4: neither repeated nor lost once the FD frames (counter 3 again) are left out
    assert (sensor["counter_repeated"], sensor["lost_frames"], sensor["crc_errors"]) == (0, 0, 0)
    assert "2 CAN FD frames with the id of ETC_Sensor" in err
    assert _run(["stats", str(path), "--strict"], capsys)[0] == 1


def test_frames_longer_than_the_dbc_are_decoded_from_their_first_bytes_and_named(
        tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    dbc = tmp_path / "clash.dbc"
    dbc.write_text(CLASH_DBC)
    log = tmp_path / "long.log"
    log.write_text("(1.000000) can0 100#34120000\n(1.001000) can0 100#3412000000000000\n")
    out_csv = tmp_path / "out.csv"
    code, _, err = _run(["decode", str(log), "--dbc", str(dbc), "-o", str(out_csv)], capsys)
    assert code == 0
    assert "long.log:line 2: Std (0x100) has 8 data bytes, the DBC says 4; decoded from its first 4" in err
    values = [r.split(",")[3] for r in out_csv.read_text().splitlines()[1:]]
    assert values == [str(0x1234), str(0x1234)]
    assert _run(["decode", str(log), "--dbc", str(dbc), "-o", str(out_csv), "--strict"], capsys)[0] == 1


def test_standard_and_extended_0x100_are_two_messages(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    dbc = tmp_path / "clash.dbc"
    dbc.write_text(CLASH_DBC)
    log = tmp_path / "clash.log"
    log.write_text("(1.000000) can0 100#01020000\n(1.001000) can0 00000100#0102030405060708\n"
                   "(1.002000) can0 100#05060000\n")
    out_csv = tmp_path / "out.csv"
    code, _, err = _run(["decode", str(log), "--dbc", str(dbc), "-o", str(out_csv)], capsys)
    assert code == 0 and "decoded 3 of 3 frames" in err
    rows = [r.split(",")[1:] for r in out_csv.read_text().splitlines()[1:]]
    assert rows == [["Std", "X", str(0x0201)], ["Ext", "Y", "2"], ["Std", "X", str(0x0605)]]
    code, out, _ = _run(["stats", str(log), "--dbc", str(dbc), "--json"], capsys)
    counts = {m["message"]: m["count"] for m in json.loads(out)["messages"]}
    assert counts == {"Std": 2, "Ext": 1}
    # the project DBC defines 0x100 standard only: an extended 0x100 is an unknown id
    code, _, err = _run(["decode", str(log), "-o", str(out_csv)], capsys)
    assert "id 0x00000100 is not in the DBC" in err
