"""Probe nodes: periodic senders and a receiver that measures arrival periods.

Used by the real-time tests and benchmarks, and handy on a real bus:
``python -m canhil.probe send --message ETC_Cmd --duration 5`` sends
``ETC_Cmd`` at its DBC cycle; ``python -m canhil.probe receive --message
ETC_Cmd`` prints the measured periods as JSON.
"""

from __future__ import annotations

import argparse
import json
import sys
from collections.abc import Callable, Sequence

import numpy as np

from canhil.codec import Network, Reception
from canhil.node import Node


def _constant(values: dict[str, float]) -> Callable[[int], dict[str, float]]:
    return lambda t_ns: values


class ProbeSender(Node):
    """Sends each message with mid-range values at its DBC cycle (or ``period_s``)."""

    def __init__(self, network: Network, messages: Sequence[str], node: str | None = None,
                 period_s: float | None = None) -> None:
        first = network[messages[0]]
        super().__init__(network, node or (first.senders[0] if first.senders else "TESTER"))
        for name in messages:
            codec = network[name]
            values = {f.name: ((f.minimum or 0.0) + (f.maximum or 0.0)) / 2 for f in codec.signal_fields}
            self.transmit(name, _constant(values), period_s=period_s)


class ProbeReceiver(Node):
    """Records the arrival time of every frame of the given messages."""

    def __init__(self, network: Network, messages: Sequence[str], node: str = "TESTER") -> None:
        super().__init__(network, node)
        self.arrivals: dict[str, list[int]] = {m: [] for m in messages}
        self.errors = 0
        for name in messages:
            self.on(name, self._got)

    def _got(self, t_ns: int, rx: Reception) -> None:
        self.arrivals[rx.message].append(t_ns)
        if not rx.ok:
            self.errors += 1

    def periods_us(self, message: str) -> np.ndarray:
        t = np.asarray(self.arrivals[message], dtype=np.int64)
        return np.diff(t) / 1000.0

    def summary(self) -> dict[str, dict[str, float]]:
        out: dict[str, dict[str, float]] = {}
        for name in self.arrivals:
            p = self.periods_us(name)
            if p.size == 0:
                out[name] = {"frames": float(len(self.arrivals[name]))}
                continue
            cycle = self.network[name].cycle_time_ns
            nominal = cycle / 1000.0 if cycle else float(np.median(p))
            dev = np.abs(p - nominal)
            out[name] = {
                "frames": float(len(self.arrivals[name])),
                "period_mean_us": float(p.mean()),
                "dev_p50_us": float(np.percentile(dev, 50)),
                "dev_p99_us": float(np.percentile(dev, 99)),
                "dev_max_us": float(dev.max()),
            }
        return out


def main(argv: Sequence[str] | None = None) -> int:
    from canhil.cli.common import add_bus_arguments, add_realtime_arguments, bus_from_args, time_scale
    from canhil.realtime import RealtimeRuntime

    parser = argparse.ArgumentParser(prog="python -m canhil.probe")
    parser.add_argument("role", choices=["send", "receive"])
    parser.add_argument("--message", action="append", required=True)
    parser.add_argument("--period", type=float, default=None, help="override the DBC cycle (s)")
    parser.add_argument("--duration", type=float, default=2.0)
    add_bus_arguments(parser)
    add_realtime_arguments(parser)
    args = parser.parse_args(argv)
    network = Network()
    node: Node
    if args.role == "send":
        node = ProbeSender(network, args.message, period_s=args.period)
    else:
        node = ProbeReceiver(network, args.message)
    runtime = RealtimeRuntime([node], bus_from_args(args), spin_us=args.spin_us, priority=args.rt_priority,
                              time_scale=time_scale(args))
    try:
        runtime.run(args.duration)
    finally:
        runtime.close()
    report: dict[str, object] = {
        "role": args.role, "cpu_s": runtime.cpu_s, "wall_s": runtime.wall_s,
        "lateness": [s.as_dict() for s in runtime.lateness()], "warnings": runtime.warnings,
    }
    if isinstance(node, ProbeReceiver):
        report["arrivals"] = node.summary()
        report["errors"] = node.errors
    json.dump(report, sys.stdout)
    print()
    return 0


if __name__ == "__main__":
    sys.exit(main())
