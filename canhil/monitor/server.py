"""The monitor's page: an aiohttp server on 127.0.0.1 with one websocket per browser tab.

Routes: ``/`` the page (``static/index.html``, ``monitor.js``, ``monitor.css``), ``/plotly.min.js`` (served
from the installed ``plotly`` wheel's package data: no CDN, works offline), ``/ws`` the websocket,
``/api/state`` the same state as one JSON document (for scripts and the tests without a browser).

Every :data:`PUMP_S` the server drains the source into the :class:`~canhil.monitor.core.MonitorCore`;
every :data:`PUSH_S` it sends each tab the signal samples and bus load bins added since the last push
(decimated, :func:`~canhil.monitor.core.decimate`), the ECU state and the replay position; every
:data:`TABLE_S` the message table. A new tab first gets the whole ring buffers (at most
:data:`INITIAL_POINTS` points a signal). The page sends ``{"cmd": ...}`` messages back: pause, play, speed,
seek (a log replay; a bus ignores them).
"""

from __future__ import annotations

import asyncio
import json
import math
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager
from importlib import resources
from pathlib import Path
from typing import Any

from canhil.monitor.core import DEFAULT_ANCHORS, MonitorCore, decimate
from canhil.monitor.sources import RESET

PUMP_S = 0.2
PUSH_S = 0.2
TABLE_S = 1.0
INITIAL_POINTS = 4000
FAVICON = ("<svg xmlns='http://www.w3.org/2000/svg' viewBox='0 0 16 16'><path d='M1 12 L5 4 L9 10 L15 2' "
           "stroke='#1f77b4' stroke-width='2' fill='none'/></svg>")


def plotly_js_path() -> Path:
    """``plotly.min.js`` of the installed ``plotly`` package (found without importing it)."""
    import importlib.util

    from canhil.errors import UserError

    spec = importlib.util.find_spec("plotly")
    if spec is None or not spec.submodule_search_locations:
        raise UserError("the monitor needs the plotly package (pip install plotly): its wheel ships plotly.js")
    path = Path(next(iter(spec.submodule_search_locations))) / "package_data" / "plotly.min.js"
    if not path.exists():
        raise UserError(f"{path} is missing: reinstall plotly")
    return path


def clean(x: Any) -> Any:
    """JSON-safe: NaN and infinities become ``None``, numpy scalars Python numbers."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, dict):
        return {str(k): clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [clean(v) for v in x]
    if hasattr(x, "item"):
        return clean(x.item())
    return x


class MonitorServer:
    """Serves one :class:`MonitorCore` fed by one source (:mod:`canhil.monitor.sources`)."""

    def __init__(self, core: MonitorCore, source: Any, host: str = "127.0.0.1", port: int = 0,
                 title: str = "canhil monitor") -> None:
        self.core = core
        self.source = source
        self.host = host
        self.port = port
        self.title = title
        self.clients: set[Any] = set()
        self._written: dict[str, int] = {}
        self._load_written = 0
        self._generation = core.generation
        self._runner: Any = None
        self._tasks: list[asyncio.Task[None]] = []
        self.cpu_s = 0.0
        """Process CPU time spent in the pump (decoding and statistics), for the page's footer."""
        self.url = ""

    # -- the app ---------------------------------------------------------------------

    def app(self) -> Any:
        from aiohttp import web

        app = web.Application()
        static = resources.files("canhil.monitor") / "static"
        plotly_path = plotly_js_path()

        def page(name: str, content_type: str) -> Any:
            body = (static / name).read_text(encoding="utf-8")

            async def handler(request: web.Request) -> web.Response:
                text = body.replace("{{title}}", self.title) if name == "index.html" else body
                return web.Response(text=text, content_type=content_type, headers={"Cache-Control": "no-store"})
            return handler

        async def plotly(request: web.Request) -> web.FileResponse:
            return web.FileResponse(plotly_path, headers={"Content-Type": "application/javascript",
                                                          "Cache-Control": "max-age=3600"})

        async def state(request: web.Request) -> web.Response:
            return web.json_response(clean(self.state()))

        app.router.add_get("/", page("index.html", "text/html"))
        app.router.add_get("/monitor.js", page("monitor.js", "application/javascript"))
        app.router.add_get("/monitor.css", page("monitor.css", "text/css"))
        app.router.add_get("/plotly.min.js", plotly)
        async def favicon(request: web.Request) -> web.Response:
            return web.Response(text=FAVICON, content_type="image/svg+xml")

        app.router.add_get("/api/state", state)
        app.router.add_get("/favicon.ico", favicon)
        app.router.add_get("/ws", self._ws)
        return app

    async def start(self) -> str:
        """Start serving; the page's URL (with the port chosen when ``port`` is 0)."""
        from aiohttp import web

        self._runner = web.AppRunner(self.app(), access_log=None)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        await site.start()
        server = site._server
        assert server is not None
        sockets = getattr(server, "sockets", None) or []
        self.port = int(sockets[0].getsockname()[1]) if sockets else self.port
        self.url = f"http://{self.host}:{self.port}/"
        self._tasks = [asyncio.create_task(self._pump()), asyncio.create_task(self._push())]
        return self.url

    async def stop(self) -> None:
        for task in self._tasks:
            task.cancel()
        for task in self._tasks:
            try:
                await task
            except asyncio.CancelledError:
                pass
        for ws in list(self.clients):
            await ws.close()
        if self._runner is not None:
            await self._runner.cleanup()

    # -- data -------------------------------------------------------------------------

    def pump(self) -> None:
        """Drain the source into the core (once)."""
        c0 = time.process_time()
        for item in self.source.drain():
            if isinstance(item, str) and item == RESET:
                self.core.reset()
            else:
                self.core.add(item)
        self.cpu_s += time.process_time() - c0

    async def _pump(self) -> None:
        while True:
            self.pump()
            await asyncio.sleep(PUMP_S)

    def hello(self) -> dict[str, Any]:
        specs = self.core.specs
        return {"type": "hello", "title": self.title, "source": self.source.status(),
                "panels": [{"title": t, "signals": keys,
                            "anchors": [DEFAULT_ANCHORS[t]] if t in DEFAULT_ANCHORS else keys}
                           for t, keys in self.core.panels],
                "signals": {k: {"unit": s.unit, "choices": s.choices} for k, s in specs.items()},
                "ring_points": {k: r.capacity for k, r in self.core.rings.items()},
                "generation": self.core.generation}

    def full(self) -> dict[str, Any]:
        """Everything the rings hold (decimated to :data:`INITIAL_POINTS` a signal)."""
        signals = {}
        for key, ring in self.core.rings.items():
            t, v = ring.since(0)
            if t.size:
                span = max(float(t[-1] - t[0]), 1e-9)
                signals[key] = decimate(t, v, INITIAL_POINTS / span)
        lt, lv = self.core.load.since(0)
        return {"type": "data", "full": True, "generation": self.core.generation, "signals": signals,
                "load": [lt.tolist(), lv.tolist()], **self._status()}

    def delta(self) -> dict[str, Any]:
        """What the rings gained since the last delta."""
        core = self.core
        if core.generation != self._generation:
            self._generation = core.generation
            self._written = {}
            self._load_written = 0
        signals = {}
        for key, ring in core.rings.items():
            t, v = ring.since(self._written.get(key, 0))
            self._written[key] = ring.written
            if t.size:
                signals[key] = decimate(t, v)
        lt, lv = core.load.since(self._load_written)
        self._load_written = core.load.written
        return {"type": "data", "full": False, "generation": core.generation, "signals": signals,
                "load": [lt.tolist(), lv.tolist()], **self._status()}

    def _status(self) -> dict[str, Any]:
        core = self.core
        return {"t": core.span(), "frames": core.frames, "ecu": core.ecu_state(),
                "source": self.source.status(), "monitor_cpu_s": self.cpu_s}

    def table(self) -> dict[str, Any]:
        return {"type": "table", **self.core.table()}

    def state(self) -> dict[str, Any]:
        """``/api/state``: the table, the ECU, the source, and per signal its sample count and last value."""
        last = {}
        for key, ring in self.core.rings.items():
            t, v = ring.since(max(ring.written - 1, 0))
            last[key] = {"samples": ring.written, "t": float(t[-1]) if t.size else None,
                         "value": float(v[-1]) if v.size else None}
        return {"table": self.core.table(), "signals": last, **self._status()}

    async def _send(self, ws: Any, payload: dict[str, Any]) -> None:
        try:
            await ws.send_str(json.dumps(clean(payload), separators=(",", ":")))
        except (ConnectionError, RuntimeError):
            self.clients.discard(ws)

    async def _push(self) -> None:
        last_table = 0.0
        while True:
            await asyncio.sleep(PUSH_S)
            delta = self.delta()
            table = None
            now = time.monotonic()
            if now - last_table >= TABLE_S:
                last_table = now
                table = self.table()
            for ws in list(self.clients):
                await self._send(ws, delta)
                if table is not None:
                    await self._send(ws, table)

    async def _ws(self, request: Any) -> Any:
        from aiohttp import WSMsgType, web

        ws = web.WebSocketResponse(heartbeat=20.0)
        await ws.prepare(request)
        await self._send(ws, self.hello())
        await self._send(ws, self.full())
        await self._send(ws, self.table())
        self.clients.add(ws)
        try:
            async for msg in ws:
                if msg.type == WSMsgType.TEXT:
                    try:
                        cmd = json.loads(msg.data)
                    except ValueError:
                        continue
                    if isinstance(cmd, dict):
                        self.source.command(cmd)
        finally:
            self.clients.discard(ws)
        return ws


async def serve(core: MonitorCore, source: Any, host: str, port: int, duration: float | None,
                open_browser: bool, title: str, on_url: Any = None) -> None:
    """Serve until ``duration`` seconds passed (``None``: until cancelled)."""
    server = MonitorServer(core, source, host, port, title)
    url = await server.start()
    if on_url is not None:
        on_url(url)
    if open_browser:
        import webbrowser

        webbrowser.open(url)
    try:
        if duration is None:
            while True:
                await asyncio.sleep(3600)
        else:
            await asyncio.sleep(duration)
    finally:
        await server.stop()


@contextmanager
def serve_in_thread(core: MonitorCore, source: Any, title: str = "canhil monitor",
                    port: int = 0) -> Iterator[MonitorServer]:
    """A :class:`MonitorServer` on 127.0.0.1 (a free port) in its own thread and event loop; stopped and the
    source closed on exit."""
    loop = asyncio.new_event_loop()
    server = MonitorServer(core, source, "127.0.0.1", port, title)
    started = threading.Event()
    failure: list[BaseException] = []

    def run() -> None:
        asyncio.set_event_loop(loop)
        try:
            loop.run_until_complete(server.start())
        except BaseException as exc:  # reported to the caller below
            failure.append(exc)
            started.set()
            return
        started.set()
        loop.run_forever()
        loop.run_until_complete(server.stop())
        loop.close()

    thread = threading.Thread(target=run, name="canhil-monitor-server", daemon=True)
    thread.start()
    started.wait(60)
    if failure:
        raise failure[0]
    try:
        yield server
    finally:
        loop.call_soon_threadsafe(loop.stop)
        thread.join(30)
        source.close()
