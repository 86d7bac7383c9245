"""Loopback blocks for emulated worlds: every emulated fleet on this machine gets addresses of its own.

Linux answers on the whole of 127.0.0.0/8, so an emulated drone can have an address to itself
without any configuration. A fleet takes whole blocks ``127.x.y.0/24`` (hosts ``.1`` .. ``.254``),
``x`` from 1 (127.0.0.0/16 stays for what is pinned by hand: ``127.0.0.1``'s services, missions
that name their hosts). A block is *claimed* with a lock that the kernel grants to one process
only and releases when that process ends, however it ends: an abstract Unix socket named after
the block (Linux), or an ``flock`` on a file named after it elsewhere. Two launches started at
the same instant cannot both win a block; a crashed launch leaves nothing to clean up.

The claim is the only thing held: the drones then bind ``(host, 0)`` on their block's addresses,
and their ports are whatever the kernel gave (announced afterwards, never guessed before).
"""

from __future__ import annotations

import contextlib
import os
import random
import socket
import sys
import tempfile
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

HOSTS_PER_BLOCK = 254
"""Addresses ``.1`` .. ``.254`` of a /24 (``.0`` and ``.255`` are left alone)."""
TRIES = 200
"""Blocks tried (at random) before giving up: 65,024 exist, so only a machine holding most of them fails."""


class LoopbackError(RuntimeError):
    """No free block could be claimed; ``str()`` says why."""


@dataclass
class Claim:
    """Blocks held by this process: their hosts, in order. ``release()`` (or the process's end) frees them."""

    blocks: list[tuple[int, int]]
    _locks: list[socket.socket | IO[bytes]] = field(default_factory=list, repr=False)

    @property
    def prefixes(self) -> list[str]:
        """``"127.x.y."`` of each block."""
        return [f"127.{x}.{y}." for x, y in self.blocks]

    def hosts(self, count: int) -> list[str]:
        """The first ``count`` addresses of the claim (block after block)."""
        every = [f"{prefix}{k}" for prefix in self.prefixes for k in range(1, HOSTS_PER_BLOCK + 1)]
        if count > len(every):
            raise LoopbackError(f"{count} addresses asked of a claim of {len(every)}")
        return every[:count]

    def host(self, k: int) -> str:
        """The ``k``-th address (from 1) of the claim."""
        return self.hosts(k)[-1]

    def release(self) -> None:
        for lock in self._locks:
            with contextlib.suppress(OSError):
                lock.close()
        self._locks.clear()

    def __enter__(self) -> Claim:
        return self

    def __exit__(self, *exc: object) -> None:
        self.release()


def claim(count: int, rng: random.Random | None = None) -> Claim:
    """Blocks enough for ``count`` addresses, each won by this process alone (``LoopbackError`` if none is free)."""
    needed = max(1, -(-count // HOSTS_PER_BLOCK))
    rng = rng or random.Random()
    held = Claim([])
    for _ in range(TRIES):
        if len(held.blocks) == needed:
            return held
        block = (rng.randint(1, 254), rng.randint(0, 255))
        if block in held.blocks:
            continue
        lock = _lock(block)
        if lock is not None:
            held.blocks.append(block)
            held._locks.append(lock)
    if len(held.blocks) == needed:
        return held
    held.release()
    raise LoopbackError(f"no free loopback block for {count} emulated drones after {TRIES} tries")


def _lock(block: tuple[int, int]) -> socket.socket | IO[bytes] | None:
    """The block's lock if this process won it, else None (another process holds it)."""
    name = f"swarmsense-loopback-127.{block[0]}.{block[1]}"
    if sys.platform.startswith("linux"):
        sock = socket.socket(socket.AF_UNIX, socket.SOCK_DGRAM)
        try:
            sock.bind("\0" + name)  # the abstract namespace: no file, gone with the process
        except OSError:
            sock.close()
            return None
        return sock
    folder = Path(tempfile.gettempdir()) / "swarmsense-loopback"
    folder.mkdir(mode=0o1777, exist_ok=True)
    return file_lock(folder / f"{name}.lock")


def file_lock(path: Path) -> IO[bytes] | None:
    """An exclusive ``flock`` on ``path`` (made if missing) held by this process until the handle is
    closed or the process ends, or None when another process holds it."""
    import fcntl

    handle = open(path, "ab")  # noqa: SIM115 (held open: the lock lives as long as the handle)
    with contextlib.suppress(OSError):
        os.chmod(path, 0o666)
    try:
        fcntl.flock(handle.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
    except OSError:
        handle.close()
        return None
    return handle
