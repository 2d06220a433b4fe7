"""``canhil campaign ... --monitor``: the campaign's progress on a page instead of signals.

:class:`CampaignProgress` takes the events of :func:`canhil.runner.sweep.run_tasks_local` (a worker started a run,
a result came back) and keeps: runs done of the total, the pass rate so far (overall and per scenario), each
scenario's worst case so far (the smallest margin, :func:`canhil.campaign.runner.run_margin`), each worker
process's state (running which instance since when, or idle; runs done), the last :data:`RECENT` results
and the pass rate after each run (at most :data:`HISTORY` points). :func:`serve_campaign` serves it on
127.0.0.1 (aiohttp): ``/`` the page (``static/campaign.html``, plotly.js from the ``plotly`` wheel),
``/api/state`` the JSON it polls each second.
"""

from __future__ import annotations

import math
import threading
import time
from collections import deque
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from typing import Any

RECENT = 20
HISTORY = 5000


class CampaignProgress:
    """What the campaign page shows, updated from the runner's events (any thread)."""

    def __init__(self, tasks: Sequence[tuple[str, dict[str, Any]]], jobs: int, command: str = "") -> None:
        self.total = len(tasks)
        self.jobs = jobs
        self.command = command
        self.started = time.time()
        self.finished: float | None = None
        self._lock = threading.Lock()
        self.planned: dict[str, int] = {}
        for name, _ in tasks:
            self.planned[name] = self.planned.get(name, 0) + 1
        self.done: dict[str, int] = dict.fromkeys(self.planned, 0)
        self.passed: dict[str, int] = dict.fromkeys(self.planned, 0)
        self.worst: dict[str, dict[str, Any]] = {}
        self.workers: dict[int, dict[str, Any]] = {}
        self._running: dict[int, int] = {}  # task -> worker
        self.recent: deque[dict[str, Any]] = deque(maxlen=RECENT)
        self.history: deque[tuple[int, float]] = deque(maxlen=HISTORY)

    def event(self, ev: dict[str, Any]) -> None:
        with self._lock:
            if ev["event"] == "start":
                worker = int(ev["worker"])
                w = self.workers.setdefault(worker, {"runs": 0})
                w.update(state="running", scenario=ev["scenario"], instance=ev["case"].get("instance"),
                         since=float(ev["t"]))
                self._running[int(ev["k"])] = worker
            elif ev["event"] == "done":
                self._done(ev)

    def _done(self, ev: dict[str, Any]) -> None:
        from canhil.campaign.runner import describe_verdict, run_margin

        name, r = ev["scenario"], ev["result"]
        self.done[name] = self.done.get(name, 0) + 1
        self.passed[name] = self.passed.get(name, 0) + int(bool(r["passed"]))
        margin, verdict = run_margin(r)
        instance = r["case"].get("instance")
        worst = self.worst.get(name)
        if worst is None or margin < worst["margin"]:
            self.worst[name] = {"margin": margin, "instance": instance, "passed": bool(r["passed"]),
                                "verdict": describe_verdict(r, verdict) if verdict else "",
                                "vehicle": r.get("vehicle", {})}
        worker = self._running.pop(int(ev["k"]), r.get("worker"))
        if worker is not None:
            w = self.workers.setdefault(int(worker), {"runs": 0})
            w["runs"] = w.get("runs", 0) + 1
            w.update(state="idle", last=f"{name} #{instance}", last_wall_s=r.get("wall_s"))
            w.pop("scenario", None)
        self.recent.append({"scenario": name, "instance": instance, "passed": bool(r["passed"]),
                            "failed": list(r["failed"])[:3], "wall_s": r.get("wall_s")})
        done = sum(self.done.values())
        self.history.append((done, sum(self.passed.values()) / done))
        if done == self.total:
            self.finished = time.time()

    def state(self) -> dict[str, Any]:
        with self._lock:
            now = time.time()
            done = sum(self.done.values())
            passed = sum(self.passed.values())
            elapsed = (self.finished or now) - self.started
            rate = done / elapsed if elapsed > 0 else 0.0
            scenarios = []
            for name, planned in self.planned.items():
                d, p = self.done[name], self.passed[name]
                worst = dict(self.worst[name]) if name in self.worst else None
                if worst is not None:
                    m = worst["margin"]
                    worst["margin"] = m if math.isfinite(m) else (None if m != m else ("inf" if m > 0 else "-inf"))
                scenarios.append({"scenario": name, "planned": planned, "done": d, "passed": p,
                                  "pass_rate": p / d if d else None, "worst": worst})
            workers = []
            for pid, w in sorted(self.workers.items()):
                entry = {"pid": pid, **w}
                if w.get("state") == "running":
                    entry["running_s"] = now - float(w["since"])
                workers.append(entry)
            return {"command": self.command, "total": self.total, "done": done, "passed": passed,
                    "pass_rate": passed / done if done else None, "elapsed_s": elapsed,
                    "eta_s": (self.total - done) / rate if rate > 0 and done < self.total else None,
                    "finished": self.finished is not None, "jobs": self.jobs, "scenarios": scenarios,
                    "workers": workers, "recent": list(self.recent)[::-1],
                    "history": [list(h) for h in self.history]}


def _app(progress: CampaignProgress) -> Any:
    from importlib import resources

    from aiohttp import web

    from canhil.monitor.server import FAVICON, clean, plotly_js_path

    page = (resources.files("canhil.monitor") / "static" / "campaign.html").read_text(encoding="utf-8")
    plotly_path = plotly_js_path()

    async def index(request: web.Request) -> web.Response:
        return web.Response(text=page, content_type="text/html", headers={"Cache-Control": "no-store"})

    async def state(request: web.Request) -> web.Response:
        return web.json_response(clean(progress.state()))

    async def plotly(request: web.Request) -> web.FileResponse:
        return web.FileResponse(plotly_path, headers={"Content-Type": "application/javascript"})

    async def favicon(request: web.Request) -> web.Response:
        return web.Response(text=FAVICON, content_type="image/svg+xml")

    app = web.Application()
    app.router.add_get("/", index)
    app.router.add_get("/api/state", state)
    app.router.add_get("/plotly.min.js", plotly)
    app.router.add_get("/favicon.ico", favicon)
    return app


@contextmanager
def serve_campaign(progress: CampaignProgress, port: int = 0) -> Iterator[str]:
    """Serve the campaign page on 127.0.0.1 in a thread while the block runs; yields its URL."""
    import asyncio

    from aiohttp import web

    loop = asyncio.new_event_loop()
    runner = web.AppRunner(_app(progress), access_log=None)
    url: list[str] = []
    ready = threading.Event()
    failure: list[BaseException] = []

    def run() -> None:
        asyncio.set_event_loop(loop)
        try:
            loop.run_until_complete(runner.setup())
            site = web.TCPSite(runner, "127.0.0.1", port)
            loop.run_until_complete(site.start())
            server = site._server
            sockets = getattr(server, "sockets", None) or []
            url.append(f"http://127.0.0.1:{sockets[0].getsockname()[1] if sockets else port}/")
        except BaseException as exc:  # reported to the caller
            failure.append(exc)
            ready.set()
            return
        ready.set()
        loop.run_forever()
        loop.run_until_complete(runner.cleanup())
        loop.close()

    thread = threading.Thread(target=run, name="canhil-campaign-monitor", daemon=True)
    thread.start()
    ready.wait(60)
    if failure:
        raise failure[0]
    try:
        yield url[0]
    finally:
        loop.call_soon_threadsafe(loop.stop)
        thread.join(30)
