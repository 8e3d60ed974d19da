"""The map's HTTP/WebSocket server (aiohttp), run in the caller's own asyncio loop.

Live: a push task wakes ``push_hz`` times a second (loop time), encodes ONE frame for the
whole swarm and hands it to every connected page. It runs between control ticks, never inside
one; a page that has not taken the previous frame yet skips this one, so a slow browser costs
frames, not loop time. Replay: the page fetches the whole run once and plays it by itself.

Control (off unless a token is given): POST /api/control/{hold,land,reload} with the token in
the ``X-GCS-Token`` header; each attempt, refused or not, is one line of ``web-control.log``.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import time
from collections.abc import Callable
from datetime import UTC, datetime
from importlib import resources
from pathlib import Path
from typing import Any
from urllib.parse import urlsplit

from aiohttp import WSMsgType, web

from gcs.web.access import TOKEN_HEADER, WebAddress, token_ok
from gcs.web.encode import encode_frame
from gcs.web.live import LiveFlights

STATIC = {
    "index.html": "text/html",
    "app.js": "text/javascript",
    "style.css": "text/css",
}
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]", "::1")
ACTIONS = {
    "hold": "hold-all",
    "land": "land-all",
    "reload": "reload priorities",
}


def _host_name(host: str) -> str:
    """The name part of a Host header (``[::1]:80`` -> ``[::1]``, ``a:80`` -> ``a``)."""
    if host.startswith("["):
        return host.split("]", 1)[0] + "]"
    return host.rsplit(":", 1)[0] if host.count(":") == 1 else host


def _static(name: str) -> bytes:
    return (resources.files("gcs.web") / "static" / name).read_bytes()


class MapServer:
    """One page server: live frames from ``live``, or one recorded run as ``replay``."""

    def __init__(
        self,
        address: WebAddress,
        *,
        live: LiveFlights | None = None,
        replay: dict[str, Any] | None = None,
        token: str | None = None,
        log_path: Path | None = None,
        push_hz: float = 15.0,
        say: Callable[[str], None] = print,
    ) -> None:
        self.address = address
        self.live = live
        self.replay = replay
        self.token = token
        self.log_path = log_path
        self.push_hz = push_hz
        self._say = say
        self._clients: set[web.WebSocketResponse] = set()
        self._busy: set[web.WebSocketResponse] = set()
        self._sent_generation: dict[web.WebSocketResponse, int] = {}
        self._tasks: set[asyncio.Task[Any]] = set()
        self._runner: web.AppRunner | None = None
        self._pusher: asyncio.Task[None] | None = None
        self.port = address.port
        self.pushes = 0
        self.push_ms: list[float] = []  # wall ms of each push's own work (encode + hand-over)

    # ------------------------------------------------------------------ life cycle
    @property
    def url(self) -> str:
        host = f"[{self.address.host}]" if ":" in self.address.host else self.address.host
        return f"http://{host}:{self.port}/"

    async def start(self) -> str:
        """Bind and serve; returns the page's URL (the real port when 0 was asked)."""
        app = web.Application(middlewares=[self._host_check])
        app.router.add_get("/", self._index)
        app.router.add_get("/static/{name}", self._asset)
        app.router.add_get("/favicon.ico", self._no_icon)
        app.router.add_get("/ws", self._ws)
        app.router.add_get("/api/scene", self._scene)
        app.router.add_get("/api/frame", self._frame)
        app.router.add_get("/api/replay", self._replay)
        app.router.add_get("/api/vehicle/{sysid}", self._vehicle)
        app.router.add_post("/api/control/{action}", self._control)
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.address.host, self.address.port)
        await site.start()
        server = site._server
        sockets = getattr(server, "sockets", None) or []
        if sockets:
            self.port = int(sockets[0].getsockname()[1])
        if self.live is not None:
            self._pusher = asyncio.create_task(self._push_loop(), name="web-push")
        return self.url

    async def close(self) -> None:
        """One last frame to every page (the final positions), then close everything."""
        if self._pusher is not None:
            self._pusher.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._pusher
        if self._tasks:  # frames still on their way go first, the final one after them
            await asyncio.wait(list(self._tasks), timeout=2.0)
        if self.live is not None and self._clients:
            await self._push(final=True)
        for ws in list(self._clients):
            with contextlib.suppress(Exception):
                await ws.close()
        for task in list(self._tasks):
            task.cancel()
        if self._runner is not None:
            await self._runner.cleanup()
            self._runner = None

    async def __aenter__(self) -> MapServer:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    # ------------------------------------------------------------------ pushing
    async def _push_loop(self) -> None:
        period = 1.0 / self.push_hz
        loop = asyncio.get_running_loop()
        next_t = loop.time()
        while True:
            next_t += period
            await asyncio.sleep(max(0.0, next_t - loop.time()))
            if next_t < loop.time() - period:  # fell behind (a long tick): do not catch up
                next_t = loop.time()
            if self._clients:
                await self._push()

    async def _push(self, final: bool = False) -> None:
        assert self.live is not None
        w0 = time.perf_counter()
        frame = self.live.frame()
        if frame is None:
            return
        text = encode_frame(frame, self.pushes)
        self.pushes += 1
        for ws in list(self._clients):
            if ws in self._busy and not final:
                continue  # still sending the previous frame to this page: skip this one
            parts = []
            if self._sent_generation.get(ws) != self.live.generation and self.live.scene:
                parts.append(json.dumps(self.live.scene, separators=(",", ":")))
                self._sent_generation[ws] = self.live.generation
            parts.append(text)
            if final:
                with contextlib.suppress(Exception):
                    for part in parts:
                        await ws.send_str(part)
                continue
            self._busy.add(ws)
            task = asyncio.create_task(self._send(ws, parts))
            self._tasks.add(task)
            task.add_done_callback(self._tasks.discard)
        self.push_ms.append((time.perf_counter() - w0) * 1e3)

    async def _send(self, ws: web.WebSocketResponse, parts: list[str]) -> None:
        try:
            for part in parts:
                await ws.send_str(part)
        except (ConnectionError, RuntimeError):
            self._clients.discard(ws)
        finally:
            self._busy.discard(ws)

    # ------------------------------------------------------------------ handlers
    @web.middleware
    async def _host_check(self, request: web.Request, handler: Any) -> web.StreamResponse:
        """Bound to loopback, answer only requests that name loopback (no DNS rebinding)."""
        if self.address.loopback and _host_name(request.host or "") not in LOOPBACK_NAMES:
            return web.Response(status=403, text="this page answers loopback names only")
        response: web.StreamResponse = await handler(request)
        return response

    async def _index(self, _request: web.Request) -> web.Response:
        return web.Response(body=_static("index.html"), content_type="text/html")

    async def _no_icon(self, _request: web.Request) -> web.Response:
        return web.Response(status=204)

    async def _asset(self, request: web.Request) -> web.Response:
        name = request.match_info["name"]
        if name not in STATIC:
            raise web.HTTPNotFound()
        return web.Response(body=_static(name), content_type=STATIC[name])

    async def _scene(self, _request: web.Request) -> web.Response:
        if self.replay is not None:
            return web.json_response(self.replay["scene"])
        if self.live is None or self.live.scene is None:
            return web.json_response({"k": "scene", "vehicles": [], "mode": "live"})
        return web.json_response(self.live.scene)

    async def _frame(self, _request: web.Request) -> web.Response:
        frame = self.live.frame() if self.live is not None else None
        if frame is None:
            raise web.HTTPNotFound(text="no flight yet")
        return web.Response(text=encode_frame(frame, self.pushes), content_type="application/json")

    async def _replay(self, _request: web.Request) -> web.Response:
        if self.replay is None:
            raise web.HTTPNotFound(text="this page is live, not a replay")
        return web.json_response(self.replay, dumps=lambda d: json.dumps(d, separators=(",", ":")))

    async def _vehicle(self, request: web.Request) -> web.Response:
        try:
            sysid = int(request.match_info["sysid"])
        except ValueError:
            raise web.HTTPBadRequest(text="sysid must be an integer") from None
        row = self.live.vehicle_row(sysid) if self.live is not None else None
        if row is None:
            raise web.HTTPNotFound(text=f"no vehicle {sysid} in this flight")
        return web.json_response(row)

    async def _ws(self, request: web.Request) -> web.StreamResponse:
        origin = request.headers.get("Origin")
        if origin is not None and urlsplit(origin).netloc != request.host:
            # a WebSocket is not bound by CORS: another site open in the same browser must
            # not read the swarm through it
            return web.Response(status=403, text="cross-origin WebSocket refused")
        ws = web.WebSocketResponse(heartbeat=None, max_msg_size=1 << 16)
        await ws.prepare(request)
        if self.replay is not None:
            await ws.send_str(json.dumps(self.replay["scene"]))
        self._clients.add(ws)
        try:
            async for msg in ws:  # the page sends nothing we act on; commands are POSTs
                if msg.type == WSMsgType.ERROR:
                    break
        finally:
            self._clients.discard(ws)
            self._busy.discard(ws)
            self._sent_generation.pop(ws, None)
        return ws

    async def _control(self, request: web.Request) -> web.Response:
        action = request.match_info["action"]
        peer = request.remote or "?"
        if not token_ok(request.headers.get(TOKEN_HEADER), self.token):
            why = "control is off (start with --web-control)" if not self.token else "bad token"
            self._log(peer, action, f"refused: {why}")
            return web.json_response({"ok": False, "error": why}, status=403)
        if action not in ACTIONS:
            self._log(peer, action, "refused: unknown action")
            return web.json_response(
                {"ok": False, "error": f"unknown action {action!r}"}, status=404
            )
        flight = self.live.flight if self.live is not None else None
        if flight is None or flight.stopping:
            self._log(peer, action, "refused: no flight running")
            return web.json_response({"ok": False, "error": "no flight running"}, status=409)
        if action == "reload":
            flight.request_priority_reload()  # what SIGHUP does
        else:
            flight.request_stop(then=action)  # what SIGINT does, then hold or land
        text = f"web: {ACTIONS[action]} requested from {peer}"
        flight.note(text)
        self._log(peer, action, "accepted")
        return web.json_response({"ok": True, "action": action, "method": flight.method})

    def _log(self, peer: str, action: str, outcome: str) -> None:
        """Every control attempt, one line, next to the run's tlogs."""
        if self.log_path is None:
            return
        stamp = datetime.now(UTC).isoformat(timespec="milliseconds")
        line = json.dumps({"utc": stamp, "peer": peer, "action": action, "outcome": outcome})
        with self.log_path.open("a", encoding="utf-8") as f:
            f.write(line + "\n")
