"""The live view in a browser (``watch --web``, ``launch --web``): an aiohttp server on the same loop.

Read-only: it serves what the ``Dashboard`` knows and sends nothing to the mesh.

* ``/``: one self-contained page (``web_page.html``: no CDN, works offline);
* ``/events``: Server-Sent Events: the whole view (``state``) four times a second and a
  ``frame`` message when a drone's cell picture comes (the page then fetches it);
* ``/state.json``: the view as JSON (``Dashboard.state``);
* ``/frame/<id>.jpg``: a drone's latest cell picture.

Bound to anything but loopback, the view serves only with its token: a random one unless given,
carried by the URL it prints (``?token=...``) and kept by the page for ``/events`` and the
pictures; compared in constant time; without it: 401. (A mission's live positions and pictures
are not for whoever reaches the port.) Given a certificate and its key (``--web-cert``, e.g. a
deploy profile's ``router.pem``), it serves HTTPS only: the token then never crosses the network
in clear.

Each browser has a bounded queue: one that does not keep up (a slow link, a tab that never
reads) is dropped, never waited for, so 100 clients cost the mesh side nothing but the copies.
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import ipaddress
import json
import secrets
import socket
import ssl
import time
from dataclasses import dataclass
from importlib import resources
from pathlib import Path
from typing import Any

from aiohttp import web

from swarmsense.mission.live.dashboard import Dashboard
from swarmsense.transport.keys import agent_of

STATE_HZ = 4.0
"""How often the page gets the whole view (it is a few kB for ten drones)."""
QUEUE = 32
"""Messages a client may be behind (8 s of views) before it is dropped."""
SEND_BUFFER = 32 * 1024
"""Bytes the kernel holds for a client (loopback would grow it to megabytes: minutes of views)."""


class WebError(RuntimeError):
    """The web view could not start (its port in use, a bad address): one line for the operator."""


def parse_address(text: str) -> tuple[str, int]:
    """``[HOST:]PORT`` -> (host, port); the host is 127.0.0.1 unless given."""
    host, _, port = text.rpartition(":")
    host = host.strip("[]") or "127.0.0.1"
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        raise WebError(f"--web {text!r}: expected [HOST:]PORT, e.g. 8080 or 0.0.0.0:8080")
    return host, int(port)


@dataclass(frozen=True)
class WebAddress:
    """Where the view listens and, for HTTPS, the server side of TLS (``tls_context``)."""

    host: str
    port: int
    tls: ssl.SSLContext | None = None


def web_address(text: str, certificate: str | None = None, key: str | None = None) -> WebAddress:
    """``--web [HOST:]PORT`` with ``--web-cert``/``--web-key``; the key defaults to the deploy
    profile's naming (``router.pem`` -> ``router-key.pem`` beside it). The certificate is loaded
    now: a bad one is the operator's one-line mistake before the mission, not after it starts."""
    host, port = parse_address(text)
    if certificate is None:
        if key is not None:
            raise WebError("--web-key needs --web-cert (the certificate the key belongs to)")
        return WebAddress(host, port)
    cert_path = Path(certificate)
    key_path = Path(key) if key is not None else cert_path.with_name(f"{cert_path.stem}-key{cert_path.suffix}")
    return WebAddress(host, port, tls_context(cert_path, key_path))


def tls_context(certificate: Path, key: Path) -> ssl.SSLContext:
    """The server side of HTTPS (TLS 1.2 or later) with ``certificate`` and its ``key`` (PEM)."""
    for flag, path in (("--web-cert", certificate), ("--web-key", key)):
        if not path.is_file():
            raise WebError(f"{flag}: {path} is not a file")
    context = ssl.create_default_context(ssl.Purpose.CLIENT_AUTH)
    context.minimum_version = ssl.TLSVersion.TLSv1_2
    try:
        context.load_cert_chain(certificate, key)
    except (ssl.SSLError, ValueError) as exc:
        raise WebError(f"--web-cert {certificate} with key {key}: not a PEM certificate and its key ({exc})") from None
    return context


def is_loopback(host: str) -> bool:
    """Whether ``host`` is this machine only (127.0.0.0/8, ::1, localhost)."""
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return host == "localhost"


def page() -> bytes:
    return resources.files("swarmsense.mission.live").joinpath("web_page.html").read_bytes()


class _Client:
    def __init__(self) -> None:
        self.queue: asyncio.Queue[bytes | None] = asyncio.Queue(maxsize=QUEUE)
        self.task: asyncio.Task | None = None


class WebView:
    """Serves ``dashboard`` over HTTP until ``stop``; ``notify`` after each sample fed to it."""

    def __init__(
        self,
        dashboard: Dashboard,
        host: str = "127.0.0.1",
        port: int = 8080,
        token: str | None = None,
        tls: ssl.SSLContext | None = None,
    ) -> None:
        self.dashboard = dashboard
        self.host, self.port = host, port
        self.tls = tls
        """HTTPS when set (``tls_context``): the only way the view is served then."""
        self.token = token if token is not None else (None if is_loopback(host) else secrets.token_urlsafe(18))
        """What a request must carry (``?token=``) to be served; None on loopback."""
        self.refused = 0
        """Requests refused for a missing or wrong token."""
        self.clients: set[_Client] = set()
        self.dropped = 0
        """Clients dropped for not keeping up."""
        self.sent = 0
        """SSE messages queued, over all clients."""
        self._runner: web.AppRunner | None = None
        self._ticker: asyncio.Task | None = None
        self._page = page()

    @classmethod
    def at(cls, dashboard: Dashboard, address: WebAddress) -> WebView:
        return cls(dashboard, address.host, address.port, tls=address.tls)

    @property
    def url(self) -> str:
        scheme = "https" if self.tls is not None else "http"
        return f"{scheme}://{self.host}:{self.port}/" + (f"?token={self.token}" if self.token else "")

    @web.middleware
    async def _guard(self, request: web.Request, handler: Any) -> web.StreamResponse:
        if self.token is not None:
            given = request.query.get("token", "")
            if not hmac.compare_digest(given.encode("utf-8"), self.token.encode("utf-8")):
                self.refused += 1
                raise web.HTTPUnauthorized(text="this view needs its token: open the URL that swarmsense printed")
        return await handler(request)

    async def start(self) -> None:
        app = web.Application(middlewares=[self._guard])
        app.router.add_get("/", self._index)
        app.router.add_get("/events", self._events)
        app.router.add_get("/state.json", self._state)
        app.router.add_get("/frame/{drone:\\d+}.jpg", self._frame)
        self._runner = web.AppRunner(app, access_log=None, handle_signals=False)
        await self._runner.setup()
        site = web.TCPSite(self._runner, self.host, self.port, ssl_context=self.tls)
        try:
            await site.start()
        except OSError as exc:
            await self._runner.cleanup()
            raise WebError(f"--web {self.host}:{self.port}: {exc.strerror or exc}") from None
        if self.port == 0:  # (tests: any free port)
            self.port = self._runner.addresses[0][1]
        self._ticker = asyncio.create_task(self._tick())

    async def stop(self) -> None:
        if self._ticker is not None:
            self._ticker.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await self._ticker
        for client in list(self.clients):
            self._drop(client, counted=False)
        if self._runner is not None:
            await self._runner.cleanup()

    # ------------------------------------------------------------------ feeding
    def notify(self, key: str, value: bytes | bool) -> None:
        """After the dashboard took a sample: a new picture goes out at once (the rest with the view)."""
        if isinstance(value, bool) or not key.endswith("/frame"):
            return
        drone = agent_of(key)
        view = self.dashboard.drones.get(drone) if drone is not None else None
        if view is not None and view.last_frame is not None:
            self._broadcast({"type": "frame", "drone": drone, "cell": view.last_frame["cell"], "n": view.frames})

    def _broadcast(self, message: dict[str, Any]) -> None:
        data = b"data: " + json.dumps(message, separators=(",", ":")).encode() + b"\n\n"
        for client in list(self.clients):
            try:
                client.queue.put_nowait(data)
                self.sent += 1
            except asyncio.QueueFull:
                self._drop(client)

    def _drop(self, client: _Client, counted: bool = True) -> None:
        self.clients.discard(client)
        if counted:
            self.dropped += 1
        if client.task is not None:
            client.task.cancel()

    async def _tick(self) -> None:
        while True:
            await asyncio.sleep(1.0 / STATE_HZ)
            if self.clients:
                self._broadcast({"type": "state", "state": self.dashboard.state(time.monotonic())})

    # ------------------------------------------------------------------ routes
    async def _index(self, request: web.Request) -> web.Response:
        return web.Response(body=self._page, content_type="text/html", charset="utf-8")

    async def _state(self, request: web.Request) -> web.Response:
        return web.json_response(self.dashboard.state())

    async def _frame(self, request: web.Request) -> web.Response:
        view = self.dashboard.drones.get(int(request.match_info["drone"]))
        if view is None or view.last_frame is None:
            raise web.HTTPNotFound(text="no picture from that drone yet")
        headers = {"Cache-Control": "no-store"}
        return web.Response(body=view.last_frame["jpeg"], content_type="image/jpeg", headers=headers)

    async def _events(self, request: web.Request) -> web.StreamResponse:
        response = web.StreamResponse(
            headers={"Content-Type": "text/event-stream", "Cache-Control": "no-cache", "X-Accel-Buffering": "no"}
        )
        await response.prepare(request)
        sock = request.transport.get_extra_info("socket") if request.transport is not None else None
        if sock is not None:  # a small send buffer: a browser that stopped reading shows in seconds, not minutes
            sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER)
        client = _Client()
        client.task = asyncio.current_task()
        self.clients.add(client)
        first = {"type": "state", "state": self.dashboard.state()}
        try:
            await response.write(b"retry: 1000\ndata: " + json.dumps(first).encode() + b"\n\n")
            while (data := await client.queue.get()) is not None:
                await response.write(data)
        except (asyncio.CancelledError, ConnectionResetError):
            pass  # dropped for not keeping up, the browser went away, or the view stopped
        finally:
            self.clients.discard(client)
        return response
