"""Opening buses as python-can's tools do: options, configuration, defaults."""

from __future__ import annotations

from pathlib import Path

import pytest

from canhil.buses import DEFAULT_MULTICAST_GROUP, open_bus, resolve, vcan_exists
from canhil.errors import UserError


def test_explicit_options_win(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    assert resolve("udp_multicast", "239.74.163.9") == ("udp_multicast", "239.74.163.9")


def test_python_can_environment_is_used(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("CAN_INTERFACE", "virtual")
    monkeypatch.setenv("CAN_CHANNEL", "bench7")
    assert resolve(None, None) == ("virtual", "bench7")


def test_default_without_configuration(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> None:
    for var in ("CAN_INTERFACE", "CAN_CHANNEL", "CAN_BITRATE", "CAN_CONFIG"):
        monkeypatch.delenv(var, raising=False)
    monkeypatch.setenv("HOME", str(tmp_path))
    monkeypatch.chdir(tmp_path)
    expected = ("socketcan", "vcan0") if vcan_exists("vcan0") else ("udp_multicast", DEFAULT_MULTICAST_GROUP)
    assert resolve(None, None) == expected


def test_virtual_bus_opens_and_bad_interface_is_a_user_error() -> None:
    bus = open_bus("virtual", "canhil-test")
    bus.shutdown()
    with pytest.raises(UserError, match="cannot open bus nosuchiface"):
        open_bus("nosuchiface", "x")
