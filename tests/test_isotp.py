"""ISO-TP (ISO 15765-2): frame formats, flow control, timing and timeouts, on the node API."""

from __future__ import annotations

from collections.abc import Callable

import pytest

from canhil.codec import Network
from canhil.isotp import IsoTpEndpoint, IsoTpLink, IsoTpParams
from canhil.isotp import frames as f
from canhil.node import Node
from canhil.virtual import FrameRecorder, VirtualRuntime

MS = 1_000_000


# -- frame formats (ISO 15765-2:2016, 9.6) -------------------------------------------------

def test_single_frame_classic_and_fd_escape() -> None:
    assert f.single_frame(b"\x22\xf1\x90") == b"\x03\x22\xf1\x90"
    assert f.pad(f.single_frame(b"\x3e\x00"), 8, 0xCC) == b"\x02\x3e\x00" + b"\xcc" * 5
    assert f.pad(f.single_frame(b"\x3e\x00"), 8, None) == b"\x02\x3e\x00"  # CAN frame data optimisation
    fd = f.single_frame(bytes(range(20)), 64)
    assert fd[:2] == b"\x00\x14" and len(f.pad(fd, 64, None)) == 24  # next FD length
    with pytest.raises(ValueError):
        f.single_frame(bytes(8), 8)
    assert f.parse(b"\x03\x22\xf1\x90\xcc\xcc\xcc\xcc").data == b"\x22\xf1\x90"
    assert f.parse(b"\x00\x14" + bytes(range(20)) + b"\xcc\xcc").data == bytes(range(20))
    assert f.parse(b"\x08" + bytes(7)).error is not None  # SF_DL 8 does not fit CAN_DL 8
    assert f.parse(b"\x00" + bytes(7)).error is not None  # SF_DL 0 on classic CAN


def test_first_consecutive_and_flow_control_frames() -> None:
    payload = bytes(range(100))
    ff = f.first_frame(len(payload), payload)
    assert ff == b"\x10\x64" + payload[:6]
    big = f.first_frame(5000, bytes(5000))
    assert big[:6] == b"\x10\x00\x00\x00\x13\x88" and len(big) == 8  # 32-bit FF_DL escape
    assert f.parse(big).length == 5000
    assert f.parse(ff).length == 100 and f.parse(ff).data == payload[:6]
    assert f.parse(b"\x10\x05" + bytes(6)).error is not None  # 5 bytes fit a single frame
    assert f.consecutive_frame(17, b"ab") == b"\x21ab"  # SN wraps modulo 16
    assert f.flow_control(f.FS_CONTINUE, 8, 0x14) == b"\x30\x08\x14"
    fc = f.parse(b"\x31\x00\x00\xcc\xcc\xcc\xcc\xcc")
    assert fc.kind == f.FLOW_CONTROL and fc.flow_status == f.FS_WAIT
    assert f.parse(b"\x33\x00\x00").error is not None  # reserved flow status
    assert f.describe(b"\x30\x08\x14") == "FC CTS BS=8 ST=0x14"


@pytest.mark.parametrize(("raw", "ns"), [(0, 0), (1, MS), (0x7F, 127 * MS), (0xF1, 100_000), (0xF9, 900_000),
                                         (0x80, 127 * MS), (0xFA, 127 * MS)])
def test_stmin_byte(raw: int, ns: int) -> None:
    assert f.stmin_to_ns(raw) == ns


def test_stmin_from_seconds_rounds_up() -> None:
    assert f.stmin_from_s(0.0) == 0 and f.stmin_from_s(0.00025) == 0xF3 and f.stmin_from_s(0.0101) == 11
    with pytest.raises(ValueError):
        f.stmin_from_s(0.2)


# -- two links wired back to back -----------------------------------------------------------

class Wire:
    """Two links; frames sent by one reach the other at the next delivery."""

    def __init__(self, a: IsoTpParams, b: IsoTpParams) -> None:
        self.sent: list[tuple[int, str, bytes]] = []
        self.got: dict[str, list[tuple[int, bytes]]] = {"a": [], "b": []}
        self.t = 0
        self.pending: list[tuple[str, bytes]] = []
        self.a = IsoTpLink(lambda d: self._tx("a", d), lambda t, p, fn: self.got["a"].append((t, p)), a)
        self.b = IsoTpLink(lambda d: self._tx("b", d), lambda t, p, fn: self.got["b"].append((t, p)), b)
        self.drop: set[str] = set()

    def _tx(self, who: str, data: bytes) -> bool:
        self.sent.append((self.t, who, data))
        if f.describe(data).split()[0] not in self.drop:
            self.pending.append((who, data))
        return True

    def run(self, until_ns: int, step_ns: int = 100_000) -> None:
        while self.t <= until_ns:
            while self.pending:
                who, data = self.pending.pop(0)
                (self.b if who == "a" else self.a).on_frame(self.t, data)
            self.a.poll(self.t)
            self.b.poll(self.t)
            self.t += step_ns


def test_multi_frame_transfer_honours_block_size_and_stmin() -> None:
    wire = Wire(IsoTpParams(), IsoTpParams(blocksize=3, stmin=0.002))
    payload = bytes(k % 251 for k in range(60))  # FF 6 + 8 CF (7 bytes each; the last 5)
    assert wire.a.send(0, payload)
    wire.run(100 * MS)
    assert wire.got["b"] == [(wire.got["b"][0][0], payload)]
    kinds = [(who, f.describe(d)) for _, who, d in wire.sent]
    assert kinds[0] == ("a", "FF 60") and kinds[1] == ("b", "FC CTS BS=3 ST=0x02")
    # a flow control after every 3 consecutive frames, none after the last block
    fc_after = [i for i, (who, k) in enumerate(kinds) if who == "b"]
    cf_before_fc = [sum(1 for who, k in kinds[:i] if k.startswith("CF")) for i in fc_after]
    assert cf_before_fc == [0, 3, 6]
    cf_times = [t for t, who, d in wire.sent if f.describe(d).startswith("CF")]
    assert len(cf_times) == 8
    sns = [f.parse(d).sn for _, who, d in wire.sent if f.describe(d).startswith("CF")]
    assert sns == [1, 2, 3, 4, 5, 6, 7, 8]
    gaps = [b - a for a, b in zip(cf_times, cf_times[1:], strict=False)]
    assert min(gaps) >= 2 * MS  # STmin 2 ms honoured within and across blocks
    assert all(len(d) == 8 for _, _, d in wire.sent)  # padded to 8 bytes


def test_stmin_zero_sends_a_whole_block_at_once_and_blocksize_zero_needs_one_fc() -> None:
    wire = Wire(IsoTpParams(), IsoTpParams(blocksize=0))
    payload = bytes(200)
    wire.a.send(0, payload)
    wire.run(10 * MS)
    assert wire.got["b"][0][1] == payload
    assert sum(1 for _, who, _ in wire.sent if who == "b") == 1
    cf_times = {t for t, who, d in wire.sent if f.describe(d).startswith("CF")}
    assert len(cf_times) == 1  # all 28 consecutive frames right after the flow control


def test_sequence_numbers_wrap_after_15() -> None:
    wire = Wire(IsoTpParams(), IsoTpParams(blocksize=0))
    payload = bytes(k % 256 for k in range(300))
    wire.a.send(0, payload)
    wire.run(10 * MS)
    sns = [f.parse(d).sn for _, who, d in wire.sent if f.describe(d).startswith("CF")]
    assert sns[14:17] == [15, 0, 1] and wire.got["b"][0][1] == payload


def test_n_bs_timeout_without_flow_control() -> None:
    wire = Wire(IsoTpParams(rx_flowcontrol_timeout=0.05), IsoTpParams())
    wire.drop = {"FC"}
    wire.a.send(0, bytes(30))
    wire.run(49 * MS)
    assert wire.a.transmitting
    wire.run(60 * MS)
    assert not wire.a.transmitting and wire.a.stats.errors == {"N_TIMEOUT_Bs": 1}
    assert wire.a.tx_done == [(wire.a.tx_done[0][0], False)] and 50 * MS < wire.a.tx_done[0][0] <= 51 * MS


def test_n_cr_timeout_when_consecutive_frames_stop() -> None:
    wire = Wire(IsoTpParams(), IsoTpParams(rx_consecutive_frame_timeout=0.02))
    wire.drop = {"CF"}
    wire.a.send(0, bytes(30))
    wire.run(15 * MS)
    assert wire.b.receiving
    wire.run(30 * MS)
    assert not wire.b.receiving and wire.b.stats.errors == {"N_TIMEOUT_Cr": 1} and wire.got["b"] == []


def _keep(sent: list[bytes]) -> Callable[[bytes], bool]:
    def transmit(data: bytes) -> bool:
        sent.append(data)
        return True

    return transmit


def test_wrong_sequence_number_aborts_and_overflow_is_refused() -> None:
    got: list[bytes] = []
    sent: list[bytes] = []
    link = IsoTpLink(_keep(sent), lambda t, p, fn: got.append(p), IsoTpParams(max_rx_length=100))
    link.on_frame(0, f.first_frame(20, bytes(20)))
    link.on_frame(1, f.consecutive_frame(2, bytes(7)))
    assert link.stats.errors == {"N_WRONG_SN": 1} and not link.receiving and got == []
    link.on_frame(2, f.first_frame(500, bytes(500)))
    assert sent[-1][:3] == b"\x32\x00\x00" and link.stats.errors["N_BUFFER_OVFLW"] == 1


def test_wait_frames_and_overflow_abort_the_sender() -> None:
    sent: list[bytes] = []
    link = IsoTpLink(_keep(sent), lambda t, p, fn: None,
                     IsoTpParams(max_wait_frames=2, rx_flowcontrol_timeout=0.01))
    link.send(0, bytes(20))
    for k in range(1, 3):
        link.on_frame(k * 8 * MS, f.flow_control(f.FS_WAIT, 0, 0))
        link.poll(k * 8 * MS + 5 * MS)  # each WAIT restarts N_Bs
        assert link.transmitting
    link.on_frame(30 * MS, f.flow_control(f.FS_WAIT, 0, 0))
    assert not link.transmitting and link.stats.errors == {"N_WFT_OVRN": 1}
    link.send(40 * MS, bytes(20))
    link.on_frame(41 * MS, f.flow_control(f.FS_OVERFLOW, 0, 0))
    assert link.stats.errors["N_BUFFER_OVFLW"] == 1 and not link.transmitting


def test_new_first_frame_replaces_a_reception_and_functional_takes_single_frames_only() -> None:
    got: list[tuple[bytes, bool]] = []
    link = IsoTpLink(lambda d: True, lambda t, p, fn: got.append((p, fn)))
    link.on_frame(0, f.first_frame(20, bytes(20)))
    link.on_frame(1, f.single_frame(b"\x3e\x00"))
    assert got == [(b"\x3e\x00", False)] and link.stats.errors == {"N_UNEXP_PDU": 1}
    link.on_frame(2, f.first_frame(20, bytes(20)), functional=True)
    assert not link.receiving and link.stats.errors["functional_multi_frame"] == 1
    link.on_frame(3, f.single_frame(b"\x10\x01"), functional=True)
    assert got[-1] == (b"\x10\x01", True)


def test_fd_link_uses_escapes_and_fd_lengths() -> None:
    wire = Wire(IsoTpParams(tx_data_length=64), IsoTpParams(tx_data_length=64, blocksize=0))
    wire.a.send(0, bytes(range(40)))  # one FD single frame with the escape
    wire.run(MS)
    assert wire.sent[0][2][:2] == b"\x00\x28" and len(wire.sent[0][2]) == 48
    assert wire.got["b"] == [(0, bytes(range(40)))]
    payload = bytes(k % 256 for k in range(300))
    assert wire.a.send(wire.t, payload)
    assert not wire.a.send(wire.t, b"\x3e\x00") and wire.a.stats.errors == {"tx_busy": 1}
    wire.run(3 * MS)
    assert wire.got["b"][-1][1] == payload
    lengths = {len(d) for _, who, d in wire.sent[1:] if who == "a"}
    assert lengths <= set(f.FD_LENGTHS) and 64 in lengths


# -- on the node API, in virtual time -------------------------------------------------------

class EchoNode(Node):
    """Answers every message with its bytes reversed."""

    def __init__(self, network: Network, params: IsoTpParams) -> None:
        super().__init__(network, "ECU")
        self.tp = IsoTpEndpoint(self, 0x7E0, 0x7E8, self._echo, params=params, functional_id=0x7DF)

    def _echo(self, t_ns: int, payload: bytes, functional: bool) -> None:
        self.tp.send(payload[::-1], t_ns)


class ClientNode(Node):
    def __init__(self, network: Network, params: IsoTpParams, requests: list[tuple[int, bytes]]) -> None:
        super().__init__(network, "TESTER")
        self.got: list[tuple[int, bytes]] = []
        self.tp = IsoTpEndpoint(self, 0x7E8, 0x7E0, lambda t, p, fn: self.got.append((t, p)), params=params)
        self.requests = requests
        self.every(1e-3, self._tick, name="requests")

    def _tick(self, t_ns: int) -> None:
        while self.requests and self.requests[0][0] <= t_ns:
            self.tp.send(self.requests.pop(0)[1], t_ns)


def test_endpoints_on_the_virtual_bus_honour_stmin_in_bus_time(network: Network) -> None:
    payload = bytes(k % 256 for k in range(64))
    client = ClientNode(network, IsoTpParams(stmin=0.003, blocksize=4), [(MS, payload)])
    ecu = EchoNode(network, IsoTpParams(stmin=0.0, blocksize=0))
    rec = FrameRecorder()
    with VirtualRuntime([ecu, client], listeners=[rec]) as rt:
        rt.run(0.2)
    assert client.got and client.got[0][1] == payload[::-1]
    responses = [(t, fr.data) for t, fr in rec.frames if fr.arbitration_id == 0x7E8]
    cf_t = [t for t, d in responses if d[0] >> 4 == f.CONSECUTIVE]
    # the sender keeps STmin between its transmit requests; at the end of frame the gap may be
    # shorter by the stuff-bit difference of two 8-byte frames (111..135 bits: 24 bits, 48 us)
    assert len(cf_t) == 9 and min(b - a for a, b in zip(cf_t, cf_t[1:], strict=False)) >= 3 * MS - 48_000
    fcs = [d for t, fr in rec.frames if fr.arbitration_id == 0x7E0 and fr.data[0] >> 4 == f.FLOW_CONTROL
           for d in [fr.data]]
    assert len(fcs) == 3 and fcs[0][:3] == b"\x30\x04\x03"  # after the FF and after CF 4 and 8
    assert all(len(fr.data) == 8 for _, fr in rec.frames)
