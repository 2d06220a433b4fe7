"""``canhil diag``: user errors, no answer, and a real-time ECU on python-can's ``virtual`` bus."""

from __future__ import annotations

import threading
import time
import uuid
from collections.abc import Callable, Iterator

import can
import pytest

from canhil.cli import main
from canhil.codec import default_network
from canhil.realtime import RealtimeRuntime
from ecu.diagnostics import attach_diagnostics
from ecu.node import make_ecu_node

ECU_TIME_SCALE = 4.0  # the ECU fixture runs in slow motion: a diag request is answered well inside P2


@pytest.mark.parametrize(("argv", "message"), [
    (["read", "Foo"], "DID 'Foo'"),
    (["read-dtc", "--mask", "0x1FF"], "outside 0x00..0xFF"),
    (["clear", "X1234"], "clear 'X1234'"),
    (["--timeout", "0", "read-dtc"], "--timeout must be positive"),
])
def test_user_errors_exit_2(argv: list[str], message: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["diag", "-i", "virtual", "-c", f"diag-{uuid.uuid4()}", *argv]) == 2
    assert message in capsys.readouterr().err


def test_no_answer_exits_1(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["diag", "-i", "virtual", "-c", f"diag-{uuid.uuid4()}", "--timeout", "0.2", "read-dtc"]) == 1
    assert "no answer from the ECU on 0x7E8" in capsys.readouterr().err


@pytest.fixture
def ecu_on_virtual_bus() -> Iterator[str]:
    """The ETC ECU with its UDS server in real time (slow motion x4) on a python-can virtual bus; no plant."""
    channel = f"diag-{uuid.uuid4()}"
    node = make_ecu_node("etc", "smc", network=default_network(), default_setpoint_deg=30.0)
    attach_diagnostics(node)
    bus = can.Bus(interface="virtual", channel=channel)
    runtime = RealtimeRuntime([node], bus, time_scale=ECU_TIME_SCALE)
    thread = threading.Thread(target=runtime.run, kwargs={"duration_s": 30.0, "handle_signals": False})
    thread.start()
    try:
        yield channel
    finally:
        runtime.stop()
        thread.join(10)
        runtime.close()


@pytest.mark.realtime
def test_diag_commands_against_a_running_ecu(ecu_on_virtual_bus: str, capsys: pytest.CaptureFixture[str],
                                            record_realtime: Callable[..., None]) -> None:
    record_realtime(ECU_TIME_SCALE)
    base = ["diag", "-i", "virtual", "-c", ecu_on_virtual_bus, "--timeout", "2"]
    assert main([*base, "read", "F195", "Mode"]) == 0
    out = capsys.readouterr().out
    assert "0xF195 SoftwareVersion: canhil " in out and "0xF403 Mode: 0" in out  # INIT: no sensor
    time.sleep(2.5)  # >= 0.1 s enable + 200 ms of failures, in slow motion x4
    assert main([*base, "read-dtc", "--snapshot", "--extended"]) == 0
    out = capsys.readouterr().out
    assert "U1100-87 ETC_Sensor missing: status 0x2F" in out and "confirmedDTC" in out
    assert "snapshot 1: Setpoint: 0; Angle: 0; SpeedEstimate: 0; Mode: 0; TimeSinceStart:" in out
    assert "extended data: occurrences 1, ageing 0, failed cycles 0" in out
    assert main([*base, "read", "1234"]) == 1
    assert ("ReadDataByIdentifier (0x22): negative response 0x31 requestOutOfRange"
            in capsys.readouterr().err)
    assert main([*base, "session", "extended"]) == 0
    assert "session extended: P2 50 ms, P2* 5000 ms" in capsys.readouterr().out
    assert main([*base, "clear"]) == 0 and "cleared all DTCs" in capsys.readouterr().out
