"""Helpers for the monitor's tests, benchmark and screenshots: a server in a thread, a log of a known
traffic pattern, a headless Chromium."""

from __future__ import annotations

import shutil
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from canhil.monitor.server import serve_in_thread as server_thread  # noqa: F401 - the tests' name

CHROMIUM = ("chromium", "chromium-browser", "google-chrome")
CHROMEDRIVER = ("chromedriver",)


def wait_for(condition: Callable[[], Any], timeout: float = 60.0, interval: float = 0.1,
             what: str = "condition") -> Any:
    """Poll ``condition`` until it returns something true; its value. ``AssertionError`` after ``timeout``."""
    end = time.monotonic() + timeout
    while True:
        value = condition()
        if value:
            return value
        if time.monotonic() > end:
            raise AssertionError(f"timed out after {timeout:g} s waiting for {what}")
        time.sleep(interval)


def write_pattern_log(path: Path, seconds: float = 2.0, t0: float = 1767225600.0) -> dict[str, Any]:
    """A candump log of a known pattern: ``Driver_Cmd`` every 10 ms (the setpoint ramping 10 to 60 deg),
    ``ECU_Status`` every 100 ms (INIT, then CLOSED_LOOP, FALLBACK with FaultCrc in the last quarter) and one
    ReadDTCInformation exchange on the diagnostic ids. Exact timestamps: the table's periods are exact.
    Returns the pattern (counts, periods)."""
    from canhil.codec import default_network

    net = default_network()
    drv, status = net["Driver_Cmd"], net["ECU_Status"]
    lines = []
    n_drv = round(seconds / 0.010)
    n_status = round(seconds / 0.100)
    events: list[tuple[float, str]] = []
    for k in range(n_drv):
        t = k * 0.010
        data = drv.encode({"ThrottleSetpoint": 10.0 + 50.0 * k / n_drv, "PedalPosition": 20.0}, k)
        events.append((t, f"200#{data.hex().upper()}"))
    for k in range(n_status):
        t = k * 0.100 + 0.005
        frac = k / n_status
        mode = "INIT" if frac < 0.1 else ("CLOSED_LOOP" if frac < 0.75 else "FALLBACK")
        data = status.encode({"Mode": mode, "FaultTimeout": 0, "FaultCrc": int(mode == "FALLBACK"),
                              "FaultCounter": 0, "FaultPlausibility": 0, "Controller": "SMC",
                              "LoopOverruns": 0, "ControlOutput": 0.0, "Setpoint": 10.0}, k)
        events.append((t, f"300#{data.hex().upper()}"))
    # ReadDTCInformation reportDTCByStatusMask: request, and a response with one DTC (0x012345, status 0x09)
    events.append((seconds * 0.8, "7E0#0319020900000000"))
    events.append((seconds * 0.8 + 0.002, "7E8#075902FF01234509"))
    events.sort()
    for t, frame in events:
        lines.append(f"({t0 + t:.6f}) can0 {frame}")
    path.write_text("\n".join(lines) + "\n")
    return {"Driver_Cmd": {"count": n_drv, "period_ms": 10.0},
            "ECU_Status": {"count": n_status, "period_ms": 100.0}, "seconds": seconds}


def chromium_paths() -> tuple[str, str] | None:
    """``(browser, driver)`` executables, or ``None`` when either is missing."""
    browser = next((p for p in map(shutil.which, CHROMIUM) if p), None)
    driver = next((p for p in map(shutil.which, CHROMEDRIVER) if p), None)
    return (browser, driver) if browser and driver else None


def headless_chromium(width: int = 1400, height: int = 1000) -> Any:
    """A Selenium driver of a headless Chromium that records the console (``driver.get_log("browser")``)."""
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service

    paths = chromium_paths()
    if paths is None:
        raise RuntimeError("chromium or chromedriver is not installed")
    options = Options()
    for arg in ("--headless=new", "--no-sandbox", "--disable-gpu", "--disable-dev-shm-usage",
                f"--window-size={width},{height}", "--disable-extensions", "--no-first-run"):
        options.add_argument(arg)
    options.binary_location = paths[0]
    options.set_capability("goog:loggingPrefs", {"browser": "ALL"})
    return webdriver.Chrome(options=options, service=Service(paths[1]))


def console_errors(driver: Any) -> list[str]:
    """The console messages of level SEVERE since the last call."""
    return [str(e.get("message")) for e in driver.get_log("browser") if e.get("level") == "SEVERE"]
