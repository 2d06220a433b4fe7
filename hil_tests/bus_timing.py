"""``bus_timing``: every message of the network at its DBC cycle, checked end to end.

A sanity scenario for the bench itself: plant, ECU and tester probes send all
their cyclic messages with E2E protection (the diagnostic messages, ISO-TP frames
sent on request, have no cycle and no E2E fields); the log must show each at its cycle time,
no counter or CRC errors, and the bus load the frame lengths add up to.
"""

from __future__ import annotations

from pathlib import Path

from canhil.frames import frame_length_bits
from canhil.node import Node
from canhil.probe import ProbeReceiver, ProbeSender
from canhil.runner.scenario import RunConfig, Scenario, Verdict, register
from hil_tests.logdata import load_log

DURATION_S = 2.0
REALTIME_VIOLATIONS_PCT = 5.0
"""Share of frames allowed to come later than 1.5 cycles in real time (virtual time: none)."""


def build(config: RunConfig) -> list[Node]:
    net = config.net()
    nodes: list[Node] = []
    for sender in ("ECU", "PLANT", "TESTER"):
        msgs = [m.name for m in net.sent_by(sender) if m.cycle_time_ns is not None]
        nodes.append(ProbeSender(net, msgs, node=sender))
    return [*nodes, ProbeReceiver(net, [], node="LOGGER")]


def judge(log_path: Path, config: RunConfig) -> tuple[list[Verdict], dict[str, float]]:
    net = config.net()
    log = load_log(log_path, net)
    cyclic = [c for c in net.messages.values() if c.cycle_time_ns is not None]
    violations = sum(log.cycle_violations(c.name) for c in cyclic)
    e2e = sum(m.crc_errors + m.counter_errors + m.dlc_errors for m in log.messages.values())
    missing = [c.name for c in cyclic if log[c.name].t.size == 0]
    # expected load: each message's frame length at its rate (mid-range payloads of the probes)
    expected_bits = 0.0
    for codec in cyclic:
        assert codec.cycle_time_ns is not None
        values = {f.name: ((f.minimum or 0.0) + (f.maximum or 0.0)) / 2 for f in codec.signal_fields}
        lengths = [frame_length_bits(codec.frame_id, codec.encode(values, c)) for c in range(16)]
        expected_bits += sum(lengths) / 16 * 1e9 / codec.cycle_time_ns
    expected_load = expected_bits / config.bitrate
    load = log.bus_load(config.bitrate)
    # real time: operating-system scheduling delays some frames, and a network
    # without bit timing (udp_multicast) has no bus load to speak of
    frames = max(log.frames, 1)
    verdicts = [
        Verdict("messages missing from the log", len(missing), "<=", 0),
        Verdict("cycle-time violations (> 1.5 cycle)", 100 * violations / frames, "<=",
                REALTIME_VIOLATIONS_PCT if config.realtime else 0.0, "%"),
        Verdict("counter/CRC/DLC errors", e2e, "<=", 0),
    ]
    if not config.realtime:
        verdicts.append(Verdict("bus load error vs arithmetic", abs(load - expected_load) * 100, "<=", 0.5, "%"))
    return verdicts, {"bus_load_pct": load * 100, "expected_load_pct": expected_load * 100,
                      "frames": float(log.frames)}


SCENARIO = register(Scenario(
    name="bus_timing",
    description="every DBC message at its cycle time with E2E: no cycle violations, no E2E errors, "
                "bus load equal to the sum of exact frame lengths",
    duration_s=DURATION_S,
    build=build,
    judge=judge,
    controllers=("probes",),
))
