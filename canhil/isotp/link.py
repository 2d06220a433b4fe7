"""One ISO 15765-2 connection (normal addressing), as a state machine driven by time.

:class:`IsoTpLink` never reads a clock: frames come in through
:meth:`IsoTpLink.on_frame` and time passes through :meth:`IsoTpLink.poll`, both with
the time in integer nanoseconds, so the same link runs under the virtual and the
real-time runtime (:class:`canhil.isotp.IsoTpEndpoint` puts it on a node). Frames go
out through the ``transmit`` callable, which returns whether the data link took the
frame (``False``: N_As / N_Ar, the transfer is aborted).

Sender: a message that fits a single frame goes out at once; a longer one as a first
frame, then consecutive frames in blocks of the receiver's ``BS`` (0: no further
flow control), separated by at least the receiver's ``STmin`` (a consecutive frame
is due at ``previous + STmin``, also across a flow control; with a poll period ``P``
it leaves at the first poll at or after that, so the gap is below ``STmin + P``). The
first consecutive frame after the first frame's flow control goes out with it. Waiting for a flow control
longer than ``N_Bs`` aborts with ``N_TIMEOUT_Bs``; more than ``max_wait_frames``
``WAIT`` in a row or an ``OVFLW`` abort too.

Receiver: a first frame is answered by a flow control (``CTS`` with our ``blocksize``
and ``stmin``, or ``OVFLW`` when the message is longer than ``max_rx_length``), and
again after every ``blocksize`` consecutive frames; a consecutive frame later than
``N_Cr`` or with a wrong sequence number aborts the reception. A new single or first
frame during a reception ends the old one (``N_UNEXP_PDU``) and starts the new one.
Frames on the functional id are single frames only (ISO 15765-2: functional
addressing is for single-frame messages).

The parameter names follow can-isotp's ``TransportLayer`` (``stmin``, ``blocksize``,
``tx_padding``, ``rx_flowcontrol_timeout``, ``rx_consecutive_frame_timeout``,
``tx_data_length``).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

from canhil.isotp import frames as f

MessageHandler = Callable[[int, bytes, bool], None]
"""``handler(t_ns, payload, functional)``: a complete message arrived."""
Transmit = Callable[[bytes], bool]


@dataclass(frozen=True)
class IsoTpParams:
    """Timing and framing of one link. Times in seconds, as can-isotp's are in ms.

    ``stmin`` and ``blocksize`` are what this side asks of a sender in its flow control;
    what it honours when sending comes from the other side's flow control.
    """

    stmin: float = 0.0
    """Separation time this receiver asks for (s; encoded as the STmin byte)."""
    blocksize: int = 8
    """Consecutive frames per block this receiver asks for (0: all of them, no more flow control)."""
    tx_data_length: int = 8
    """TX_DL: 8 on classic CAN, 12..64 on CAN FD."""
    tx_padding: int | None = 0xCC
    """Byte that fills frames up to TX_DL (``None``: classic frames as short as their content)."""
    rx_flowcontrol_timeout: float = 1.0
    """N_Bs (s): longest wait for a flow control after a first frame or a block."""
    rx_consecutive_frame_timeout: float = 1.0
    """N_Cr (s): longest wait for the next consecutive frame."""
    max_wait_frames: int = 10
    """N_WFTmax: flow controls with ``WAIT`` accepted in a row."""
    max_rx_length: int = 4095
    """Longest message accepted; a longer first frame gets ``OVFLW``."""

    def __post_init__(self) -> None:
        f.check_tx_dl(self.tx_data_length)
        f.stmin_from_s(self.stmin)
        if not 0 <= self.blocksize <= 255:
            raise ValueError(f"blocksize {self.blocksize} is outside 0..255")
        if self.tx_padding is not None and not 0 <= self.tx_padding <= 255:
            raise ValueError(f"tx_padding {self.tx_padding} is not a byte")


@dataclass
class LinkStats:
    """What a link did: messages, frames and the errors by ISO 15765-2 name."""

    rx_messages: int = 0
    tx_messages: int = 0
    rx_frames: int = 0
    tx_frames: int = 0
    errors: dict[str, int] = field(default_factory=dict)

    def error(self, name: str) -> None:
        self.errors[name] = self.errors.get(name, 0) + 1


IDLE = 0
WAIT_FC = 1
SENDING = 2


class IsoTpLink:
    """One ISO-TP connection; see the module docstring.

    Parameters
    ----------
    transmit
        Sends one frame's data on the link's transmit id; returns whether it was taken.
    on_message
        Called with each complete received message.
    params
        Timing and framing.
    """

    def __init__(self, transmit: Transmit, on_message: MessageHandler, params: IsoTpParams | None = None) -> None:
        self.params = params or IsoTpParams()
        self._transmit = transmit
        self._on_message = on_message
        self.stats = LinkStats()
        p = self.params
        self._n_bs_ns = round(p.rx_flowcontrol_timeout * 1e9)
        self._n_cr_ns = round(p.rx_consecutive_frame_timeout * 1e9)
        self._stmin_byte = f.stmin_from_s(p.stmin)
        # receiver
        self._rx_buf = bytearray()
        self._rx_total = 0
        self._rx_sn = 0
        self._rx_block = 0
        self._rx_deadline = -1
        # sender
        self._tx_state = IDLE
        self._tx_data = b""
        self._tx_pos = 0
        self._tx_sn = 0
        self._tx_block_left = 0
        self._tx_bs = 0
        self._tx_stmin_ns = 0
        self._tx_next_ns = 0
        self._tx_last_cf_ns = -1
        self._tx_deadline = -1
        self._tx_waits = 0
        self.tx_done: list[tuple[int, bool]] = []
        """``(t_ns, ok)`` of every finished transmission, in order."""

    # -- state ---------------------------------------------------------------

    @property
    def receiving(self) -> bool:
        return self._rx_deadline >= 0

    @property
    def transmitting(self) -> bool:
        return self._tx_state != IDLE

    @property
    def idle(self) -> bool:
        """Nothing under way: :meth:`poll` has nothing to do."""
        return self._rx_deadline < 0 and self._tx_state == IDLE

    # -- sending -------------------------------------------------------------

    def _send_frame(self, data: bytes) -> bool:
        p = self.params
        ok = self._transmit(f.pad(data, p.tx_data_length, p.tx_padding))
        if ok:
            self.stats.tx_frames += 1
        return ok

    def send(self, t_ns: int, payload: bytes) -> bool:
        """Start sending ``payload``; ``False`` when a transmission is under way or the link refused."""
        if self._tx_state != IDLE:
            self.stats.error("tx_busy")
            return False
        if not payload:
            raise ValueError("ISO-TP cannot send an empty message")
        dl = self.params.tx_data_length
        if len(payload) <= f.single_frame_capacity(dl):
            ok = self._send_frame(f.single_frame(payload, dl))
            self._finish_tx(t_ns, ok, "N_TIMEOUT_A")
            return ok
        if len(payload) > 0xFFFFFFFF:
            raise ValueError(f"{len(payload)} bytes exceed the 32-bit FF_DL")
        first = f.first_frame(len(payload), payload, dl)
        if not self._send_frame(first):
            self._finish_tx(t_ns, False, "N_TIMEOUT_A")
            return False
        self._tx_data = payload
        self._tx_pos = f.first_frame_capacity(len(payload), dl)
        self._tx_sn = 1
        self._tx_last_cf_ns = -1
        self._tx_waits = 0
        self._tx_state = WAIT_FC
        self._tx_deadline = t_ns + self._n_bs_ns
        return True

    def _finish_tx(self, t_ns: int, ok: bool, error: str = "") -> None:
        if ok:
            self.stats.tx_messages += 1
        else:
            self.stats.error(error)
        self._tx_state = IDLE
        self._tx_deadline = -1
        self._tx_data = b""
        self.tx_done.append((t_ns, ok))

    def _send_consecutive(self, t_ns: int) -> None:
        """Send the consecutive frames that are due at ``t_ns``."""
        dl = self.params.tx_data_length
        chunk = dl - 1
        while self._tx_state == SENDING and t_ns >= self._tx_next_ns:
            data = self._tx_data
            part = data[self._tx_pos: self._tx_pos + chunk]
            if not self._send_frame(f.consecutive_frame(self._tx_sn, part)):
                self._finish_tx(t_ns, False, "N_TIMEOUT_A")
                return
            self._tx_last_cf_ns = t_ns
            self._tx_pos += len(part)
            self._tx_sn = (self._tx_sn + 1) & 0xF
            if self._tx_pos >= len(data):
                self._finish_tx(t_ns, True)
                return
            if self._tx_bs:
                self._tx_block_left -= 1
                if self._tx_block_left == 0:
                    self._tx_state = WAIT_FC
                    self._tx_deadline = t_ns + self._n_bs_ns
                    return
            self._tx_next_ns = t_ns + self._tx_stmin_ns
            if self._tx_stmin_ns:
                return

    def _on_flow_control(self, t_ns: int, pdu: f.Pdu) -> None:
        if self._tx_state != WAIT_FC:
            self.stats.error("N_UNEXP_PDU")
            return
        if pdu.flow_status == f.FS_WAIT:
            self._tx_waits += 1
            if self._tx_waits > self.params.max_wait_frames:
                self._finish_tx(t_ns, False, "N_WFT_OVRN")
            else:
                self._tx_deadline = t_ns + self._n_bs_ns
            return
        if pdu.flow_status == f.FS_OVERFLOW:
            self._finish_tx(t_ns, False, "N_BUFFER_OVFLW")
            return
        self._tx_waits = 0
        self._tx_bs = pdu.block_size
        self._tx_block_left = pdu.block_size
        self._tx_stmin_ns = f.stmin_to_ns(pdu.stmin)
        self._tx_state = SENDING
        self._tx_deadline = -1
        # STmin holds across a flow control too: the next block's first frame waits for it
        last = self._tx_last_cf_ns
        self._tx_next_ns = t_ns if last < 0 else max(t_ns, last + self._tx_stmin_ns)
        self._send_consecutive(t_ns)

    # -- receiving -----------------------------------------------------------

    def on_frame(self, t_ns: int, data: bytes, functional: bool = False) -> None:
        """A frame arrived on the link's receive id (or its functional id)."""
        self.stats.rx_frames += 1
        pdu = f.parse(data)
        if pdu.error is not None:
            self.stats.error("invalid_frame")
            return
        if functional and pdu.kind != f.SINGLE:
            self.stats.error("functional_multi_frame")
            return
        if pdu.kind == f.FLOW_CONTROL:
            self._on_flow_control(t_ns, pdu)
            return
        if pdu.kind == f.SINGLE:
            if self.receiving:
                self.stats.error("N_UNEXP_PDU")
                self._rx_abort()
            self._deliver(t_ns, pdu.data, functional)
            return
        if pdu.kind == f.FIRST:
            if self.receiving:
                self.stats.error("N_UNEXP_PDU")
                self._rx_abort()
            if pdu.length > self.params.max_rx_length:
                self._send_frame(f.flow_control(f.FS_OVERFLOW, 0, 0))
                self.stats.error("N_BUFFER_OVFLW")
                return
            self._rx_buf = bytearray(pdu.data)
            self._rx_total = pdu.length
            self._rx_sn = 1
            self._rx_block = 0
            self._rx_deadline = t_ns + self._n_cr_ns
            self._send_frame(f.flow_control(f.FS_CONTINUE, self.params.blocksize, self._stmin_byte))
            return
        # consecutive frame
        if not self.receiving:
            self.stats.error("N_UNEXP_PDU")
            return
        if pdu.sn != self._rx_sn:
            self.stats.error("N_WRONG_SN")
            self._rx_abort()
            return
        self._rx_sn = (self._rx_sn + 1) & 0xF
        need = self._rx_total - len(self._rx_buf)
        self._rx_buf += pdu.data[:need]
        if len(self._rx_buf) >= self._rx_total:
            payload = bytes(self._rx_buf)
            self._rx_abort()
            self._deliver(t_ns, payload, False)
            return
        self._rx_deadline = t_ns + self._n_cr_ns
        bs = self.params.blocksize
        if bs:
            self._rx_block += 1
            if self._rx_block == bs:
                self._rx_block = 0
                self._send_frame(f.flow_control(f.FS_CONTINUE, bs, self._stmin_byte))

    def _rx_abort(self) -> None:
        self._rx_buf = bytearray()
        self._rx_total = 0
        self._rx_deadline = -1

    def _deliver(self, t_ns: int, payload: bytes, functional: bool) -> None:
        self.stats.rx_messages += 1
        self._on_message(t_ns, payload, functional)

    # -- time ----------------------------------------------------------------

    def poll(self, t_ns: int) -> None:
        """Let time pass: send due consecutive frames, check N_Bs and N_Cr."""
        if self._rx_deadline >= 0 and t_ns > self._rx_deadline:
            self.stats.error("N_TIMEOUT_Cr")
            self._rx_abort()
        state = self._tx_state
        if state == SENDING:
            self._send_consecutive(t_ns)
        elif state == WAIT_FC and t_ns > self._tx_deadline:
            self._finish_tx(t_ns, False, "N_TIMEOUT_Bs")
