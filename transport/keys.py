"""The key-space ``swarmsense/<mission>/...`` (ARCHITECTURE.md, "Key-space").

Every key an agent publishes names its own id: at the end (``alive/<k>``, ``epos/<run>/up/<k>``)
or after ``drone/`` (``drone/<k>/telemetry``), so one access-control rule per agent ("agent k
may publish only keys of agent k") secures the mesh. ``control`` is the one key without an id:
operators publish it. ``parse`` is the one reader of keys: strict, a key that does not have one
of these shapes gives ``None``, never an exception.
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

    def cohda(self, run: int, agent: int) -> str:
        """An agent's COHDA step publications (the ``cohda`` method over the mesh), for its neighbours."""
        return f"{self.root}/epos/{run}/cohda/{agent}"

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

    def receipt(self, drone: int) -> str:
        """A recorder's answer to the agent's last batch: whether it holds the whole folder."""
        return f"{self.root}/drone/{drone}/receipt"

    @property
    def control(self) -> str:
        return f"{self.root}/control"


DRONE_KINDS = frozenset({"plan", "telemetry", "event", "airspace", "frame", "records", "receipt"})
EPOS_KINDS = frozenset({"up", "down", "cohda", "done"})


@dataclass(frozen=True)
class Key:
    """What a key says: its mission, its kind, the agent it names (None for ``control``), its round."""

    mission: str
    kind: str
    """"alive", "up", "down", "done", "control", or a drone key's last part ("telemetry", ...)."""
    agent: int | None = None
    run: int | None = None

    @property
    def is_drone(self) -> bool:
        return self.kind in DRONE_KINDS


def parse(key: str) -> Key | None:
    """The parts of a swarmsense key, or None for any other shape (a foreign or malformed key)."""
    parts = key.split("/")
    if len(parts) < 3 or parts[0] != PREFIX or not _CHUNK.match(parts[1]):
        return None
    mission, rest = parts[1], parts[2:]
    if rest == ["control"]:
        return Key(mission, "control")
    if len(rest) == 2 and rest[0] == "alive":
        agent = _id(rest[1])
        return None if agent is None else Key(mission, "alive", agent)
    if len(rest) == 3 and rest[0] == "drone" and rest[2] in DRONE_KINDS:
        agent = _id(rest[1])
        return None if agent is None else Key(mission, rest[2], agent)
    if len(rest) == 4 and rest[0] == "epos" and rest[2] in EPOS_KINDS:
        run, agent = _id(rest[1]), _id(rest[3])
        return None if run is None or agent is None else Key(mission, rest[2], agent, run)
    return None


def _id(text: str) -> int | None:
    return int(text) if text.isdigit() and len(text) <= 9 else None


def agent_of(key: str) -> int | None:
    """The agent a key names (``.../alive/7``, ``.../epos/2/up/7``, ``.../drone/7/event`` -> 7), or None."""
    parsed = parse(key)
    return None if parsed is None else parsed.agent
