"""The log tools read diagnostics: ISO-TP reassembly, UDS names, ``decode --uds``, ``stats``."""

from __future__ import annotations

import json
from pathlib import Path

import pytest

from canhil.cli import main
from canhil.codec import Network
from canhil.isotp.tester import DiagTesterNode
from canhil.virtual import VirtualRuntime
from ecu.diagnostics import attach_diagnostics
from ecu.node import make_ecu_node
from tools.uds import describe, read_log_frames, uds_counts, uds_messages


def test_reassembly_follows_sf_ff_cf_and_names_what_is_wrong() -> None:
    version = b"\x62\xf1\x95canhil 0.1.0 etc"  # 19 bytes: FF 6 + CF 7 + CF 6
    frames = [
        (0.0, 0x7E0, b"\x03\x22\xf1\x95\xcc\xcc\xcc\xcc"),
        (0.1, 0x7E8, b"\x10\x13" + version[:6]),
        (0.2, 0x7E0, b"\x30\x08\x00\xcc\xcc\xcc\xcc\xcc"),
        (0.3, 0x7E8, b"\x21" + version[6:13]),
        (0.4, 0x7E8, b"\x22" + version[13:] + b"\xcc"),
        (0.5, 0x7E8, b"\x23xxxxxxx"),  # no first frame before it
        (0.6, 0x123, b"\x01\x02"),  # not a diagnostic id
        (0.7, 0x7E8, b"\x10\x13" + version[:6]),
        (0.8, 0x7E8, b"\x22xxxxxxx"),  # wrong sequence number
        (0.9, 0x7E8, b"\x03\x7f\x22\x31\xcc\xcc\xcc\xcc"),
    ]
    result = uds_messages(frames)
    assert [m.payload for m in result.messages] == [b"\x22\xf1\x95", version, b"\x7f\x22\x31"]
    assert result.messages[1].frames == 3 and result.messages[1].t == 0.4 and result.messages[1].t_first == 0.1
    assert result.flow_control == 1 and result.frames == 9
    assert result.problems == {"consecutive frame without a first frame": 1, "wrong sequence number": 1}
    assert result.messages[2].describe() == ("ReadDataByIdentifier negative response: requestOutOfRange (0x31)")
    counts = uds_counts(result)
    assert counts["services"]["ReadDataByIdentifier"] == {"request": 1, "positive": 1, "negative": 1}
    assert counts["nrcs"] == {"requestOutOfRange": 1}


@pytest.mark.parametrize(("payload", "is_request", "text"), [
    (b"\x10\x83", True, "DiagnosticSessionControl request: extended (no response wanted)"),
    (b"\x50\x03\x00\x32\x01\xf4", False, "DiagnosticSessionControl positive response: extended"),
    (b"\x59\x02\x7f\xd1\x00\x83\x2f", False,
     "ReadDTCInformation positive response: reportDTCByStatusMask: U1100-83 0x2F"),
    (b"\x14\xff\xff\xff", True, "ClearDiagnosticInformation request: all DTCs"),
    (b"\x7f\x31\x78", False,
     "RoutineControl negative response: requestCorrectlyReceived-ResponsePending (0x78)"),
    (b"\x99", True, "service 0x99 request"),
])
def test_describe_names_services_and_responses(payload: bytes, is_request: bool, text: str) -> None:
    assert describe(payload, is_request) == text


def test_decode_and_stats_read_the_diagnostics_of_a_run(network: Network, tmp_path: Path,
                                                         capsys: pytest.CaptureFixture[str]) -> None:
    ecu = make_ecu_node("etc", "smc", network=network, default_setpoint_deg=20.0)
    attach_diagnostics(ecu)
    tester = DiagTesterNode(network, [(0.05, b"\x22\xf1\x95"), (0.1, b"\x22\x12\x34"), (0.15, b"\x3e\x00", True)])
    log = tmp_path / "diag.blf"
    with VirtualRuntime([ecu, tester], log=log) as rt:
        rt.run(0.3)
    assert len(uds_messages(read_log_frames(log)).messages) == 6
    assert main(["decode", str(log), "--uds"]) == 0
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 6
    assert "0x7E0  tester -> ECU  22 F1 95" in out[0]
    assert "ReadDataByIdentifier request: 0xF195 SoftwareVersion" in out[0]
    assert "ReadDataByIdentifier positive response: 0xF195 SoftwareVersion" in out[1]
    assert "negative response: requestOutOfRange (0x31)" in out[3]
    assert "0x7DF" in out[4] and "TesterPresent request (functional)" in out[4]
    assert main(["stats", str(log), "--json"]) == 0
    res = json.loads(capsys.readouterr().out)
    d = res["diagnostics"]
    assert d["messages"] == 6 and d["flow_control_frames"] == 1 and d["nrcs"] == {"requestOutOfRange": 1}
    assert d["services"]["TesterPresent"] == {"request": 1, "positive": 1, "negative": 0}
    assert main(["stats", str(log)]) == 0
    assert "diagnostics (ISO-TP 0x7DF/0x7E0/0x7E8):" in capsys.readouterr().out
