"""A blocking UDS request/response client over ISO-TP on a python-can bus (wall clock).

:class:`BusUdsClient` runs one :class:`~canhil.isotp.IsoTpLink` on a python-can bus:
it sends a request, feeds the frames of the response id to the link and lets time
pass on the monotonic clock until the final response arrives. A negative response
``7F SID 78`` (response pending) extends the wait from P2 to P2*, as ISO 14229-2
says. Used by ``canhil diag``; any python-can interface works.
"""

from __future__ import annotations

import time
from collections import deque

import can

from canhil.errors import CanhilError
from canhil.isotp.endpoint import FUNCTIONAL_REQUEST_ID, PHYSICAL_REQUEST_ID, PHYSICAL_RESPONSE_ID
from canhil.isotp.frames import pad, single_frame
from canhil.isotp.link import IsoTpLink, IsoTpParams

RESPONSE_PENDING = 0x78


class NoResponse(CanhilError):
    """No (complete) response within the timeout."""


class BusUdsClient:
    """UDS requests on a python-can bus.

    Parameters
    ----------
    bus
        An open python-can bus.
    tx_id, rx_id, functional_id
        Request, response and functional request identifiers.
    params
        ISO-TP parameters of the client's side.
    p2_s, p2_star_s
        Response timeouts: until the first response, and after a response-pending.
    """

    def __init__(self, bus: can.BusABC, *, tx_id: int = PHYSICAL_REQUEST_ID, rx_id: int = PHYSICAL_RESPONSE_ID,
                 functional_id: int = FUNCTIONAL_REQUEST_ID, params: IsoTpParams | None = None,
                 p2_s: float = 1.0, p2_star_s: float = 5.0) -> None:
        self.bus = bus
        self.tx_id = tx_id
        self.rx_id = rx_id
        self.functional_id = functional_id
        self.p2_s = p2_s
        self.p2_star_s = p2_star_s
        self._got: deque[bytes] = deque()
        self.link = IsoTpLink(self._transmit, lambda t, p, fn: self._got.append(p), params)

    def _transmit(self, data: bytes, arbitration_id: int | None = None) -> bool:
        msg = can.Message(arbitration_id=self.tx_id if arbitration_id is None else arbitration_id,
                          data=data, is_extended_id=False)
        try:
            self.bus.send(msg)
        except can.CanError:
            return False
        return True

    def _pump(self, until: float) -> None:
        """Receive and let time pass until a message is complete or ``until`` (monotonic s)."""
        link = self.link
        while not self._got:
            now = time.monotonic()
            if now >= until:
                return
            msg = self.bus.recv(timeout=min(0.001, until - now))
            t_ns = time.monotonic_ns()
            if msg is not None and msg.arbitration_id == self.rx_id and not msg.is_extended_id \
                    and not msg.is_error_frame and not msg.is_remote_frame:
                link.on_frame(t_ns, bytes(msg.data))
            link.poll(t_ns)

    def request(self, payload: bytes, *, functional: bool = False, timeout_s: float | None = None) -> bytes:
        """Send ``payload`` and return the final response (raises :class:`NoResponse`)."""
        self._got.clear()
        if functional:
            frame = pad(single_frame(payload), 8, self.link.params.tx_padding)
            if not self._transmit(frame, self.functional_id):
                raise NoResponse("the bus refused the request frame")
        elif not self.link.send(time.monotonic_ns(), payload):
            raise NoResponse("the bus refused the request frame")
        wait = self.p2_s if timeout_s is None else timeout_s
        while True:
            self._pump(time.monotonic() + wait)
            if not self._got:
                raise NoResponse(f"no response within {wait:g} s")
            response = self._got.popleft()
            if len(response) >= 3 and response[0] == 0x7F and response[2] == RESPONSE_PENDING:
                wait = self.p2_star_s
                continue
            return response

    def send_only(self, payload: bytes) -> None:
        """Send a request that expects no response (e.g. TesterPresent with the suppress bit)."""
        self.link.send(time.monotonic_ns(), payload)
        self._pump(time.monotonic() + 0.01)
