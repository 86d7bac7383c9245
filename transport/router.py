"""A Zenoh router in Python (``swarmsense router``): the relay of multi-machine deployments.

The PyPI package has no ``zenohd``; a session in ``mode: "router"`` does the same routing
with the same JSON5 configuration keys. Peers and clients connect to it; it relays between
them (peers alone do not relay for each other).
"""

from __future__ import annotations

import asyncio
import signal
from collections.abc import Callable

from swarmsense.transport.bridge import Mesh
from swarmsense.transport.config import MeshConfig

DEFAULT_LISTEN = "tcp/[::]:7447"
"""zenohd's default endpoint, used when neither ``--listen`` nor a config file gives one."""

LOCAL_ROUTER = "tcp/127.0.0.1:7447"
"""Where the operator's commands (watch, replay, land-all, replan) connect when given no ``--connect``."""


async def serve(
    config: MeshConfig, on_ready: Callable[[str, list[str]], None], stop: asyncio.Event | None = None
) -> None:
    """Run a router until ``stop`` is set or SIGINT/SIGTERM arrives; ``on_ready(zid, locators)`` once listening."""
    stop = stop or asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    async with await Mesh.open(config) as mesh:
        on_ready(mesh.zid, await mesh.locators())
        await stop.wait()
