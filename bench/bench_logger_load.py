"""A logger at 100 % of a 500 kbit/s bus: frames lost, counted by sequence number.

One process sends 4,500 numbered 8-byte frames per second (``canhil.loadtest
send``: about 100 % of a 500 kbit/s bus) for ``--seconds``; another logs the
bus to BLF with the real-time runtime (``canhil.loadtest log``: its receive
path, a 4 MiB socket receive buffer, the log flushed every 0.1 s); the log is
read back and every sequence number accounted for.

    python bench/bench_logger_load.py [--seconds 60] [--rate 4500] [--interface udp_multicast]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--rate", type=float, default=4500.0)
    parser.add_argument("--interface", default="udp_multicast")
    parser.add_argument("--channel", default=None)
    args = parser.parse_args()
    channel = args.channel or (f"239.74.171.{os.getpid() % 200 + 20}" if args.interface == "udp_multicast"
                               else "vcan0")
    bus = ["--interface", args.interface, "--channel", channel]
    if args.interface == "udp_multicast":
        bus += ["--bus-option", f"port={42000 + os.getpid() % 20000}"]
    from canhil.loadtest import count

    with tempfile.TemporaryDirectory(prefix="bench-logger-") as tmp:
        path = Path(tmp) / "load.blf"
        logger = subprocess.Popen([sys.executable, "-m", "canhil.loadtest", "log", "--out", str(path), *bus],
                                  stdout=subprocess.PIPE, text=True)
        assert logger.stdout is not None
        assert logger.stdout.readline().strip() == "READY"
        load0 = os.getloadavg()[0]
        sender = subprocess.run([sys.executable, "-m", "canhil.loadtest", "send", "--rate", str(args.rate),
                                 "--seconds", str(args.seconds), "--run-id", "1", *bus],
                                capture_output=True, text=True, check=True)
        time.sleep(1.0)
        logger.send_signal(signal.SIGINT)
        out, _ = logger.communicate(timeout=120)
        sent, logged = json.loads(sender.stdout), json.loads(out)
        got = count(path, run_id=1)
        size = path.stat().st_size
    lost = sent["sent"] - got["frames"] + got["duplicates"]
    print(json.dumps({"sent": sent, "logger": logged, "log": got, "log_bytes": size}, indent=1), file=sys.stderr)
    print("| bus | rate (frames/s) | seconds | sent | logged | missing | lost | logger CPU | sender CPU "
          "| load avg |")
    print("|---|---|---|---|---|---|---|---|---|---|")
    print(f"| {args.interface} | {sent['rate']:.0f} | {sent['seconds']:.1f} | {sent['sent']} | {got['frames']} | "
          f"{got['missing']} | {lost} | {100 * logged['cpu_s'] / logged['wall_s']:.0f} % | "
          f"{100 * sent['cpu_s'] / sent['seconds']:.0f} % | {load0:.1f} |")


if __name__ == "__main__":
    main()
