"""Replay as a stimulus: a recorded log's tester frames sent again with fresh counters and CRCs,
overrides and id remapping; deterministic in virtual time; the ``canhil replay`` command."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from canhil.cli import main
from canhil.codec import Network
from canhil.errors import UserError
from canhil.testing import Bench
from conftest import RecordRealtime

SETPOINT = "Driver_Cmd.ThrottleSetpoint"


@pytest.fixture(scope="module")
def recorded(tmp_path_factory: pytest.TempPathFactory) -> Path:
    """A recorded etc run: setpoint steps 11 -> 45 -> 25 deg."""
    bench = Bench("etc", tmp_path_factory.mktemp("recorded"))
    bench.steps(SETPOINT, [0.0, 0.05, 0.3], [11.0, 45.0, 25.0])
    bench.run(0.5)
    bench.execute()
    assert bench.log_path is not None
    return bench.log_path


def _replay(tmp_path: Path, log: Path, name: str, **kwargs: object) -> Bench:
    bench = Bench("etc", tmp_path / name)
    bench.replay(log, **kwargs)  # type: ignore[arg-type]
    bench.run(0.55)
    bench.execute()
    return bench


def test_a_replay_in_virtual_time_is_bit_identical(tmp_path: Path, recorded: Path) -> None:
    a, b = _replay(tmp_path, recorded, "a"), _replay(tmp_path, recorded, "b")
    assert a.log_path is not None and b.log_path is not None
    assert a.log_path.read_bytes() == b.log_path.read_bytes()
    from canhil.logdata import load_log

    _, sent = a.signal(SETPOINT)
    want = load_log(recorded, a.net)["Driver_Cmd"]["ThrottleSetpoint"]
    np.testing.assert_array_equal(sent, want)  # every recorded frame, in order, same values
    assert a.log["Driver_Cmd"].crc_errors == a.log["Driver_Cmd"].counter_errors == 0
    a.expect("Plant_TruthThrottle.PlateAngle", within=(25.0, 0.5), since=0.45)


def test_overrides_replace_a_signal(tmp_path: Path, recorded: Path) -> None:
    bench = _replay(tmp_path, recorded, "o", overrides={SETPOINT: 30.0})
    _, sent = bench.signal(SETPOINT)
    assert sent.size >= 50 and set(sent) == {30.0}
    ramp = _replay(tmp_path, recorded, "r", overrides={SETPOINT: lambda t: 20.0 + 10.0 * t})
    t, sent = ramp.signal(SETPOINT)
    # evaluated when sent; the log has the frame's end on the bus (up to ~1.3 ms later behind
    # higher-priority frames: 0.013 deg) and the signal's 0.01 deg resolution
    np.testing.assert_allclose(sent, 20.0 + 10.0 * t, atol=0.02)


def _foreign_candump(path: Path, network: Network, frame_id: int = 0x201) -> None:
    """A candump log of another network: the setpoint at id 0x201, counter stuck at 0 and CRC 0."""
    codec = network["Driver_Cmd"]
    lines = []
    for k in range(40):
        data = bytearray(codec.encode({"ThrottleSetpoint": 30.0 if k >= 5 else 11.0, "PedalPosition": 0.0}, 0))
        data[0] = 0  # the CRC byte of the other network's tool
        lines.append(f"({1000.0 + 0.01 * k:.6f}) can0 {frame_id:03X}#{bytes(data).hex().upper()}")
    path.write_text("\n".join(lines) + "\n")


def test_remapped_ids_are_sent_with_fresh_counters_and_crcs(tmp_path: Path) -> None:
    log = tmp_path / "foreign.log"
    bench = Bench("etc", tmp_path / "remap")
    _foreign_candump(log, bench.net)
    with pytest.raises(UserError, match=r"foreign.log: no frame of Driver_Cmd to replay"):
        bench.replay(log)
    bench.replay(log, remap={0x201: "Driver_Cmd"})
    bench.run(0.45)
    drv = bench.log["Driver_Cmd"]
    assert drv.t.size == 40 and drv.crc_errors == drv.counter_errors == drv.lost_frames == 0
    bench.expect("ECU_Status.Mode", equals="CLOSED_LOOP", since=0.05, for_s=0.33)  # the replay lasts 0.39 s
    bench.expect("Plant_TruthThrottle.PlateAngle", within=(30.0, 0.5), since=0.3, for_s=0.08)


def test_replay_rejects_a_set_signal_of_a_replayed_message(tmp_path: Path, recorded: Path) -> None:
    bench = Bench("etc", tmp_path)
    bench.replay(recorded)
    with pytest.raises(UserError, match="Driver_Cmd is replayed; change it with replay"):
        bench.set(SETPOINT, 10.0)


def test_the_replay_command(tmp_path: Path, recorded: Path, capsys: pytest.CaptureFixture[str]) -> None:
    out = tmp_path / "cli"
    assert main(["replay", str(recorded), "--out", str(out), "--override", f"{SETPOINT}=20"]) == 0
    text = capsys.readouterr().out
    assert "replayed 50 frames of Driver_Cmd" in text and "PASS counter/CRC errors" in text
    assert (out / "log.blf").exists() and (out / "report.json").exists()
    assert main(["replay", str(recorded), "--out", str(tmp_path / "cli2"), "--override", f"{SETPOINT}=20"]) == 0
    assert (out / "log.blf").read_bytes() == (tmp_path / "cli2" / "log.blf").read_bytes()


@pytest.mark.parametrize(("argv", "message"), [
    (["missing.blf"], "missing.blf: no such log file"),
    (["{log}", "--override", "Driver_Cmd.Nope=1"], "Driver_Cmd has no signal 'Nope'"),
    (["{log}", "--override", "Driver_Cmd.ThrottleSetpoint=high"], "'high' is not a number"),
    (["{log}", "--remap", "0x201=NoSuchMessage"], "--remap target 'NoSuchMessage'"),
    (["{log}", "--message", "Nope"], "no message 'Nope' in the DBC"),
    (["{log}", "--loop", "diesel"], "unknown loop 'diesel'"),
    (["short.log"], "short.log: frame 2 (id 0x200, Driver_Cmd, t=1.010000 s, data 0011) does not decode: "
                    "Driver_Cmd (0x200): 2 data bytes, DBC says 8"),
])
def test_replay_mistakes_exit_2_naming_the_thing(tmp_path: Path, recorded: Path, capsys: pytest.CaptureFixture[str],
                                                 argv: list[str], message: str) -> None:
    args = [a.format(log=recorded) for a in argv]
    if args[0] == "missing.blf":
        args[0] = str(tmp_path / "missing.blf")
    if args[0] == "short.log":
        args[0] = str(tmp_path / "short.log")
        Path(args[0]).write_text("(1.000000) can0 200#0000000000000000\n(1.010000) can0 200#0011\n")
    assert main(["replay", *args, "--out", str(tmp_path / "o")]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err


@pytest.mark.realtime
def test_the_replay_command_in_real_time(tmp_path: Path, recorded: Path, capsys: pytest.CaptureFixture[str],
                                         record_realtime: RecordRealtime) -> None:
    import json

    out = tmp_path / "rt"
    code = main(["replay", str(recorded), "--realtime", "--interface", "udp_multicast", "--time-scale", "auto",
                 "--override", f"{SETPOINT}=30", "--out", str(out)])
    report = json.loads((out / "report.json").read_text())["runs"][0]
    metrics = report["metrics"]
    record_realtime(metrics["time_scale"], runs=int(metrics["time_scale_runs"]),
                    held=metrics["schedule_held"] == 1.0, notes=[(out / "realtime-time-scale.txt").read_text()])
    assert code == 0, capsys.readouterr().out
    from canhil.logdata import load_log

    drv = load_log(out / "log.blf", Network())["Driver_Cmd"]
    assert drv.t.size == 50 and set(drv["ThrottleSetpoint"]) == {30.0}
    assert drv.crc_errors == drv.counter_errors == 0
