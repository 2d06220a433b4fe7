"""SocketCAN ``vcan`` set-up (tools/vcan.py, ``canhil vcan``) and can-utils interop.

Two kinds of tests live here:

- ``socketcan``-marked tests that need a real ``vcan0`` (python-can's socketcan
  interface between processes, ``cansend``, ``candump -L``, the kernel's
  broadcast manager). They run where ``vcan0`` can be brought up, e.g. inside
  the VM of ``.ci/vm-tier.sh``, and are skipped with the reason elsewhere. With
  ``CANHIL_REQUIRE_SOCKETCAN=1`` (set by the CI tier) a missing ``vcan0`` is a
  failure instead, so a broken tier cannot pass by skipping everything.
- unmarked tests of the error paths, which run anywhere: against a fake ``ip``
  and ``modprobe``, and against this host's real kernel where it lacks vcan.
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import can
import pytest

import tools.vcan as vcan_module
from canhil.cli import main, vcan_cmd
from canhil.errors import UserError
from hil_tests.socketcan_support import (
    CHANNEL,
    TOOL_TIMEOUT_S,
    can_utility,
    raw_receivers,
    require_vcan,
    socketcan_bus,
    wait_for_new_receiver,
)
from tools.vcan import (
    CAN_MTU,
    CANFD_MTU,
    VcanError,
    vcan_available,
    vcan_down,
    vcan_link,
    vcan_up,
)


@pytest.fixture(scope="module")
def vcan0() -> str:
    """The name of an up ``vcan0``, brought up if this host can; else skip."""
    return require_vcan(CHANNEL)


# ---------------------------------------------------------------------------
# real SocketCAN (the VM tier)

SENDER_SCRIPT = """
import sys
import can

channel, can_id, count = sys.argv[1], int(sys.argv[2], 0), int(sys.argv[3])
with can.Bus(interface="socketcan", channel=channel) as bus:
    for index in range(count):
        payload = index.to_bytes(2, "little") + bytes([0xA5] * 6)
        bus.send(can.Message(arbitration_id=can_id, data=payload, is_extended_id=False))
"""


@pytest.mark.socketcan
def test_frames_between_two_processes_arrive_in_order(vcan0: str) -> None:
    can_id, count = 0x5A5, 50
    filters: list[can.typechecking.CanFilter] = [{"can_id": can_id, "can_mask": 0x7FF}]
    with socketcan_bus(vcan0, can_filters=filters) as receiver:
        sender = subprocess.run(
            [sys.executable, "-c", SENDER_SCRIPT, vcan0, hex(can_id), str(count)],
            capture_output=True,
            text=True,
            timeout=TOOL_TIMEOUT_S,
        )
        assert sender.returncode == 0, sender.stderr
        received: list[can.Message] = []
        deadline = time.monotonic() + 10.0
        while len(received) < count and time.monotonic() < deadline:
            message = receiver.recv(timeout=0.5)
            if message is not None:
                received.append(message)
    assert [int.from_bytes(m.data[:2], "little") for m in received] == list(range(count))
    assert all(m.arbitration_id == can_id and not m.is_extended_id for m in received)
    assert all(bytes(m.data[2:]) == bytes([0xA5] * 6) for m in received)


@pytest.mark.socketcan
def test_cansend_frame_is_received_by_python_can(vcan0: str) -> None:
    cansend = can_utility("cansend")
    filters: list[can.typechecking.CanFilter] = [{"can_id": 0x123, "can_mask": 0x7FF}]
    with socketcan_bus(vcan0, can_filters=filters) as receiver:
        subprocess.run([cansend, vcan0, "123#DEADBEEF"], check=True, timeout=TOOL_TIMEOUT_S)
        message = receiver.recv(timeout=5.0)
    assert message is not None, "cansend's frame did not arrive"
    assert message.arbitration_id == 0x123
    assert not message.is_extended_id
    assert bytes(message.data) == bytes.fromhex("DEADBEEF")


def _interop_frames() -> list[can.Message]:
    """Standard and extended ids, every DLC from 0 to 8, remote frames aside."""
    frames = []
    for index in range(18):
        extended = index % 2 == 1
        can_id = (0x18DA00F1 + index) if extended else (0x100 + index)
        dlc = index % 9
        data = bytes((index * 17 + k) & 0xFF for k in range(dlc))
        frames.append(can.Message(arbitration_id=can_id, data=data, is_extended_id=extended))
    return frames


@pytest.mark.socketcan
def test_candump_capture_parses_with_canutils_log_reader(vcan0: str, tmp_path: Path) -> None:
    candump = can_utility("candump")
    frames = _interop_frames()
    capture = tmp_path / "capture.log"
    before = raw_receivers(vcan0)
    with capture.open("w") as out:
        dump = subprocess.Popen(
            [candump, "-L", "-n", str(len(frames)), vcan0],
            stdout=out,
            stderr=subprocess.PIPE,
            text=True,
        )
        try:
            wait_for_new_receiver(vcan0, before)
            with socketcan_bus(vcan0) as sender:
                for frame in frames:
                    sender.send(frame)
            _, stderr = dump.communicate(timeout=TOOL_TIMEOUT_S)
        finally:
            if dump.poll() is None:
                dump.kill()
                dump.communicate()
    assert dump.returncode == 0, stderr
    captured = list(can.CanutilsLogReader(capture))
    assert [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in captured] == [
        (m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in frames
    ]
    assert all(m.channel == vcan0 for m in captured)
    stamps = [m.timestamp for m in captured]
    assert stamps == sorted(stamps)


@pytest.mark.socketcan
def test_canplayer_replays_a_python_can_log(vcan0: str, tmp_path: Path) -> None:
    canplayer = can_utility("canplayer")
    frames = _interop_frames()
    log = tmp_path / "replay.log"
    with can.CanutilsLogWriter(log, channel=vcan0) as writer:
        for index, frame in enumerate(frames):
            frame.timestamp = 1000.0 + index * 0.002
            writer.on_message_received(frame)
    with socketcan_bus(vcan0) as receiver:
        subprocess.run([canplayer, "-I", str(log)], check=True, timeout=TOOL_TIMEOUT_S)
        received: list[can.Message] = []
        while len(received) < len(frames):
            message = receiver.recv(timeout=5.0)
            if message is None:
                break
            received.append(message)
    assert [(m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in received] == [
        (m.arbitration_id, m.is_extended_id, bytes(m.data)) for m in frames
    ]


def _bcm_periods(channel: str, period_s: float, duration_s: float) -> list[float]:
    """Let the kernel's broadcast manager send for ``duration_s``; the periods it kept."""
    from can.interfaces.socketcan import CyclicSendTask

    can_id, expected = 0x321, round(duration_s / period_s)
    filters: list[can.typechecking.CanFilter] = [{"can_id": can_id, "can_mask": 0x7FF}]
    message = can.Message(arbitration_id=can_id, data=bytes(8), is_extended_id=False)
    stamps: list[float] = []
    with socketcan_bus(channel) as sender, socketcan_bus(channel, can_filters=filters) as receiver:
        task = sender.send_periodic(message, period_s, duration=duration_s)
        try:
            # The kernel's broadcast manager, not python-can's thread fallback.
            assert isinstance(task, CyclicSendTask)
            # Stay idle while the kernel sends: the frames queue on the receiving
            # socket with their kernel receive timestamps and are read afterwards.
            time.sleep(duration_s + 0.2)
            while len(stamps) < expected:
                received = receiver.recv(timeout=0.5)
                if received is None:
                    break
                stamps.append(received.timestamp)
        finally:
            task.stop()
    assert len(stamps) >= 0.9 * expected, f"{len(stamps)} of {expected} frames"
    return [later - earlier for earlier, later in zip(stamps, stamps[1:], strict=False)]


@pytest.mark.socketcan
def test_bcm_periodic_send_keeps_its_period(vcan0: str, record_property: Callable[[str, object], None]) -> None:
    """BCM at 10 ms for 1 s: the mean period is within 10 % of 10 ms.

    The broadcast manager re-arms its timer from the instant it fired, so every
    late wake-up lengthens the mean. Under software emulation on a shared host a
    descheduled virtual CPU does exactly that (seen: 10.3 to 10.9 ms when quiet,
    12 ms once under load), and such noise only ever adds delay: the test takes
    the best of up to three runs and reports every run.
    """
    period_s, duration_s, attempts = 0.010, 1.0, 3
    means: list[float] = []
    for attempt in range(1, attempts + 1):
        periods = _bcm_periods(vcan0, period_s, duration_s)
        mean, stdev = statistics.fmean(periods), statistics.pstdev(periods)
        jitter = max(abs(p - period_s) for p in periods)
        means.append(mean)
        record_property(f"bcm_run{attempt}_period_mean_ms", round(mean * 1e3, 4))
        record_property(f"bcm_run{attempt}_period_stdev_ms", round(stdev * 1e3, 4))
        record_property(f"bcm_run{attempt}_max_abs_jitter_ms", round(jitter * 1e3, 4))
        print(
            f"BCM {period_s * 1e3:g} ms, run {attempt}: {len(periods) + 1} frames, mean period "
            f"{mean * 1e3:.3f} ms, stdev {stdev * 1e3:.3f} ms, max |jitter| {jitter * 1e3:.3f} ms"
        )
        if mean == pytest.approx(period_s, rel=0.10):
            return
    pytest.fail(
        f"BCM mean period not within 10 % of {period_s * 1e3:g} ms in {attempts} runs: "
        + ", ".join(f"{m * 1e3:.3f} ms" for m in means)
    )


@pytest.fixture
def scratch_vcan(vcan0: str) -> Iterator[str]:
    """A spare interface name for create/remove tests; removed afterwards."""
    name = "vcanhil7"
    vcan_down(name)
    yield name
    vcan_down(name)


@pytest.mark.socketcan
def test_vcan_up_is_idempotent_and_fd_sets_mtu_72(scratch_vcan: str) -> None:
    link = vcan_up(scratch_vcan)
    assert (link.kind, link.mtu, link.is_up) == ("vcan", CAN_MTU, True)
    assert vcan_up(scratch_vcan) == link  # already up: nothing changes
    fd_link = vcan_up(scratch_vcan, fd=True)  # classic → FD needs down, mtu, up
    assert (fd_link.mtu, fd_link.is_up) == (CANFD_MTU, True)
    assert vcan_up(scratch_vcan).mtu == CANFD_MTU  # FD is not narrowed back
    assert vcan_available(scratch_vcan)[0]
    assert vcan_down(scratch_vcan) is True
    assert vcan_link(scratch_vcan) is None
    assert vcan_down(scratch_vcan) is False


@pytest.mark.socketcan
def test_cli_vcan_up_and_down(scratch_vcan: str, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["vcan", "up", "--channel", scratch_vcan, "--fd"]) == 0
    assert capsys.readouterr().out.strip() == f"{scratch_vcan}: up, MTU 72 (CAN FD)"
    assert main(["vcan", "up", "--channel", scratch_vcan, "--fd"]) == 0
    assert main(["vcan", "down", "--channel", scratch_vcan]) == 0
    assert capsys.readouterr().out.splitlines()[-1] == f"{scratch_vcan}: removed"
    assert main(["vcan", "down", "--channel", scratch_vcan]) == 0
    assert "nothing to do" in capsys.readouterr().out


# ---------------------------------------------------------------------------
# error paths on this host's real kernel (where it lacks vcan)


def _host_lacks_vcan() -> str | None:
    """Why the real-kernel error tests cannot run here, or ``None`` if they can."""
    if vcan_module._find_tool("ip") is None:
        return "`ip` is not installed here"
    if vcan_available(CHANNEL)[0]:
        return "vcan works on this host"
    if vcan_module._kernel_vcan_missing() is None:
        return "this kernel has vcan support (the failure would be another one)"
    return None


@pytest.mark.skipif(_host_lacks_vcan() is not None, reason=str(_host_lacks_vcan()))
def test_vcan_up_on_kernel_without_vcan_names_config_can_vcan() -> None:
    with pytest.raises(VcanError, match="CONFIG_CAN_VCAN") as caught:
        vcan_up(CHANNEL)
    assert "--interface udp_multicast" in str(caught.value)
    available, reason = vcan_available(CHANNEL)
    assert not available
    assert "CONFIG_CAN_VCAN" in reason


@pytest.mark.skipif(_host_lacks_vcan() is not None, reason=str(_host_lacks_vcan()))
def test_cli_vcan_up_on_kernel_without_vcan_exits_non_zero(
    capsys: pytest.CaptureFixture[str],
) -> None:
    assert main(["vcan", "up", "--fd"]) != 0
    error = capsys.readouterr().err
    assert error.startswith("error: ")
    assert "CONFIG_CAN_VCAN" in error and "udp_multicast" in error


# ---------------------------------------------------------------------------
# error paths against a fake `ip` and `modprobe` (run anywhere)


@dataclass
class FakeLink:
    mtu: int = 72  # the kernel's default for a new vcan
    up: bool = False
    kind: str = "vcan"


@dataclass
class FakeIpRoute:
    """Just enough of ``ip`` and ``modprobe`` to drive tools.vcan."""

    links: dict[str, FakeLink] = field(default_factory=dict)
    privileged: bool = True
    kernel_has_vcan: bool = True
    calls: list[list[str]] = field(default_factory=list)

    def run(self, argv: list[str]) -> subprocess.CompletedProcess[str]:
        self.calls.append(argv)
        tool, args = Path(argv[0]).name, argv[1:]
        if tool == "modprobe":
            if not self.kernel_has_vcan:
                return self._fail(f"modprobe: FATAL: Module vcan not found in directory /lib/{args}")
            if not self.privileged:
                return self._fail("modprobe: ERROR: could not insert 'vcan': Operation not permitted")
            return self._ok()
        assert tool == "ip", argv
        if args[:4] == ["-details", "-json", "link", "show"]:
            name = args[-1]
            if name not in self.links:
                return self._fail(f'Device "{name}" does not exist.')
            link = self.links[name]
            entry = {
                "ifname": name,
                "mtu": link.mtu,
                "flags": ["NOARP", "UP", "LOWER_UP"] if link.up else ["NOARP"],
                "link_type": "can",
                "linkinfo": {"info_kind": link.kind} if link.kind else {},
            }
            return self._ok(json.dumps([entry]))
        if not self.privileged:
            return self._fail("RTNETLINK answers: Operation not permitted")
        if args[:3] == ["link", "add", "dev"]:
            if not self.kernel_has_vcan:
                return self._fail("Error: Unknown device type.")
            self.links[args[3]] = FakeLink()
        elif args[:3] == ["link", "set", "dev"]:
            link = self.links[args[3]]
            if args[4] == "mtu":
                if link.up:
                    return self._fail("RTNETLINK answers: Device or resource busy")
                link.mtu = int(args[5])
            else:
                link.up = args[4] == "up"
        elif args[:3] == ["link", "delete", "dev"]:
            del self.links[args[3]]
        else:
            raise AssertionError(f"unexpected ip call {argv}")
        return self._ok()

    def ip_actions(self) -> list[list[str]]:
        """The calls that change something (no ``show``)."""
        return [call[1:] for call in self.calls if "show" not in call]

    @staticmethod
    def _ok(stdout: str = "") -> subprocess.CompletedProcess[str]:
        return subprocess.CompletedProcess([], 0, stdout, "")

    @staticmethod
    def _fail(stderr: str) -> subprocess.CompletedProcess[str]:
        return subprocess.CompletedProcess([], 2, "", stderr + "\n")


@pytest.fixture
def fake_ip(monkeypatch: pytest.MonkeyPatch, tmp_path: Path) -> FakeIpRoute:
    fake = FakeIpRoute()
    monkeypatch.setattr(vcan_module, "_run", fake.run)
    monkeypatch.setattr(vcan_module, "_find_tool", lambda name: f"/usr/sbin/{name}")
    monkeypatch.setattr(vcan_module, "_SYS_MODULE_VCAN", tmp_path / "no-such-module")
    monkeypatch.setattr(vcan_module, "_has_net_admin", lambda: fake.privileged)
    monkeypatch.setattr(
        vcan_module,
        "_kernel_vcan_missing",
        lambda: None if fake.kernel_has_vcan else "vcan is not in modules.dep",
    )
    return fake


def test_vcan_up_creates_classic_interface(fake_ip: FakeIpRoute) -> None:
    link = vcan_up("vcan0")
    assert (link.channel, link.kind, link.mtu, link.is_up) == ("vcan0", "vcan", 16, True)
    assert link.describe() == "vcan0: up, MTU 16 (classic CAN)"
    assert fake_ip.ip_actions() == [
        ["vcan"],  # modprobe vcan
        ["link", "add", "dev", "vcan0", "type", "vcan"],
        ["link", "set", "dev", "vcan0", "mtu", "16"],
        ["link", "set", "dev", "vcan0", "up"],
    ]


def test_vcan_up_fd_sets_mtu_72(fake_ip: FakeIpRoute) -> None:
    assert vcan_up("vcan1", fd=True).mtu == CANFD_MTU
    assert ["link", "set", "dev", "vcan1", "mtu", "72"] in fake_ip.ip_actions()


def test_vcan_up_on_up_interface_changes_nothing(fake_ip: FakeIpRoute) -> None:
    fake_ip.links["vcan0"] = FakeLink(mtu=16, up=True)
    assert vcan_up("vcan0").is_up
    assert fake_ip.ip_actions() == []


def test_vcan_up_raises_a_down_interface(fake_ip: FakeIpRoute) -> None:
    fake_ip.links["vcan0"] = FakeLink(mtu=16, up=False)
    assert vcan_up("vcan0").is_up
    assert fake_ip.ip_actions() == [["link", "set", "dev", "vcan0", "up"]]


def test_vcan_up_fd_widens_an_up_classic_interface(fake_ip: FakeIpRoute) -> None:
    fake_ip.links["vcan0"] = FakeLink(mtu=16, up=True)
    assert vcan_up("vcan0", fd=True).mtu == CANFD_MTU
    assert fake_ip.ip_actions() == [
        ["link", "set", "dev", "vcan0", "down"],
        ["link", "set", "dev", "vcan0", "mtu", "72"],
        ["link", "set", "dev", "vcan0", "up"],
    ]


def test_vcan_up_not_root_suggests_sudo_and_cap_net_admin(fake_ip: FakeIpRoute) -> None:
    fake_ip.privileged = False
    with pytest.raises(VcanError, match="not permitted") as caught:
        vcan_up("vcan0")
    message = str(caught.value)
    assert "sudo" in message and "CAP_NET_ADMIN" in message
    assert "setcap cap_net_admin+ep" in message
    available, reason = vcan_available("vcan0")
    assert not available and "CAP_NET_ADMIN" in reason


def test_vcan_up_not_root_on_existing_down_interface(fake_ip: FakeIpRoute) -> None:
    fake_ip.privileged = False
    fake_ip.links["vcan0"] = FakeLink(mtu=16, up=False)
    with pytest.raises(VcanError, match="CAP_NET_ADMIN"):
        vcan_up("vcan0")
    assert not vcan_available("vcan0")[0]


def test_vcan_up_without_kernel_support_names_config_can_vcan(fake_ip: FakeIpRoute) -> None:
    fake_ip.kernel_has_vcan = False
    with pytest.raises(VcanError, match="CONFIG_CAN_VCAN") as caught:
        vcan_up("vcan0")
    assert "--interface udp_multicast" in str(caught.value)
    assert not any("add" in call for call in fake_ip.calls)  # modprobe already said so
    available, reason = vcan_available("vcan0")
    assert not available and "CONFIG_CAN_VCAN" in reason


def test_vcan_up_unknown_device_type_names_config_can_vcan(
    fake_ip: FakeIpRoute, monkeypatch: pytest.MonkeyPatch
) -> None:
    fake_ip.kernel_has_vcan = False

    def modprobe_succeeds(argv: list[str]) -> subprocess.CompletedProcess[str]:
        return FakeIpRoute._ok() if argv[0].endswith("modprobe") else fake_ip.run(argv)

    monkeypatch.setattr(vcan_module, "_run", modprobe_succeeds)
    with pytest.raises(VcanError, match="Unknown device type.*CONFIG_CAN_VCAN.*udp_multicast"):
        vcan_up("vcan0")


def test_vcan_up_without_ip_says_install_iproute2(fake_ip: FakeIpRoute, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(vcan_module, "_find_tool", lambda name: None)
    with pytest.raises(VcanError, match="iproute2"):
        vcan_up("vcan0")
    with pytest.raises(VcanError, match="iproute2"):
        vcan_down("vcan0")
    available, reason = vcan_available("vcan0")
    assert not available and "iproute2" in reason


def test_vcan_up_refuses_a_real_can_adapter(fake_ip: FakeIpRoute) -> None:
    fake_ip.links["can0"] = FakeLink(mtu=16, up=False, kind="")
    with pytest.raises(VcanError, match="not vcan.*bitrate"):
        vcan_up("can0")
    with pytest.raises(VcanError, match="not a vcan interface"):
        vcan_down("can0")
    assert "can0" in fake_ip.links


def test_vcan_down_removes_and_is_idempotent(fake_ip: FakeIpRoute) -> None:
    fake_ip.links["vcan0"] = FakeLink(mtu=16, up=True)
    assert vcan_down("vcan0") is True
    assert "vcan0" not in fake_ip.links
    assert vcan_down("vcan0") is False


@pytest.mark.parametrize("name", ["", "a/b", "vcan 0", "x" * 16, "..", "vcan0:1"])
def test_invalid_channel_names_are_value_errors(name: str, fake_ip: FakeIpRoute) -> None:
    with pytest.raises(ValueError, match="invalid interface name"):
        vcan_up(name)
    assert not vcan_available(name)[0]
    assert fake_ip.calls == []


# ---------------------------------------------------------------------------
# the CLI wiring


def _vcan_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="canhil")
    vcan_cmd.add_subparser(parser.add_subparsers(dest="command"))
    return parser


def test_cli_parses_up_and_down() -> None:
    parser = _vcan_parser()
    up = parser.parse_args(["vcan", "up", "--channel", "vcan1", "--fd"])
    assert (up.channel, up.fd, up.func) == ("vcan1", True, vcan_cmd._up)
    down = parser.parse_args(["vcan", "down"])
    assert (down.channel, down.func) == ("vcan0", vcan_cmd._down)
    with pytest.raises(SystemExit):
        parser.parse_args(["vcan"])


def test_cli_turns_vcan_errors_into_user_errors(fake_ip: FakeIpRoute) -> None:
    fake_ip.privileged = False
    args = _vcan_parser().parse_args(["vcan", "up"])
    with pytest.raises(UserError, match="CAP_NET_ADMIN"):
        args.func(args)
    args = _vcan_parser().parse_args(["vcan", "down", "--channel", "a/b"])
    with pytest.raises(UserError, match="invalid interface name"):
        args.func(args)


def test_cli_up_prints_the_state(fake_ip: FakeIpRoute, capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["vcan", "up", "--channel", "vcan2", "--fd"]) == 0
    assert capsys.readouterr().out == "vcan2: up, MTU 72 (CAN FD)\n"
