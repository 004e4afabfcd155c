"""The dashboard's web server: Starlette routes, server-sent events, uvicorn in a thread.

Everything the page can ask for is in memory or in a fixed table of asset names read
from this package at start: no route turns a URL into a file path, so no ``../`` or
absolute path can reach another file. Every route is a GET; nothing on the page can
change the run.

The server runs on its own event loop in a daemon thread. A *board* (the live stream's
``LiveBoard`` or a finished run's ``StaticBoard``) owns the page's state; every
``TICK_S`` the hub asks it for new messages and hands them to each connected browser.
A browser that falls ``CLIENT_QUEUE`` messages behind gets a fresh snapshot instead of
the backlog, so a slow or vanished browser costs memory it cannot grow and never makes
anyone wait.
"""
from __future__ import annotations

import asyncio
import ipaddress
import json
import logging
import math
import socket
import sys
import threading
from collections import deque
from importlib import resources
from typing import Protocol

import uvicorn  # uvicorn and starlette: the `dashboard` extra
from starlette.applications import Starlette
from starlette.middleware import Middleware
from starlette.middleware.trustedhost import TrustedHostMiddleware
from starlette.responses import JSONResponse, Response, StreamingResponse
from starlette.routing import Route

from anomalyzoo.errors import AnomalyzooError

log = logging.getLogger(__name__)

TICK_S = 0.1          # how often new points reach the page: 10 updates/s whatever the fps
CLIENT_QUEUE = 256    # messages a browser may lag (~25 s of ticks) before it is resynced
PING_S = 15.0         # an SSE comment on a quiet connection, so proxies and browsers keep it
KINDS = ("input", "recon", "heat")
LOOPBACK_NAMES = ["127.0.0.1", "localhost"]
ASSET_TYPES = {".html": "text/html; charset=utf-8", ".js": "text/javascript; charset=utf-8",
               ".css": "text/css; charset=utf-8", ".txt": "text/plain; charset=utf-8"}
# the only files the server can send: name in the URL -> file in anomalyzoo/dashboard/static
ASSETS = {"app.js": "app.js", "style.css": "style.css",
          "vendor/uPlot.iife.min.js": "vendor/uPlot.iife.min.js",
          "vendor/uPlot.min.css": "vendor/uPlot.min.css",
          "vendor/uPlot.LICENSE.txt": "vendor/uPlot.LICENSE"}


class Board(Protocol):
    """The page's state; every method runs on the server's event loop."""

    def snapshot(self) -> dict: ...

    def drain(self) -> list[tuple[str, dict]]: ...

    def image(self, event: int, kind: str) -> bytes | None: ...


def jsonable(value):
    """Floats JSON (and the browser) can read: NaN and infinities become null."""
    if isinstance(value, float) and not math.isfinite(value):
        return None
    return value


def sse(name: str, data: dict) -> str:
    return f"event: {name}\ndata: {json.dumps(data, separators=(',', ':'))}\n\n"


def _read_assets() -> dict[str, tuple[bytes, str]]:
    root = resources.files("anomalyzoo.dashboard") / "static"
    table = {"index.html": "index.html", **ASSETS}
    out = {}
    for name, file in table.items():
        suffix = "." + name.rsplit(".", 1)[-1]
        out[name] = ((root / file).read_bytes(), ASSET_TYPES[suffix])
    return out


class _Client:
    def __init__(self):
        self.queue: deque[str] = deque()
        self.wake = asyncio.Event()
        self.resync = False

    def push(self, message: str) -> None:
        if len(self.queue) >= CLIENT_QUEUE:  # lagging: the next snapshot replaces the backlog
            self.queue.clear()
            self.resync = True
        else:
            self.queue.append(message)
        self.wake.set()


class Hub:
    """Connected browsers and the tick that feeds them; lives on the event loop."""

    def __init__(self, board: Board):
        self.board = board
        self.clients: set[_Client] = set()
        self.closing = False

    async def run_ticks(self) -> None:
        while not self.closing:
            await asyncio.sleep(TICK_S)
            try:
                self.tick()
            except Exception:  # noqa: BLE001 - one bad message must not stop the page's updates
                log.exception("dashboard update failed")

    def tick(self) -> None:
        messages = [sse(name, data) for name, data in self.board.drain()]
        for client in self.clients:
            for message in messages:
                client.push(message)

    def close(self) -> None:
        self.tick()  # the last points and the summary still reach the page
        self.closing = True
        for client in self.clients:
            client.wake.set()

    async def events(self):
        client = _Client()
        self.clients.add(client)
        try:
            yield sse("snapshot", self.board.snapshot())
            while True:
                if client.resync:
                    client.resync = False
                    client.queue.clear()
                    yield sse("snapshot", self.board.snapshot())
                while client.queue:
                    yield client.queue.popleft()
                if self.closing:
                    return
                try:
                    await asyncio.wait_for(client.wake.wait(), PING_S)
                except asyncio.TimeoutError:  # (an alias of TimeoutError from 3.11)
                    yield ": ping\n\n"
                client.wake.clear()
        finally:  # the browser went away (or the server stops): forget its queue
            self.clients.discard(client)


def build_app(hub: Hub, trusted_hosts: list[str] | None = None) -> Starlette:
    assets = _read_assets()

    def asset(name: str) -> Response:
        if name not in assets:
            return Response("not found", status_code=404, media_type="text/plain")
        body, media = assets[name]
        return Response(body, media_type=media, headers={"Cache-Control": "no-cache"})

    async def index(request):
        return asset("index.html")

    async def static(request):
        return asset(request.path_params["name"])

    async def snapshot(request):
        return JSONResponse(hub.board.snapshot())

    async def events(request):
        return StreamingResponse(hub.events(), media_type="text/event-stream",
                                 headers={"Cache-Control": "no-cache", "X-Accel-Buffering": "no"})

    async def image(request):
        kind = request.path_params["kind"]
        body = hub.board.image(request.path_params["event"], kind) if kind in KINDS else None
        if body is None:
            return Response("not found", status_code=404, media_type="text/plain")
        return Response(body, media_type="image/jpeg", headers={"Cache-Control": "no-store"})

    get = ["GET"]  # (and HEAD, which Starlette adds): every route is read-only
    # on loopback, only requests addressed to loopback: a web page that points its own host
    # name at 127.0.0.1 (DNS rebinding) gets 400, not the video's frames
    middleware = ([Middleware(TrustedHostMiddleware, allowed_hosts=trusted_hosts)]
                  if trusted_hosts else [])
    return Starlette(middleware=middleware, routes=[
        Route("/", index, methods=get), Route("/static/{name:path}", static, methods=get),
        Route("/api/snapshot", snapshot, methods=get), Route("/events", events, methods=get),
        Route("/img/event/{event:int}/{kind}.jpg", image, methods=get)])


def _bind(host: str, port: int) -> socket.socket:
    try:
        family = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM)[0][0]
    except OSError as exc:
        raise AnomalyzooError(f"the dashboard cannot resolve host {host!r} ({exc})",
                              key="stream.dashboard_host") from None
    sock = socket.socket(family, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    try:
        sock.bind((host, port))
    except OSError as exc:
        sock.close()
        raise AnomalyzooError(f"the dashboard cannot listen on {host}:{port} ({exc.strerror or exc}); "
                              f"pick another stream.dashboard_port (0 = any free port)",
                              key="stream.dashboard_port") from None
    sock.listen(64)
    return sock


def is_loopback(host: str) -> bool:
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


class Server:
    """uvicorn serving a board from a daemon thread; ``url`` is known once the constructor returns."""

    def __init__(self, board: Board, host: str = "127.0.0.1", port: int = 8765):
        self.hub = Hub(board)
        self.sock = _bind(host, port)
        bound = self.sock.getsockname()[1]
        self.url = f"http://{f'[{host}]' if ':' in host else host}:{bound}/"
        # an IPv6 literal's Host header ([::1]:port) is not parsed by TrustedHostMiddleware
        trusted = sorted({host, *LOOPBACK_NAMES}) if is_loopback(host) and ":" not in host else None
        config = uvicorn.Config(build_app(self.hub, trusted), log_level="warning", lifespan="off",
                                access_log=False, timeout_graceful_shutdown=1)
        self.server = uvicorn.Server(config)
        self.loop: asyncio.AbstractEventLoop | None = None
        ready = threading.Event()
        self.thread = threading.Thread(target=self._run, args=(ready,), name="dashboard",
                                       daemon=True)
        self.thread.start()
        ready.wait(10)
        if not is_loopback(host):
            log.warning("the dashboard listens on %s: anyone who can reach this machine can "
                        "watch the video's frames (stream.dashboard_host)", host)

    def _run(self, ready: threading.Event) -> None:
        self.loop = asyncio.new_event_loop()
        asyncio.set_event_loop(self.loop)
        ticks = self.loop.create_task(self.hub.run_ticks())
        self.loop.call_soon(ready.set)
        try:
            self.loop.run_until_complete(self.server.serve(sockets=[self.sock]))
        finally:
            ticks.cancel()
            self.loop.run_until_complete(asyncio.gather(ticks, return_exceptions=True))
            self.loop.close()

    def announce(self, what: str) -> None:
        if log.hasHandlers():  # the CLI: Hydra's console and log file
            log.info("%s: %s", what, self.url)
        else:  # called from Python with no logging set up: still say where the page is
            print(f"{what}: {self.url}", file=sys.stderr, flush=True)

    def close(self, timeout: float = 5.0) -> None:
        """Send what is left, end every browser's stream and stop the server."""
        loop = self.loop
        if loop is not None and not loop.is_closed() and self.thread.is_alive():
            try:
                loop.call_soon_threadsafe(self.hub.close)
            except RuntimeError:  # the loop closed in between
                pass
        self.server.should_exit = True
        self.thread.join(timeout)
        self.sock.close()
