"""Interop in real time: udsoncan + can-isotp (python-can transport) against ``canhil ecu etc``
on udp_multicast, and ``canhil diag`` against the same ECU.

The ECU starts alone: its ETC_Sensor input is missing (DTC U1100-87 confirmed after
the debounce). Then the plant starts: the fault is gone, the test passes again.
udsoncan reads the DTC with its snapshot and extended data, clears it, and reads
nothing afterwards while the plant keeps sending. Both processes run in slow motion
(``--time-scale``, ``$CANHIL_TIME_SCALE`` or 8): the ECU's 1 ms loop cannot hold
its deadlines on a loaded 2-core machine at real time, and an ECU far behind its
schedule reads the bus rarely. udsoncan's timeouts are wall-clock seconds.
"""

from __future__ import annotations

import os
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from typing import Any, cast

import pytest

from ecu.diagnostics import dtc_code

pytestmark = pytest.mark.realtime
udsoncan = pytest.importorskip("udsoncan")
isotp = pytest.importorskip("isotp")

MISSING = dtc_code("U1100-87")


def _group() -> str:
    return f"239.74.{100 + os.getpid() % 50}.{os.getpid() % 200 + 30}"


def _scale() -> str:
    return os.environ.get("CANHIL_TIME_SCALE", "8")


def _start(*args: str) -> subprocess.Popen[str]:
    env = dict(os.environ)
    return subprocess.Popen([sys.executable, "-m", "canhil", *args], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)


def _stop(proc: subprocess.Popen[str]) -> str:
    if proc.poll() is None:
        proc.terminate()
    try:
        _, err = proc.communicate(timeout=20)
    except subprocess.TimeoutExpired:
        proc.kill()
        _, err = proc.communicate()
    return err


@pytest.fixture
def ecu_alone() -> Iterator[tuple[str, subprocess.Popen[str]]]:
    group = _group()
    ecu = _start("ecu", "etc", "--setpoint", "30", "-i", "udp_multicast", "-c", group, "--duration", "20",
                 "--time-scale", _scale())
    yield group, ecu
    _stop(ecu)


def _until(predicate: Any, timeout_s: float, what: str) -> Any:
    end = time.monotonic() + timeout_s
    last: Any = None
    while time.monotonic() < end:
        try:
            last = predicate()
        except (udsoncan.exceptions.TimeoutException, TimeoutError):
            last = None
        if last:
            return last
        time.sleep(0.2)
    raise AssertionError(f"{what} within {timeout_s} s (last: {last!r})")


def test_udsoncan_over_can_isotp_reads_and_clears_the_missing_sensor_dtc(
        ecu_alone: tuple[str, subprocess.Popen[str]], record_realtime: Callable[..., None]) -> None:
    record_realtime(float(_scale()))  # the ECU and the plant processes run at --time-scale _scale()
    import can
    from udsoncan.client import Client
    from udsoncan.connections import PythonIsoTpConnection

    from tools.uds_client import udsoncan_config

    group, ecu = ecu_alone
    bus = can.Bus(interface="udp_multicast", channel=group)
    stack = isotp.CanStack(bus, address=isotp.Address(isotp.AddressingMode.Normal_11bits, rxid=0x7E8, txid=0x7E0),
                           params={"tx_padding": 0xCC, "stmin": 0, "blocksize": 8})
    config = udsoncan_config(use_server_timing=False, p2_timeout=1.0, p2_star_timeout=10.0, request_timeout=12.0)
    plant: subprocess.Popen[str] | None = None
    try:
        with Client(PythonIsoTpConnection(stack), config=cast(Any, config)) as raw:
            client: Any = raw

            def missing_status() -> int:
                dtcs = client.get_dtc_by_status_mask(0xFF).service_data.dtcs
                return next((d.status.get_byte_as_int() for d in dtcs if d.id == MISSING), 0)

            status = _until(lambda: missing_status() & 0x08, 30.0, "U1100-87 confirmed")
            assert status
            version = client.read_data_by_identifier(0xF195).service_data.values[0xF195]
            assert version.startswith("canhil ")
            plant = _start("plant", "etc", "-i", "udp_multicast", "-c", group, "--duration", "20",
                           "--time-scale", _scale())
            _until(lambda: not missing_status() & 0x01, 30.0, "U1100-87 testFailed cleared once the plant sends")
            dtc = next(d for d in client.get_dtc_by_status_mask(0x2F).service_data.dtcs if d.id == MISSING)
            assert dtc.status.confirmed and dtc.status.test_failed_since_last_clear
            snap = client.get_dtc_snapshot_by_dtc_number(MISSING, record_number=1).service_data.dtcs[0]
            values = {sn.did: sn.data for sn in snap.snapshots}
            # the sensor never came before the failure: the loop was still in INIT and had not
            # taken a setpoint yet (the ECU's setpoint is the one its last control step used)
            assert values[0xF403] == 0 and values[0xF400] == 0.0 and values[0xF40F] > 0
            ext = client.get_dtc_extended_data_by_dtc_number(MISSING, record_number=1).service_data.dtcs[0]
            assert ext.extended_data[0].raw_data[0] >= 1  # occurrences
            client.clear_dtc(0xFFFFFF)
            assert client.get_dtc_by_status_mask(0x2F).service_data.dtcs == []
            time.sleep(2.0)
            assert client.get_dtc_by_status_mask(0x2F).service_data.dtcs == []
            live = client.read_data_by_identifier([0xF401, 0xF403]).service_data.values
            assert live[0xF403] == 1 and abs(live[0xF401] - 30.0) < 3.0  # closed loop near 30 deg
    finally:
        bus.shutdown()
        err = _stop(ecu)  # before the plant: a plant gone first would be a missing sensor again
        if plant is not None:
            _stop(plant)
    assert "diagnostic requests; DTCs: none" in err, err
