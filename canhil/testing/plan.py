"""A test's stimulus as a plan, and the tester node that plays it.

A :class:`Plan` is the ordered list of what a test does to the bus: set a
signal to a profile (:class:`SetSignal`), run for a time (:class:`Run`), wait
until a received signal enters a band (:class:`Wait`), replay a recorded log
(:class:`StartReplay`). Faults are not steps: the bench turns them into the run's
:class:`~canhil.faults.FaultPlan`, which both runtimes apply where frames are sent.

:class:`BenchTester` is the ``TESTER`` node that plays a plan. It sends each
stimulus message at its DBC cycle with the values the profiles give at that
instant, so it behaves exactly like the scenarios' tester for the same
profiles. It runs under either clock (virtual or real time) because it only
ever learns the time from its runtime: a step's start is the end of the
step before (a :class:`Wait` ends at the first received frame at or after its
start whose signal is in the band, or at its timeout), so everything after a
wait moves with it.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field

from canhil.codec import Network, Reception
from canhil.node import Node
from canhil.testing.profiles import Profile, constant
from canhil.testing.replay import Replay

NS = 1_000_000_000
REPLAY_TICK_S = 0.0005
"""How often the tester sends the replayed frames that are due (a frame goes out at most this late)."""


@dataclass(frozen=True)
class SetSignal:
    """From this step's start, ``message.signal`` follows ``profile`` (time since the start, s)."""

    message: str
    signal: str
    profile: Profile
    label: str


@dataclass(frozen=True)
class Run:
    """Let ``duration_ns`` pass."""

    duration_ns: int
    label: str


@dataclass(frozen=True)
class Band:
    """``lo <= value <= hi``."""

    lo: float
    hi: float

    def holds(self, value: float) -> bool:
        return self.lo <= value <= self.hi

    def describe(self) -> str:
        if self.lo == self.hi:
            return f"= {self.lo:g}"
        if self.lo == -math.inf:
            return f"<= {self.hi:g}"
        if self.hi == math.inf:
            return f">= {self.lo:g}"
        return f"in [{self.lo:g}, {self.hi:g}]"


@dataclass(frozen=True)
class Wait:
    """Until a frame of ``message`` (at or after the step's start) carries ``signal`` in ``band``;
    at most ``timeout_ns``."""

    message: str
    signal: str
    band: Band
    timeout_ns: int
    label: str


@dataclass(frozen=True)
class StartReplay:
    """Send the frames of ``replay`` from this step's start on (their recorded spacing)."""

    replay: Replay
    label: str


Step = SetSignal | Run | Wait | StartReplay


@dataclass
class Plan:
    """The steps of a test, in order."""

    steps: list[Step] = field(default_factory=list)

    @property
    def has_waits(self) -> bool:
        return any(isinstance(s, Wait) for s in self.steps)

    def static_end_ns(self, *, waits_take_timeout: bool = False) -> int | None:
        """The end of the plan when no wait decides it (``None`` if one does); with
        ``waits_take_timeout``, the latest end (every wait to its timeout)."""
        end = 0
        for s in self.steps:
            if isinstance(s, Run):
                end += s.duration_ns
            elif isinstance(s, Wait):
                if not waits_take_timeout:
                    return None
                end += s.timeout_ns
        return end

    def replayed(self) -> set[str]:
        return {m for s in self.steps if isinstance(s, StartReplay) for m in s.replay.messages}


class BenchTester(Node):
    """The ``TESTER`` node of a bench: plays a :class:`Plan`.

    Parameters
    ----------
    network
        The DBC network.
    plan
        The steps (complete before the run starts: the node declares its receptions from it).
    stimulus
        The messages sent at their DBC cycle and each signal's value before any step sets it.
    """

    def __init__(self, network: Network, plan: Plan, stimulus: Mapping[str, Mapping[str, float]]) -> None:
        super().__init__(network, "TESTER")
        self.plan = plan
        self.steps = list(plan.steps)
        self.ends_ns: list[int | None] = [None] * len(self.steps)
        """When each step ended (its mark); ``None`` until then."""
        self.timed_out: list[bool] = [False] * len(self.steps)
        self.done_ns: int | None = None
        """When the last step ended (the end of the test)."""
        self._index = 0
        self._cursor_ns = 0
        self._hit_ns: int | None = None
        self._channels: dict[tuple[str, str], list[tuple[int, float, Profile]]] = {}
        self._replays: list[tuple[int, Replay, list[int]]] = []
        replayed = plan.replayed()
        for message, defaults in stimulus.items():
            # the loop's stated signals first (in its order), then any other the DBC gives the message
            names = (*defaults, *(n for n in self.network[message].signal_names if n not in defaults))
            for signal in names:
                self._channels[(message, signal)] = [(0, 0.0, constant(defaults.get(signal, 0.0)))]
            if message not in replayed:
                self.transmit(message, self._producer(message, names))
        for step in self.steps:
            if isinstance(step, SetSignal) and (step.message, step.signal) not in self._channels:
                self._channels[(step.message, step.signal)] = [(0, 0.0, constant(0.0))]
                if step.message not in stimulus and step.message not in replayed:
                    names = tuple(self.network[step.message].signal_names)
                    for other in names:
                        self._channels.setdefault((step.message, other), [(0, 0.0, constant(0.0))])
                    self.transmit(step.message, self._producer(step.message, names))
        waited = sorted({s.message for s in self.steps if isinstance(s, Wait)})
        for message in waited:
            self.on(message, self._on_frame)
        if replayed:
            self.every(REPLAY_TICK_S, self._replay_tick, name="replay")

    # -- sequencing ---------------------------------------------------------------

    def advance(self, t_ns: int) -> None:
        """Play every step whose start has come by ``t_ns`` (a run's end is known ahead; a wait
        blocks until its frame or its timeout)."""
        steps = self.steps
        while self._index < len(steps):
            k = self._index
            step = steps[k]
            if isinstance(step, SetSignal):
                self._channels[(step.message, step.signal)].append(
                    (self._cursor_ns, self._cursor_ns / NS, step.profile))
            elif isinstance(step, StartReplay):
                self._replays.append((self._cursor_ns, step.replay, [0]))
            elif isinstance(step, Run):
                self._cursor_ns += step.duration_ns
            else:
                if self._hit_ns is not None:
                    self._cursor_ns = self._hit_ns
                    self._hit_ns = None
                elif t_ns >= self._cursor_ns + step.timeout_ns:
                    self._cursor_ns += step.timeout_ns
                    self.timed_out[k] = True
                else:
                    return
            self.ends_ns[k] = self._cursor_ns
            self._index += 1
        if self.done_ns is None:
            self.done_ns = self._cursor_ns

    def _pending_wait(self) -> Wait | None:
        if self._index < len(self.steps):
            step = self.steps[self._index]
            if isinstance(step, Wait):
                return step
        return None

    def _on_frame(self, t_ns: int, rx: Reception) -> None:
        self.advance(t_ns)
        wait = self._pending_wait()
        if wait is None or rx.error is not None or rx.message != wait.message or t_ns < self._cursor_ns:
            return
        if wait.band.holds(float(rx.values[wait.signal])):
            self._hit_ns = t_ns
            self.advance(t_ns)

    # -- sending ------------------------------------------------------------------

    def value(self, message: str, signal: str, t_ns: int) -> float:
        """The value ``message.signal`` has at ``t_ns`` (the latest profile started by then)."""
        segments = self._channels[(message, signal)]
        for start_ns, start_s, profile in reversed(segments):
            if start_ns <= t_ns:
                return profile(t_ns * 1e-9 - start_s)
        return segments[0][2](t_ns * 1e-9)

    def _producer(self, message: str, signals: tuple[str, ...]) -> Callable[[int], dict[str, float]]:
        def produce(t_ns: int) -> dict[str, float]:
            self.advance(t_ns)
            return {s: self.value(message, s, t_ns) for s in signals}

        return produce

    def _replay_tick(self, t_ns: int) -> None:
        self.advance(t_ns)
        for start_ns, replay, pos in self._replays:
            frames = replay.frames
            k = pos[0]
            while k < len(frames) and start_ns + frames[k].offset_ns <= t_ns:
                frame = frames[k]
                values = dict(frame.values)
                since = (t_ns - start_ns) * 1e-9
                for (message, signal), override in replay.overrides.items():
                    if message == frame.message:
                        values[signal] = override(since) if callable(override) else float(override)
                self.send(frame.message, values)
                k += 1
            pos[0] = k
