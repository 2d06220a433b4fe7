"""A diagnostic tester on the node API, and a udsoncan connection that drives it in virtual time.

:class:`DiagTesterNode` is a bus node (DBC name ``TESTER``) with an ISO-TP
endpoint on the ECU's physical ids (sends 0x7E0, receives 0x7E8) and, for
functional requests, a second transmit path on 0x7DF. Requests are either sent
by a script (``schedule``: ``(time_s, request_bytes)`` pairs, sent by its 1 ms task)
or by :meth:`DiagTesterNode.request` from outside.

:class:`VirtualUdsConnection` is a ``udsoncan`` ``BaseConnection`` over such a node:
``specific_send`` hands the request to the node's ISO-TP endpoint, and
``specific_wait_frame(timeout)`` *advances the virtual runtime* in steps until a
response arrives or ``timeout`` seconds of virtual time have passed. udsoncan's
P2 / P2* checks then run against the bus time (with the wall clock as an upper
bound: the client's overall timeout is wall time, which virtual time outruns).
"""

from __future__ import annotations

from collections import deque
from collections.abc import Sequence
from typing import Any

from canhil.codec import Network
from canhil.isotp.endpoint import FUNCTIONAL_REQUEST_ID, PHYSICAL_REQUEST_ID, PHYSICAL_RESPONSE_ID, IsoTpEndpoint
from canhil.isotp.frames import pad, single_frame
from canhil.isotp.link import IsoTpParams
from canhil.node import NS_PER_S, Frame, Node


class DiagTesterNode(Node):
    """A UDS tester node: ISO-TP to the ECU, optional scripted requests.

    Parameters
    ----------
    network
        The DBC network.
    schedule
        ``(time_s, request)`` pairs sent in time order, or ``(time_s, request, True)`` triples
        for a functional request (0x7DF).
    params
        ISO-TP parameters of the tester's side.
    """

    def __init__(self, network: Network, schedule: Sequence[tuple[Any, ...]] = (),
                 params: IsoTpParams | None = None, name: str = "TESTER") -> None:
        super().__init__(network, name)
        self.tp = IsoTpEndpoint(self, PHYSICAL_RESPONSE_ID, PHYSICAL_REQUEST_ID, self._on_response,
                                params=params or IsoTpParams())
        self.received: deque[tuple[int, bytes]] = deque()
        self.responses: list[tuple[int, bytes]] = []
        """Every response ``(t_ns, payload)``, in order."""
        self.sent: list[tuple[int, bytes, bool]] = []
        self._schedule = sorted((round(item[0] * NS_PER_S), bytes(item[1]), bool(item[2]) if len(item) > 2 else False)
                                for item in schedule)
        if self._schedule:
            self.every(1e-3, self._script, name="diag_script")

    def _on_response(self, t_ns: int, payload: bytes, functional: bool) -> None:
        self.received.append((t_ns, payload))
        self.responses.append((t_ns, payload))

    def _script(self, t_ns: int) -> None:
        while self._schedule and self._schedule[0][0] <= t_ns and not self.tp.link.transmitting:
            _, request, functional = self._schedule.pop(0)
            self.request(request, t_ns, functional=functional)

    def request(self, payload: bytes, t_ns: int | None = None, *, functional: bool = False) -> bool:
        """Send one request now (physical, or functional on 0x7DF: single frames only)."""
        t = self.now_ns if t_ns is None else t_ns
        self.sent.append((t, payload, functional))
        if not functional:
            return self.tp.send(payload, t)
        port = self._port
        if port is None:
            return False
        link = self.tp.link.params
        port.send(Frame(FUNCTIONAL_REQUEST_ID, pad(single_frame(payload, 8), 8, link.tx_padding), sender=self.name))
        return True


try:  # udsoncan is optional (the ``diag`` extra)
    from udsoncan.connections import BaseConnection
    from udsoncan.exceptions import TimeoutException
except ImportError:  # pragma: no cover - exercised only without udsoncan
    BaseConnection = object  # type: ignore[assignment,misc]
    TimeoutException = TimeoutError  # type: ignore[assignment,misc]


class VirtualUdsConnection(BaseConnection):
    """udsoncan connection over a :class:`DiagTesterNode` in a :class:`~canhil.virtual.VirtualRuntime`.

    Parameters
    ----------
    runtime
        The virtual runtime the tester node runs in (started or not).
    tester
        The tester node.
    step_s
        Virtual time advanced per step while waiting for a response.
    """

    def __init__(self, runtime: Any, tester: DiagTesterNode, step_s: float = 1e-3, name: str | None = None) -> None:
        super().__init__(name)
        self.runtime = runtime
        self.tester = tester
        self.step_ns = round(step_s * NS_PER_S)
        self._open = False

    def open(self) -> VirtualUdsConnection:
        self._open = True
        return self

    def close(self) -> None:
        self._open = False

    def is_open(self) -> bool:
        return self._open

    def empty_rxqueue(self) -> None:
        self.tester.received.clear()

    def specific_send(self, payload: bytes, timeout: float | None = None) -> None:
        rt = self.runtime
        if not self.tester.tp.send(bytes(payload), rt.now_ns):
            raise TimeoutException("ISO-TP refused the request (a transmission is under way)")
        self.tester.sent.append((rt.now_ns, bytes(payload), False))

    def specific_wait_frame(self, timeout: float | None = None) -> bytes | None:
        rt = self.runtime
        end = rt.now_ns + round((2.0 if timeout is None else timeout) * NS_PER_S)
        received = self.tester.received
        while not received:
            if rt.now_ns >= end:
                raise TimeoutException(f"no response within {timeout} s of virtual time")
            rt.run(until_ns=min(rt.now_ns + self.step_ns, end))
        return received.popleft()[1]

    def advance(self, seconds: float) -> None:
        """Let ``seconds`` of virtual time pass (between requests)."""
        self.runtime.run(seconds)
