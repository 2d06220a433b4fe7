"""The bench as a HIL rig for any device under test (``canhil.dut``, ``canhil run --dut``, ``canhil contract``).

Virtual time: the foreign Python ECU's logic (``examples/py_ecu/etc_ecu.py``, no canhil code) as the
DUT of ``etc_step`` plus the contract check, good and with each defect. Real time (``realtime``):
the same ECU as its own process on ``udp_multicast``, judged by ``canhil.runner.rtrun`` with ``dut="ecu"``.
The C ECU on SocketCAN is ``tests/test_dut_socketcan.py``.
"""

from __future__ import annotations

import inspect
import json
import math
import os
import subprocess
import sys
import xml.etree.ElementTree as ET
from collections.abc import Callable
from pathlib import Path

import can
import cantools
import pytest
from dut_support import (
    PY_ECU,
    ROOT,
    ForeignEcuNode,
    assert_good,
    describe,
    first_scale,
    foreign_module,
    reruns,
    run_against_dut,
    verdict,
)

from canhil.cli import main
from canhil.codec import Network, RxMonitor
from canhil.dut.contract import LOOPS, RECOVERY_FRAMES, SAFE_VALUES, contract_of, contract_text, safe_state_words
from canhil.dut.judge import NEEDS, needs_of, split_not_judged
from canhil.dut.virtual import run_virtual_dut
from canhil.dut.wait import wait_for_dut
from canhil.e2e import e2e_crc
from canhil.errors import UserError
from canhil.runner.report import not_judged_lines, verdict_table, write_json, write_junit
from canhil.runner.scenario import NotJudged, RunConfig, RunResult, Verdict, select

SAFE_STATE = "DUT safe state after the ETC_Sensor timeout"
RECOVERY = "DUT recovery after ETC_Sensor returns"
BAD_CRC = "DUT ETC_Cmd: frames with a wrong CRC"
COUNTER = "DUT ETC_Cmd: alive counter repeated"


# -- the contract -----------------------------------------------------------------------------------

@pytest.mark.parametrize("scenario", ["etc_step", "pta_step", "traction_snow"])
def test_loops_are_what_the_bench_nodes_send(scenario: str, network: Network) -> None:
    """Each loop of the contract is what canhil's own plant and ECU send, and the DBC's senders agree."""
    sc = select([scenario])[0]
    nodes = {n.name: n for n in sc.build(sc.config_for(RunConfig()))}
    sent = {name: {t.name.partition(":")[2] for t in node.tasks} for name, node in nodes.items()}
    loop = next(lp for lp in LOOPS.values() if set(lp.sensors) <= sent["PLANT"])
    assert sent["PLANT"] == {*loop.sensors, *loop.plant_tester}
    assert set(loop.ecu_tester) <= sent["ECU"]
    assert f"{loop.name}_loop" in sent["ECU"]  # the commands go out from the control task
    for m in loop.commands:
        assert network[m].senders == ["ECU"]
    for m in (*loop.sensors, *loop.plant_tester):
        assert network[m].senders == ["PLANT"]
    ecu = contract_of("ecu", loop.name)
    for m in ecu.receives:
        assert any("ECU" in s.receivers for s in network.db.get_message_by_name(m).signals)


def test_safe_values_are_the_dbc_comments_and_the_receiver_rules_the_monitors(network: Network) -> None:
    for message, (signal, value, words) in SAFE_VALUES.items():
        assert safe_state_words(network, message) == words
        codec = network[message]
        assert signal in codec.fields
        decoded = codec.decode(codec.encode({signal: value}, 0))
        assert decoded[signal] == value
    assert inspect.signature(RxMonitor).parameters["recovery_frames"].default == RECOVERY_FRAMES
    assert "no frame for 3 GenMsgCycleTime" in network.path.read_text()  # the timeout, as TIMEOUT_CYCLES


def _crc_bitwise(data: bytes) -> int:
    crc = 0xFF
    for byte in data:
        crc ^= byte
        for _ in range(8):
            crc = ((crc << 1) ^ 0x1D) & 0xFF if crc & 0x80 else (crc << 1) & 0xFF
    return crc ^ 0xFF


@pytest.mark.parametrize(("role", "loop"), [("ecu", "etc"), ("ecu", "pta"), ("plant", "etc"), ("plant", "traction")])
def test_contract_text_and_its_worked_example(role: str, loop: str, network: Network) -> None:
    text = contract_text(role, loop, network)
    c = contract_of(role, loop)
    for m in (*c.must_send, *c.receives):
        assert m in text
    line = next(x for x in text.splitlines() if "data bytes" in x)
    data = bytes.fromhex(line.split("data bytes")[1].strip())
    example = c.must_send[0]
    codec = network[example]
    assert data[0] == _crc_bitwise(bytes([codec.data_id & 0xFF, codec.data_id >> 8]) + data[1:])  # type: ignore[operator]
    assert _crc_bitwise(b"123456789") == 0x4B
    assert network.db.decode_message(codec.frame_id, data)["Counter"] == 5  # type: ignore[call-overload]
    assert "Timeouts and safe states" in text and "Start-up" in text


def test_canhil_contract_prints_it(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["contract", "ecu"]) == 0
    out = capsys.readouterr().out
    assert "Must send" in out and "ETC_Cmd" in out and "0 V" in out and "CRC (byte 0)" in out
    assert main(["contract", "plant", "--loop", "pta"]) == 0
    assert "PTA_ValveCmd" in capsys.readouterr().out


@pytest.mark.parametrize(("argv", "words"), [
    (["run", "etc_step", "--dut", "ecu"], "--realtime"),
    (["run", "etc_step", "--dut", "ecu", "--realtime", "--time-scale", "auto"], "--time-scale K"),
    (["run", "bus_timing", "--dut", "ecu", "--realtime", "-i", "udp_multicast", "--dut-wait", "0.1"],
     "cannot tell the loop"),
    (["run", "etc_cmd_timeout", "--dut", "ecu", "--realtime", "-i", "udp_multicast", "--dut-wait", "0.1"],
     "cannot inject a fault into the DUT's own frames (silence of ECU)"),
])
def test_dut_user_errors(argv: list[str], words: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(argv) == 2
    assert words in capsys.readouterr().err


def test_waiting_for_a_dut_that_is_not_there_names_the_frames(network: Network) -> None:
    port = 47000 + os.getpid() % 1000
    with pytest.raises(UserError, match=r"waited for 3 frames each of ETC_Cmd \(0x080, every 1 ms\)"):
        wait_for_dut(network, ["ETC_Cmd"], interface="udp_multicast", channel="239.74.163.2",
                     bus_kwargs={"port": port}, timeout_s=0.3, what="the ECU under test")


# -- not judged ---------------------------------------------------------------------------------------

def test_not_judged_is_neither_passed_nor_failed_in_every_report(tmp_path: Path) -> None:
    verdicts = [Verdict("settle time", 0.1, "<=", 0.2, "s"), Verdict("plate-speed estimate error (RMS / RMS speed)",
                                                                   math.nan, "<=", 0.25)]
    kept, skipped = split_not_judged(verdicts, {"ECU_Estimates"})
    assert [v.name for v in kept] == ["settle time"]
    assert skipped == [NotJudged("plate-speed estimate error (RMS / RMS speed)",
                                 "needs ECU_Estimates, which the DUT does not send")]
    assert split_not_judged(verdicts, set())[1] == []  # the same verdict is judged where the frame is there
    result = RunResult("etc_step", "dut:ecu", kept, {}, tmp_path / "log.blf", 1.0, 1.0, [], skipped)
    assert result.passed
    assert "1 not judged" in verdict_table([[result]])
    assert "NOT JUDGED plate-speed estimate error" in not_judged_lines([[result]])
    write_json([result], tmp_path / "report.json")
    run = json.loads((tmp_path / "report.json").read_text())["runs"][0]
    assert run["not_judged"][0]["reason"].startswith("needs ECU_Estimates")
    assert all(v["name"] != skipped[0].name for v in run["verdicts"])
    write_junit([[result]], tmp_path / "junit.xml")
    props = {p.get("name"): p.get("value") for p in ET.parse(tmp_path / "junit.xml").iter("property")}
    assert str(props["dut:ecu:plate-speed estimate error (RMS / RMS speed)"]).startswith("not judged")
    assert ET.parse(tmp_path / "junit.xml").find(".//failure") is None


def _without(src: Path, dst: Path, frame_id: int, perturb: bool) -> None:
    """``src`` without the frames of ``frame_id``, or with their signals changed (CRC made good again)."""
    net = Network()
    codec = net.lookup(frame_id)
    assert codec is not None and codec.data_id is not None
    with can.LogReader(str(src)) as reader, can.Logger(str(dst)) as writer:
        for msg in reader:
            if msg.arbitration_id == frame_id:
                if not perturb:
                    continue
                d = bytearray(msg.data)
                d[1] ^= 0x30  # Mode CLOSED_LOOP <-> FALLBACK, SafeState flipped
                for i in range(2, 8):
                    d[i] ^= 0x55
                d[0] = e2e_crc(codec.data_id, d, 0)
                msg = can.Message(timestamp=msg.timestamp, arbitration_id=frame_id, data=bytes(d),
                                  is_extended_id=False, channel=msg.channel)
            writer.on_message_received(msg)


@pytest.mark.parametrize("scenario", ["etc_step", "etc_sensor_fault", "pta_sensor_fault"])
def test_needs_table_lists_every_verdict_the_ecus_optional_frames_change(scenario: str, tmp_path: Path) -> None:
    """Judging the log without one of the ECU's optional messages (or with its content changed) changes exactly
    verdicts that ``hil_tests/dut_needs.py`` lists for that message."""
    import hil_tests.scenarios  # noqa: F401  (registers the needs)

    sc = select([scenario])[0]
    config = sc.config_for(RunConfig(dut="ecu"))
    log = sc.run(config, tmp_path).log_path
    base = {v.name: v.measured for v in sc.judge(log, config)[0]}
    net = config.net()
    changed: dict[str, set[str]] = {}
    for message in contract_of("ecu", "etc").may_send:
        for perturb in (False, True):
            _without(log, tmp_path / "f.blf", net[message].frame_id, perturb)
            for v in sc.judge(tmp_path / "f.blf", config)[0]:
                a = base[v.name]
                if not (a == v.measured or (a != a and v.measured != v.measured)):
                    changed.setdefault(v.name, set()).add(message)
    assert NEEDS
    changed.pop("bus load", None)  # judged on whatever is on the bus: fewer frames, less load (rightly)
    for name, messages in changed.items():
        assert messages <= set(needs_of(name)), (name, messages)


# -- the foreign ECU in virtual time ----------------------------------------------------------------------

def _virtual(defect: str, tmp_path: Path) -> RunResult:
    module = foreign_module()
    db = cantools.database.load_file(str(ROOT / "dbc" / "canhil.dbc"))
    sc = select(["etc_step"])[0]
    net = Network()
    return run_virtual_dut(sc, RunConfig(seed=0, network=net), "ecu", [ForeignEcuNode(net, module.EtcEcu(db, defect))],
                           tmp_path / defect)


def test_foreign_ecu_passes_etc_step_and_its_contract_in_virtual_time(tmp_path: Path) -> None:
    result = _virtual("none", tmp_path)
    print(describe(result, []))
    assert result.passed, [str(v) for v in result.verdicts if not v.passed]
    assert verdict(result, SAFE_STATE).measured <= 0.005  # 3 ms timeout + the next 1 ms command
    assert verdict(result, RECOVERY).measured <= 0.004  # 2 good 1 ms frames + the next command
    names = {n.name for n in result.not_judged}
    assert "plate-speed estimate error (RMS / RMS speed)" in names
    assert all(v.name != "plate-speed estimate error (RMS / RMS speed)" for v in result.verdicts)


@pytest.mark.parametrize(("defect", "fails"), [
    ("no-safe-state", SAFE_STATE), ("no-recovery", RECOVERY), ("bad-crc", BAD_CRC), ("repeat-counter", COUNTER),
])
def test_a_contract_violating_foreign_ecu_fails_the_named_verdict(defect: str, fails: str, tmp_path: Path) -> None:
    result = _virtual(defect, tmp_path)
    print(describe(result, []))
    assert not verdict(result, fails).passed
    if defect in ("no-safe-state", "no-recovery"):
        assert verdict(result, BAD_CRC).passed and verdict(result, COUNTER).passed  # the rest of the contract holds
        assert verdict(result, "settle time").passed  # a defect that only shows after a timeout


# -- the foreign ECU as its own process on udp_multicast ----------------------------------------------------

def _py_ecu(port: int, defect: str) -> Callable[[float], subprocess.Popen[bytes]]:
    def start(scale: float) -> subprocess.Popen[bytes]:
        return subprocess.Popen([sys.executable, str(PY_ECU), "--interface", "udp_multicast", "--bus-option",
                                 f"port={port}", "--time-scale", repr(scale), "--defect", defect],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    return start


@pytest.mark.realtime
@pytest.mark.parametrize(("defect", "fails"), [("none", None), ("no-safe-state", SAFE_STATE), ("bad-crc", BAD_CRC)])
def test_foreign_python_ecu_on_udp_multicast(defect: str, fails: str | None, tmp_path: Path,
                                             record_realtime: Callable[..., None]) -> None:
    """``canhil run etc_step --realtime --dut ecu`` on udp_multicast judges a separate python-can/cantools ECU."""
    port = 46000 + (os.getpid() * 7 + len(defect)) % 2000
    scale, why = first_scale("etc_step")
    result, tries = run_against_dut(_py_ecu(port, defect), "etc_step", tmp_path, interface="udp_multicast",
                                    channel="239.74.163.2", bus_options=(f"port={port}",), scale=float(scale),
                                    retry=fails is None, rerun_failed=fails is None)
    print(why)
    print(describe(result, tries))
    record_realtime(result.metrics["time_scale"], int(result.metrics["time_scale_runs"]),
                    bool(result.metrics["schedule_held"]), [why, *(str(t) for t in tries)], reruns=reruns(tries))
    assert "plate-speed estimate error (RMS / RMS speed)" in {n.name for n in result.not_judged}
    if fails is None:
        assert_good(result, tries)
    else:
        assert not verdict(result, fails).passed


def test_canhils_own_plant_as_the_plant_under_test_meets_the_plant_contract(tmp_path: Path) -> None:
    """``--dut plant`` judging: the bench's own throttle body as the DUT (it sends its truth frame)."""
    sc = select(["etc_step"])[0]
    net = Network()
    config = sc.config_for(RunConfig(seed=0, network=net))
    plant = next(n for n in sc.build(config) if n.name == "PLANT")
    result = run_virtual_dut(sc, config, "plant", [plant], tmp_path)
    print(describe(result, []))
    assert verdict(result, "DUT safe state after the command timeout").passed
    assert verdict(result, "DUT recovery after the commands return").passed
    assert verdict(result, "DUT ETC_Sensor keeps coming").measured >= 0.99
    assert verdict(result, "DUT ETC_Sensor: frames with a wrong CRC").passed
    assert result.passed, [str(v) for v in result.verdicts if not v.passed]


@pytest.mark.realtime
def test_canhil_plant_process_as_the_plant_under_test_on_udp_multicast(tmp_path: Path,
                                                                       record_realtime: Callable[..., None]) -> None:
    """``--dut plant``: ``canhil plant etc`` started on its own (a plant on the bus), the bench's ECU and tester."""
    port = 46000 + (os.getpid() * 7 + 11) % 2000

    def start(scale: float) -> subprocess.Popen[bytes]:
        return subprocess.Popen([sys.executable, "-m", "canhil", "plant", "etc", "--interface", "udp_multicast",
                                 "--bus-option", f"port={port}", "--time-scale", repr(scale)],
                                stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)

    scale, why = first_scale("etc_step")
    result, tries = run_against_dut(start, "etc_step", tmp_path, interface="udp_multicast", channel="239.74.163.2",
                                    bus_options=(f"port={port}",), scale=float(scale), role="plant")
    print(why)
    print(describe(result, tries))
    record_realtime(result.metrics["time_scale"], int(result.metrics["time_scale_runs"]),
                    bool(result.metrics["schedule_held"]), [why, *(str(t) for t in tries)], reruns=reruns(tries))
    assert verdict(result, "DUT safe state after the command timeout").passed
    assert verdict(result, "DUT recovery after the commands return").passed
    assert verdict(result, "DUT ETC_Sensor: frames with a wrong CRC").passed
    assert result.controller == "dut:plant"
