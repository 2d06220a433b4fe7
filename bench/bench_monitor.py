"""The monitor at 100 % of a 500 kbit/s bus: CPU per wall second and memory, beside a bare receiver.

One process sends about 4,500 8-byte frames per second on ``udp_multicast`` (``send``: nine DBC messages
round-robin, 500 frames/s each, their E2E counters and CRCs right and their signals ramping, so the monitor
decodes every frame and its table would show any frame lost by the counter). Two processes listen to the
same traffic in the same run:

* the **baseline**, a bare python-can receiver (``baseline``: ``bus.recv()`` in a loop, counting frames);
* ``canhil monitor --interface udp_multicast`` with one websocket client connected (this script), so the
  page's push path (JSON at 5 Hz, the table at 1 Hz) runs too.

After a warm-up the script samples both processes' CPU time (user + system, ``psutil``) and RSS; the figure
is CPU seconds per wall second (1.0 = one core) over the measured window, and the RSS growth over it.

    python bench/bench_monitor.py [--seconds 60] [--rate 4500] [--warmup 5]
"""

from __future__ import annotations

import argparse
import asyncio
import json
import os
import signal
import subprocess
import sys
import threading
import time
import urllib.request
from pathlib import Path
from typing import Any

ROOT = Path(__file__).resolve().parents[1]
MESSAGES = ("ETC_Sensor", "ETC_Cmd", "Driver_Cmd", "ECU_Status", "ECU_Estimates", "Plant_Truth", "Spark_Cmd",
            "PTA_Sensor", "PTA_ValveCmd")
PER_MESSAGE = 1008
"""Frames per message in one cycle of the pattern (a multiple of 16: the counters stay in step)."""


def _bus(args: argparse.Namespace) -> Any:
    import can

    return can.Bus(interface="udp_multicast", channel=args.channel, port=args.port)


def pattern() -> list[Any]:
    """One cycle of the traffic: ``PER_MESSAGE`` frames of each message, interleaved, signals ramping."""
    import can

    from canhil.codec import default_network
    from tools.decode import load_dbc

    net, db = default_network(), load_dbc(None)
    frames = []
    for k in range(PER_MESSAGE):
        x = k / PER_MESSAGE
        for name in MESSAGES:
            codec = net[name]
            values: dict[str, float | str] = {}
            for f in db.get_message_by_name(name).signals:
                if f.name in ("CRC", "Counter"):
                    continue
                if f.choices:
                    values[f.name] = str(next(iter(f.choices.values())))
                else:
                    lo = f.minimum if f.minimum is not None else 0.0
                    hi = f.maximum if f.maximum is not None else 1.0
                    values[f.name] = lo + (hi - lo) * (0.25 + 0.5 * x)
            data = codec.encode(values, k, clamp=True)
            frames.append(can.Message(arbitration_id=codec.frame_id, data=data, is_extended_id=False))
    return frames


def send(args: argparse.Namespace) -> None:
    import can

    from canhil.realtime import is_backpressure, reduce_timer_slack

    reduce_timer_slack()
    frames = pattern()
    bus = _bus(args)
    sent = 0
    t0 = time.monotonic()
    end = t0 + args.seconds
    while time.monotonic() < end:
        due = int((time.monotonic() - t0) * args.rate) + 1
        while sent < due:
            try:
                bus.send(frames[sent % len(frames)])
            except can.CanError as exc:
                if is_backpressure(exc):
                    time.sleep(0.0002)
                    continue
                raise
            sent += 1
        time.sleep(max(min(t0 + (sent + 1) / args.rate - time.monotonic(), 0.001), 0.0))
    wall = time.monotonic() - t0
    bus.shutdown()
    print(json.dumps({"sent": sent, "seconds": wall, "rate": sent / wall}))


def baseline(args: argparse.Namespace) -> None:
    """A bare python-can receiver: ``recv`` and count, until SIGINT."""
    from canhil.realtime import enlarge_receive_buffer

    bus = _bus(args)
    enlarge_receive_buffer(bus)
    stop = threading.Event()
    signal.signal(signal.SIGINT, lambda *_: stop.set())
    frames = 0
    print("READY", flush=True)
    while not stop.is_set():
        if bus.recv(0.1) is not None:
            frames += 1
    bus.shutdown()
    print(json.dumps({"frames": frames}), flush=True)


def _sample(procs: dict[str, Any]) -> dict[str, tuple[float, float, int]]:
    out = {}
    for name, p in procs.items():
        cpu = p.cpu_times()
        out[name] = (time.monotonic(), cpu.user + cpu.system, p.memory_info().rss)
    return out


def _ws_client(url: str, stop: threading.Event, got: dict[str, int]) -> None:
    import aiohttp

    async def run() -> None:
        async with aiohttp.ClientSession() as session, session.ws_connect(url + "ws") as ws:
            while not stop.is_set():
                try:
                    msg = await ws.receive(timeout=1.0)
                except asyncio.TimeoutError:
                    continue
                if msg.type != aiohttp.WSMsgType.TEXT:
                    break
                got["messages"] = got.get("messages", 0) + 1
                got["bytes"] = got.get("bytes", 0) + len(msg.data)

    asyncio.run(run())


def measure(args: argparse.Namespace) -> None:
    import psutil

    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    bus = ["--interface", "udp_multicast", "--channel", args.channel, "--bus-option", f"port={args.port}"]
    me = [sys.executable, str(Path(__file__).resolve()), "--channel", args.channel, "--port", str(args.port)]
    monitor = subprocess.Popen([sys.executable, "-m", "canhil", "monitor", *bus, "--duration",
                                str(args.seconds + args.warmup + 60)], stdout=subprocess.PIPE, text=True, env=env,
                               cwd=ROOT)
    base = subprocess.Popen([*me, "baseline"], stdout=subprocess.PIPE, text=True, env=env)
    assert monitor.stdout is not None and base.stdout is not None
    url = monitor.stdout.readline().strip()
    assert base.stdout.readline().strip() == "READY"
    stop = threading.Event()
    got: dict[str, int] = {}
    client = threading.Thread(target=_ws_client, args=(url, stop, got), daemon=True)
    client.start()
    procs = {"monitor": psutil.Process(monitor.pid), "baseline": psutil.Process(base.pid)}
    load0 = os.getloadavg()[0]
    sender = subprocess.Popen([*me, "--seconds", str(args.seconds + args.warmup), "--rate", str(args.rate), "send"],
                              stdout=subprocess.PIPE, text=True, env=env)
    time.sleep(args.warmup)
    first = _sample(procs)
    peak = {k: v[2] for k, v in first.items()}
    series: list[tuple[float, float]] = []  # (seconds since warm-up, monitor RSS MB) every 10 s
    while sender.poll() is None:
        time.sleep(1.0)
        s = _sample(procs)
        for k, v in s.items():
            peak[k] = max(peak[k], v[2])
        last = s
        elapsed = s["monitor"][0] - first["monitor"][0]
        if not series or elapsed - series[-1][0] >= 10.0:
            series.append((elapsed, s["monitor"][2] / 2**20))
    out, _ = sender.communicate()
    if sender.returncode != 0:
        for p in (monitor, base):
            p.kill()
        sys.exit(f"the sender failed ({sender.returncode})")
    sent = json.loads(out)
    state: dict[str, Any] = {}
    for _ in range(60):  # until the monitor has taken what its queue held (two equal reads 0.5 s apart)
        time.sleep(0.5)
        with urllib.request.urlopen(url + "api/state", timeout=60) as r:
            now = json.loads(r.read())
        if state and now["table"]["monitor_frames"] == state["table"]["monitor_frames"]:
            break
        state = now
    stop.set()
    client.join(10)
    base.send_signal(signal.SIGINT)
    base_out, _ = base.communicate(timeout=60)
    monitor.send_signal(signal.SIGINT)
    monitor.wait(60)
    rows = {}
    for name in procs:
        (w0, c0, r0), (w1, c1, r1) = first[name], last[name]
        rows[name] = {"cpu_per_wall_s": (c1 - c0) / (w1 - w0), "rss0_mb": r0 / 2**20, "rss1_mb": r1 / 2**20,
                      "rss_growth_mb": (r1 - r0) / 2**20, "rss_peak_mb": peak[name] / 2**20, "window_s": w1 - w0}
    table = state["table"]
    lost = sum(m["lost_frames"] for m in table["messages"])
    crc = sum(m["crc_errors"] for m in table["messages"])
    report = {"sent": sent, "monitor": rows["monitor"], "baseline": rows["baseline"],
              "monitor_frames": table["monitor_frames"], "baseline_frames": json.loads(base_out)["frames"],
              "monitor_lost_by_counter": lost, "monitor_crc_errors": crc, "monitor_dropped": state["source"]["dropped"],
              "monitor_rss_series_mb": [(round(t), round(m, 1)) for t, m in series],
              "ws_messages": got.get("messages", 0), "ws_bytes": got.get("bytes", 0), "load_avg": load0,
              "bus_load_now": table["load_now"]}
    print(json.dumps(report, indent=1), file=sys.stderr)
    print("| process | frames received | CPU per wall second | RSS at warm-up | RSS growth | RSS peak |")
    print("|---|---|---|---|---|---|")
    for name, frames in (("bare python-can receiver (baseline)", report["baseline_frames"]),
                         ("canhil monitor + 1 websocket client", report["monitor_frames"])):
        r = rows["baseline" if name.startswith("bare") else "monitor"]
        print(f"| {name} | {frames} | {100 * r['cpu_per_wall_s']:.1f} % | {r['rss0_mb']:.1f} MB "
              f"| {r['rss_growth_mb']:+.1f} MB | {r['rss_peak_mb']:.1f} MB |")
    print(f"\nsent {sent['sent']} frames in {sent['seconds']:.1f} s ({sent['rate']:.0f} frames/s, bus load "
          f"{100 * (report['bus_load_now'] or 0):.0f} % by the monitor); measured over "
          f"{rows['monitor']['window_s']:.1f} s "
          f"after a {args.warmup:g} s warm-up; monitor: {lost} frames lost by the counter, {crc} CRC errors, "
          f"{report['monitor_dropped']} dropped; {report['ws_messages']} websocket messages "
          f"({report['ws_bytes'] / 1e3:.0f} kB); load average {load0:.1f}")
    print("monitor RSS (s after warm-up: MB): " + ", ".join(f"{t}: {m}" for t, m in report["monitor_rss_series_mb"]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("mode", nargs="?", default="measure", choices=("measure", "send", "baseline"))
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--warmup", type=float, default=5.0)
    parser.add_argument("--rate", type=float, default=4500.0)
    parser.add_argument("--channel", default=f"239.74.172.{os.getpid() % 200 + 20}")
    parser.add_argument("--port", type=int, default=43000 + os.getpid() % 20000)
    args = parser.parse_args()
    {"measure": measure, "send": send, "baseline": baseline}[args.mode](args)


if __name__ == "__main__":
    main()
