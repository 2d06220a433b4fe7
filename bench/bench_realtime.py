"""Real-time task lateness on ``udp_multicast`` across two processes.

canhil's real-time runtime (absolute deadlines, measured lateness per
activation) sends a 1 ms and a 10 ms message from one process; a second
process receives and measures the arrival periods. The baseline is
python-can's own ``Bus.send_periodic`` for the same two messages on the same
bus, in the same run, measured by the same receiver.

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
bus = can.Bus(interface="udp_multicast", channel=sys.argv[1])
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


def _receiver(group: str, seconds: float) -> subprocess.Popen[str]:
    return subprocess.Popen(
        [sys.executable, "-m", "canhil.probe", "receive", "--message", "ETC_Cmd", "--message", "Spark_Cmd",
         "--duration", str(seconds), "--interface", "udp_multicast", "--channel", group],
        stdout=subprocess.PIPE, text=True)


def run_canhil(group: str, seconds: float, spin_us: float, priority: int | None) -> dict:
    rx = _receiver(group, seconds + 3)
    time.sleep(1.5)
    tx = subprocess.run(
        [sys.executable, "-m", "canhil.probe", "send", "--message", "ETC_Cmd", "--message", "Spark_Cmd",
         "--duration", str(seconds), "--interface", "udp_multicast", "--channel", group,
         "--spin-us", str(spin_us), *(["--rt-priority", str(priority)] if priority else [])],
        capture_output=True, text=True, check=True)
    out, _ = rx.communicate(timeout=seconds + 30)
    return {"sender": json.loads(tx.stdout), "receiver": json.loads(out)}


def run_baseline(group: str, seconds: float) -> dict:
    rx = _receiver(group, seconds + 3)
    time.sleep(1.5)
    tx = subprocess.run([sys.executable, "-c", BASELINE, group, str(seconds)],
                        capture_output=True, text=True, check=True)
    out, _ = rx.communicate(timeout=seconds + 30)
    return {"sender": json.loads(tx.stdout), "receiver": json.loads(out)}


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=10.0)
    parser.add_argument("--spin-us", type=float, default=0.0)
    parser.add_argument("--rt-priority", type=int, default=None)
    args = parser.parse_args()
    group = f"239.74.170.{os.getpid() % 200 + 20}"
    ours = run_canhil(group, args.seconds, args.spin_us, args.rt_priority)
    base = run_baseline(group, args.seconds)
    print(json.dumps({"canhil": ours, "send_periodic": base}, indent=1), file=sys.stderr)
    print("| sender | message | frames | period mean (us) | dev p50 (us) | dev p99 (us) | dev max (us) | sender CPU |")
    print("|---|---|---|---|---|---|---|---|")
    for label, res in (("canhil runtime", ours), ("python-can send_periodic", base)):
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
    rcpu = ours["receiver"]["cpu_s"] / ours["receiver"]["wall_s"] * 100
    print(f"\nreceiver process CPU: {rcpu:.0f} %")


if __name__ == "__main__":
    main()
