"""Virtual bus throughput: canhil's scheduler vs python-can's ``virtual`` interface.

canhil moves frames through its discrete-event scheduler with exact stuffed
lengths, arbitration among three nodes' transmit queues and delivery of every
frame to the two other nodes at its end of frame. The baseline moves the same
frames between three python-can ``virtual`` buses on one channel (send on one,
``recv`` on the two others), with no timing at all.

    python bench/bench_bus.py [--frames 300000]
"""

from __future__ import annotations

import argparse
import json
import random
import time

import can

from canhil.codec import Network
from canhil.node import Frame, Node
from canhil.virtual import VirtualRuntime


def _frames(network: Network, n: int, seed: int = 1) -> list[list[Frame]]:
    rng = random.Random(seed)
    names = [("ECU", "ETC_Cmd"), ("PLANT", "ETC_Sensor"), ("TESTER", "Driver_Cmd")]
    per_node: list[list[Frame]] = [[], [], []]
    for k in range(n):
        node, name = names[k % 3]
        codec = network[name]
        values = {f.name: rng.uniform(f.minimum or 0.0, f.maximum or 1.0) for f in codec.signal_fields}
        per_node[k % 3].append(Frame(codec.frame_id, codec.encode(values, k // 3), sender=node))
    return per_node


class Replayer(Node):
    """Sends its pre-encoded frames, one per 1 ms task."""

    def __init__(self, network: Network, name: str, frames: list[Frame], check: bool) -> None:
        super().__init__(network, name)
        self.frames = frames
        self.k = 0
        self.got = 0
        self.every(0.001, self._send)
        if check:
            for msg in ("ETC_Cmd", "ETC_Sensor", "Driver_Cmd"):
                if network[msg].senders[0] != name:
                    self.on(msg)
        else:
            self.on_any(self._count)

    def _count(self, t_ns: int, frame: Frame) -> None:
        self.got += 1

    def _send(self, t_ns: int) -> None:
        if self.k < len(self.frames):
            assert self._port is not None
            self._port.send(self.frames[self.k])
            self.k += 1


def bench_canhil(network: Network, per_node: list[list[Frame]], check: bool) -> tuple[float, int]:
    names = ["ECU", "PLANT", "TESTER"]
    nodes = [Replayer(network, names[i], per_node[i], check) for i in range(3)]
    rt = VirtualRuntime(nodes)
    seconds = len(per_node[0]) / 1000 + 0.01
    t0 = time.perf_counter()
    rt.run(seconds)
    dt = time.perf_counter() - t0
    return rt.bus.stats.frames / dt, rt.bus.stats.frames


def bench_python_can(per_node: list[list[Frame]]) -> tuple[float, int]:
    buses = [can.Bus(interface="virtual", channel="bench", receive_own_messages=False) for _ in range(3)]
    msgs = [[can.Message(arbitration_id=f.arbitration_id, data=f.data, is_extended_id=False)
             for f in frames] for frames in per_node]
    moved = 0
    t0 = time.perf_counter()
    for k in range(len(msgs[0])):
        for i in range(3):
            buses[i].send(msgs[i][k])
            for j in range(3):
                if j != i:
                    if buses[j].recv(0) is not None:
                        moved += 1
            # one frame is "moved" when both other buses got it
    dt = time.perf_counter() - t0
    for b in buses:
        b.shutdown()
    frames = moved // 2
    return frames / dt, frames


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--frames", type=int, default=300_000)
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    network = Network()
    per_node = _frames(network, args.frames)
    base, n_base = bench_python_can(per_node)
    ours, n_ours = bench_canhil(network, per_node, check=False)
    ours_e2e, _ = bench_canhil(network, per_node, check=True)
    result = {
        "frames": n_ours, "python_can_virtual_fps": base, "canhil_fps": ours,
        "canhil_e2e_fps": ours_e2e, "ratio": ours / base, "ratio_e2e": ours_e2e / base,
    }
    if args.json:
        print(json.dumps(result))
        return
    print(f"frames moved: canhil {n_ours}, python-can {n_base}")
    print(f"python-can virtual, 3 buses (baseline): {base:10.0f} frames/s")
    print(f"canhil virtual bus, 3 nodes           : {ours:10.0f} frames/s  ({ours / base:.2f}x)")
    print(f"canhil + E2E check at both receivers  : {ours_e2e:10.0f} frames/s  ({ours_e2e / base:.2f}x)")


if __name__ == "__main__":
    main()
