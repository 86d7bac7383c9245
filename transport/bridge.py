"""The one asyncio bridge to Zenoh, whose Python API is synchronous.

Rules from ``docs/platform-notes.md`` that this module enforces so nobody else has to:

* a subscriber callback does nothing but hand the sample's key and bytes to the event loop
  (``call_soon_threadsafe``); callbacks run directly on Zenoh's network thread
  (``indirect=False``), so there is no thread per subscriber and no blocking in them;
* ``zenoh.open`` and ``Session.close`` run in a worker thread with a timeout, and the session
  is closed in ``finally`` (an open session with callback subscribers hangs interpreter exit);
* publishers block on congestion instead of dropping: EPOS messages must arrive or the
  round must fail visibly, never stall silently.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import threading
from collections import deque
from collections.abc import Callable, Iterable
from typing import Any, TypeVar

import zenoh

from swarmsense.transport.config import MeshConfig, MeshConfigError

T = TypeVar("T")

INBOX_LIMIT = 200_000
"""Samples buffered per inbox before new ones are dropped (and counted): bounds memory under a flood."""


class MeshError(RuntimeError):
    """The mesh could not be joined or did not answer in time."""


async def in_daemon_thread(fn: Callable[[], T], timeout: float) -> T:
    """Run a blocking Zenoh call off the loop, giving up after ``timeout`` (``TimeoutError``).

    Not ``asyncio.to_thread``: a call stuck in the default executor would also hang
    ``asyncio.run``'s executor shutdown at exit. A daemon thread is simply abandoned.
    """
    loop = asyncio.get_running_loop()
    future: asyncio.Future[T] = loop.create_future()

    def settle(setter: Callable[[Any], None], value: Any) -> None:
        if not future.done():
            setter(value)

    def work() -> None:
        setter: Callable[[Any], None]
        value: Any
        try:
            result = fn()
        except BaseException as exc:
            setter, value = future.set_exception, exc
        else:
            setter, value = future.set_result, result
        with contextlib.suppress(RuntimeError):  # the loop is already closed
            loop.call_soon_threadsafe(settle, setter, value)

    threading.Thread(target=work, name="zenoh-blocking", daemon=True).start()
    return await asyncio.wait_for(asyncio.shield(future), timeout)


class Inbox:
    """Samples from any number of subscriptions, in arrival order, for one asyncio consumer.

    Items are ``(key, payload)`` for data and ``(key, present)`` for liveliness. ``overflow``
    counts samples dropped because the consumer fell ``INBOX_LIMIT`` behind. A deque and one
    waiter future, not ``asyncio.Queue`` + ``wait_for``: the latter costs ~37 us per message
    (a task per wait), which is a sizeable share of a loopback hop.
    """

    def __init__(self, loop: asyncio.AbstractEventLoop, limit: int = INBOX_LIMIT) -> None:
        self._loop = loop
        self._items: deque[tuple[str, Any]] = deque()
        self._waiter: asyncio.Future[None] | None = None
        self._limit = limit
        self.overflow = 0

    def _put(self, item: tuple[str, Any]) -> None:
        if len(self._items) >= self._limit:
            self.overflow += 1
            return
        self._items.append(item)
        waiter = self._waiter
        if waiter is not None and not waiter.done():
            waiter.set_result(None)

    def feed(self, item: tuple[str, Any]) -> None:
        """Thread-safe: called from Zenoh's threads (or the loop's own, for local puts)."""
        with contextlib.suppress(RuntimeError):  # the loop is closed: the process is shutting down
            self._loop.call_soon_threadsafe(self._put, item)

    async def get(self, timeout: float | None = None) -> tuple[str, Any]:
        """The next item; ``TimeoutError`` if none arrives within ``timeout`` seconds."""
        if self._items:
            return self._items.popleft()
        waiter = self._loop.create_future()
        self._waiter = waiter
        timer = None
        if timeout is not None:
            timer = self._loop.call_later(timeout, _expire, waiter)
        try:
            await waiter
        finally:
            self._waiter = None
            if timer is not None:
                timer.cancel()
        return self._items.popleft()

    def get_nowait(self) -> tuple[str, Any] | None:
        return self._items.popleft() if self._items else None

    def __len__(self) -> int:
        return len(self._items)


def _expire(waiter: asyncio.Future[None]) -> None:
    if not waiter.done():
        waiter.set_exception(TimeoutError())


class Mesh:
    """One Zenoh session, used from asyncio. Open with ``async with await Mesh.open(cfg)``."""

    def __init__(self, session: zenoh.Session, loop: asyncio.AbstractEventLoop, mode: str = "peer") -> None:
        self.session = session
        self.mode = mode
        self._loop = loop
        self._declared: list[Any] = []
        self._closed = False

    @classmethod
    async def open(cls, config: MeshConfig, timeout: float = 15.0) -> Mesh:
        zconfig = config.to_zenoh()
        try:
            session = await in_daemon_thread(lambda: zenoh.open(zconfig), timeout)
        except TimeoutError:
            raise MeshError(f"could not open a Zenoh session within {timeout:g} s") from None
        except MeshConfigError:
            raise
        except Exception as exc:  # ZError: bad endpoint, port in use, unreachable connect endpoint
            raise MeshError(f"could not open a Zenoh session: {exc}") from None
        return cls(session, asyncio.get_running_loop(), config.mode)

    async def __aenter__(self) -> Mesh:
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.close()

    @property
    def zid(self) -> str:
        return str(self.session.zid())

    def inbox(self) -> Inbox:
        return Inbox(self._loop)

    # ------------------------------------------------------------------ declarations
    def subscribe(self, key_expr: str, inbox: Inbox) -> None:
        """Deliver ``(key, payload bytes)`` of every sample on ``key_expr`` to ``inbox``."""
        feed = inbox.feed

        def on_sample(sample: zenoh.Sample) -> None:
            feed((str(sample.key_expr), sample.payload.to_bytes()))

        self._declared.append(
            self.session.declare_subscriber(key_expr, zenoh.handlers.Callback(on_sample, indirect=False))
        )

    def watch_liveliness(self, key_expr: str, inbox: Inbox) -> None:
        """Deliver ``(key, True)`` when a token appears (also those present now), ``(key, False)`` when it goes."""
        feed = inbox.feed

        def on_change(sample: zenoh.Sample) -> None:
            feed((str(sample.key_expr), sample.kind == zenoh.SampleKind.PUT))

        self._declared.append(
            self.session.liveliness().declare_subscriber(
                key_expr, zenoh.handlers.Callback(on_change, indirect=False), history=True
            )
        )

    def declare_token(self, key: str) -> Any:
        token = self.session.liveliness().declare_token(key)
        self._declared.append(token)
        return token

    def publisher(self, key: str, express: bool = False) -> zenoh.Publisher:
        """A reliable publisher that blocks on congestion.

        ``express`` sends each message at once instead of batching it: Zenoh's default batching
        holds messages up to 1 ms (``transport/link/tx/queue/batching/time_limit``), which made
        an EPOS iteration over 10 processes take 5.6 ms instead of ~2.
        """
        publisher = self.session.declare_publisher(
            key,
            congestion_control=zenoh.CongestionControl.BLOCK,
            reliability=zenoh.Reliability.RELIABLE,
            express=express,
        )
        self._declared.append(publisher)
        return publisher

    def put(self, key: str, payload: bytes) -> None:
        """A one-off put (telemetry, tests); EPOS traffic uses declared publishers."""
        self.session.put(key, payload, congestion_control=zenoh.CongestionControl.BLOCK)

    async def live_tokens(self, key_expr: str, timeout: float = 1.0) -> set[str] | None:
        """The liveliness tokens on ``key_expr`` now, by a query; None if it did not answer in time.

        A query, not a subscriber: declaring a liveliness subscriber with history makes Zenoh
        replay the known tokens to every liveliness subscriber of the session
        (eclipse-zenoh/zenoh#2071), which a watch must not be fed. Peers answer it from their
        own token table, in well under a millisecond.
        """

        def query() -> set[str]:
            replies = self.session.liveliness().get(key_expr, timeout=timeout)
            return {str(reply.ok.key_expr) for reply in replies if reply.ok is not None}

        try:
            return await in_daemon_thread(query, timeout + 0.5)
        except Exception:  # (a timeout, or a session closing under it): no snapshot this time
            return None

    async def wait_matching(self, publishers: Iterable[zenoh.Publisher], timeout: float) -> list[str]:
        """Wait until every publisher has a matching subscriber; returns the keys still unmatched."""
        waiting = list(publishers)
        deadline = self._loop.time() + timeout
        while True:
            waiting = [p for p in waiting if not p.matching_status.matching]  # type: ignore[attr-defined]  # (the stub says bool)
            if not waiting or self._loop.time() >= deadline:
                return [str(p.key_expr) for p in waiting]
            await asyncio.sleep(0.002)

    async def locators(self, timeout: float = 5.0) -> list[str]:
        """The endpoints this session really listens on (needs ``admin_space``; resolves ``:0`` ports)."""

        def query() -> list[str]:
            kind = "router" if self.mode == "router" else "peer"
            for reply in self.session.get(f"@/{self.zid}/{kind}", timeout=timeout):
                if reply.ok is not None:
                    return list(json.loads(reply.ok.payload.to_string()).get("locators", []))
            return []

        return await in_daemon_thread(query, timeout + 1.0)

    # ------------------------------------------------------------------ shutdown
    async def close(self, timeout: float = 2.0) -> bool:
        """Close the session; ``False`` if Zenoh did not finish within ``timeout`` (caller may hard-exit)."""
        if self._closed:
            return True
        self._closed = True
        self._declared.clear()
        try:
            await in_daemon_thread(self.session.close, timeout)
        except TimeoutError:
            return False
        return True
