"""Fault injection for the simulated bus, seeded and deterministic.

Faults act where they would on a vehicle network:

* :class:`Drop` - a frame never reaches the bus (lost in a gateway or a
  driver queue): by id, with a probability, within a time window;
* :class:`Delay` - a frame enters its node's transmit queue late;
* :class:`Corrupt` - payload bits flip after the E2E CRC was computed (the
  CAN CRC is fine, so only the E2E CRC catches it);
* :class:`Silence` - a node sends nothing during a window;
* :class:`Freeze` - a frame's payload freezes at the last one sent before the
  window (a hung sensor task or a gateway re-sending its buffer): CRC right,
  alive counter repeated, so only the counter check catches the stale data;
* :class:`Babble` - a babbling node keeps a high-priority frame pending;
* :class:`ErrorFrames` - a transmission is destroyed by an error frame and
  retransmitted; each costs the transmitter 8 on its error counter, and a
  counter above 255 takes the node bus-off; ``count=N`` keeps destroying every
  transmission of its ids from the window's start until N are destroyed (past
  ``end`` too), so that a stimulus reaches error-passive (16 in a row) whatever
  the seeded error positions make each attempt last;
* :class:`BusOff` - a node goes bus-off at a given time and recovers later.

A fault specification for the command line is a ``;``-separated list of
``kind:key=value,key=value``; times in seconds, ids as numbers or message
names, e.g. ``drop:id=ETC_Sensor,p=0.05;silence:node=ECU,start=1,end=1.5``;
``busoff:node=ECU,at=0.3`` without ``duration`` recovers by the ISO 11898-1 rule
(:mod:`canhil.simbus`).
"""

from __future__ import annotations

import random
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Final

from canhil.errors import FaultSpecError
from canhil.node import Frame

if TYPE_CHECKING:
    from canhil.codec import Network

NS: Final = 1_000_000_000


@dataclass(frozen=True)
class Window:
    """Time window ``[start, end)`` in integer nanoseconds (``end=None``: open)."""

    start_ns: int = 0
    end_ns: int | None = None

    def active(self, t_ns: int) -> bool:
        return t_ns >= self.start_ns and (self.end_ns is None or t_ns < self.end_ns)


@dataclass(frozen=True)
class Drop:
    ids: frozenset[int] | None = None
    probability: float = 1.0
    window: Window = Window()


@dataclass(frozen=True)
class Delay:
    delay_ns: int
    ids: frozenset[int] | None = None
    probability: float = 1.0
    window: Window = Window()


@dataclass(frozen=True)
class Corrupt:
    ids: frozenset[int] | None = None
    probability: float = 1.0
    bits: int = 1
    window: Window = Window()


@dataclass(frozen=True)
class Silence:
    node: str
    window: Window = Window()


@dataclass(frozen=True)
class Freeze:
    ids: frozenset[int] | None = None
    window: Window = Window()


@dataclass(frozen=True)
class Babble:
    arbitration_id: int = 0x001
    data: bytes = bytes(8)
    window: Window = Window()


@dataclass(frozen=True)
class ErrorFrames:
    ids: frozenset[int] | None = None
    probability: float = 1.0
    window: Window = Window()
    at_least: int = 0
    """After the window's start, keep destroying every transmission of ``ids`` (past its end too) until this
    many are destroyed (``count=N``): a stimulus that must reach a confinement state (16 errors: TEC 128,
    error-passive) whatever the seeded error positions make each attempt last."""


@dataclass(frozen=True)
class BusOff:
    node: str
    at_ns: int
    recovery_ns: int | None = None
    """Time bus-off lasts; ``None``: the standard 128 × 11 recessive bits."""


Fault = Drop | Delay | Corrupt | Silence | Freeze | Babble | ErrorFrames | BusOff


@dataclass
class FaultPlan:
    """The faults of one run."""

    faults: list[Fault] = field(default_factory=list)

    def __bool__(self) -> bool:
        return bool(self.faults)

    def of(self, kind: type) -> list:
        return [f for f in self.faults if isinstance(f, kind)]

    def extend(self, other: FaultPlan) -> FaultPlan:
        return FaultPlan(self.faults + other.faults)

    def send_side(self) -> list[Fault]:
        """The faults that act where a node hands a frame to its controller."""
        return [f for f in self.faults if isinstance(f, Drop | Delay | Corrupt | Silence | Freeze)]


class SendFaults:
    """Applies the send-side faults (silence, drop, freeze, corrupt, delay) to frames, in that order.

    Shared by the simulated bus and the real-time runtime, so a fault
    specification means the same under both clocks.
    """

    def __init__(self, plan: FaultPlan, rng: random.Random) -> None:
        self.rng = rng
        self.silences: list[Silence] = plan.of(Silence)
        self.drops: list[Drop] = plan.of(Drop)
        self.corrupts: list[Corrupt] = plan.of(Corrupt)
        self.delays: list[Delay] = plan.of(Delay)
        self.freezes: list[Freeze] = plan.of(Freeze)
        self._last: dict[tuple[str, int], bytes] = {}
        """The last payload each sender sent of each id outside a freeze window."""
        self.dropped = self.delayed = self.corrupted = self.silenced = self.frozen = 0

    def _hits(self, fault: Drop | Corrupt | Delay, t_ns: int, ident: int) -> bool:
        return fault.window.active(t_ns) and (fault.ids is None or ident in fault.ids) and (
            fault.probability >= 1.0 or self.rng.random() < fault.probability)

    def apply(self, t_ns: int, frame: Frame) -> tuple[Frame | None, int]:
        """The frame to send (``None``: lost) and a delay in ns (0: now)."""
        ident = frame.arbitration_id
        for s in self.silences:
            if s.node == frame.sender and s.window.active(t_ns):
                self.silenced += 1
                return None, 0
        for d in self.drops:
            if self._hits(d, t_ns, ident):
                self.dropped += 1
                return None, 0
        if self.freezes:
            frame = self._freeze(t_ns, frame)
        for c in self.corrupts:
            if frame.data and self._hits(c, t_ns, ident):
                data = bytearray(frame.data)
                for _ in range(max(1, c.bits)):
                    bit = self.rng.randrange(8 * len(data))
                    data[bit // 8] ^= 1 << (bit % 8)
                frame = Frame(frame.arbitration_id, bytes(data), frame.is_extended, frame.is_remote, False,
                              frame.sender)
                self.corrupted += 1
        for dl in self.delays:
            if self._hits(dl, t_ns, ident):
                self.delayed += 1
                return frame, dl.delay_ns
        return frame, 0


    def _freeze(self, t_ns: int, frame: Frame) -> Frame:
        key = (frame.sender, frame.arbitration_id)
        for f in self.freezes:
            if f.window.active(t_ns) and (f.ids is None or frame.arbitration_id in f.ids):
                stale = self._last.get(key)
                if stale is None:
                    return frame
                self.frozen += 1
                return Frame(frame.arbitration_id, stale, frame.is_extended, frame.is_remote, False, frame.sender)
        self._last[key] = frame.data
        return frame


def _number(text: str, what: str) -> float:
    try:
        return float(text)
    except ValueError:
        raise FaultSpecError(f"fault spec: {what}={text!r} is not a number") from None


def _ids(text: str, network: Network | None) -> frozenset[int]:
    out = set()
    for part in text.split("|"):
        part = part.strip()
        if not part:
            continue
        try:
            out.add(int(part, 0))
            continue
        except ValueError:
            pass
        if network is None or part not in network.messages:
            raise FaultSpecError(f"fault spec: id {part!r} is neither a number nor a message name")
        out.add(network.messages[part].frame_id)
    return frozenset(out)


def _window(kv: dict[str, str]) -> Window:
    start = round(_number(kv.pop("start", "0"), "start") * NS)
    end = kv.pop("end", None)
    return Window(start, None if end is None else round(_number(end, "end") * NS))


_KEYS: Final = {
    "drop": {"id", "p", "start", "end"},
    "delay": {"id", "p", "by", "start", "end"},
    "corrupt": {"id", "p", "bits", "start", "end"},
    "silence": {"node", "start", "end"},
    "freeze": {"id", "start", "end"},
    "babble": {"id", "start", "end"},
    "error": {"id", "p", "start", "end", "count"},
    "busoff": {"node", "at", "duration"},
}


def parse_faults(spec: str, network: Network | None = None) -> FaultPlan:
    """Parse a ``--faults`` string (see the module docstring)."""
    plan = FaultPlan()
    for item in spec.split(";"):
        item = item.strip()
        if not item:
            continue
        kind, _, rest = item.partition(":")
        kind = kind.strip().lower()
        if kind not in _KEYS:
            raise FaultSpecError(f"fault spec: unknown fault {kind!r} (one of {', '.join(_KEYS)})")
        kv: dict[str, str] = {}
        for pair in rest.split(","):
            if not pair.strip():
                continue
            key, eq, value = pair.partition("=")
            key = key.strip()
            if not eq or key not in _KEYS[kind]:
                raise FaultSpecError(
                    f"fault spec {item!r}: {pair.strip()!r}; {kind} takes {', '.join(sorted(_KEYS[kind]))}"
                )
            kv[key] = value.strip()
        ids = _ids(kv.pop("id"), network) if "id" in kv else None
        p = _number(kv.pop("p", "1"), "p")
        if not 0.0 <= p <= 1.0:
            raise FaultSpecError(f"fault spec {item!r}: p={p} not in [0, 1]")
        fault: Fault
        if kind == "drop":
            fault = Drop(ids, p, _window(kv))
        elif kind == "delay":
            if "by" not in kv:
                raise FaultSpecError(f"fault spec {item!r}: delay needs by=SECONDS")
            fault = Delay(round(_number(kv.pop("by"), "by") * NS), ids, p, _window(kv))
        elif kind == "corrupt":
            fault = Corrupt(ids, p, int(_number(kv.pop("bits", "1"), "bits")), _window(kv))
        elif kind == "silence":
            if "node" not in kv:
                raise FaultSpecError(f"fault spec {item!r}: silence needs node=NAME")
            fault = Silence(kv.pop("node"), _window(kv))
        elif kind == "freeze":
            fault = Freeze(ids, _window(kv))
        elif kind == "babble":
            fault = Babble(min(ids) if ids else 0x001, bytes(8), _window(kv))
        elif kind == "error":
            count = kv.pop("count", "0")
            at_least = int(_number(count, "count"))
            if at_least < 0 or at_least != _number(count, "count"):
                raise FaultSpecError(f"fault spec {item!r}: count={count} is not a whole number >= 0")
            fault = ErrorFrames(ids, p, _window(kv), at_least)
        else:
            if "node" not in kv or "at" not in kv:
                raise FaultSpecError(f"fault spec {item!r}: busoff needs node=NAME,at=SECONDS")
            dur = kv.pop("duration", None)
            fault = BusOff(
                kv.pop("node"), round(_number(kv.pop("at"), "at") * NS),
                None if dur is None else round(_number(dur, "duration") * NS),
            )
        plan.faults.append(fault)
    return plan
