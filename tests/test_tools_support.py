"""Shared helpers of the log-tool tests: canhil-network logs made by the real runtime or the codec.

(No tests here; the other ``test_tools_*`` modules import it.)
"""

from __future__ import annotations

import math
from collections.abc import Iterable
from pathlib import Path

import can
import numpy as np

from canhil.buslog import VIRTUAL_EPOCH, open_writer
from canhil.codec import Network
from canhil.faults import FaultPlan
from canhil.node import Node
from canhil.virtual import VirtualRuntime


def _values(codec, t_ns: int) -> dict[str, float]:
    """Smooth in-range values of every application signal at time ``t_ns``."""
    out = {}
    t = t_ns * 1e-9
    for k, f in enumerate(codec.signal_fields):
        lo = f.minimum if f.minimum is not None else 0.0
        hi = f.maximum if f.maximum is not None else 1.0
        out[f.name] = lo + (hi - lo) * 0.5 * (1.0 + math.sin(2.0 * math.pi * (0.7 + 0.1 * k) * t + k))
    return out


class Sender(Node):
    """Transmits every message its DBC node sends, with smooth values.

    ``repeat`` maps a message name to the times (ns) at which that message
    is sent with the previous frame's counter again (a repeated-counter fault).
    """

    def __init__(self, network: Network, name: str, repeat: dict[str, set[int]] | None = None) -> None:
        super().__init__(network, name)
        self.repeat = repeat or {}
        for codec in network.sent_by(name):
            if codec.cycle_time_ns is not None:  # the diagnostic messages are sent on request only
                self.transmit(codec.name, self._producer(codec))

    def _producer(self, codec):
        times = self.repeat.get(codec.name, set())

        def produce(t_ns: int) -> dict[str, float]:
            if t_ns in times:
                # the alive counter does not advance: this frame repeats the last one's
                self._counters[codec.name] = (self._counters.get(codec.name, 0) - 1) % 16
            return _values(codec, t_ns)

        return produce


def run_canhil(path: Path | str, duration_s: float, faults: FaultPlan | None = None,
               repeat: dict[str, set[int]] | None = None, seed: int = 0) -> VirtualRuntime:
    """Run the three canhil nodes on the virtual bus and log every frame to ``path``."""
    net = Network()
    nodes = [Sender(net, name, repeat) for name in ("ECU", "PLANT", "TESTER")]
    rt = VirtualRuntime(nodes, faults=faults, seed=seed, log=path)
    rt.run(duration_s)
    rt.close()
    return rt


def synthetic_messages(n: int, seed: int = 0, extras: bool = False) -> list[can.Message]:
    """``n`` frames of the canhil network encoded with the codec (random in-range values).

    With ``extras``, a few unknown ids, error and remote frames are mixed in.
    """
    net = Network()
    rng = np.random.default_rng(seed)
    codecs = [c for c in net.messages.values() if c.protected]  # not the on-request diagnostic frames
    out = []
    for i in range(n):
        codec = codecs[i % len(codecs)]
        values = {f.name: float(rng.uniform(f.minimum or 0.0, f.maximum or 1.0))
                  for f in codec.signal_fields}
        data = codec.encode(values, i % 16, clamp=True)
        t = VIRTUAL_EPOCH + i * 1e-4 + int(rng.integers(0, 1000)) * 1e-9
        out.append(can.Message(timestamp=t, arbitration_id=codec.frame_id, is_extended_id=False,
                               data=data, dlc=len(data), channel=0))
        if extras and i % 97 == 5:
            out.append(can.Message(timestamp=t + 2e-5, arbitration_id=0x7FF, is_extended_id=False,
                                   data=bytes(8), dlc=8, channel=0))
        if extras and i % 211 == 7:
            out.append(can.Message(timestamp=t + 3e-5, arbitration_id=0x100, is_remote_frame=True,
                                   is_extended_id=False, dlc=8, channel=0))
    return out


def write_log(path: Path | str, messages: Iterable[can.Message]) -> Path:
    """Write ``messages`` with python-can's writer for ``path``'s suffix."""
    writer = open_writer(path)
    for m in messages:
        writer.on_message_received(m)
    writer.stop()
    return Path(path)
