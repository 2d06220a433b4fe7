"""``canhil stats``: exactly the injected faults, and bus load by arithmetic."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import can
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from test_tools_support import run_canhil, synthetic_messages, write_log

from canhil.cli import main
from canhil.codec import Network
from canhil.faults import Corrupt, Delay, Drop, FaultPlan, Silence, Window
from canhil.frames import ERROR_FRAME_BITS, INTERMISSION_BITS, frame_length_bits
from tools.readers import empty_chunk
from tools.stats import frame_lengths

MS = 1_000_000
WHEEL_SPEEDS = 0x130
COUNTS = ("cycle_violations", "timeouts", "late_frames", "dlc_mismatches", "crc_errors",
          "counter_repeated", "counter_jumps", "lost_frames")


def _stats(log: Path, capsys: pytest.CaptureFixture[str], *extra: str) -> dict[str, Any]:
    code = main(["stats", str(log), "--json", *extra])
    out = capsys.readouterr().out
    assert code == 0
    return json.loads(out)


def _by_name(res: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return {m["message"]: m for m in res["messages"]}


@pytest.fixture(scope="module")
def faulty_log(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """0.6 s of the canhil network with four faults on Wheel_Speeds (10 ms cycle)."""
    path = tmp_path_factory.mktemp("faults") / "faults.blf"
    ids = frozenset({WHEEL_SPEEDS})

    def at(t_ms: int) -> Window:  # a window around one transmission
        return Window(t_ms * MS - MS // 2, t_ms * MS + MS // 2)

    plan = FaultPlan([Drop(ids, 1.0, at(100)), Corrupt(ids, 1.0, 1, at(200)), Delay(8 * MS, ids, 1.0, at(300))])
    run_canhil(path, 0.6, plan, repeat={"Wheel_Speeds": {400 * MS}})
    return path


def test_stats_report_exactly_the_injected_faults(faulty_log: Path, capsys: pytest.CaptureFixture[str]) -> None:
    res = _by_name(_stats(faulty_log, capsys))
    ws = res["Wheel_Speeds"]
    assert ws["count"] == 59  # 60 sent, one dropped
    assert {k: ws[k] for k in COUNTS} == {
        "cycle_violations": 2,  # the gap of the dropped frame, the late frame
        "timeouts": 0,
        "late_frames": 1,
        "dlc_mismatches": 0,
        "crc_errors": 1,
        "counter_repeated": 1,
        "counter_jumps": 1,
        "lost_frames": 1,
    }
    for name, m in res.items():
        if name != "Wheel_Speeds":
            assert {k: m[k] for k in COUNTS} == dict.fromkeys(COUNTS, 0), name
            assert m["count"] in (60, 600)


def test_fault_locations_are_named(faulty_log: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """The object numbers given point at the frames around 100, 200, 300 and 400 ms."""
    from tools.problems import Problems
    from tools.readers import read_all

    chunk = read_all(faulty_log, Problems())
    ws = _by_name(_stats(faulty_log, capsys))["Wheel_Speeds"]
    t_of = {int(w): float(t) for w, t in zip(chunk.where, chunk.timestamp - chunk.timestamp[0], strict=True)}
    first = ws["first"]
    assert abs(t_of[first["lost"][0]] - 0.110) < 0.002
    assert abs(t_of[first["crc"][0]] - 0.200) < 0.002
    assert abs(t_of[first["late"][0]] - 0.308) < 0.002
    assert abs(t_of[first["repeated"][0]] - 0.400) < 0.002


def test_clean_run_has_no_errors_and_its_periods(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "clean.log"
    run_canhil(path, 0.3)
    res = _stats(path, capsys)
    for m in res["messages"]:
        assert {k: m[k] for k in COUNTS} == dict.fromkeys(COUNTS, 0)
        assert m["period_mean_ms"] == pytest.approx(m["cycle_ms"], rel=0.01)
        assert m["period_max_ms"] < 1.5 * m["cycle_ms"]
    assert res["unknown_ids"] == {} and res["problems"]["total"] == 0


def test_silence_is_a_timeout_and_the_counter_resyncs(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "silence.log"
    run_canhil(path, 0.4, FaultPlan([Silence("TESTER", Window(100 * MS, 160 * MS))]))
    m = _by_name(_stats(path, capsys))["Driver_Cmd"]  # the tester's 10 ms message
    assert m["timeouts"] == 1 and m["cycle_violations"] == 1
    assert m["late_frames"] == 0 and m["lost_frames"] == 0 and m["counter_jumps"] == 0
    assert m["period_max_ms"] == pytest.approx(70.0, abs=1.0)


def test_dlc_mismatch_and_unknown_ids(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    messages = synthetic_messages(48, seed=2)
    index = next(i for i, m in enumerate(messages) if i > 5 and m.arbitration_id == 0x090)
    short = messages[index]  # a PTA_ValveCmd frame, 7 bytes instead of 8
    messages[index] = can.Message(timestamp=short.timestamp, arbitration_id=short.arbitration_id,
                               is_extended_id=False, data=bytes(short.data[:7]), channel=0)
    messages.insert(5, can.Message(timestamp=messages[4].timestamp + 1e-5, arbitration_id=0x7AB,
                                   is_extended_id=False, data=b"\0", channel=0))
    path = write_log(tmp_path / "dlc.log", messages)
    res = _stats(path, capsys)
    m = _by_name(res)["PTA_ValveCmd"]
    assert m["dlc_mismatches"] == 1 and m["crc_errors"] == 0
    assert res["unknown_ids"] == {"0x7AB": 1}
    assert main(["stats", str(path), "--strict"]) == 1
    assert "id 0x7AB is not in the DBC" in capsys.readouterr().err


def test_bus_load_of_a_known_mix(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    """Three 1 s windows of a fixed mix; the load is the sum of the frames' exact lengths."""
    rng = np.random.default_rng(4)
    mix = [(0x000, bytes(8), False), (0x7FF, b"\xff" * 8, False), (0x123, b"\x55\xaa", False),
           (0x1ABCDEF, b"\x00\x01\x02", True), (0x100, b"", False)]
    messages = []
    expected_bits = [0, 0, 0]
    t0 = 1767225600.0
    for w, frames_per_kind in enumerate((100, 250, 40)):
        for k in range(frames_per_kind):
            for j, (ident, data, ext) in enumerate(mix):
                data = data if j != 2 else rng.integers(0, 256, 2, dtype=np.uint8).tobytes()
                t = t0 + w + (k * len(mix) + j) / (frames_per_kind * len(mix) + 1)
                messages.append(can.Message(timestamp=t, arbitration_id=ident, is_extended_id=ext,
                                            data=data, channel=0))
                expected_bits[w] += frame_length_bits(ident, data, ext)
    messages.append(can.Message(timestamp=t0 + 3.0, is_error_frame=True, channel=0))
    path = write_log(tmp_path / "mix.blf", messages)
    res = _stats(path, capsys, "--bitrate", "250000")
    bus = res["bus"]
    windows = bus["windows"]
    assert [w["bits"] for w in windows[:3]] == expected_bits
    assert [w["load"] for w in windows[:3]] == [b / 250_000 for b in expected_bits]
    assert windows[3]["bits"] == ERROR_FRAME_BITS + INTERMISSION_BITS
    assert bus["total_bits"] == sum(expected_bits) + ERROR_FRAME_BITS + INTERMISSION_BITS
    assert bus["load_window_max"] == max(b / 250_000 for b in expected_bits)
    assert res["error_frames"] == 1


def test_canhil_network_load_matches_the_simulated_bus(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    path = tmp_path / "net.blf"
    rt = run_canhil(path, 0.5)
    res = _stats(path, capsys)
    assert res["bus"]["total_bits"] == rt.bus.stats.busy_bits


frames = st.tuples(
    st.booleans(), st.integers(0, (1 << 29) - 1), st.booleans(), st.integers(0, 15),
    st.binary(min_size=8, max_size=8),
)


@settings(max_examples=200, deadline=None)
@given(st.lists(frames, min_size=1, max_size=40))
def test_vectorized_frame_lengths_equal_frame_length_bits(batch: list[tuple[bool, int, bool, int, bytes]]) -> None:
    n = len(batch)
    chunk = empty_chunk(n)
    expected = []
    for i, (ext, ident, remote, dlc, data) in enumerate(batch):
        ident = ident if ext else ident & 0x7FF
        n_data = 0 if remote else min(dlc, 8)
        if not remote and data[0] % 3 == 0:  # runs of equal bits
            data = bytes(b & 0xF0 if b % 2 else 0xFF for b in data)
        chunk.arbitration_id[i], chunk.is_extended[i], chunk.is_remote[i] = ident, ext, remote
        chunk.dlc[i], chunk.length[i] = dlc, n_data
        chunk.data[i, :n_data] = np.frombuffer(data[:n_data], np.uint8)
        expected.append(frame_length_bits(ident, data[:n_data], ext, remote, dlc))
    assert frame_lengths(chunk).tolist() == expected


def test_e2e_profile_matches_the_codec() -> None:
    """The vectorized CRC agrees with MessageCodec.check on good and corrupted frames."""
    import cantools

    from dbc import DBC_PATH
    from tools.stats import e2e_profile
    from tools.vdecode import MessagePlan

    net = Network()
    db = cantools.database.load_file(str(DBC_PATH))
    assert isinstance(db, cantools.database.can.Database)
    rng = np.random.default_rng(9)
    for message in db.messages:
        codec = net[message.name]
        profile = e2e_profile(message, MessagePlan(message))
        if not codec.protected:  # the ISO-TP diagnostic messages
            assert profile is None, message.name
            continue
        assert profile is not None and profile.data_id == codec.data_id
        payloads = [codec.encode({f.name: 0.0 if f.minimum is None else f.minimum for f in codec.signal_fields},
                                 c, clamp=True) for c in range(16)]
        payloads += [rng.integers(0, 256, 8, dtype=np.uint8).tobytes() for _ in range(16)]
        rows = np.frombuffer(b"".join(payloads), np.uint8).reshape(-1, 8)
        ok = profile.crc(rows) == rows[:, profile.crc_index]
        assert ok.tolist() == [codec.check(p) is None for p in payloads]
