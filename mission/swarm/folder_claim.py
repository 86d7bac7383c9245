"""A run folder one launch at a time: two launches on one machine never write into one folder.

A launch holds its folder's ``logs/launch.lock`` (an ``flock``, ``drivers.loopback.file_lock``)
from the moment its command line is known good until its process ends. The default folder, when
another launch holds it, becomes ``FOLDER-2``, ``FOLDER-3``, ...; a folder the user named is refused.
"""

from __future__ import annotations

from pathlib import Path
from typing import IO

from swarmsense.drivers.loopback import file_lock

FOLDER_LOCK = "launch.lock"
"""In a run folder's ``logs/``: held by the launch writing the folder, released when it ends."""


class FolderInUse(RuntimeError):
    """Another launch is writing the run folder; ``str()`` names it."""


class FolderClaim:
    """A run folder this process alone writes (``claim_folder``); the lock goes with the process."""

    def __init__(self, folder: Path, handle: IO[bytes]) -> None:
        self.folder, self._handle = folder, handle

    def release(self) -> None:
        self._handle.close()


def claim_folder(folder: Path, numbered: bool) -> FolderClaim:
    """The run folder ``folder``, locked for this process. Taken by another launch: with ``numbered``
    (the default folder, not one the user named) the first free of ``folder-2``, ...; else ``FolderInUse``."""
    for k in range(1, 1000 if numbered else 2):
        candidate = folder if k == 1 else folder.with_name(f"{folder.name}-{k}")
        (candidate / "logs").mkdir(parents=True, exist_ok=True)
        handle = file_lock(candidate / "logs" / FOLDER_LOCK)
        if handle is not None:
            return FolderClaim(candidate, handle)
    raise FolderInUse(f"{folder}: another launch on this machine is writing this run folder now (give another --out)")
