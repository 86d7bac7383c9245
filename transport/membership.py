"""Who is on the mesh, from liveliness tokens: a plain state object fed by the bridge's events.

A token ``.../alive/<id>`` appears when an agent joins and disappears when its process
exits (within milliseconds: the socket closes) or hangs or is cut off (after the lease,
~1 s). ``Membership`` records both, and when each member was seen first and last.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass, field

from swarmsense.transport.keys import last_id


@dataclass
class Membership:
    """The set of present ids under one liveliness prefix, compared with the expected ones."""

    expected: frozenset[int]
    present: set[int] = field(default_factory=set)
    seen: set[int] = field(default_factory=set)
    departed: dict[int, float] = field(default_factory=dict)
    strangers: set[int] = field(default_factory=set)
    complete_at: float | None = None

    @classmethod
    def of(cls, expected: Iterable[int]) -> Membership:
        return cls(frozenset(expected))

    def update(self, key: str, present: bool) -> tuple[int, bool] | None:
        """Apply one liveliness event; returns ``(id, present)`` for expected ids, else None."""
        agent = last_id(key)
        if agent is None:
            return None
        if agent not in self.expected:
            if present:
                self.strangers.add(agent)
            else:
                self.strangers.discard(agent)
            return None
        if present:
            self.present.add(agent)
            self.seen.add(agent)
            if self.complete_at is None and self.complete:
                self.complete_at = time.monotonic()
        else:
            self.present.discard(agent)
            self.departed[agent] = time.monotonic()
        return agent, present

    @property
    def complete(self) -> bool:
        return self.expected <= self.present

    @property
    def missing(self) -> list[int]:
        return sorted(self.expected - self.present)

    @property
    def all_seen(self) -> bool:
        """Every expected id was present at some point (for "done" tokens, which vanish at exit)."""
        return self.expected <= self.seen

    @property
    def never_seen(self) -> list[int]:
        return sorted(self.expected - self.seen)
