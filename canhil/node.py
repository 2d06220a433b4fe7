"""The one node API that plant, ECU and tester share.

A :class:`Node` is logic only. It *declares* what it does:

* periodic transmit tasks (:meth:`Node.transmit`): the period comes from the
  DBC ``GenMsgCycleTime`` unless overridden, with an optional phase offset;
  the producer returns the physical values to send (or ``None`` to skip);
* periodic compute tasks (:meth:`Node.every`), e.g. a 1 ms control loop;
* receive handlers (:meth:`Node.on`), called with each checked frame.

A runtime (:mod:`canhil.virtual` or :mod:`canhil.realtime`) drives it and
hands it the time: a node never sleeps and never reads a clock. Every input
message has an :class:`~canhil.codec.RxMonitor` (CRC, counter, timeout) in
``node.inputs``.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import Any, Final, Protocol

from mypy_extensions import mypyc_attr

from canhil.codec import EncodeStats, MessageCodec, Network, Reception, RxMonitor
from canhil.errors import UserError

NS_PER_S: Final = 1_000_000_000
Values = Mapping[str, float | str]
Producer = Callable[[int], Values | None]
Handler = Callable[[int, Reception], None]
TaskFn = Callable[[int], None]


class Frame:
    """A classic CAN frame as the runtimes move it (timestamps live outside).

    A plain class rather than a dataclass: compiled, its constructor is native
    (a dataclass's generated ``__init__`` stays interpreted), and the runtimes
    build one per frame. Equality and ``repr`` are a dataclass's.
    """

    __slots__ = ("arbitration_id", "data", "is_extended", "is_remote", "is_error", "sender")

    def __init__(self, arbitration_id: int, data: bytes, is_extended: bool = False, is_remote: bool = False,
                 is_error: bool = False, sender: str = "") -> None:
        self.arbitration_id = arbitration_id
        self.data = data
        self.is_extended = is_extended
        self.is_remote = is_remote
        self.is_error = is_error
        self.sender = sender
        """DBC node name of the sender (``""`` when unknown, e.g. from a real bus)."""

    def _key(self) -> tuple[int, bytes, bool, bool, bool, str]:
        return (self.arbitration_id, self.data, self.is_extended, self.is_remote, self.is_error, self.sender)

    def __eq__(self, other: object) -> bool:
        if not isinstance(other, Frame):
            return NotImplemented
        return self._key() == other._key()

    __hash__ = None  # type: ignore[assignment]  # mutable, as a dataclass with eq

    def __repr__(self) -> str:
        return (f"Frame(arbitration_id={self.arbitration_id!r}, data={self.data!r}, "
                f"is_extended={self.is_extended!r}, is_remote={self.is_remote!r}, "
                f"is_error={self.is_error!r}, sender={self.sender!r})")


class Port(Protocol):
    """What a runtime offers a node: a way to put a frame on the bus."""

    def send(self, frame: Frame) -> None: ...


@dataclass
class Task:
    """A periodic activity of a node."""

    name: str
    period_ns: int
    phase_ns: int
    run: TaskFn
    lateness_ns: list[int] = field(default_factory=list)
    """Measured lateness of each activation (real time only)."""


def seconds_to_ns(seconds: float) -> int:
    return round(seconds * NS_PER_S)


@mypyc_attr(allow_interpreted_subclasses=True)
class Node:
    """Base class of every bus node.

    Parameters
    ----------
    network
        The DBC network.
    name
        The node's DBC name (``ECU``, ``PLANT``, ``TESTER``): counters are
        kept per sender.
    clamp
        Clamp out-of-range physical values at encode time (counted in
        ``encode_stats``) instead of raising.
    """

    def __init__(self, network: Network, name: str, *, clamp: bool = True) -> None:
        self.network = network
        self.name = name
        self.clamp = clamp
        self.encode_stats = EncodeStats()
        self.tasks: list[Task] = []
        self.handlers: dict[str, list[Handler]] = {}
        self.inputs: dict[str, RxMonitor] = {}
        self._rx_by_id: dict[int, tuple[RxMonitor, list[Handler]]] = {}
        """Monitor and handlers (``handlers[message]``, the same list) by ``2 * id + is_extended``."""
        self.raw_handlers: list[Callable[[int, Frame], None]] = []
        self._counters: dict[str, int] = {}
        self._port: Port | None = None
        self.now_ns = 0
        self.sent_frames = 0

    # -- declarations -------------------------------------------------------

    def transmit(
        self, message: str, producer: Producer, *, period_s: float | None = None,
        phase_s: float = 0.0,
    ) -> Task:
        """Send ``message`` periodically with the values ``producer(t_ns)`` returns."""
        codec = self.network[message]
        if period_s is None:
            if codec.cycle_time_ns is None:
                raise UserError(f"message {message} has no GenMsgCycleTime: give period_s")
            period_ns = codec.cycle_time_ns
        else:
            period_ns = seconds_to_ns(period_s)

        def run(t_ns: int) -> None:
            values = producer(t_ns)
            if values is not None:
                self.send(message, values)

        task = Task(f"{self.name}:{message}", period_ns, seconds_to_ns(phase_s), run)
        self.tasks.append(task)
        return task

    def every(self, period_s: float, fn: TaskFn, *, phase_s: float = 0.0, name: str = "task") -> Task:
        """Run ``fn(t_ns)`` every ``period_s`` seconds."""
        task = Task(f"{self.name}:{name}", seconds_to_ns(period_s), seconds_to_ns(phase_s), fn)
        self.tasks.append(task)
        return task

    def on(self, message: str, handler: Handler | None = None, *, timeout_s: float | None = None,
           recovery_frames: int = 2) -> RxMonitor:
        """Receive ``message``: monitor it and call ``handler(t_ns, reception)`` for each frame."""
        codec = self.network[message]
        monitor = self.inputs.get(message)
        if monitor is None:
            timeout_ns = None if timeout_s is None else seconds_to_ns(timeout_s)
            monitor = RxMonitor(codec, timeout_ns=timeout_ns, recovery_frames=recovery_frames)
            self.inputs[message] = monitor
        handlers = self.handlers.setdefault(message, [])
        self._rx_by_id[2 * codec.frame_id + (1 if codec.is_extended else 0)] = (monitor, handlers)
        if handler is not None:
            handlers.append(handler)
        return monitor

    def on_any(self, handler: Callable[[int, Frame], None]) -> None:
        """Call ``handler(t_ns, frame)`` for every frame received (known or not)."""
        self.raw_handlers.append(handler)

    # -- runtime side -------------------------------------------------------

    def attach(self, port: Port) -> None:
        """Called by the runtime before the first task runs."""
        self._port = port

    def start(self, t_ns: int) -> None:
        """Hook called once at the start of a run (time ``t_ns``)."""

    def stop(self, t_ns: int) -> None:
        """Hook called once at the end of a run."""

    def wants(self, arbitration_id: int, is_extended: bool = False) -> bool:
        """Whether frames with this id reach the node (a monitor or a raw handler takes them).

        Runtimes may cache the answer: declare receptions before the run starts.
        """
        return bool(self.raw_handlers) or 2 * arbitration_id + (1 if is_extended else 0) in self._rx_by_id

    def deliver(self, t_ns: int, frame: Frame) -> None:
        """Hand a received frame to the node (runtime side)."""
        self.now_ns = t_ns
        if self.raw_handlers:
            for raw in self.raw_handlers:
                raw(t_ns, frame)
        if frame.is_error or frame.is_remote:
            return
        rx = self._rx_by_id.get(2 * frame.arbitration_id + (1 if frame.is_extended else 0))
        if rx is None:
            return
        monitor, handlers = rx
        reception = monitor.receive(t_ns, frame.data)
        for handler in handlers:
            handler(t_ns, reception)

    # -- helpers for node logic ---------------------------------------------

    def send(self, message: str, values: Values) -> None:
        """Encode and send one frame now (counter and CRC filled)."""
        codec: MessageCodec = self.network[message]
        counter = self._counters.get(message, 0)
        self._counters[message] = (counter + 1) % 16
        data = codec.encode(values, counter, clamp=self.clamp, stats=self.encode_stats)
        if self._port is None:
            raise RuntimeError(f"node {self.name} is not attached to a runtime")
        self.sent_frames += 1
        self._port.send(Frame(codec.frame_id, data, codec.is_extended, sender=self.name))

    def send_frame(self, frame: Frame) -> None:
        """Send a frame as it is (its bytes already made: a foreign node's own counter and CRC)."""
        if self._port is None:
            raise RuntimeError(f"node {self.name} is not attached to a runtime")
        self.sent_frames += 1
        self._port.send(frame)

    def valid(self, message: str, t_ns: int | None = None) -> bool:
        """Whether the latest ``message`` values may be used now."""
        return self.inputs[message].is_valid(self.now_ns if t_ns is None else t_ns)

    def latest(self, message: str) -> dict[str, Any]:
        """The latest good values of an input message (empty before the first)."""
        return self.inputs[message].values
