"""The ECU's UDS server in virtual time: services, sessions, NRCs, DTCs from injected faults."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass

import pytest

from canhil.codec import Network
from canhil.faults import parse_faults
from canhil.isotp.tester import DiagTesterNode
from canhil.node import NS_PER_S
from canhil.virtual import FrameRecorder, VirtualRuntime
from ecu.diagnostics import UdsServer, attach_diagnostics, dtc_code, security_key
from ecu.diagnostics import services as s
from ecu.node import EtcEcuNode, make_ecu_node
from hil_tests import tester as hil_tester
from plant_emulator import EtcParams, EtcPlantNode


@dataclass
class Rig:
    rt: VirtualRuntime
    ecu: EtcEcuNode
    server: UdsServer
    tester: DiagTesterNode
    rec: FrameRecorder

    def ask(self, request: bytes, wait_s: float = 0.1, *, functional: bool = False) -> bytes | None:
        """Send a request now; the final response (after any 0x78) within ``wait_s``, else None."""
        tester = self.tester
        tester.received.clear()
        assert tester.request(request, self.rt.now_ns, functional=functional)
        end = self.rt.now_ns + round(wait_s * NS_PER_S)
        while self.rt.now_ns < end:
            self.rt.run(until_ns=min(self.rt.now_ns + 1_000_000, end))
            while tester.received:
                _, resp = tester.received.popleft()
                if not (resp[0] == 0x7F and resp[2] == s.RESPONSE_PENDING):
                    return resp
        return None


def _rig(network: Network, faults: str = "", seed: int = 0) -> Rig:
    plant = EtcPlantNode(network, EtcParams(), seed=seed)
    ecu = make_ecu_node("etc", "smc", network=network)
    assert isinstance(ecu, EtcEcuNode)
    server = attach_diagnostics(ecu)
    tester = DiagTesterNode(network)
    rec = FrameRecorder()
    plan = parse_faults(faults, network) if faults else None
    driver = hil_tester.Tester(network, setpoint=lambda t: 30.0)
    rt = VirtualRuntime([plant, ecu, driver, tester], faults=plan, seed=seed, listeners=[rec])
    rt.run(0.2)
    return Rig(rt, ecu, server, tester, rec)


@pytest.fixture
def rig(network: Network) -> Iterator[Rig]:
    r = _rig(network)
    yield r
    r.rt.close()


def nrc(resp: bytes | None) -> int:
    assert resp is not None and resp[0] == 0x7F, resp
    return resp[2]


def test_session_control_announces_p2_and_s3_returns_to_default(rig: Rig) -> None:
    assert rig.ask(b"\x22\xf1\x86") == b"\x62\xf1\x86\x01"
    assert rig.ask(b"\x10\x03") == b"\x50\x03\x00\x32\x01\xf4"  # P2 50 ms, P2* 5000 ms (10 ms units)
    assert rig.ask(b"\x22\xf1\x86") == b"\x62\xf1\x86\x03"
    rig.rt.run(4.0)
    assert rig.ask(b"\x3e\x00") == b"\x7e\x00"  # tester present restarts S3
    rig.rt.run(4.0)
    assert rig.server.session == s.EXTENDED_SESSION
    assert rig.ask(b"\x3e\x80", 0.05) is None  # suppressed positive response
    rig.rt.run(5.1)
    assert rig.server.session == s.DEFAULT_SESSION
    t_change, session = rig.server.session_changes[-1]
    assert session == s.DEFAULT_SESSION
    last_request = max(t for t, _, _ in rig.tester.sent)
    assert 5.0 * NS_PER_S < t_change - last_request <= 5.0 * NS_PER_S + 10_000_000  # S3 + one 10 ms tick


def test_read_did_live_values_and_several_at_once(rig: Rig) -> None:
    resp = rig.ask(b"\x22\xf1\x95")
    assert resp is not None and resp[:3] == b"\x62\xf1\x95" and resp[3:].decode().startswith("canhil ")
    resp = rig.ask(b"\x22\xf4\x00\xf4\x01\xf4\x03")
    assert resp is not None and resp[:3] == b"\x62\xf4\x00" and len(resp) == 1 + 4 + 4 + 3
    setpoint = s.decode_did(s.DID_SETPOINT, resp[3:5])
    angle = s.decode_did(s.DID_ANGLE, resp[7:9])
    assert setpoint == pytest.approx(30.0) and angle == pytest.approx(rig.ecu.position_deg, abs=0.5)
    assert resp[9:11] == b"\xf4\x03" and resp[11] == 1  # CLOSED_LOOP
    resp = rig.ask(b"\x22\xf4\x05")
    assert resp is not None and len(resp) == 3 + 6


@pytest.mark.parametrize(("request_", "code"), [
    (b"\x22\x12\x34", s.REQUEST_OUT_OF_RANGE),
    (b"\x22\xf1", s.INCORRECT_LENGTH),
    (b"\x10\x05", s.SUBFUNCTION_NOT_SUPPORTED),
    (b"\x10\x03\x00", s.INCORRECT_LENGTH),
    (b"\x85\x01", s.SERVICE_NOT_SUPPORTED),
    (b"\x27\x01", s.SERVICE_NOT_SUPPORTED_IN_SESSION),
    (b"\x2e\xf1\xa0\x01\x2c", s.SERVICE_NOT_SUPPORTED_IN_SESSION),
    (b"\x31\x01\x02\x00", s.SERVICE_NOT_SUPPORTED_IN_SESSION),
    (b"\x19\x03", s.SUBFUNCTION_NOT_SUPPORTED),
    (b"\x19\x04\x00\x00\x01\x01", s.REQUEST_OUT_OF_RANGE),
    (b"\x14\x00\x00\x01", s.REQUEST_OUT_OF_RANGE),
    (b"\x14\xff\xff", s.INCORRECT_LENGTH),
    (b"\x11\x04", s.SUBFUNCTION_NOT_SUPPORTED),
])
def test_negative_responses_in_the_default_session(rig: Rig, request_: bytes, code: int) -> None:
    resp = rig.ask(request_)
    assert nrc(resp) == code and resp is not None and resp[1] == request_[0]


def test_functional_requests_suppress_the_nrcs_iso_14229_says(rig: Rig) -> None:
    assert rig.ask(b"\x85\x01", 0.05, functional=True) is None  # 0x11 suppressed
    assert rig.ask(b"\x3e\x00", functional=True) == b"\x7e\x00"
    assert nrc(rig.ask(b"\x22\xf1", functional=True)) == s.INCORRECT_LENGTH  # 0x13 is sent


def test_security_access_guards_calibration_writes(rig: Rig) -> None:
    assert rig.ask(b"\x10\x03") is not None
    assert nrc(rig.ask(b"\x2e\xf1\xa0\x01\x2c")) == s.SECURITY_ACCESS_DENIED
    assert nrc(rig.ask(b"\x27\x02\x00\x00\x00\x00")) == s.REQUEST_SEQUENCE_ERROR  # key before seed
    for expected in (s.INVALID_KEY, s.INVALID_KEY, s.EXCEEDED_ATTEMPTS):
        seed = rig.ask(b"\x27\x01")
        assert seed is not None and seed[:2] == b"\x67\x01" and seed[2:] != bytes(4)
        wrong = (security_key(int.from_bytes(seed[2:], "big")) ^ 1).to_bytes(4, "big")
        assert nrc(rig.ask(b"\x27\x02" + wrong)) == expected
    assert nrc(rig.ask(b"\x27\x01")) == s.TIME_DELAY_NOT_EXPIRED
    rig.rt.run(4.0)
    assert rig.ask(b"\x3e\x00") == b"\x7e\x00"
    rig.rt.run(4.0)
    assert rig.ask(b"\x3e\x00") == b"\x7e\x00"
    rig.rt.run(2.1)  # the 10 s delay has passed
    seed = rig.ask(b"\x27\x01")
    assert seed is not None and seed[:2] == b"\x67\x01"
    key = security_key(int.from_bytes(seed[2:], "big")).to_bytes(4, "big")
    assert rig.ask(b"\x27\x02" + key) == b"\x67\x02"
    assert rig.ask(b"\x27\x01") == b"\x67\x01\x00\x00\x00\x00"  # unlocked: seed 0
    assert nrc(rig.ask(b"\x2e\xf1\xa0\x00\x01")) == s.REQUEST_OUT_OF_RANGE  # 0.01 deg: below 0.5
    assert nrc(rig.ask(b"\x2e\xf1\xa0\x01")) == s.INCORRECT_LENGTH
    assert rig.ask(b"\x2e\xf1\xa0\x01\x2c") == b"\x6e\xf1\xa0"  # 3.00 deg -> 3.00
    assert rig.ask(b"\x2e\xf1\xa0\x01\x90") == b"\x6e\xf1\xa0"  # 4.00 deg
    assert rig.ecu._plausibility == pytest.approx(4.0)
    assert rig.ask(b"\x22\xf1\xa0") == b"\x62\xf1\xa0\x01\x90"
    assert rig.ask(b"\x10\x01") is not None and not rig.server.unlocked  # a session change locks


def test_limp_home_routine_answers_response_pending_then_passes(rig: Rig) -> None:
    assert rig.ask(b"\x10\x03") is not None
    assert nrc(rig.ask(b"\x31\x03\x02\x00")) == s.REQUEST_SEQUENCE_ERROR  # results before a start
    assert nrc(rig.ask(b"\x31\x01\x12\x34")) == s.REQUEST_OUT_OF_RANGE
    t0 = rig.rt.now_ns
    resp = rig.ask(b"\x31\x01\x02\x00", 2.0)
    pending = [(t, r) for t, r in rig.tester.responses if r == b"\x7f\x31\x78" and t >= t0]
    assert pending and pending[0][0] - t0 < 0.05 * NS_PER_S  # 0x78 within P2
    assert resp is not None and resp[:5] == b"\x71\x01\x02\x00\x00", resp  # passed
    duration_ms = int.from_bytes(resp[5:7], "big")
    final = int.from_bytes(resp[7:9], "big") * 0.01
    assert 50 <= duration_ms < 1000 and final == pytest.approx(11.0, abs=1.0)
    # the ECU sent 0 V while it ran, and closes the loop again afterwards
    volts = [(t, fr.data) for t, fr in rig.rec.frames if fr.arbitration_id == 0x080 and t0 < t < t0 + 40_000_000]
    assert volts and all(rig.ecu.network["ETC_Cmd"].decode(d)["MotorVoltage"] == 0.0 for _, d in volts)
    assert rig.ecu.controller is not None
    assert rig.ask(b"\x31\x03\x02\x00") == resp[:1] + b"\x03" + resp[2:]
    rig.rt.run(0.5)
    assert abs(rig.ecu.position_deg - 30.0) < 1.0


def test_ecu_reset_starts_an_operation_cycle(rig: Rig) -> None:
    assert rig.ask(b"\x10\x03") is not None
    cycles = rig.server.memory.operation_cycles
    assert rig.ask(b"\x11\x01") == b"\x51\x01"
    assert rig.server.session == s.DEFAULT_SESSION and rig.server.memory.operation_cycles == cycles + 1
    rig.rt.run(0.3)
    assert rig.ecu.mode == "CLOSED_LOOP"


def test_sensor_corruption_sets_the_crc_dtc_with_snapshot_and_extended_data(network: Network) -> None:
    rig = _rig(network, "corrupt:id=ETC_Sensor,p=1,start=0.3,end=0.6")
    try:
        code = dtc_code("U1100-83")
        rig.rt.run(0.15)  # 0.35 s: 5 failed evaluations: pending, not confirmed
        resp = rig.ask(b"\x19\x02\x2f")
        assert resp is not None and resp[:3] == b"\x59\x02\x7f"
        found = {int.from_bytes(resp[k:k + 3], "big"): resp[k + 3] for k in range(3, len(resp), 4)}
        assert set(found) == {code}, found  # only the CRC DTC: frames arrive, so none is "missing"
        assert found[code] & 0x05 == 0x05 and not found[code] & 0x08  # testFailed, pending, not confirmed
        rig.rt.run(0.5)  # 0.85 s: confirmed (300 ms > 200 ms of failures), then 23 passes clear testFailed
        resp = rig.ask(b"\x19\x02\x2f")
        assert resp is not None and resp[3:7] == code.to_bytes(3, "big") + bytes([0x2E])  # confirmed, not failed
        assert rig.ask(b"\x19\x01\x08") == b"\x59\x01\x7f\x01\x00\x01"
        snap = rig.ask(b"\x19\x04" + code.to_bytes(3, "big") + b"\x01")
        assert snap is not None and snap[:6] == b"\x59\x04" + code.to_bytes(3, "big") + b"\x2e"
        assert snap[6:8] == b"\x01\x05" and snap[8:10] == b"\xf4\x00"
        time_ms = int.from_bytes(snap[-4:], "big")
        assert 320 <= time_ms <= 340  # third failed 10 ms evaluation after the fault began at 300 ms
        assert s.decode_did(s.DID_SETPOINT, snap[10:12]) == pytest.approx(30.0)
        assert snap[20:23] == b"\xf4\x03\x02"  # FALLBACK at the failure
        ext = rig.ask(b"\x19\x06" + code.to_bytes(3, "big") + b"\xff")
        assert ext == b"\x59\x06" + code.to_bytes(3, "big") + b"\x2e\x01\x01\x02\x00\x03\x00"
        assert rig.ask(b"\x14\xff\xff\xff") == b"\x54"
        assert rig.ask(b"\x19\x02\x2f") == b"\x59\x02\x7f"
        rig.rt.run(0.5)
        assert rig.ask(b"\x19\x02\x2f") == b"\x59\x02\x7f"  # the fault is gone: stays cleared
        assert rig.server.memory.states[code].status == 0x00  # tests completed and passed
    finally:
        rig.rt.close()


def test_sensor_silence_sets_the_missing_dtc_and_multi_frame_reports(network: Network) -> None:
    rig = _rig(network, "silence:node=PLANT,start=0.3,end=0.7")
    try:
        rig.rt.run(0.6)
        resp = rig.ask(b"\x19\x0a")
        assert resp is not None and len(resp) == 3 + 4 * len(rig.server.memory.states)  # multi-frame
        status = {int.from_bytes(resp[k:k + 3], "big"): resp[k + 3] for k in range(3, len(resp), 4)}
        assert status[dtc_code("U1100-87")] & 0x08 and not status[dtc_code("U1100-83")] & 0x2F
        assert not status[dtc_code("U1200-87")] & 0x2F  # Driver_Cmd kept coming
    finally:
        rig.rt.close()
