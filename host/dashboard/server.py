"""The dashboard's web server (aiohttp): static page, one WebSocket per browser, access rule.

It runs its own asyncio loop on a thread, so the node's loop (bus side) stays
plain and synchronous. Node -> browsers: `publish(state, images)` keeps only the
newest state and images per client (a slow browser skips frames, it never
delays the rig); `notice(...)` is queued for every client. Browsers -> node:
each JSON request is handed to `on_request(request, peer)` on the server's
thread (the node queues it). Every HTTP and WebSocket request passes the access
rule (access.py: peer address, token, Host header); a WebSocket must also come
from a page of this server (its Origin), so a web page elsewhere cannot press
buttons in the operator's browser.
"""

from __future__ import annotations

import asyncio
import json
import logging
import threading
from collections import deque
from collections.abc import Callable
from pathlib import Path
from urllib.parse import urlsplit

from aiohttp import WSMsgType, web

from .access import TOKEN_COOKIE, TOKEN_HEADER, TOKEN_QUERY, AccessPolicy

log = logging.getLogger("cellbot.dashboard")

STATIC_DIR = Path(__file__).resolve().parent / "static"
START_TIMEOUT_S = 10.0
MAX_REQUEST_BYTES = 256 * 1024  # a drawn path of a few thousand points fits


class _Client:
    def __init__(self, ws: web.WebSocketResponse, peer: str):
        self.ws = ws
        self.peer = peer
        self.state: str | None = None
        self.images: dict[int, bytes] = {}
        self.notices: deque = deque(maxlen=100)
        self.wake = asyncio.Event()


class DashboardServer:
    def __init__(
        self,
        *,
        policy: AccessPolicy,
        on_request: Callable[[dict, str], None],
        hello: dict,
        host: str = "127.0.0.1",
        port: int = 0,
        static_dir: Path = STATIC_DIR,
    ):
        self.policy = policy
        self.on_request = on_request
        self.hello = hello
        self.host, self.port = host, port
        self.static_dir = static_dir
        self._clients: set[_Client] = set()
        self._loop: asyncio.AbstractEventLoop | None = None
        self._runner: web.AppRunner | None = None
        self._thread: threading.Thread | None = None

    # ---- life cycle (called from the node's thread) ----------------------------------------

    def start(self) -> tuple[str, int]:
        """Serve on a thread; returns the bound (host, port). OSError when the port is taken."""
        started = threading.Event()
        failure: list[BaseException] = []

        def run() -> None:
            self._loop = asyncio.new_event_loop()
            try:
                self._loop.run_until_complete(self._serve())
            except BaseException as exc:  # reported to start()'s caller
                failure.append(exc)
                started.set()
                return
            started.set()
            self._loop.run_forever()
            self._loop.run_until_complete(self._close())
            self._loop.close()

        self._thread = threading.Thread(target=run, name="dashboard-http", daemon=True)
        self._thread.start()
        if not started.wait(START_TIMEOUT_S):
            raise OSError(f"dashboard server did not start within {START_TIMEOUT_S:.0f} s")
        if failure:
            raise OSError(
                f"dashboard cannot listen on {self.host}:{self.port} ({failure[0]}); "
                "choose another [dashboard] port in the rig file"
            ) from None
        return self.host, self.port

    def stop(self) -> None:
        if self._loop is not None and self._thread is not None and self._thread.is_alive():
            self._loop.call_soon_threadsafe(self._loop.stop)
            self._thread.join(START_TIMEOUT_S)

    @property
    def url(self) -> str:
        host = f"[{self.host}]" if ":" in self.host else self.host
        return f"http://{host}:{self.port}/"

    # ---- node -> browsers (thread-safe) ----------------------------------------------------

    def publish(self, state: dict, images: dict[int, bytes]) -> None:
        """The newest state and images (kind -> JPEG) for every browser; older unsent ones are dropped."""
        if self._loop is not None:
            self._loop.call_soon_threadsafe(self._offer, json.dumps(state, separators=(",", ":")), images)

    def notice(self, message: dict) -> None:
        """A message every browser gets (acknowledgements, errors, who pressed STOP)."""
        if self._loop is not None:
            self._loop.call_soon_threadsafe(self._queue_notice, json.dumps(message, separators=(",", ":")))

    # ---- the server's loop -----------------------------------------------------------------

    async def _serve(self) -> None:
        app = web.Application(middlewares=[self._access], client_max_size=MAX_REQUEST_BYTES)
        app.router.add_get("/", self._index)
        app.router.add_get("/ws", self._websocket)
        app.router.add_get("/health", self._health)
        app.router.add_static("/static/", self.static_dir)
        self._runner = web.AppRunner(app, access_log=None)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port)
        await site.start()
        self.port = self._runner.addresses[0][1]

    async def _close(self) -> None:
        for client in list(self._clients):
            await client.ws.close()
        if self._runner is not None:
            await self._runner.cleanup()

    @web.middleware
    async def _access(self, request: web.Request, handler):
        presented = (
            request.query.get(TOKEN_QUERY)
            or request.headers.get(TOKEN_HEADER)
            or request.cookies.get(TOKEN_COOKIE)
        )
        refusal = self.policy.refusal(request.remote, presented, request.headers.get("Host"))
        if refusal:
            log.warning("refused %s %s from %s: %s", request.method, request.path, request.remote, refusal)
            return web.Response(status=403, text=refusal + "\n")
        return await handler(request)

    async def _index(self, request: web.Request) -> web.StreamResponse:
        response = web.FileResponse(self.static_dir / "index.html")
        if request.query.get(
            TOKEN_QUERY
        ):  # valid (the middleware checked it): the WebSocket presents it again
            response.set_cookie(TOKEN_COOKIE, request.query[TOKEN_QUERY], httponly=True, samesite="Strict")
        return response

    async def _health(self, request: web.Request) -> web.Response:
        return web.json_response({"ok": True, "clients": len(self._clients)})

    async def _websocket(self, request: web.Request) -> web.StreamResponse:
        origin = request.headers.get("Origin")
        if origin and urlsplit(origin).netloc != request.host:
            return web.Response(
                status=403, text=f"WebSocket from a page of {origin} refused: open {request.host}\n"
            )
        ws = web.WebSocketResponse(heartbeat=10.0, max_msg_size=MAX_REQUEST_BYTES)
        await ws.prepare(request)
        client = _Client(ws, request.remote or "?")
        self._clients.add(client)
        client.notices.append(json.dumps({"type": "hello", **self.hello}))
        client.wake.set()
        sender = asyncio.ensure_future(self._send_loop(client))
        try:
            async for msg in ws:
                if msg.type != WSMsgType.TEXT:
                    continue
                try:
                    req = json.loads(msg.data)
                    if not isinstance(req, dict) or not isinstance(req.get("op"), str):
                        raise ValueError('a request is a JSON object with an "op"')
                except ValueError as exc:
                    client.notices.append(
                        json.dumps({"type": "notice", "ok": False, "text": f"bad request: {exc}"})
                    )
                    client.wake.set()
                    continue
                self.on_request(req, client.peer)
        finally:
            self._clients.discard(client)
            sender.cancel()
        return ws

    async def _send_loop(self, client: _Client) -> None:
        try:
            while not client.ws.closed:
                await client.wake.wait()
                client.wake.clear()
                while client.notices:
                    await client.ws.send_str(client.notices.popleft())
                if client.state is not None:
                    state, client.state = client.state, None
                    await client.ws.send_str(state)
                images, client.images = client.images, {}
                for kind, data in images.items():
                    await client.ws.send_bytes(bytes([kind]) + data)
        except (ConnectionError, RuntimeError):
            pass  # the browser went away; the receive loop ends the connection

    def _offer(self, state: str, images: dict[int, bytes]) -> None:
        for client in self._clients:
            client.state = state
            client.images.update(images)
            client.wake.set()

    def _queue_notice(self, message: str) -> None:
        for client in self._clients:
            client.notices.append(message)
            client.wake.set()
