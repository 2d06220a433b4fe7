"""``canhil monitor``: ring buffers, the core on a known traffic pattern, the server's HTTP and websocket
data path, the CLI, and (where Debian's chromium and chromium-driver are installed) the page in a headless
Chromium: no console errors, values that change while frames arrive, the table's periods, the report's
plots."""

from __future__ import annotations

import asyncio
import json
import math
import os
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from canhil.monitor.core import DEFAULT_PANELS, MonitorCore, Ring, chunk_from_messages, decimate, parse_panels
from canhil.monitor.sources import BusSource, LogSource
from canhil.monitor.testing import (
    chromium_paths,
    console_errors,
    headless_chromium,
    server_thread,
    wait_for,
    write_pattern_log,
)

ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="module")
def db() -> Any:
    from tools.decode import load_dbc

    return load_dbc(None)


@pytest.fixture
def pattern(tmp_path: Path) -> tuple[Path, dict[str, Any]]:
    path = tmp_path / "pattern.log"
    return path, write_pattern_log(path, seconds=3.0)


def _get(url: str) -> Any:
    import urllib.request

    with urllib.request.urlopen(url, timeout=30) as response:
        return json.loads(response.read())


# --- pieces --------------------------------------------------------------------------


def test_ring_keeps_the_last_samples_in_order_across_wraps() -> None:
    ring = Ring(10)
    seen = 0
    for n in (3, 4, 5, 25, 1, 9):
        t = np.arange(ring.written, ring.written + n, dtype=float)
        ring.extend(t, 2 * t)
        t_all, v_all = ring.since(0)
        assert len(ring) == min(ring.written, 10)
        assert t_all.tolist() == list(range(max(ring.written - 10, 0), ring.written))
        assert (v_all == 2 * t_all).all()
        new_t, _ = ring.since(seen)
        assert new_t.tolist() == list(range(max(seen, ring.written - 10), ring.written))
        seen = ring.written
    assert ring.since(ring.written)[0].size == 0


def test_decimate_bounds_the_points_and_keeps_the_last() -> None:
    t = np.arange(0, 1.0, 0.001)
    v = np.sin(t)
    v[5] = math.nan
    dt, dv = decimate(t, v, 100.0)
    assert len(dt) <= 101
    assert dt[-1] == t[-1] and dv[-1] == v[-1]
    assert all(x is None or isinstance(x, float) for x in dv)
    # a batch within the rate passes through; two samples always do
    assert decimate(t[::20], v[::20], 100.0)[0] == t[::20].tolist()
    assert decimate(t[:2], v[:2], 100.0)[0] == t[:2].tolist()


def test_parse_panels_and_unknown_signal(db: Any) -> None:
    from canhil.errors import UserError

    assert parse_panels(None) == DEFAULT_PANELS
    panels = parse_panels("ETC_Sensor.ThrottlePosition+Driver_Cmd.ThrottleSetpoint,ETC_Cmd.MotorVoltage")
    assert [p[1] for p in panels] == [("ETC_Sensor.ThrottlePosition", "Driver_Cmd.ThrottleSetpoint"),
                                      ("ETC_Cmd.MotorVoltage",)]
    core = MonitorCore(db, parse_panels("ETC_Sensor.Throttle*"))
    assert set(core.specs) == {"ETC_Sensor.ThrottlePosition", "ETC_Sensor.ThrottleSensor2"}
    with pytest.raises(UserError, match="NoSuchSignal"):
        MonitorCore(db, parse_panels("ETC_Cmd.NoSuchSignal"))


def test_chunk_from_messages_matches_the_frames() -> None:
    import can

    msgs = [can.Message(timestamp=1.5, arbitration_id=0x100, data=b"\x01\x02\x03", is_extended_id=False),
            can.Message(timestamp=1.6, arbitration_id=0x1ABCDE, data=bytes(range(8)), is_extended_id=True),
            can.Message(timestamp=1.7, is_error_frame=True, is_extended_id=False)]
    chunk = chunk_from_messages(msgs)
    assert chunk.n == 3
    assert chunk.timestamp.tolist() == [1.5, 1.6, 1.7]
    assert chunk.arbitration_id.tolist()[:2] == [0x100, 0x1ABCDE]
    assert chunk.is_extended.tolist() == [False, True, False]
    assert chunk.is_error.tolist() == [False, False, True]
    assert chunk.payload(0) == b"\x01\x02\x03" and chunk.payload(1) == bytes(range(8))


def _feed_log(core: MonitorCore, path: Path, chunk_frames: int) -> None:
    from tools.problems import Problems
    from tools.readers import read_log

    for chunk in read_log(path, Problems(max_shown=0), chunk_frames=chunk_frames):
        core.add(chunk)


@pytest.mark.parametrize("chunk_frames", [7, 1 << 14])
def test_core_on_a_known_pattern(db: Any, pattern: tuple[Path, dict[str, Any]], chunk_frames: int) -> None:
    """Periods, counts, violations, the ECU state and its changes, the DTCs, the load: the same in small and
    large batches."""
    path, expect = pattern
    core = MonitorCore(db)
    _feed_log(core, path, chunk_frames)
    table = {m["message"]: m for m in core.table()["messages"]}
    for name in ("Driver_Cmd", "ECU_Status"):
        assert table[name]["count"] == expect[name]["count"]
        assert table[name]["period_mean_ms"] == pytest.approx(expect[name]["period_ms"], abs=1e-3)
        assert table[name]["jitter_ms"] == pytest.approx(0.0, abs=1e-3)
        assert table[name]["crc_errors"] == 0 and table[name]["lost_frames"] == 0
    # ECU_Status's DBC cycle is 10 ms: every 100 ms gap is a violation and a timeout
    assert table["ECU_Status"]["cycle_violations"] == expect["ECU_Status"]["count"] - 1
    assert table["Driver_Cmd"]["cycle_violations"] == 0
    assert table["Driver_Cmd"]["last"]["ThrottleSetpoint"] == pytest.approx(60.0, abs=0.5)
    ring = core.rings["Driver_Cmd.ThrottleSetpoint"]
    assert ring.written == expect["Driver_Cmd"]["count"]
    t, v = ring.since(0)
    assert t[0] == pytest.approx(0.0) and np.all(np.diff(v) >= 0) and v[-1] > v[0] + 40
    ecu = core.ecu_state()
    assert ecu["status"]["Mode"] == "FALLBACK" and ecu["status"]["FaultCrc"] == 1
    assert ecu["status"]["Controller"] == "SMC"
    assert [e["Mode"] for e in ecu["events"]] == ["INIT", "CLOSED_LOOP", "FALLBACK"]
    dtcs = ecu["diagnostics"]["dtcs"]
    assert dtcs is not None and "0x09" in dtcs["text"]
    # bus load: 0.1 s bins of 10 Driver_Cmd frames (+1 ECU_Status), about 111 bits each at 500 kbit/s
    _, load = core.load.since(0)
    assert load.size >= 25
    assert np.median(load) == pytest.approx(11 * 111 / (0.1 * 500_000), rel=0.1)


def test_core_time_scale_divides_the_times(db: Any, pattern: tuple[Path, dict[str, Any]]) -> None:
    """Slow motion x2 of the nodes: the 10 ms wall-clock periods of the log are 5 ms of the nodes' time."""
    path, expect = pattern
    core = MonitorCore(db, time_scale=2.0)
    _feed_log(core, path, 1 << 14)
    table = {m["message"]: m for m in core.table()["messages"]}
    assert table["Driver_Cmd"]["period_mean_ms"] == pytest.approx(5.0, abs=1e-3)
    assert core.span() == pytest.approx(expect["seconds"] / 2, abs=0.01)


def test_core_memory_is_bounded(db: Any) -> None:
    """A long stream keeps the rings, the period history and the load windows at their stated sizes."""
    from canhil.codec import default_network
    from canhil.monitor import core as mc
    from tools.readers import empty_chunk

    codec = default_network()["ETC_Sensor"]
    core = MonitorCore(db)
    n = 5000
    for batch in range(30):  # 150,000 frames, 150 s of a 1 ms message
        chunk = empty_chunk(n)
        k = batch * n + np.arange(n)
        chunk.timestamp[:] = k * 0.001
        chunk.arbitration_id[:] = 0x100
        chunk.dlc[:] = 8
        chunk.length[:] = 8
        payloads = [codec.encode({"ThrottlePosition": 20.0, "ThrottleSensor2": 3.7, "MotorCurrent": 0.0}, int(i))
                    for i in k[:16]]
        chunk.data[:] = np.frombuffer(b"".join(payloads[i % 16] for i in range(n)), np.uint8).reshape(n, 8)
        core.add(chunk)
    st = next(s for s in core.stats.stats.states.values() if s.plan.name == "ETC_Sensor")
    assert sum(p.size for p in st.periods) <= mc.PERIOD_HISTORY
    assert len(core.stats.stats.window_bits) <= mc.LOAD_POINTS + 10
    assert len(core.rings["ETC_Sensor.ThrottlePosition"]) == mc.SIGNAL_POINTS
    assert core.rings["ETC_Sensor.ThrottlePosition"].written == 30 * n
    table = {m["message"]: m for m in core.table()["messages"]}
    assert table["ETC_Sensor"]["count"] == 30 * n
    assert table["ETC_Sensor"]["lost_frames"] == 0 and table["ETC_Sensor"]["crc_errors"] == 0


def test_log_source_replays_pauses_and_seeks(pattern: tuple[Path, dict[str, Any]]) -> None:
    path, expect = pattern
    source = LogSource(path, speed=math.inf)
    try:
        assert source.duration == pytest.approx(2.995, abs=0.01)
        frames: list[Any] = []

        def drained_to_the_end() -> bool:
            frames.extend(source.drain())
            return source.ended

        wait_for(drained_to_the_end, 60, what="the replay's end")
        frames.extend(source.drain())
        assert sum(c.n for c in frames) == source.frames
        source.command({"cmd": "speed", "value": "1"})
        source.command({"cmd": "pause"})
        source.command({"cmd": "seek", "t": 1.0})
        got = wait_for(source.drain, 30, what="the reset after the seek")
        assert got[0] == "reset"
        time.sleep(0.5)
        paused_at = source.position
        assert source.paused and paused_at <= 1.0 + 0.05
        source.command({"cmd": "play"})
        wait_for(lambda: source.drain() and source.position > 1.2, 30, what="the replay to move on")
    finally:
        source.close()


# --- the server without a browser ---------------------------------------------------------


def test_server_http_and_websocket_on_a_replayed_log(db: Any, pattern: tuple[Path, dict[str, Any]]) -> None:
    """The data path a browser uses: the page and plotly.js over HTTP, hello + data + table over the
    websocket, values that change while the replay runs, the table's periods, a seek command."""
    import aiohttp

    path, expect = pattern
    with server_thread(MonitorCore(db), LogSource(path, speed=2.0)) as server:
        url = server.url
        assert url.startswith("http://127.0.0.1:")
        import urllib.request

        with urllib.request.urlopen(url, timeout=30) as r:
            page = r.read().decode()
        assert "plotly.min.js" in page and "monitor.js" in page
        with urllib.request.urlopen(url + "plotly.min.js", timeout=30) as r:
            assert len(r.read()) > 1_000_000  # the real library, from the plotly wheel

        async def client() -> dict[str, Any]:
            got: dict[str, Any] = {"data": [], "table": []}
            async with aiohttp.ClientSession() as session, session.ws_connect(url + "ws") as ws:
                end = time.monotonic() + 60
                while time.monotonic() < end:
                    msg = await ws.receive(timeout=30)
                    payload = json.loads(msg.data)
                    if payload["type"] == "hello":
                        got["hello"] = payload
                    else:
                        got[payload["type"]].append(payload)
                    values = [d["signals"]["Driver_Cmd.ThrottleSetpoint"][1][-1] for d in got["data"]
                              if "Driver_Cmd.ThrottleSetpoint" in d["signals"]]
                    if len(set(values)) >= 3 and got["data"][-1]["source"]["ended"] and len(got["table"]) >= 2:
                        await ws.send_str(json.dumps({"cmd": "seek", "t": 0.5}))
                        break
                return got

        got = asyncio.run(client())
        titles = [p["title"] for p in got["hello"]["panels"]]
        assert titles == [p[0] for p in DEFAULT_PANELS]
        assert got["hello"]["source"]["kind"] == "log"
        assert got["data"][0]["full"]
        table = {m["message"]: m for m in got["table"][-1]["messages"]}
        assert table["Driver_Cmd"]["period_mean_ms"] == pytest.approx(10.0, abs=1e-3)
        assert table["ECU_Status"]["period_mean_ms"] == pytest.approx(100.0, abs=1e-3)
        # the seek restarts the replay from 0.5 s: a new generation with fewer frames
        state = wait_for(lambda: (s := _get(url + "api/state"))["table"]["monitor_frames"] < source_frames(path)
                         and s, 30, what="the seek")
        assert state["source"]["position"] >= 0.5


def source_frames(path: Path) -> int:
    return sum(1 for line in path.read_text().splitlines() if line.strip())


def test_server_on_a_live_virtual_bus(db: Any) -> None:
    """A bus source: frames sent at 10 ms and 100 ms on a python-can virtual bus arrive in the table with
    those periods (means, wide bands: a busy machine delays a thread) and the plot's values change."""
    import can

    from canhil.codec import default_network

    channel = f"monitor-{os.getpid()}"
    rx = can.Bus(interface="virtual", channel=channel, receive_own_messages=False)
    tx = can.Bus(interface="virtual", channel=channel)
    net = default_network()
    drv, status = net["Driver_Cmd"], net["ECU_Status"]
    stop = [False]

    def sender() -> None:
        t0 = time.monotonic()
        k = 0
        while not stop[0]:
            due = t0 + k * 0.010
            time.sleep(max(due - time.monotonic(), 0))
            tx.send(can.Message(arbitration_id=0x200, is_extended_id=False,
                                data=drv.encode({"ThrottleSetpoint": 10 + (k % 500) * 0.1, "PedalPosition": 5}, k)))
            if k % 10 == 0:
                tx.send(can.Message(arbitration_id=0x300, is_extended_id=False, data=status.encode(
                    {"Mode": "CLOSED_LOOP", "FaultTimeout": 0, "FaultCrc": 0, "FaultCounter": 0,
                     "FaultPlausibility": 0, "Controller": "PID", "LoopOverruns": 0, "ControlOutput": 0,
                     "Setpoint": 10}, k // 10)))
            k += 1

    import threading

    thread = threading.Thread(target=sender, daemon=True)
    thread.start()
    try:
        with server_thread(MonitorCore(db), BusSource(rx)) as server:
            url = server.url
            first = wait_for(lambda: _get(url + "api/state")["signals"]["Driver_Cmd.ThrottleSetpoint"]["value"],
                             60, what="the first Driver_Cmd")

            def enough() -> Any:
                s = _get(url + "api/state")
                table = {m["message"]: m for m in s["table"]["messages"]}
                if table.get("ECU_Status", {}).get("count", 0) >= 15 and table["Driver_Cmd"]["count"] >= 150:
                    return s
                return None

            state = wait_for(enough, 120, 0.5, "150 Driver_Cmd frames")
            table = {m["message"]: m for m in state["table"]["messages"]}
            assert table["Driver_Cmd"]["period_mean_ms"] == pytest.approx(10.0, rel=0.3)
            assert table["ECU_Status"]["period_mean_ms"] == pytest.approx(100.0, rel=0.3)
            assert table["Driver_Cmd"]["lost_frames"] == 0
            assert state["signals"]["Driver_Cmd.ThrottleSetpoint"]["value"] != first
            assert state["ecu"]["status"]["Controller"] == "PID"
            assert state["source"]["kind"] == "bus"
    finally:
        stop[0] = True
        thread.join(5)
        tx.shutdown()


def test_cli_monitor_prints_its_url_and_serves(pattern: tuple[Path, dict[str, Any]]) -> None:
    path, _ = pattern
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "canhil", "monitor", str(path), "--speed", "max",
                             "--duration", "60"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                            env=env, cwd=ROOT)
    try:
        assert proc.stdout is not None
        url = proc.stdout.readline().strip()
        assert url.startswith("http://127.0.0.1:"), proc.stderr.read() if proc.stderr else ""
        total = source_frames(path)
        state = wait_for(lambda: (s := _get(url + "api/state"))["table"]["monitor_frames"] >= total and s, 60,
                         what="every frame of the log in the monitor")
        assert state["source"]["ended"] and state["table"]["monitor_frames"] == total
    finally:
        proc.terminate()
        proc.wait(30)


@pytest.mark.parametrize("argv, message", [
    (["--speed", "fast"], "--speed"),
    (["--signals", "Nope.Nothing"], "Nope.Nothing"),
    (["--port", "70000"], "--port"),
])
def test_cli_monitor_user_errors(pattern: tuple[Path, dict[str, Any]], argv: list[str], message: str) -> None:
    path, _ = pattern
    proc = subprocess.run([sys.executable, "-m", "canhil", "monitor", str(path), *argv, "--duration", "1"],
                          capture_output=True, text=True, timeout=120, env={**os.environ, "PYTHONPATH": str(ROOT)},
                          cwd=ROOT)
    assert proc.returncode == 2
    assert message in proc.stderr and "Traceback" not in proc.stderr


def test_import_canhil_does_not_load_the_server_or_plotting() -> None:
    code = ("import sys, canhil, canhil.cli; canhil.cli.build_parser(); "
            "print(sorted(m for m in ('aiohttp', 'plotly', 'rich', 'selenium') if m in sys.modules))")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120,
                         env={**os.environ, "PYTHONPATH": str(ROOT)}, cwd=ROOT)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "[]"


# --- in a real browser ---------------------------------------------------------------------

REQUIRE_BROWSER = os.environ.get("CANHIL_REQUIRE_BROWSER") == "1"
"""CI sets it: there a missing browser fails the browser tests instead of skipping them."""

needs_chromium = pytest.mark.skipif(
    chromium_paths() is None and not REQUIRE_BROWSER,
    reason="Debian's chromium and chromium-driver are not installed (.ci/run installs them); "
           "test_server_http_and_websocket_on_a_replayed_log covers the data path without a browser")


def _text(driver: Any, element_id: str) -> str:
    """An element's text, read in one script (the page rebuilds its panels: no stale references)."""
    return str(driver.execute_script(f"const e = document.getElementById('{element_id}');"
                                     "return e ? e.textContent : '';"))


@pytest.fixture
def browser() -> Iterator[Any]:
    pytest.importorskip("selenium", reason="selenium is in the test extra")
    driver = headless_chromium()
    driver.set_page_load_timeout(60)
    try:
        yield driver
    finally:
        driver.quit()


SCREENSHOTS = os.environ.get("CANHIL_SCREENSHOTS")
"""A directory: the browser tests save their screenshots there (``docs/img`` when regenerating the README's)."""


def _screenshot(driver: Any, name: str, tmp_path: Path) -> Path:
    out = Path(SCREENSHOTS) if SCREENSHOTS else tmp_path
    out.mkdir(parents=True, exist_ok=True)
    path = out / name
    driver.save_screenshot(str(path))
    assert path.stat().st_size > 10_000
    return path


@needs_chromium
def test_browser_page_loads_and_values_change(db: Any, browser: Any, tmp_path: Path) -> None:
    path = tmp_path / "long.log"
    write_pattern_log(path, seconds=120.0)  # at x1 it outlasts the browser's start on a busy machine
    panels = parse_panels("Driver_Cmd.ThrottleSetpoint,ECU_Status.Mode,PTA_ValveCmd.Valve")
    with server_thread(MonitorCore(db, panels), LogSource(path, speed=1.0)) as server:
        browser.get(server.url)
        js = "return window.canhilMonitor && [window.canhilMonitor.updates, window.canhilMonitor.t]"
        wait_for(lambda: (r := browser.execute_script(js)) and r[0] >= 2, 60, what="the page's first data")

        def setpoint() -> float | None:
            return browser.execute_script(
                "const s = window.canhilMonitor.store['Driver_Cmd.ThrottleSetpoint'];"
                "return s && s.v.length ? s.v[s.v.length - 1] : null;")

        first = wait_for(setpoint, 60, what="a setpoint sample in the page")
        wait_for(lambda: (v := setpoint()) is not None and v > first + 0.5, 60, what="the setpoint to move")
        wait_for(lambda: browser.find_elements("css selector", "#panel-0 .main-svg"), 60,
                 what="the ETC panel's plot")
        assert _text(browser, "conn") == "live"
        assert not browser.find_element("id", "panel-0").get_attribute("hidden")
        assert browser.find_elements("css selector", "#panel-1 .main-svg")  # the mode, a value-table signal
        assert browser.find_element("id", "panel-2").get_attribute("hidden")  # no PTA frames: no PTA panel
        wait_for(lambda: _text(browser, "ecu-mode") in ("CLOSED_LOOP", "FALLBACK"), 60,
                 what="the ECU mode")
        assert console_errors(browser) == []
        _screenshot(browser, "monitor_pattern.png", tmp_path)


@needs_chromium
def test_browser_table_shows_the_periods_of_a_known_pattern(db: Any, browser: Any,
                                                            pattern: tuple[Path, dict[str, Any]]) -> None:
    path, expect = pattern
    with server_thread(MonitorCore(db), LogSource(path, speed=math.inf)) as server:
        browser.get(server.url)

        def rows() -> dict[str, list[str]] | None:
            got = {cells[0]: cells for cells in browser.execute_script(
                "return [...document.querySelectorAll('#table tbody tr')].map("
                "(tr) => [...tr.querySelectorAll('td')].map((td) => td.textContent));")}
            return got if got.get("Driver_Cmd", [None, None, "0"])[2] == str(expect["Driver_Cmd"]["count"]) \
                else None

        table = wait_for(rows, 60, 0.5, "the whole pattern in the table")
        assert float(table["Driver_Cmd"][4]) == pytest.approx(10.0, abs=0.001)
        assert float(table["ECU_Status"][4]) == pytest.approx(100.0, abs=0.001)
        assert table["ECU_Status"][2] == str(expect["ECU_Status"]["count"])
        assert table["ECU_Status"][8] == str(expect["ECU_Status"]["count"] - 1)  # violations of its 10 ms cycle
        assert "ThrottleSetpoint=" in table["Driver_Cmd"][-1]
        wait_for(lambda: "0x09" in _text(browser, "diag"), 30, what="the DTC")
        assert console_errors(browser) == []


@needs_chromium
@pytest.mark.realtime
def test_browser_live_etc_loop_on_udp_multicast(db: Any, browser: Any, tmp_path: Path,
                                                record_realtime: Any) -> None:
    """`canhil plant etc` + `canhil ecu etc` on udp_multicast: the page shows the loop live (slow motion x4,
    so a busy machine holds the 1 ms loop; the monitor only listens)."""
    import can

    record_realtime(4.0)
    group = f"239.74.{163 + os.getpid() % 50}.{os.getpid() % 200 + 21}"
    port = 47000 + os.getpid() % 9000
    bus_args = ["--interface", "udp_multicast", "--channel", group, "--bus-option", f"port={port}",
                "--time-scale", "4", "--duration", "90"]
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    procs = [subprocess.Popen([sys.executable, "-m", "canhil", role, "etc", *bus_args, *extra],
                              stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, env=env, cwd=ROOT)
             for role, extra in (("plant", []), ("ecu", ["--setpoint", "30"]))]
    try:
        rx = can.Bus(interface="udp_multicast", channel=group, port=port)
        with server_thread(MonitorCore(db), BusSource(rx)) as server:
            browser.get(server.url)

            def angle() -> float | None:
                return browser.execute_script(
                    "const s = window.canhilMonitor.store['ETC_Sensor.ThrottlePosition'];"
                    "return s && s.v.length > 20 ? s.v[s.v.length - 1] : null;")

            wait_for(angle, 90, 0.5, "ETC_Sensor frames in the page")
            counts = []

            def count() -> int:
                n = browser.execute_script("return window.canhilMonitor.store['ETC_Sensor.ThrottlePosition'].t.length")
                counts.append(n)
                return int(n)

            c0 = count()
            wait_for(lambda: count() > c0 + 50, 60, 0.5, "more ETC_Sensor samples")
            wait_for(lambda: _text(browser, "ecu-mode") == "CLOSED_LOOP", 60, 0.5,
                     "the ECU in CLOSED_LOOP")
            wait_for(lambda: abs((angle() or 0.0) - 30.0) < 3.0, 90, 0.5, "the plate at the 30 deg setpoint")
            time.sleep(2.0)
            assert console_errors(browser) == []
            _screenshot(browser, "monitor_live_etc.png", tmp_path)
    finally:
        for p in procs:
            p.terminate()
        for p in procs:
            p.wait(30)


# --- the run report's interactive plots ------------------------------------------------------


def _loop_log(path: Path, gain: float) -> None:
    """1 s of an ETC loop at 10 ms: the setpoint steps 20 -> 60 deg, the angle follows at ``gain``."""
    from canhil.codec import default_network

    net = default_network()
    lines, angle = [], 20.0
    for k in range(100):
        t = 1767225600.0 + k * 0.010
        setpoint = 20.0 if k < 30 else 60.0
        angle += gain * (setpoint - angle)
        for ident, name, values in (
                (0x200, "Driver_Cmd", {"ThrottleSetpoint": setpoint, "PedalPosition": 10.0}),
                (0x100, "ETC_Sensor", {"ThrottlePosition": angle, "ThrottleSensor2": 4.5 - 0.04 * angle,
                                       "MotorCurrent": 0.1}),
                (0x080, "ETC_Cmd", {"MotorVoltage": 10 * gain * (setpoint - angle)})):
            lines.append(f"({t:.6f}) can0 {ident:03X}#{net[name].encode(values, k, clamp=True).hex().upper()}")
    path.write_text("\n".join(lines) + "\n")


def _report(tmp_path: Path) -> Path:
    from canhil.runner.report import write_index
    from canhil.runner.scenario import RunResult, Verdict

    results = []
    for controller, gain in (("smc", 0.3), ("pid", 0.08)):
        log = tmp_path / controller / "log.log"
        log.parent.mkdir()
        _loop_log(log, gain)
        results.append(RunResult("etc_fake", controller, [Verdict("settle time", 0.1 / gain, "<=", 1.0, "s")], {},
                                 log, 1.0, 0.1))
    return write_index([results], tmp_path, {"etc_fake": "a fake ETC loop"})


def test_report_has_interactive_plots_with_the_baseline_overlaid(tmp_path: Path) -> None:
    page = _report(tmp_path).read_text()
    assert "<script src=" not in page  # nothing loaded from elsewhere: plotly.js is inlined
    assert page.count("canhilPlots('plot-0'") == 1
    assert "ETC_Sensor.ThrottlePosition (smc under test)" in page
    assert "ETC_Sensor.ThrottlePosition (pid baseline)" in page
    assert "ETC: motor voltage" in page and "PTA: valve state" not in page  # only the loops in the log


@needs_chromium
def test_browser_report_plots_render(browser: Any, tmp_path: Path) -> None:
    index = _report(tmp_path)
    browser.get(index.as_uri())
    wait_for(lambda: browser.execute_script("return window.canhilPlotsDrawn") == 2, 60, what="both plots")
    traces = browser.execute_script("return document.getElementById('plot-0-0').data.map((t) => t.name)")
    assert traces == ["Driver_Cmd.ThrottleSetpoint", "ETC_Sensor.ThrottlePosition (smc under test)",
                      "ETC_Sensor.ThrottlePosition (pid baseline)"]
    assert browser.find_elements("css selector", "#plot-0-0 .main-svg .scatterlayer .trace")
    assert console_errors(browser) == []
    _screenshot(browser, "report_pattern.png", tmp_path)


# --- during a run ---------------------------------------------------------------------------


@pytest.mark.realtime
def test_run_realtime_monitor_serves_the_runs_bus(tmp_path: Path, record_realtime: Any) -> None:
    """`canhil run etc_step --realtime --monitor print`: the page's state fills with the run's frames
    (slow motion x4), and the run still passes and writes its report."""
    record_realtime(4.0)
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    proc = subprocess.Popen([sys.executable, "-m", "canhil", "run", "etc_step", "--realtime", "--time-scale", "4",
                             "--controller", "smc", "--monitor", "print", "--out", str(tmp_path / "out")],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, env=env, cwd=ROOT)
    try:
        assert proc.stderr is not None
        line = wait_for(proc.stderr.readline, 120, what="the monitor's URL")
        assert "canhil monitor on http://127.0.0.1:" in line, line
        url = line.split(" on ")[1].split()[0]
        state = wait_for(lambda: (s := _get(url + "api/state"))["signals"]["ETC_Sensor.ThrottlePosition"]["samples"]
                         > 200 and s, 120, 0.5, "the run's ETC_Sensor frames on the page")
        assert state["source"]["kind"] == "bus"
        assert state["ecu"]["status"].get("Controller") == "SMC"
        out, err = proc.communicate(timeout=300)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(30)
    assert (tmp_path / "out" / "index.html").exists()
    assert "etc_step" in out


def test_run_monitor_needs_realtime() -> None:
    proc = subprocess.run([sys.executable, "-m", "canhil", "run", "etc_step", "--monitor", "print"],
                          capture_output=True, text=True, timeout=120, env={**os.environ, "PYTHONPATH": str(ROOT)},
                          cwd=ROOT)
    assert proc.returncode == 2 and "--realtime" in proc.stderr


# --- campaign progress ------------------------------------------------------------------------


def _fake_result(instance: int, passed: bool, settle: float) -> dict[str, Any]:
    return {"case": {"instance": str(instance)}, "passed": passed, "wall_s": 0.5, "controller": "smc",
            "vehicle": {"coulomb_friction": 1.0 + instance / 10}, "verdicts": {"settle time": settle},
            "limits": {"settle time": ["<=", 0.12, "s"]}, "failed": [] if passed else ["settle time"],
            "worker": 100 + instance % 2}


def _fake_progress() -> Any:
    from canhil.monitor.campaign import CampaignProgress

    tasks = [("etc_step", {"instance": str(k)}) for k in range(6)] + [("pta_step", {"instance": "0"})]
    progress = CampaignProgress(tasks, 2, "canhil campaign etc_step pta_step -n 6")
    settles = [0.05, 0.10, 0.20, 0.08]
    for k, settle in enumerate(settles):
        progress.event({"event": "start", "k": k, "scenario": "etc_step", "case": {"instance": str(k)},
                        "worker": 100 + k % 2, "t": time.time()})
        progress.event({"event": "done", "k": k, "scenario": "etc_step",
                        "result": _fake_result(k, settle <= 0.12, settle)})
    progress.event({"event": "start", "k": 4, "scenario": "etc_step", "case": {"instance": "4"}, "worker": 100,
                    "t": time.time()})
    return progress


def test_campaign_progress_counts_worst_case_and_workers() -> None:
    s = _fake_progress().state()
    assert (s["total"], s["done"], s["passed"]) == (7, 4, 3)
    assert s["pass_rate"] == pytest.approx(0.75)
    etc = next(c for c in s["scenarios"] if c["scenario"] == "etc_step")
    assert (etc["planned"], etc["done"], etc["passed"]) == (6, 4, 3)
    assert etc["worst"]["instance"] == "2" and not etc["worst"]["passed"]  # 0.20 s against 0.12 s
    assert etc["worst"]["margin"] < 0
    pta = next(c for c in s["scenarios"] if c["scenario"] == "pta_step")
    assert pta["done"] == 0 and pta["worst"] is None and pta["pass_rate"] is None
    workers = {w["pid"]: w for w in s["workers"]}
    assert workers[100]["state"] == "running" and workers[100]["instance"] == "4"
    assert workers[101]["state"] == "idle" and workers[101]["runs"] == 2
    assert [h[0] for h in s["history"]] == [1, 2, 3, 4]
    json.dumps(s)


def test_campaign_events_from_worker_processes() -> None:
    """Two local worker processes: a start event from each run's own process, then its result."""
    from canhil.campaign.runner import campaign_base, execute, plan
    from canhil.monitor.campaign import CampaignProgress
    from canhil.runner.scenario import select

    tasks = plan(select(["etc_step"]), 2, 0)
    seen: list[dict[str, Any]] = []
    progress = CampaignProgress(tasks, 2)

    def events(ev: dict[str, Any]) -> None:
        seen.append(ev)
        progress.event(ev)

    results = execute(tasks, campaign_base(0, controller="smc"), jobs=2, events=events)
    dones = [e for e in seen if e["event"] == "done"]
    assert len(dones) == len(tasks) == len(results)
    wait_for(lambda: len([e for e in seen if e["event"] == "start"]) == len(tasks), 30, what="every start event")
    starts = [e for e in seen if e["event"] == "start"]
    assert {e["worker"] for e in starts} <= {r["worker"] for r in results}
    assert all(e["worker"] != os.getpid() for e in starts)
    s = progress.state()
    assert s["done"] == len(tasks) and s["finished"]


@needs_chromium
def test_browser_campaign_page_shows_progress(browser: Any, tmp_path: Path) -> None:
    from canhil.monitor.campaign import serve_campaign

    progress = _fake_progress()
    with serve_campaign(progress) as url:
        browser.get(url)
        wait_for(lambda: browser.execute_script("return window.canhilCampaign.polls") >= 1, 60, what="a poll")
        rows = wait_for(lambda: browser.execute_script(
            "return [...document.querySelectorAll('#scenarios tbody tr')].map((tr) => tr.textContent)"), 30,
            what="the scenario rows")
        assert "4 / 6" in rows[0] and "75 %" in rows[0] and "instance 2" in rows[0]
        assert "running" in _text(browser, "workers")
        wait_for(lambda: browser.find_elements("css selector", "#rate .main-svg"), 30, what="the pass-rate plot")
        assert console_errors(browser) == []
        _screenshot(browser, "campaign_monitor.png", tmp_path)


# --- the terminal view --------------------------------------------------------------------------


def test_sparkline_scales_and_bins() -> None:
    from canhil.monitor.tui import BLOCKS, sparkline

    t = np.linspace(0, 10, 1001)
    line = sparkline(t, t, 10.0, seconds=10.0, width=10)
    assert len(line) == 10 and line[0] == BLOCKS[0] and line[-1] == BLOCKS[-1]
    assert list(line) == sorted(line)  # a ramp rises
    assert sparkline(t[:0], t[:0], 10.0, width=5) == " " * 5


def test_tui_renders_the_table_and_sparklines(db: Any, pattern: tuple[Path, dict[str, Any]]) -> None:
    from rich.console import Console

    from canhil.monitor.tui import run_tui

    path, expect = pattern
    console = Console(record=True, width=200, force_terminal=False)
    source = LogSource(path, speed=math.inf)
    core = MonitorCore(db, parse_panels("Driver_Cmd.ThrottleSetpoint"))
    try:
        run_tui(core, source, duration=3.0, console=console)
    finally:
        source.close()
    text = console.export_text()
    assert "Driver_Cmd" in text and "ECU_Status" in text and "100.000" in text and "10.000" in text
    assert "Driver_Cmd.ThrottleSetpoint" in text and "▁" in text
    assert "Mode FALLBACK" in text


def test_cli_monitor_tui(pattern: tuple[Path, dict[str, Any]]) -> None:
    path, _ = pattern
    proc = subprocess.run([sys.executable, "-m", "canhil", "monitor", str(path), "--tui", "--speed", "max",
                           "--duration", "3"], capture_output=True, text=True, timeout=120,
                          env={**os.environ, "PYTHONPATH": str(ROOT), "COLUMNS": "200"}, cwd=ROOT)
    assert proc.returncode == 0, proc.stderr
    assert "Driver_Cmd" in proc.stdout and "bus load %" in proc.stdout
