"""Real-time task lateness on ``udp_multicast`` across two processes.

canhil's real-time runtime (absolute deadlines, measured lateness per
activation) sends a 1 ms and a 10 ms message from one process; a second
process receives and measures the arrival periods. The baselines, in the
same run and measured by the same receiver: python-can's own
``Bus.send_periodic`` for the same two messages, and a bare busy-wait loop
(``BARE``: spins on the monotonic clock to absolute 1 ms and 10 ms deadlines
and sends, nothing else; its own lateness is measured too), the best a
Python process can do on this machine at this moment. The load average at the
start is printed: the figures of a shared machine depend on it.

    python bench/bench_realtime.py [--seconds 10]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

BASELINE = r"""
import sys, time, can, resource
from canhil.codec import Network
net = Network()
bus = can.Bus(interface="udp_multicast", channel=sys.argv[1], port=int(sys.argv[3]))
tasks = []
for name, period in (("ETC_Cmd", 0.001), ("Spark_Cmd", 0.01)):
    codec = net[name]
    values = {f.name: ((f.minimum or 0) + (f.maximum or 0)) / 2 for f in codec.signal_fields}
    msg = can.Message(arbitration_id=codec.frame_id, data=codec.encode(values, 0), is_extended_id=False)
    tasks.append(bus.send_periodic(msg, period))
c0 = time.process_time()
time.sleep(float(sys.argv[2]))
cpu = time.process_time() - c0
for t in tasks:
    t.stop()
bus.shutdown()
print('{"cpu_s": %f, "wall_s": %f}' % (cpu, float(sys.argv[2])))
"""


BARE = r"""
import sys, time, json, can
import numpy as np
from canhil.codec import Network
net = Network()
bus = can.Bus(interface="udp_multicast", channel=sys.argv[1], port=int(sys.argv[3]))
msgs = []
for name, period in (("ETC_Cmd", 1_000_000), ("Spark_Cmd", 10_000_000)):
    codec = net[name]
    values = {f.name: ((f.minimum or 0) + (f.maximum or 0)) / 2 for f in codec.signal_fields}
    msgs.append((can.Message(arbitration_id=codec.frame_id, data=codec.encode(values, 0), is_extended_id=False),
                 period))
seconds = float(sys.argv[2])
late = []
c0 = time.process_time()
t0 = time.monotonic_ns()
due = [t0, t0]
end = t0 + int(seconds * 1e9)
while True:
    i = 0 if due[0] <= due[1] else 1
    if due[i] >= end:
        break
    while (now := time.monotonic_ns()) < due[i]:
        pass
    bus.send(msgs[i][0])
    if i == 0:
        late.append(now - due[i])
    due[i] += msgs[i][1]
cpu = time.process_time() - c0
bus.shutdown()
a = np.array(late) / 1000.0
print(json.dumps({"cpu_s": cpu, "wall_s": seconds, "lateness_p50_us": float(np.percentile(a, 50)),
                  "lateness_p99_us": float(np.percentile(a, 99)), "lateness_max_us": float(a.max())}))
"""


PORT = 42500 + os.getpid() % 20000
"""This run's own UDP port: Linux hands a multicast datagram to every socket bound to its port, whatever
group it joined, so another run on python-can's default port would add its frames to these."""


def _receiver(group: str, seconds: float) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "canhil.probe", "receive", "--message", "ETC_Cmd", "--message", "Spark_Cmd",
         "--duration", str(seconds), "--interface", "udp_multicast", "--channel", group,
         "--bus-option", f"port={PORT}"],
        stdout=subprocess.PIPE, text=True)


def run_canhil(group: str, seconds: float, spin_us: float, priority: int | None) -> dict:
    rx = _receiver(group, seconds + 3)
    time.sleep(1.5)
    tx = subprocess.run(
        [sys.executable, "-m", "canhil.probe", "send", "--message", "ETC_Cmd", "--message", "Spark_Cmd",
         "--duration", str(seconds), "--interface", "udp_multicast", "--channel", group,
         "--bus-option", f"port={PORT}", "--spin-us", str(spin_us),
         *(["--rt-priority", str(priority)] if priority else [])],
        capture_output=True, text=True, check=True)
    out, _ = rx.communicate(timeout=seconds + 30)
    return {"sender": json.loads(tx.stdout), "receiver": json.loads(out)}


def run_baseline(group: str, seconds: float) -> dict:
    rx = _receiver(group, seconds + 3)
    time.sleep(1.5)
    tx = subprocess.run([sys.executable, "-c", BASELINE, group, str(seconds), str(PORT)],
                        capture_output=True, text=True, check=True)
    out, _ = rx.communicate(timeout=seconds + 30)
    return {"sender": json.loads(tx.stdout), "receiver": json.loads(out)}


def run_bare(group: str, seconds: float) -> dict:
    rx = _receiver(group, seconds + 3)
    time.sleep(1.5)
    tx = subprocess.run([sys.executable, "-c", BARE, group, str(seconds), str(PORT)], capture_output=True, text=True,
                        check=True)
    out, _ = rx.communicate(timeout=seconds + 30)
    return {"sender": json.loads(tx.stdout), "receiver": json.loads(out)}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--spin-us", type=float, default=0.0)
    parser.add_argument("--rt-priority", type=int, default=None)
    args = parser.parse_args()
    group = f"239.74.170.{os.getpid() % 200 + 20}"
    load0 = os.getloadavg()[0]
    ours = run_canhil(group, args.seconds, args.spin_us, args.rt_priority)
    base = run_baseline(group, args.seconds)
    bare = run_bare(group, args.seconds)
    print(json.dumps({"canhil": ours, "send_periodic": base, "bare_busy_wait": bare}, indent=1), file=sys.stderr)
    print(f"load average at the start: {load0:.2f} ({os.cpu_count()} CPUs)\n")
    print("| sender | message | frames | period mean (us) | dev p50 (us) | dev p99 (us) | dev max (us) | sender CPU |")
    print("|---|---|---|---|---|---|---|---|")
    for label, res in (("canhil runtime", ours), ("python-can send_periodic", base), ("bare busy-wait loop", bare)):
        cpu = res["sender"]["cpu_s"] / res["sender"]["wall_s"] * 100
        for msg, s in res["receiver"]["arrivals"].items():
            print(f"| {label} | {msg} | {s['frames']:.0f} | {s['period_mean_us']:.1f} | {s['dev_p50_us']:.1f} | "
                  f"{s['dev_p99_us']:.1f} | {s['dev_max_us']:.1f} | {cpu:.0f} % |")
    print()
    print("canhil task lateness (sender side, from its own deadlines):")
    print("| task | activations | p50 (us) | p99 (us) | max (us) | overruns |")
    print("|---|---|---|---|---|---|")
    for t in ours["sender"]["lateness"]:
        print(f"| {t['task']} | {t['count']} | {t['p50_us']:.1f} | {t['p99_us']:.1f} | {t['max_us']:.1f} | "
              f"{t['overruns']} |")
    b = bare["sender"]
    print(f"| bare busy-wait loop ETC_Cmd | {round(args.seconds * 1000)} | {b['lateness_p50_us']:.1f} | "
          f"{b['lateness_p99_us']:.1f} | {b['lateness_max_us']:.1f} | - |")
    rcpu = ours["receiver"]["cpu_s"] / ours["receiver"]["wall_s"] * 100
    print(f"\nreceiver process CPU: {rcpu:.0f} %")


if __name__ == "__main__":
    main()
