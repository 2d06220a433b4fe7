"""Diagnostics on a real ``vcan0`` (the ``socketcan`` tier, run in the VM by ``.ci/vm-tier.sh``).

``canhil ecu pta`` (the 10 ms loop keeps up under the VM's software emulation; the
1 ms loop does not, see ``hil_tests/test_socketcan.py``) runs with its UDS server
and no plant, so its ``PTA_Sensor`` input is missing: DTC U1110-87. Two clients
nobody here wrote read it:

- can-utils' ``isotpsend`` / ``isotprecv``, i.e. the kernel's ``can-isotp`` module
  (flow control and padding by the kernel): ReadDTCInformation, a multi-frame
  ReadDataByIdentifier response (the kernel sends the flow control), ClearDTC;
- udsoncan over can-isotp's python-can transport on the same ``vcan0``.

The same behaviour is covered without SocketCAN by ``tests/test_uds_realtime.py``
(udp_multicast) and ``tests/test_uds_udsoncan.py`` (virtual time).
"""

from __future__ import annotations

import shutil
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any, cast

import pytest

from ecu.diagnostics import dtc_code
from hil_tests.socketcan_support import CHANNEL, TOOL_TIMEOUT_S, can_utility, require_vcan, unavailable

pytestmark = pytest.mark.socketcan

MISSING = dtc_code("U1110-87")
ECU_STDERR = Path("/nonexistent")
STARTUP_TIMEOUT_S = 300.0
"""A canhil process takes 10-30 s to import under emulation."""


@pytest.fixture(scope="module")
def vcan() -> str:
    return require_vcan(CHANNEL)


@pytest.fixture(scope="module")
def kernel_isotp(vcan: str) -> None:
    if subprocess.run(["modprobe", "can-isotp"], capture_output=True).returncode != 0 and not Path(
            "/proc/net/can-isotp").exists():
        import socket

        try:
            socket.socket(socket.AF_CAN, socket.SOCK_DGRAM, socket.CAN_ISOTP).close()
        except OSError as exc:
            unavailable(f"the kernel has no can-isotp module: {exc}")


@pytest.fixture(scope="module")
def ecu(vcan: str, tmp_path_factory: pytest.TempPathFactory) -> Iterator[subprocess.Popen[str]]:
    global ECU_STDERR
    log = ECU_STDERR = tmp_path_factory.mktemp("uds") / "ecu.stderr"
    # ``python -m canhil`` from the checkout (the tests' own code), not a console script that
    # may belong to another checkout's editable install
    with log.open("w") as err:
        proc = subprocess.Popen([sys.executable, "-m", "canhil", "ecu", "pta", "--setpoint", "30",
                                 "--interface", "socketcan", "--channel", vcan, "--duration", "1800"],
                                stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=err, text=True)
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=TOOL_TIMEOUT_S)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


def isotp_request(request: bytes, timeout_s: float = 20.0) -> bytes:
    """One request with ``isotpsend``, the response with ``isotprecv`` (kernel ISO-TP, padding 0xCC)."""
    recv = subprocess.Popen([can_utility("isotprecv"), "-s", "7E0", "-d", "7E8", "-p", "CC", CHANNEL],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        time.sleep(0.5)  # isotprecv binds its socket
        subprocess.run([can_utility("isotpsend"), "-s", "7E0", "-d", "7E8", "-p", "CC", CHANNEL],
                       input=request.hex(" "), text=True, check=True, timeout=TOOL_TIMEOUT_S)
        out, err = recv.communicate(timeout=timeout_s)
    finally:
        if recv.poll() is None:
            recv.kill()
            recv.wait()
    assert recv.returncode == 0, err
    return bytes.fromhex(out.strip())


def _wait_for_ecu(ecu: subprocess.Popen[str]) -> None:
    end = time.monotonic() + STARTUP_TIMEOUT_S
    while time.monotonic() < end:
        assert ecu.poll() is None, "canhil ecu pta exited"
        try:
            if isotp_request(b"\x3e\x00", timeout_s=5.0) == b"\x7e\x00":
                return
        except subprocess.TimeoutExpired:
            pass
    pytest.fail(f"the ECU did not answer TesterPresent within {STARTUP_TIMEOUT_S} s; its stderr:\n"
                f"{ECU_STDERR.read_text() if ECU_STDERR.exists() else '(none)'}")


def test_diag_can_utils_isotp_tools_read_and_clear_the_dtc(kernel_isotp: None, ecu: subprocess.Popen[str]) -> None:
    if shutil.which("isotpsend") is None:
        unavailable("isotpsend not found: install can-utils")
    _wait_for_ecu(ecu)
    time.sleep(2.0)  # 0.1 s enable + 200 ms of failures, with room for the emulated CPU
    resp = isotp_request(b"\x19\x02\x2f")
    assert resp[:3] == b"\x59\x02\x7f"
    found = {int.from_bytes(resp[k:k + 3], "big"): resp[k + 3] for k in range(3, len(resp), 4)}
    assert found.get(MISSING, 0) & 0x09 == 0x09, found  # testFailed, confirmed
    version = isotp_request(b"\x22\xf1\x95")  # 19 bytes: first frame + 2 consecutive frames
    assert version[:3] == b"\x62\xf1\x95" and version[3:].decode().startswith("canhil ")
    assert isotp_request(b"\x14\xff\xff\xff") == b"\x54"
    assert isotp_request(b"\x22\x12\x34") == b"\x7f\x22\x31"  # requestOutOfRange


def test_diag_udsoncan_over_can_isotp_on_vcan0(ecu: subprocess.Popen[str], vcan: str) -> None:
    udsoncan = pytest.importorskip("udsoncan")
    isotp = pytest.importorskip("isotp")
    import can
    from udsoncan.client import Client
    from udsoncan.connections import PythonIsoTpConnection

    from tools.uds_client import udsoncan_config

    _wait_for_ecu(ecu)
    bus = can.Bus(interface="socketcan", channel=vcan)
    stack = isotp.CanStack(bus, address=isotp.Address(isotp.AddressingMode.Normal_11bits, rxid=0x7E8, txid=0x7E0),
                           params={"tx_padding": 0xCC})
    config = udsoncan_config(use_server_timing=False, p2_timeout=10.0, p2_star_timeout=20.0, request_timeout=30.0)
    try:
        with Client(PythonIsoTpConnection(stack), config=cast(Any, config)) as raw:
            client: Any = raw
            deadline = time.monotonic() + 60.0
            while True:
                dtcs = client.get_dtc_by_status_mask(0x08).service_data.dtcs
                if any(d.id == MISSING for d in dtcs) or time.monotonic() > deadline:
                    break
                time.sleep(0.5)
            assert [d.id for d in dtcs] == [MISSING]
            client.change_session(3)
            assert client.read_data_by_identifier(0xF186).service_data.values[0xF186] == 3

            def snapshot_ms() -> float | None:
                snaps = client.get_dtc_snapshot_by_dtc_number(MISSING, record_number=1).service_data.dtcs[0].snapshots
                return next((sn.data for sn in snaps if sn.did == 0xF40F), None)

            before = snapshot_ms()
            assert before is not None
            client.clear_dtc(0xFFFFFF)
            # the sensor is still missing, so the DTC fails again; the clear shows in its snapshot,
            # taken anew at the first failure after it
            deadline = time.monotonic() + 60.0
            after = snapshot_ms()
            while (after is None or after == before) and time.monotonic() < deadline:
                time.sleep(0.5)
                after = snapshot_ms()
            assert after is not None and after > before
            assert udsoncan is not None
    finally:
        bus.shutdown()
