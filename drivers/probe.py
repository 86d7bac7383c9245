"""Finding Tellos on a network: one UDP socket asks many hosts the SDK's read commands.

``fleet scan`` needs to learn, for a whole lab network, which address answers as a Tello and
with which serial, SDK, battery, temperature and Wi-Fi signal, without disturbing anything:
only read commands (after ``command``, which puts a drone in SDK mode and starts nothing), at
a bounded rate (``rate`` new hosts a second, ``parallel`` at once), each with a bounded
timeout, all from one local port (replies are told apart by their source address). A host
that does not answer ``command`` in time is skipped after that one datagram.

``fleet station`` sends the EDU's ``ap SSID PASSWORD`` to a drone in access-point mode (out of
the box at 192.168.10.1): it answers ``ok`` and reboots onto that network.

Not djitellopy: its ``Tello`` binds the fixed ports 8889/8890 per process and is made for one
drone it already knows; a scan asks hundreds of addresses that are mostly not drones.
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import time
from dataclasses import asdict, dataclass, field
from typing import Any, cast

TELLO_PORT = 8889
MAX_TARGET = 256
"""Addresses one TARGET may stand for (a /24 at most): a scan is for a lab network, not the internet."""
MAX_SCAN = 1024
"""Addresses one scan may probe in all."""
QUERIES = ("sn?", "sdk?", "battery?", "temp?", "wifi?")


class ScanError(ValueError):
    """A scan target that names too much or nothing; ``str()`` says which and why."""


def parse_targets(targets: list[str]) -> list[str]:
    """Hosts from ``TARGET...``: an address or name, a range ``A-B`` (or ``A-N``: the last number),
    or a CIDR network; at most ``MAX_TARGET`` addresses each and ``MAX_SCAN`` in all, in order,
    each once."""
    hosts: list[str] = []
    for target in targets:
        target = target.strip()
        if "/" in target:
            try:
                network = ipaddress.ip_network(target, strict=False)
            except ValueError as exc:
                raise ScanError(f"{target}: not a network ({exc})") from None
            if network.num_addresses > MAX_TARGET:
                raise ScanError(f"{target}: {network.num_addresses} addresses, more than {MAX_TARGET} (a /24 at most)")
            found = [str(a) for a in (network.hosts() if network.num_addresses > 2 else network)]
        elif "-" in target and target.replace("-", "").replace(".", "").isdigit():
            first_text, last_text = target.split("-", 1)
            try:
                first = ipaddress.IPv4Address(first_text)
                last = (
                    ipaddress.IPv4Address(last_text)
                    if "." in last_text
                    else ipaddress.IPv4Address(f"{first_text.rsplit('.', 1)[0]}.{last_text}")
                )
            except ValueError as exc:
                raise ScanError(f"{target}: not a range of addresses ({exc})") from None
            count = int(last) - int(first) + 1
            if count < 1:
                raise ScanError(f"{target}: the range ends before it begins")
            if count > MAX_TARGET:
                raise ScanError(f"{target}: {count} addresses, more than {MAX_TARGET}")
            found = [str(first + k) for k in range(count)]
        elif target:
            found = [target]
        else:
            raise ScanError("an empty target")
        hosts += [h for h in found if h not in hosts]
        if len(hosts) > MAX_SCAN:
            raise ScanError(f"{len(hosts)} addresses in all, more than {MAX_SCAN}")
    return hosts


@dataclass
class Found:
    """What one host answered (``serial`` None: no Tello answered there)."""

    host: str
    serial: str | None = None
    sdk: str | None = None
    battery: int | None = None
    temperature_c: tuple[int, int] | None = None
    wifi_snr: int | None = None
    reply_ms: float | None = None
    """Round trip of ``command``."""
    problems: list[str] = field(default_factory=list)
    """Queries that got no reply or a reply that does not parse."""

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


class _Replies(asyncio.DatagramProtocol):
    def __init__(self) -> None:
        self.queues: dict[str, asyncio.Queue[str]] = {}
        self.transport: asyncio.DatagramTransport | None = None
        self.foreign = 0
        """Datagrams from a host not being asked (or not text): dropped."""

    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        # A datagram endpoint's transport (asyncio's class for it does not derive from DatagramTransport).
        self.transport = cast(asyncio.DatagramTransport, transport)

    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        queue = self.queues.get(addr[0])
        if queue is None or addr[1] != TELLO_PORT or queue.qsize() > 16:
            self.foreign += 1
            return
        queue.put_nowait(data.decode("utf-8", errors="replace").strip())


class SdkProbe:
    """One local UDP port asking Tello SDK read commands of many hosts (``async with``)."""

    def __init__(self, bind_host: str = "0.0.0.0", port: int = 0, timeout_s: float = 0.5) -> None:
        self.bind_host = bind_host
        self.port = port
        self.timeout_s = timeout_s
        self._replies = _Replies()

    async def __aenter__(self) -> SdkProbe:
        loop = asyncio.get_running_loop()
        await loop.create_datagram_endpoint(lambda: self._replies, local_addr=(self.bind_host, self.port))
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._replies.transport is not None:
            self._replies.transport.close()

    async def ask(self, host: str, command: str, timeout_s: float | None = None) -> str | None:
        """Send ``command`` once to ``host``:8889; its reply, or None after the timeout."""
        queue = self._replies.queues.setdefault(host, asyncio.Queue())
        while not queue.empty():
            queue.get_nowait()  # a late reply to an earlier question
        assert self._replies.transport is not None
        self._replies.transport.sendto(command.encode("ascii"), (host, TELLO_PORT))
        with contextlib.suppress(TimeoutError):
            return await asyncio.wait_for(queue.get(), timeout_s or self.timeout_s)
        return None

    async def probe(self, host: str) -> Found:
        """``command``, then the read queries, one after the other; stops at the first silence."""
        found = Found(host)
        began = time.monotonic()
        reply = await self.ask(host, "command")
        if reply is None:
            self._replies.queues.pop(host, None)
            return found
        found.reply_ms = round((time.monotonic() - began) * 1000, 1)
        if reply.lower() != "ok":
            found.problems.append(f"command: {reply!r}")
        for query in QUERIES:
            answer = await self.ask(host, query)
            if answer is None:
                found.problems.append(f"{query} no reply")
                break
            try:
                read_reply(found, query, answer)
            except ValueError:
                found.problems.append(f"{query} {answer!r}")
        self._replies.queues.pop(host, None)
        return found

    async def scan(self, hosts: list[str], rate: float = 50.0, parallel: int = 32) -> list[Found]:
        """Probe every host: at most ``rate`` begun a second and ``parallel`` at once; in ``hosts``' order."""
        gate = asyncio.Semaphore(parallel)

        async def one(k: int, host: str) -> Found:
            await asyncio.sleep(k / rate)
            async with gate:
                return await self.probe(host)

        return list(await asyncio.gather(*(one(k, h) for k, h in enumerate(hosts))))


def read_reply(into: Any, query: str, answer: str) -> None:
    """Set ``into``'s field for a read query (``serial``, ``sdk``, ``battery``, ``temperature_c``,
    ``wifi_snr``) from its reply; ``ValueError`` for a reply that does not parse (``fleet check`` too)."""
    if query == "sn?":
        if not answer or answer.lower() in ("ok", "error") or not answer.isalnum():
            raise ValueError(answer)
        into.serial = answer
    elif query == "sdk?":
        if not answer.isdigit():
            raise ValueError(answer)
        into.sdk = answer
    elif query == "battery?":
        into.battery = int(answer)
    elif query == "temp?":
        into.temperature_c = parse_temperature(answer)
    elif query == "wifi?":
        into.wifi_snr = int(answer)


def parse_temperature(answer: str) -> tuple[int, int]:
    """``temp?``'s reply (``"55~58C"``: the lowest and highest of its sensors) -> (55, 58); ValueError otherwise."""
    low, high = answer.removesuffix("C").split("~")
    return int(low), int(high)


async def station(host: str, ssid: str, password: str, timeout_s: float = 3.0) -> str | None:
    """``command`` then ``ap SSID PASSWORD`` to ``host``; the reply to ``ap`` (None: no answer)."""
    async with SdkProbe(timeout_s=timeout_s) as probe:
        if await probe.ask(host, "command") is None:
            return None
        return await probe.ask(host, f"ap {ssid} {password}")
