"""Interop: udsoncan as the client of canhil's ECU, in virtual time through the node API.

The udsoncan connection (:class:`canhil.isotp.tester.VirtualUdsConnection`) sends
through a tester node's ISO-TP endpoint and advances the virtual runtime while it
waits, so udsoncan's own service encoders and response parsers judge the ECU.
"""

from __future__ import annotations

from typing import Any, cast

import pytest

from canhil.codec import Network
from canhil.faults import parse_faults
from canhil.isotp.tester import DiagTesterNode, VirtualUdsConnection
from canhil.virtual import VirtualRuntime
from ecu.diagnostics import UdsServer, attach_diagnostics, dtc_code
from ecu.node import make_ecu_node
from hil_tests import tester as hil_tester
from plant_emulator import EtcParams, EtcPlantNode

udsoncan = pytest.importorskip("udsoncan")
from udsoncan.client import Client  # noqa: E402
from udsoncan.exceptions import NegativeResponseException  # noqa: E402

from tools.uds_client import udsoncan_config  # noqa: E402

CRC_DTC = dtc_code("U1100-83")


def _client(network: Network, faults: str) -> tuple[VirtualRuntime, Any, UdsServer]:
    plant = EtcPlantNode(network, EtcParams(), seed=0)
    ecu = make_ecu_node("etc", "smc", network=network)
    server = attach_diagnostics(ecu)
    tester = DiagTesterNode(network)
    rt = VirtualRuntime([plant, ecu, hil_tester.Tester(network, setpoint=lambda t: 30.0), tester],
                        faults=parse_faults(faults, network), seed=0)
    conn = VirtualUdsConnection(rt, tester)
    client: Any = Client(conn, config=cast(Any, udsoncan_config()))  # responses typed Optional
    return rt, client, server


def test_udsoncan_reads_and_clears_the_dtcs_a_sensor_fault_caused(network: Network) -> None:
    rt, client, server = _client(network, "corrupt:id=ETC_Sensor,p=1,start=0.3,end=0.6")
    with rt, client:
        rt.run(0.2)
        assert client.get_dtc_by_status_mask(0x2F).service_data.dtcs == []
        rt.run(0.15)
        dtcs = client.get_dtc_by_status_mask(0x2F).service_data.dtcs
        assert [d.id for d in dtcs] == [CRC_DTC]
        assert dtcs[0].status.pending and dtcs[0].status.test_failed and not dtcs[0].status.confirmed
        rt.run(0.6)
        count = client.get_number_of_dtc_by_status_mask(0x08).service_data
        assert count.dtc_count == 1 and count.dtc_format == udsoncan.Dtc.Format.ISO14229_1
        dtcs = client.get_dtc_by_status_mask(0x2F).service_data.dtcs
        assert dtcs[0].status.confirmed and not dtcs[0].status.test_failed
        assert dtcs[0].status.test_failed_since_last_clear and not dtcs[0].status.test_not_completed_since_last_clear
        snap = client.get_dtc_snapshot_by_dtc_number(CRC_DTC, record_number=1).service_data.dtcs[0].snapshots
        values = {sn.did: sn.data for sn in snap}
        assert values[0xF400] == pytest.approx(30.0) and values[0xF403] == 2  # setpoint, FALLBACK
        assert 320 <= values[0xF40F] <= 340  # ms: the third failed evaluation after 300 ms
        ext = client.get_dtc_extended_data_by_dtc_number(CRC_DTC, record_number=0xFF).service_data.dtcs[0]
        assert {e.record_number: e.raw_data for e in ext.extended_data} == {1: b"\x01", 2: b"\x00", 3: b"\x00"}
        client.clear_dtc(0xFFFFFF)
        assert client.get_dtc_by_status_mask(0x2F).service_data.dtcs == []
        rt.run(0.5)
        assert client.get_dtc_by_status_mask(0x2F).service_data.dtcs == []
        assert server.memory.states[CRC_DTC].status == 0  # tested and passed since the clear


def test_udsoncan_sessions_dids_security_routine(network: Network) -> None:
    rt, client, server = _client(network, "")
    with rt, client:
        rt.run(0.3)
        version = client.read_data_by_identifier(0xF195).service_data.values[0xF195]
        assert version.startswith("canhil ")
        live = client.read_data_by_identifier([0xF400, 0xF401, 0xF403]).service_data.values
        assert live[0xF400] == pytest.approx(30.0) and abs(live[0xF401] - 30.0) < 1.0 and live[0xF403] == 1
        with pytest.raises(NegativeResponseException) as exc:
            client.unlock_security_access(1)
        assert exc.value.response.code == 0x7F  # serviceNotSupportedInActiveSession
        timing = client.change_session(3).service_data
        assert timing.p2_server_max == pytest.approx(0.05) and timing.p2_star_server_max == pytest.approx(5.0)
        client.unlock_security_access(1)
        client.write_data_by_identifier(0xF1A0, 2.5)
        assert client.read_data_by_identifier(0xF1A0).service_data.values[0xF1A0] == pytest.approx(2.5)
        routine = client.start_routine(0x0200).service_data  # 0x78 first: udsoncan waits P2*
        assert routine.routine_status_record[0] == 0x00  # passed
        client.tester_present()
        client.ecu_reset(1)
        assert server.session == 1 and server.resets == 1
