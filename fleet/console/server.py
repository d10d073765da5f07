"""The console's web server (aiohttp): one page, its static files, one WebSocket.

Safe by default: it binds 127.0.0.1, and every request needs the login token (printed at start
in the URL, like Jupyter): ``/?token=T`` sets an HttpOnly, SameSite=Strict cookie that the page's
own requests and its WebSocket then carry; a WebSocket from another origin is refused.

The WebSocket speaks JSON. Server → page: ``hello`` (mode, fleet, operator, tile URL, replay
span), ``state`` (everything, see :class:`~fleet.console.state.ConsoleState`), ``update`` (what
changed, pushed in batches every ``flush_s``), ``reply`` (the outcome of an edit). Page →
server: ``edit`` (``request_id``, ``ops``: the wire edit ops), ``import`` (``request_id``,
``name``, ``text``: a GeoJSON / ED-269 file), ``seek`` (replay: ``t``, wall seconds). A
message the server cannot read gets an ``error`` back; the connection stays.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import logging
import secrets
import socket
from pathlib import Path
from typing import Any, Protocol
from urllib.parse import urlsplit

from aiohttp import WSMsgType, web

log = logging.getLogger("fleet.console")
WEB_DIR = Path(__file__).resolve().parent / "web"
LEAFLET_DIR = WEB_DIR / "node_modules" / "leaflet" / "dist"
COOKIE = "fleet_console_token"
DEFAULT_FLUSH_S = 0.1
PAGE_FILES = {"console.js": "application/javascript", "console.css": "text/css"}


class Source(Protocol):
    """What the server shows: a live fleet or a recorded run."""

    def hello(self) -> dict[str, Any]: ...

    def full(self) -> dict[str, Any]: ...

    def take_update(self) -> dict[str, Any] | None: ...

    def handle(self, message: dict[str, Any]) -> dict[str, Any] | None:
        """Answer one page message (blocking is fine: it runs in a worker thread)."""
        ...


class ConsoleSetupError(RuntimeError):
    """The console cannot start (e.g. the page's map library is not installed)."""


def check_web_assets() -> None:
    if not (LEAFLET_DIR / "leaflet.js").is_file():
        raise ConsoleSetupError(
            f"the page's map library is missing: run `npm ci` in {WEB_DIR} "
            "(`make` does it when node_modules is missing)")


def new_token() -> str:
    return secrets.token_urlsafe(24)


def bind_socket(host: str, port: int) -> socket.socket:
    sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
    sock.bind((host, port))
    sock.listen(64)
    sock.setblocking(False)
    return sock


class ConsoleServer:
    def __init__(self, source: Source, token: str, flush_s: float = DEFAULT_FLUSH_S) -> None:
        self.source = source
        self.token = token
        self.flush_s = flush_s
        self.clients: set[web.WebSocketResponse] = set()
        self.app = web.Application(middlewares=[self._auth])
        self.app.add_routes([
            web.get("/", self._index),
            web.get("/ws", self._websocket),
            web.get("/app/{name}", self._page_file),
            web.static("/leaflet", LEAFLET_DIR),
        ])

    def _token_ok(self, request: web.Request) -> bool:
        given = request.query.get("token") or request.cookies.get(COOKIE) or ""
        return secrets.compare_digest(given.encode(), self.token.encode())

    @web.middleware
    async def _auth(self, request: web.Request, handler: Any) -> web.StreamResponse:
        if not self._token_ok(request):
            return web.Response(status=403, text="fleet console: open the URL printed at "
                                "start (it carries the login token)\n")
        origin = request.headers.get("Origin")
        if origin is not None and urlsplit(origin).netloc != request.host:
            return web.Response(status=403, text="fleet console: cross-origin request\n")
        response: web.StreamResponse = await handler(request)
        return response

    async def _index(self, request: web.Request) -> web.StreamResponse:
        response = web.FileResponse(WEB_DIR / "index.html")
        if request.query.get("token"):
            response.set_cookie(COOKIE, self.token, httponly=True, samesite="Strict")
        return response

    async def _page_file(self, request: web.Request) -> web.StreamResponse:
        name = request.match_info["name"]
        if name not in PAGE_FILES:
            raise web.HTTPNotFound()
        return web.FileResponse(WEB_DIR / name, headers={"Content-Type": PAGE_FILES[name]})

    async def _websocket(self, request: web.Request) -> web.StreamResponse:
        ws = web.WebSocketResponse(heartbeat=20.0, max_msg_size=4 * 1024 * 1024)
        await ws.prepare(request)
        loop = asyncio.get_running_loop()
        await ws.send_str(_dumps(self.source.hello()))
        await ws.send_str(_dumps(await loop.run_in_executor(None, self.source.full)))
        self.clients.add(ws)
        try:
            async for msg in ws:
                if msg.type != WSMsgType.TEXT:
                    continue
                try:
                    message = json.loads(msg.data)
                    if not isinstance(message, dict):
                        raise ValueError("not a JSON object")
                except ValueError as error:
                    await ws.send_str(_dumps({"type": "error", "message": str(error)}))
                    continue
                answer = await loop.run_in_executor(None, self._answer, message)
                if answer is not None and not ws.closed:
                    await ws.send_str(_dumps(answer))
        finally:
            self.clients.discard(ws)
        return ws

    def _answer(self, message: dict[str, Any]) -> dict[str, Any] | None:
        try:
            return self.source.handle(message)
        except Exception as error:  # a page message must never take the console down
            log.exception("page message failed")
            return {"type": "error", "message": f"{type(error).__name__}: {error}"}

    async def _flusher(self) -> None:
        while True:
            await asyncio.sleep(self.flush_s)
            update = self.source.take_update()
            if update is None or not self.clients:
                continue
            text = _dumps(update)
            for ws in list(self.clients):
                with contextlib.suppress(ConnectionError, RuntimeError):
                    await ws.send_str(text)

    async def serve(self, sock: socket.socket, stop: asyncio.Event) -> None:
        runner = web.AppRunner(self.app, access_log=None)
        await runner.setup()
        site = web.SockSite(runner, sock)
        await site.start()
        flusher = asyncio.create_task(self._flusher())
        try:
            await stop.wait()
        finally:
            flusher.cancel()
            for ws in list(self.clients):
                await ws.close()
            await runner.cleanup()


def _dumps(message: dict[str, Any]) -> str:
    return json.dumps(message, separators=(",", ":"), allow_nan=False)


def url(host: str, port: int, token: str) -> str:
    return f"http://{host}:{port}/?token={token}"
