"""Where a test's emulated world lives: loopback addresses of its own, never written by hand.

Tests run in parallel (pytest-xdist), beside a user's own missions: every emulated drone a test
starts gets an address of a loopback block claimed for that test alone (``drivers.loopback``, the
same claim a launch makes), every port is 0 (bound, then read), and launched missions leave their
hosts out (the fleet claims its own block). This is the one file of the tests that writes a
loopback address (``LOOPBACK``, for sockets bound to any free port on it); ``test_house`` checks.
"""

from __future__ import annotations

import socket
from collections.abc import Iterator
from contextlib import contextmanager

from swarmsense.drivers.loopback import Claim, claim

LOOPBACK = "127.0.0.1"
"""Bind here, port 0, for a test's own client sockets, routers and web views."""
LOOPBACK_ANY = f"tcp/{LOOPBACK}:0"
"""A Zenoh endpoint on any free loopback port."""


class World:
    """A test's loopback block: ``host(k)`` its ``k``-th address (from 1), ``prefix`` ``"127.x.y."``."""

    def __init__(self, held: Claim) -> None:
        self.claim = held
        self.prefix = held.prefixes[0]

    def host(self, k: int = 1) -> str:
        return self.claim.host(k)

    def hosts(self, count: int) -> list[str]:
        return self.claim.hosts(count)

    def span(self, first: int, last: int) -> str:
        """``fleet scan``'s range form of addresses ``first``..``last`` of the block."""
        return f"{self.host(first)}-{self.host(last)}"


_PROCESS: list[World] = []


def this_process() -> World:
    """The block this test process holds for as long as it runs (each pytest-xdist worker its own):
    for a module's constants, since a process runs one test at a time. Its drones take any free port
    (``port=0``), so a socket a test left behind never stands in the next one's way."""
    if not _PROCESS:
        _PROCESS.append(World(claim(1)))
    return _PROCESS[0]


def host(k: int = 1) -> str:
    """Address ``k`` of this process's block (``this_process``)."""
    return this_process().host(k)


@contextmanager
def world_of_its_own() -> Iterator[World]:
    with claim(1) as held:
        yield World(held)


def free_port(host: str = LOOPBACK, kind: int = socket.SOCK_DGRAM) -> int:
    """A port free on ``host`` now (for what must be told a port before it binds one itself: a
    router's command line, a web view's): the kernel's pick, released at once."""
    with socket.socket(socket.AF_INET, kind) as probe:
        probe.bind((host, 0))
        return probe.getsockname()[1]


def emulated(log: dict, drone: int) -> dict:
    """Drone ``drone``'s entry in an emulator's log (``emulator.json``, keyed by host): found by its id."""
    return next(entry for key, entry in log.items() if key != "airspace" and entry.get("drone") == drone)
