"""The key-space ``swarmsense/<mission>/...`` of ``docs/architecture.md``.

Every key an agent publishes ends with its own id, so one access-control rule per agent
("agent k may publish only keys of agent k") secures the mesh. Parsing is strict: a key
that does not have the expected shape gives ``None``, never an exception.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

PREFIX = "swarmsense"
_CHUNK = re.compile(r"^[A-Za-z0-9_\-]+$")


@dataclass(frozen=True)
class KeySpace:
    """Keys of one mission."""

    mission: str

    def __post_init__(self) -> None:
        if not _CHUNK.match(self.mission):
            raise ValueError(f"mission id {self.mission!r} is not a valid key chunk (letters, digits, '_', '-')")

    @property
    def root(self) -> str:
        return f"{PREFIX}/{self.mission}"

    # membership
    def alive(self, agent: int) -> str:
        return f"{self.root}/alive/{agent}"

    @property
    def alive_all(self) -> str:
        return f"{self.root}/alive/*"

    # EPOS rounds
    def up(self, run: int, child: int) -> str:
        return f"{self.root}/epos/{run}/up/{child}"

    def down(self, run: int, parent: int) -> str:
        return f"{self.root}/epos/{run}/down/{parent}"

    def done(self, run: int, agent: int) -> str:
        """Liveliness token: the agent finished round ``run`` and everything it sent is out."""
        return f"{self.root}/epos/{run}/done/{agent}"

    def done_all(self, run: int) -> str:
        return f"{self.root}/epos/{run}/done/*"

    # drones
    def plan(self, drone: int) -> str:
        return f"{self.root}/drone/{drone}/plan"

    def telemetry(self, drone: int) -> str:
        return f"{self.root}/drone/{drone}/telemetry"

    def event(self, drone: int) -> str:
        return f"{self.root}/drone/{drone}/event"

    def airspace(self, drone: int) -> str:
        """The drone's claims on the shared airspace: its spans for the round and its progress."""
        return f"{self.root}/drone/{drone}/airspace"

    def frame(self, drone: int) -> str:
        """The downward camera's picture of each sensed cell (a JPEG of a few kB)."""
        return f"{self.root}/drone/{drone}/frame"

    def records(self, drone: int) -> str:
        """The agent's folder as it grows (its records' lines, its small files): for a recorder elsewhere."""
        return f"{self.root}/drone/{drone}/records"

    @property
    def control(self) -> str:
        return f"{self.root}/control"


def last_id(key: str) -> int | None:
    """The agent id a key ends with (``.../alive/7`` -> 7), or None if it does not end with one."""
    tail = key.rsplit("/", 1)[-1]
    if not tail.isdigit() or len(tail) > 9:
        return None
    return int(tail)
