"""Screenshots of the monitor's pages for the README, in headless Chromium (Debian's chromium and
chromium-driver): the monitor on a live ETC loop (`canhil plant etc` + `canhil ecu etc` + a tester
stepping the setpoint, on udp_multicast), the monitor replaying a traction log, the run report's
interactive plots and a campaign's progress page.

    python -m tools.monitor_screenshots [--out docs/img]
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path
from typing import Any

from canhil.monitor.core import MonitorCore
from canhil.monitor.sources import LogSource
from canhil.monitor.testing import headless_chromium, server_thread, wait_for

ROOT = Path(__file__).resolve().parents[1]


def _run(args: list[str], **kw: Any) -> subprocess.CompletedProcess[str]:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    return subprocess.run([sys.executable, "-m", "canhil", *args], text=True, capture_output=True, env=env,
                          cwd=ROOT, check=False, **kw)  # a failing scenario still has its logs


def live_etc(driver: Any, out: Path, tmp: Path, scale: float = 8.0) -> None:
    """`canhil run etc_tracking --realtime --monitor`: plant, ECU and tester as three processes on
    udp_multicast (slow motion x8, so a busy machine holds the 1 ms loop); the shot near the run's end."""
    from hil_tests.etc_scenarios import TRACK_DURATION_S

    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "canhil", "run", "etc_tracking", "--realtime", "--time-scale",
                             f"{scale:g}", "--controller", "smc", "--monitor", "print", "--out", str(tmp / "rt")],
                            env=env, cwd=ROOT, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stderr is not None
        line = wait_for(proc.stderr.readline, 120, what="the monitor's URL")
        driver.get(line.split(" on ")[1].split()[0])
        driver.execute_script("document.getElementById('window').value = '0';"
                              "document.getElementById('window').dispatchEvent(new Event('change'));")
        wait_for(lambda: driver.execute_script(
            "const s = window.canhilMonitor.store['ETC_Sensor.ThrottlePosition'];"
            "return s && s.t.length > 10 && "
            f"s.t[s.t.length - 1] - s.t[0] > {0.9 * TRACK_DURATION_S:.2f}"), 300, 0.2, "90 % of the run")
        time.sleep(0.3)
        driver.save_screenshot(str(out / "monitor_live_etc.png"))
    finally:
        proc.wait(600)


def replay(db: Any, driver: Any, log: Path, out: Path, name: str) -> None:
    with server_thread(MonitorCore(db), LogSource(log, speed=0.5), f"canhil monitor: {log.parent.name} log") as server:
        driver.get(server.url)
        wait_for(lambda: driver.execute_script("return window.canhilMonitor.source && "
                                               "window.canhilMonitor.source.ended"), 120, 0.5, "the replay's end")
        driver.execute_script("document.getElementById('window').value = '0';"
                              "document.getElementById('window').dispatchEvent(new Event('change'));")
        time.sleep(2.0)
        driver.save_screenshot(str(out / name))


def campaign(driver: Any, out: Path, tmp: Path) -> None:
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "canhil", "campaign", "etc_step", "etc_tracking", "-n", "8",
                             "--jobs", "2", "--monitor", "print", "--out", str(tmp / "campaign")], env=env, cwd=ROOT,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        assert proc.stderr is not None
        line = wait_for(proc.stderr.readline, 120, what="the campaign monitor's URL")
        url = line.split(" on ")[1].strip()
        driver.get(url)
        wait_for(lambda: (s := driver.execute_script("return window.canhilCampaign.state")) and s["done"] >= 10,
                 600, 0.5, "ten runs")
        time.sleep(1.5)
        driver.save_screenshot(str(out / "campaign_monitor.png"))
    finally:
        proc.wait(900)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=ROOT / "docs" / "img")
    args = parser.parse_args()
    from tools.decode import load_dbc

    args.out.mkdir(parents=True, exist_ok=True)
    db = load_dbc(None)
    with tempfile.TemporaryDirectory(prefix="canhil-shots-") as tmp_name:
        tmp = Path(tmp_name)
        _run(["run", "etc_step", "traction_mu_jump", "--out", str(tmp / "run")], timeout=900)
        driver = headless_chromium(1400, 1280)
        try:
            live_etc(driver, args.out, tmp)
            replay(db, driver, tmp / "run" / "traction_mu_jump" / "log.blf", args.out, "monitor_traction.png")
            driver.set_window_size(1300, 1500)
            driver.get((tmp / "run" / "index.html").as_uri())
            wait_for(lambda: driver.execute_script("return window.canhilPlotsDrawn") >= 4, 60, what="the plots")
            driver.execute_script("document.getElementById('etc_step').scrollIntoView()")
            time.sleep(1.0)
            driver.save_screenshot(str(args.out / "report_index.png"))
            driver.set_window_size(1300, 1000)
            campaign(driver, args.out, tmp)
        finally:
            driver.quit()
    for name in ("monitor_live_etc.png", "monitor_traction.png", "report_index.png", "campaign_monitor.png"):
        print(args.out / name)


if __name__ == "__main__":
    main()
