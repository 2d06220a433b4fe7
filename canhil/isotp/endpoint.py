"""ISO-TP on the node API: a link bound to a :class:`~canhil.node.Node`'s frames and tasks.

:class:`IsoTpEndpoint` takes the frames of its receive ids from the node's raw
receive path (:meth:`Node.on_any`: diagnostic frames carry no DBC signals, CRC or
counter), sends on its transmit id through the node's port, and lets time pass with
one periodic task (:meth:`Node.every`) of period ``poll_s``, the resolution of its
timers (STmin, N_Bs, N_Cr). The task returns at once while the link is idle. The
node runs under either runtime, so does the endpoint.
"""

from __future__ import annotations

from collections.abc import Iterable

from canhil.isotp.link import IsoTpLink, IsoTpParams, MessageHandler
from canhil.node import Frame, Node

PHYSICAL_REQUEST_ID = 0x7E0
"""Tester -> ECU, physical addressing (the DBC's ``Diag_Request``)."""
PHYSICAL_RESPONSE_ID = 0x7E8
"""ECU -> tester (``Diag_Response``)."""
FUNCTIONAL_REQUEST_ID = 0x7DF
"""Tester -> every ECU, functional addressing (``Diag_Functional``; single frames only)."""
DIAG_IDS = (FUNCTIONAL_REQUEST_ID, PHYSICAL_REQUEST_ID, PHYSICAL_RESPONSE_ID)


class IsoTpEndpoint:
    """An ISO-TP link on a node.

    Parameters
    ----------
    node
        The node; the endpoint declares a raw receive handler and a task on it, so build
        the endpoint before the runtime starts.
    rx_id, tx_id
        Physical receive and transmit identifiers (ECU: 0x7E0 / 0x7E8; tester: the reverse).
    on_message
        ``handler(t_ns, payload, functional)`` for each complete message.
    params
        ISO-TP parameters.
    functional_id
        Also accept single frames on this id (ECU: 0x7DF), reported as functional.
    poll_s
        Period of the endpoint's timer task.
    """

    def __init__(self, node: Node, rx_id: int, tx_id: int, on_message: MessageHandler, *,
                 params: IsoTpParams | None = None, functional_id: int | None = None,
                 poll_s: float = 1e-3) -> None:
        self.node = node
        self.rx_id = rx_id
        self.tx_id = tx_id
        self.functional_id = -1 if functional_id is None else functional_id
        self.link = IsoTpLink(self._transmit, on_message, params)
        self.is_fd = self.link.params.tx_data_length > 8
        node.on_any(self._on_frame)
        self.task = node.every(poll_s, self._poll, name=f"isotp_0x{tx_id:03X}")

    @property
    def ids(self) -> Iterable[int]:
        return (self.rx_id,) if self.functional_id < 0 else (self.rx_id, self.functional_id)

    def _transmit(self, data: bytes) -> bool:
        port = self.node._port  # the runtime's port: the same one Node.send uses
        if port is None:
            return False
        port.send(Frame(self.tx_id, data, sender=self.node.name))
        self.node.sent_frames += 1
        return True

    def _on_frame(self, t_ns: int, frame: Frame) -> None:
        ident = frame.arbitration_id
        if frame.is_extended or frame.is_error or frame.is_remote:
            return
        if ident == self.rx_id:
            self.link.on_frame(t_ns, frame.data)
        elif ident == self.functional_id:
            self.link.on_frame(t_ns, frame.data, functional=True)

    def _poll(self, t_ns: int) -> None:
        link = self.link
        if not link.idle:
            link.poll(t_ns)

    def send(self, payload: bytes, t_ns: int | None = None) -> bool:
        """Send one message now (the node's current time unless ``t_ns`` is given)."""
        return self.link.send(self.node.now_ns if t_ns is None else t_ns, payload)
