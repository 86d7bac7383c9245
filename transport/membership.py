"""Who is on the mesh, from liveliness tokens: a plain state object fed by the bridge's events.

A token ``.../alive/<id>`` appears when an agent joins and disappears when its process
exits (within milliseconds: the socket closes) or hangs or is cut off (after the lease,
2 s). ``Membership`` records both, and when each member was seen first and last.

A vanished token is not yet a departure. A process that was only slow (CPU-starved, or
paused by the OS for longer than the lease) loses its links, and its tokens with them, and
reconnects the moment it runs again: its tokens come back within milliseconds. So a
vanished member is a *suspect* for ``CONFIRM_S``; only one still absent after that has
left (``due``). A killed member is thus known within ``CONFIRM_S``, a frozen or cut-off one
within the lease plus ``CONFIRM_S`` (4 s), and a pause of up to about that long is survived.

``CONFIRM_S`` was 1 s, and a busy 2-core host (three CPU hogs beside ten agents, two of them
paused) failed rounds with "member 7 left the mesh" for a member that was never paused: a token
can vanish *before* the lease runs out, when another peer's links close and reopen (the peer
that carried it), and then stays away for as long as its member is paused. At 1 s the CPU-hog
test failed 3 runs of 7 here; at 2 s it passed 11 of 11 (5 of them beside a fourth hog), as it
did at 3 s (10 of 10), which would have put a frozen member's detection past the 5 s step timeout.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass, field

from swarmsense.transport.keys import agent_of

CONFIRM_S = 2.0
"""How long a vanished token has to come back before its member counts as gone (real s)."""


@dataclass
class Membership:
    """The set of present ids under one liveliness prefix, compared with the expected ones."""

    expected: frozenset[int]
    present: set[int] = field(default_factory=set)
    seen: set[int] = field(default_factory=set)
    departed: dict[int, float] = field(default_factory=dict)
    strangers: set[int] = field(default_factory=set)
    complete_at: float | None = None
    suspects: dict[int, float] = field(default_factory=dict)
    """Members whose token vanished and has not come back: monotonic time it vanished."""
    returned: int = 0
    """Tokens that vanished and came back (departures that were not: a slow or paused member)."""
    away_s: float = 0.0
    """The longest a returned token stayed away (real s): how close a return came to ``CONFIRM_S``."""

    @classmethod
    def of(cls, expected: Iterable[int]) -> Membership:
        return cls(frozenset(expected))

    def update(self, key: str, present: bool) -> tuple[int, bool] | None:
        """Apply one liveliness event; returns ``(id, present)`` for expected ids, else None."""
        agent = agent_of(key)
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
            vanished = self.suspects.pop(agent, None)
            if vanished is not None:
                self.returned += 1
                self.away_s = max(self.away_s, time.monotonic() - vanished)
            if self.complete_at is None and self.complete:
                self.complete_at = time.monotonic()
        elif agent in self.present:
            self.present.discard(agent)
            self.departed[agent] = self.suspects[agent] = time.monotonic()
        return agent, present

    def due(self, now: float | None = None, confirm_s: float = CONFIRM_S) -> list[int]:
        """The suspects absent for ``confirm_s`` or longer: they have left."""
        now = time.monotonic() if now is None else now
        return sorted(a for a, at in self.suspects.items() if now - at >= confirm_s)

    def next_due(self, confirm_s: float = CONFIRM_S) -> float | None:
        """Monotonic time the earliest suspect is confirmed gone, or None without suspects."""
        return min(self.suspects.values()) + confirm_s if self.suspects else None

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
