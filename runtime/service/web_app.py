"""The web process: the live page, its event stream, commands and ``/metrics`` (aiohttp).

Runs in a child process of the daemon (see :mod:`avis.runtime.service.web`). It reads

- the loop's ticks from the shared-memory tap (:mod:`avis.runtime.service.web_tap`), every
  ``STREAM_PERIOD_S``, and turns them into decimated traces, spectra and the online
  transmissibility (:mod:`avis.runtime.service.web_analysis`);
- the status from the control socket (a ``status`` request every ``STATUS_PERIOD_S``), the
  same reply ``avis ctl status --json`` prints.

Everything reaches the page as server-sent events on ``GET /api/stream`` (``status``,
``traces``, ``spectra``, ``transmissibility``, ``model``); each client has a bounded queue and
a client that falls behind loses messages rather than slowing the others. The scope's
windows: the web process keeps the last ``RECENT_S`` (5 min) of decimated traces
(``web_history.TraceRing``), sent first on connect (``/api/stream?backlog=SECONDS``) so a page
shows data at once, and on request (``GET /api/recent?seconds=S``: a page that widens its time
base); ``GET /api/history?seconds=S&points=N`` reads a bounded window of the running
archive back (:mod:`avis.runtime.service.web_history`; one read at a time). Commands
(``POST /api/command``, JSON body) are accepted only when the daemon was started with
``--web-control``, only ``mode``, ``fault-reset`` and ``excitation``, validated by the control
protocol's own parser and then sent over the control socket: the page can do nothing a socket
client could not. Cross-site requests are refused (JSON content type and same Origin).
"""
from __future__ import annotations

import asyncio
import collections
import logging
import os
import time
from importlib import resources
from typing import Any

import numpy as np
from aiohttp import web

from avis.runtime.bundle import MODES
from avis.runtime.service import metrics
from avis.runtime.service.protocol import ProtocolError, encode, parse_request
from avis.runtime.service.web_analysis import (OnlineTransmissibility, TraceDecimator, amplitude_spectra,
                                               geometry_points, model_curves)
from avis.runtime.service.signals import physical_signals
from avis.runtime.service.web_guard import HostGuard
from avis.runtime.service.web_history import (MAX_POINTS, MAX_SECONDS, RECENT_S, ArchiveSource, HistoryError,
                                              TraceRing, read_window)
from avis.runtime.service.web_link import DaemonError, StatusLink, control_request
from avis.runtime.service.web_tap import NCOLS, TapReader, TapSpec

log = logging.getLogger("avis.web")

STATUS_PERIOD_S = 0.25
STREAM_PERIOD_S = 0.2  # 5 trace messages a second: smooth enough, half the wake-ups of 10
SPECTRA_PERIOD_S = 1.0
TF_PERIOD_S = 2.0
SPECTRA_SECONDS = 8.0
TIMING_HISTORY = 240  # status samples kept for the timing trends (60 s at 4 Hz)
QUEUE_MESSAGES = 64
WEB_COMMANDS = ("mode", "fault-reset", "excitation")
def _sse(event: str, data: Any) -> bytes:
    return f"event: {event}\ndata: ".encode() + encode(data).rstrip(b"\n") + b"\n\n"


class Hub:
    """State shared by the handlers: latest status, analysis, subscribers."""

    def __init__(self, socket_path: str, tap: TapSpec | None, control: bool) -> None:
        self.socket_path = socket_path
        self.control = control
        self.reader = TapReader(tap) if tap is not None else None
        self.rate_hz = tap.rate_hz if tap is not None else None
        self.status: dict | None = None
        self.status_time = 0.0
        self.status_error: str | None = None
        self.timing: collections.deque[dict] = collections.deque(maxlen=TIMING_HISTORY)
        self.subscribers: set[asyncio.Queue] = set()
        self.decimator = TraceDecimator(self.rate_hz) if self.rate_hz else None
        self.recent = TraceRing(self.decimator.out_rate_hz) if self.decimator is not None else None
        self.history_busy = asyncio.Lock()
        # The last SPECTRA_SECONDS of ticks, a preallocated ring (no per-read reallocation).
        self._hist = np.zeros((int(SPECTRA_SECONDS * (self.rate_hz or 1)), NCOLS))
        self._hist_n = 0
        self.tf: OnlineTransmissibility | None = None
        self.model: dict | None = None
        self._model_key: tuple | None = None
        self._geometry_key: str | None = None
        self.messages_sent = 0

    # -- sources -----------------------------------------------------------------------
    async def poll_status(self) -> None:
        loop = asyncio.get_running_loop()
        link = StatusLink(self.socket_path)
        t_start = time.monotonic()
        while True:
            try:
                reply = await loop.run_in_executor(None, link.status)
                if reply.get("ok"):
                    self.status, self.status_time, self.status_error = reply["status"], time.monotonic(), None
                    self._on_status(self.status, time.monotonic() - t_start)
            except (OSError, ValueError, DaemonError) as exc:
                self.status_error = f"control socket {self.socket_path}: {exc}"
            self.publish("status", self.page_status())
            await asyncio.sleep(STATUS_PERIOD_S)

    def _on_status(self, st: dict, wall_s: float) -> None:
        t = st.get("timing") or {}
        self.timing.append({"t": wall_s, "lateness_p50_us": t.get("lateness_p50_us"),
                            "lateness_p99_us": t.get("lateness_p99_us"), "exec_p50_us": t.get("exec_p50_us"),
                            "exec_p99_us": t.get("exec_p99_us"), "overruns": t.get("overruns")})
        pay = st.get("payload") or {}
        config = pay.get("config")
        if self.rate_hz and config and config != self._geometry_key:
            from avis.config import load_payload

            try:
                cfg = load_payload(config)
            except Exception as exc:  # the daemon loaded it; a file changed since is reported, not fatal
                self.status_error = f"payload {config}: {exc}"
            else:
                self._geometry_key = config
                old = self.tf.estimates if self.tf is not None else {}
                self.tf = OnlineTransmissibility(self.rate_hz, geometry_points(cfg))
                if self.decimator is not None:
                    self.decimator.set_geometry(geometry_points(cfg))
                self.tf.estimates.update(old)  # the previous payload's curves stay until replaced
                loop = asyncio.get_running_loop()
                loop.run_in_executor(None, self._design_model, cfg, loop)
        if self.tf is not None:
            self.tf.set_regime(str(st.get("mode")), str(pay.get("payload")), st.get("excitation") is not None)

    def _design_model(self, cfg: Any, loop: asyncio.AbstractEventLoop) -> None:
        """In an executor thread (a design takes seconds); the result is published on the loop."""
        key = (cfg.path, self.rate_hz)
        if key == self._model_key:
            return
        try:
            self.model = model_curves(cfg, float(self.rate_hz), MODES)  # type: ignore[arg-type]
            self._model_key = key
        except Exception as exc:
            self.model = {"error": f"model prediction failed: {type(exc).__name__}: {exc}"}
        loop.call_soon_threadsafe(self.publish, "model", self.model)  # the queues are the loop's

    async def pump(self) -> None:
        """Read the tap, stream traces; spectra and transmissibility at their slower periods."""
        next_spec = next_tf = time.monotonic()
        while True:
            await asyncio.sleep(STREAM_PERIOD_S)
            rows = self.reader.read(max_rows=self._hist.shape[0])  # type: ignore[union-attr]
            if rows.shape[0]:
                self._remember(rows)
                if self.tf is not None:
                    self.tf.feed(rows)
                msg = self.decimator.feed(rows)  # type: ignore[union-attr]
                self.recent.add(msg)  # type: ignore[union-attr]
                self.publish("traces", msg)
            now = time.monotonic()
            if now >= next_spec:
                next_spec = now + SPECTRA_PERIOD_S
                spec = amplitude_spectra(self.history(), float(self.rate_hz))  # type: ignore[arg-type]
                if spec is not None:
                    self.publish("spectra", spec)
            if now >= next_tf and self.tf is not None:
                next_tf = now + TF_PERIOD_S
                self.publish("transmissibility", dict(self.tf.to_dict(), has_base=self.reader.has_base))  # type: ignore[union-attr]

    def _remember(self, rows: np.ndarray) -> None:
        cap = self._hist.shape[0]
        idx = (self._hist_n + np.arange(rows.shape[0])) % cap
        self._hist[idx] = rows
        self._hist_n += rows.shape[0]

    def history(self) -> np.ndarray:
        """The remembered ticks, oldest first."""
        cap = self._hist.shape[0]
        if self._hist_n <= cap:
            return self._hist[:self._hist_n]
        return np.roll(self._hist, -(self._hist_n % cap), axis=0)

    # -- out ---------------------------------------------------------------------------
    def page_status(self) -> dict:
        return {"status": self.status, "age_s": time.monotonic() - self.status_time if self.status else None,
                "error": self.status_error, "control": self.control,
                "timing": self.timing[-1] if self.timing else None,
                "lost_rows": self.reader.lost_rows if self.reader else 0}

    def publish(self, event: str, data: Any) -> None:
        if not self.subscribers:
            return
        msg = _sse(event, data)
        for q in self.subscribers:
            if q.full():
                try:
                    q.get_nowait()  # a slow client loses its oldest message, never blocks the others
                except asyncio.QueueEmpty:
                    pass
            q.put_nowait(msg)
        self.messages_sent += 1

    def snapshot(self) -> tuple[dict | None, float, dict]:
        extra: dict[str, Any] = {"lost_rows": self.reader.lost_rows if self.reader else 0}
        if self.reader is not None:  # the physical signals of /metrics, from what the page shows
            tf = self.tf if self.reader.has_base else None  # no floor sensors: no transmissibility
            extra["signals"] = physical_signals(self.history(), float(self.rate_hz), tf)  # type: ignore[arg-type]
        return self.status, self.status_time, extra


# -- handlers --------------------------------------------------------------------------
HUB = web.AppKey("hub", Hub)
#: The site's guard, set once it listens (the port is known only then); None on a Unix socket.
GUARD = web.AppKey("guard", dict)


async def index(request: web.Request) -> web.StreamResponse:
    return web.FileResponse(_static_dir() / "index.html", headers={"Cache-Control": "no-cache"})


async def api_info(request: web.Request) -> web.Response:
    hub = request.app[HUB]
    return web.json_response({"control": hub.control, "commands": list(WEB_COMMANDS) if hub.control else [],
                              "modes": list(MODES), "rate_hz": hub.rate_hz,
                              "timing_history": list(hub.timing), "model": hub.model})


async def api_status(request: web.Request) -> web.Response:
    return web.Response(body=encode(request.app[HUB].page_status()), content_type="application/json")


async def api_stream(request: web.Request) -> web.StreamResponse:
    hub = request.app[HUB]
    resp = web.StreamResponse(headers={"Content-Type": "text/event-stream", "Cache-Control": "no-cache",
                                       "X-Accel-Buffering": "no"})
    await resp.prepare(request)
    q: asyncio.Queue = asyncio.Queue(QUEUE_MESSAGES)
    try:
        backlog_s = min(float(request.query.get("backlog", 0)), RECENT_S)
    except ValueError:
        backlog_s = 0.0
    # The backlog and the subscription in one step of the event loop: no message lost between them.
    backlog = hub.recent.window(backlog_s) if backlog_s > 0 and hub.recent is not None else None
    hub.subscribers.add(q)
    try:
        await resp.write(_sse("status", hub.page_status()))
        if backlog is not None:
            await resp.write(_sse("traces", backlog))
        if hub.model is not None:
            await resp.write(_sse("model", hub.model))
        while True:
            try:
                msg = await asyncio.wait_for(q.get(), 15.0)
            except asyncio.TimeoutError:
                msg = b": keep-alive\n\n"
            await resp.write(msg)
    except (ConnectionResetError, asyncio.CancelledError):
        pass
    finally:
        hub.subscribers.discard(q)
    return resp


async def api_history(request: web.Request) -> web.Response:
    """A bounded window of the running archive: ``?seconds=S`` (<= MAX_SECONDS) ``&points=N``."""
    hub = request.app[HUB]
    try:
        seconds = float(request.query.get("seconds", "60"))
        points = int(request.query.get("points", "2000"))
    except ValueError:
        return _refuse(400, f"history: seconds and points are numbers (seconds <= {MAX_SECONDS:g}, "
                            f"points <= {MAX_POINTS})")
    if not (0 < seconds <= MAX_SECONDS) or not (10 <= points <= MAX_POINTS):
        return _refuse(400, f"history: seconds must be in (0, {MAX_SECONDS:g}] and points in [10, {MAX_POINTS}]")
    if hub.history_busy.locked():  # one archive read at a time: a page cannot pile them up
        return _refuse(429, "history: a read of the archive is already running; try again")
    async with hub.history_busy:
        try:
            source = ArchiveSource.from_status((hub.status or {}).get("recording"))
            gmap = hub.decimator.gmap if hub.decimator is not None else None
            out = await asyncio.get_running_loop().run_in_executor(None, read_window, source, seconds, points, gmap)
        except HistoryError as exc:
            return _refuse(404, f"history: {exc}")
    return web.Response(body=encode(dict(out, ok=True)), content_type="application/json")


async def api_recent(request: web.Request) -> web.Response:
    """The web process's recent traces: ``?seconds=S`` (<= RECENT_S), thinned to BACKLOG_POINTS."""
    hub = request.app[HUB]
    try:
        seconds = float(request.query.get("seconds", "30"))
    except ValueError:
        seconds = float("nan")
    if not 0 < seconds <= RECENT_S:
        return _refuse(400, f"recent: seconds must be in (0, {RECENT_S:g}]")
    if hub.recent is None:
        return _refuse(404, "recent: this web process has no live traces (no tap)")
    return web.Response(body=encode(hub.recent.window(seconds)), content_type="application/json")


async def favicon(request: web.Request) -> web.StreamResponse:
    return web.FileResponse(_static_dir() / "favicon.svg", headers={"Content-Type": "image/svg+xml",
                                                                    "Cache-Control": "max-age=86400"})


def _refuse(status: int, message: str) -> web.Response:
    return web.json_response({"ok": False, "error": message}, status=status)


async def api_command(request: web.Request) -> web.Response:
    hub = request.app[HUB]
    if not hub.control:
        return _refuse(403, "the web view is read-only: start the daemon with --web-control to allow commands")
    origin = request.headers.get("Origin")
    if not _guard(request).origin_ok(origin):  # the server's own origins, never the request's Host
        return _refuse(403, f"cross-origin command refused (Origin {origin!r} is not this server)")
    if request.content_type != "application/json":
        return _refuse(415, "commands are JSON: Content-Type: application/json")
    body = await request.read()
    try:
        req = parse_request(body)  # the control socket's own validation, before anything is sent
    except ProtocolError as exc:
        return _refuse(400, str(exc))
    if req.cmd not in WEB_COMMANDS:
        return _refuse(403, f"command {req.cmd!r} is not offered by the web view (allowed: {', '.join(WEB_COMMANDS)})")
    loop = asyncio.get_running_loop()
    try:
        reply = await loop.run_in_executor(None, control_request, hub.socket_path, body.strip(), 60.0)
    except (OSError, ValueError, DaemonError) as exc:
        return _refuse(502, f"control socket {hub.socket_path}: {exc}")
    return web.Response(body=encode(reply), status=200 if reply.get("ok") else 409, content_type="application/json")


async def metrics_handler(request: web.Request) -> web.Response:
    body = metrics.exposition(request.app[HUB].snapshot)
    return web.Response(body=body, headers={"Content-Type": metrics.CONTENT_TYPE})


def _static_dir() -> Any:
    return resources.files("avis.runtime.service") / "web"


def _guard(request: web.Request) -> HostGuard:
    guard = request.app[GUARD].get("guard")
    if guard is None:  # not listening yet, or a Unix socket: only the operator's names are origins
        guard = request.app[GUARD].get("unix") or HostGuard(frozenset(), frozenset())
    return guard


@web.middleware
async def host_guard(request: web.Request, handler: Any) -> web.StreamResponse:
    """Answer only requests addressed to one of this server's own names (web_guard): a page
    elsewhere that rebinds its host name to this address sends its own name in Host and is
    refused, so it can neither read the status nor send commands. A Unix-socket site is
    reached only through its file and checks no Host."""
    guard = request.app[GUARD].get("guard")
    if guard is not None and not guard.host_ok(request.headers.get("Host")):
        return web.json_response({"ok": False, "error": f"host {request.headers.get('Host')!r} refused: this "
                                  f"server answers {guard.describe()} (this machine only, unless started with "
                                  "--web-host NAME)"}, status=421)
    return await handler(request)


def page_app(hub: Hub) -> web.Application:
    app = web.Application(client_max_size=64 * 1024, middlewares=[host_guard])
    app[HUB] = hub
    app[GUARD] = {}
    app.router.add_get("/", index)
    app.router.add_get("/api/info", api_info)
    app.router.add_get("/api/status", api_status)
    app.router.add_get("/api/stream", api_stream)
    app.router.add_get("/api/history", api_history)
    app.router.add_get("/api/recent", api_recent)
    app.router.add_get("/favicon.ico", favicon)
    app.router.add_post("/api/command", api_command)
    app.router.add_get("/metrics", metrics_handler)
    app.router.add_static("/static/", str(_static_dir()))
    return app


def metrics_app(hub: Hub) -> web.Application:
    app = web.Application(client_max_size=1024, middlewares=[host_guard])
    app[HUB] = hub
    app[GUARD] = {}
    app.router.add_get("/metrics", metrics_handler)
    return app


async def _site(runner: web.AppRunner, addr: tuple, names: tuple[str, ...] = ()) -> str:
    """Start ``runner`` on ``("tcp", host, port)`` or ``("unix", path)``; the URL it serves.

    The app's guard is set from the bound port (known only now when port 0 was asked for)."""
    slot = runner.app[GUARD]
    if addr[0] == "unix":
        site: web.BaseSite = web.UnixSite(runner, addr[1])
        await site.start()
        os.chmod(addr[1], 0o660)
        if names:  # behind a reverse proxy: its public names are the only browser origins
            origins = {f"{scheme}://{n.lower()}" for n in names for scheme in ("http", "https")}
            slot["unix"] = HostGuard(frozenset(), frozenset(origins))
        return f"unix:{addr[1]}"
    site = web.TCPSite(runner, addr[1], addr[2], reuse_address=True)
    await site.start()
    host, port = site._server.sockets[0].getsockname()[:2]  # type: ignore[union-attr]
    slot["guard"] = HostGuard.for_site(addr[1], port, names)
    return f"http://{'[' + host + ']' if ':' in host else host}:{port}/"


async def serve(socket_path: str, tap: TapSpec | None, web_addr: tuple | None, metrics_addr: tuple | None,
                control: bool, report: Any, parent_pid: int, host_names: tuple[str, ...] = ()) -> None:
    """Run until the parent daemon goes away; ``report(dict)`` once with the bound URLs or an error."""
    hub = Hub(socket_path, tap, control)
    runners = []
    urls: dict[str, str] = {}
    try:
        for name, addr, make in (("web", web_addr, page_app), ("metrics", metrics_addr, metrics_app)):
            if addr is None:
                continue
            runner = web.AppRunner(make(hub), access_log=None, handle_signals=False)
            await runner.setup()
            runners.append(runner)
            urls[name] = await _site(runner, addr, host_names)
    except OSError as exc:
        report({"error": f"cannot listen on {addr}: {exc}"})
        return
    report(urls)
    tasks = [asyncio.create_task(hub.poll_status())]
    if hub.reader is not None:
        tasks.append(asyncio.create_task(hub.pump()))
    try:
        while os.getppid() == parent_pid:
            await asyncio.sleep(0.5)
            for t in tasks:
                if t.done() and t.exception() is not None:
                    raise t.exception()  # type: ignore[misc]
    finally:
        for t in tasks:
            t.cancel()
        for r in runners:
            await r.cleanup()
