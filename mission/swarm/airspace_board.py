"""What an agent knows of the shared airspace: every member's spans and progress, and the schedule.

Each agent keeps one board, fed from ``drone/<id>/airspace`` (every drone's spans for the round
and how far it has got, republished with its telemetry, so a lost message is replaced within a
quarter second) and from the mission's events (a failure or a departed agent freezes that
drone's airspace until it is known down). Once the spans of every member of the round are in,
the board computes the round's schedule (``deconflict.schedule``); every agent computes the same
one from the same messages. A drone may start span ``k`` when ``may_start`` says so.

The board is sans-IO: it is fed, it answers, and it sets an event when something changed.
"""

from __future__ import annotations

import asyncio
import time
from dataclasses import dataclass
from typing import Any

from swarmsense.mission.flight.deconflict import (
    FROZEN_S,
    ORDERS_TRIED,
    Point,
    Schedule,
    Span,
    Trip,
    best_schedule,
    near,
    parts,
)

SPANS_WAIT_S = 10.0
"""Real seconds a drone waits for the spans of every member of its round; then it stands down (on
the ground) or lands where it is (in the air), rather than fly without knowing the others' plans."""


@dataclass
class _Claim:
    trip: Trip
    progress: int


@dataclass
class _Frozen:
    """A drone that may still hover in the space it held: its current span and the next two, until ``until``."""

    segments: list[tuple[Point, Point]]
    until: float  # time.monotonic()


class AirspaceBoard:
    def __init__(
        self,
        clearance_cm: float,
        max_airborne: int,
        time_factor: float,
        gap_s: float = 1.0,
        rooms: dict[int, str] | None = None,
    ) -> None:
        self.rooms = dict(rooms or {})
        """Each drone's airspace (``fleet.drones[].airspace``): a schedule per room, no waits across."""
        self.clearance_cm = clearance_cm
        self.max_airborne = max_airborne
        self.time_factor = time_factor
        self.gap_s = gap_s
        self.round: str | None = None
        self.order: list[int] = []
        self.claims: dict[int, _Claim] = {}
        self.down: set[int] = set()
        """Members of this round known on the ground for good (landed, stayed, failed before takeoff)."""
        self.frozen: dict[int, _Frozen] = {}
        self.schedules: dict[str, Schedule] = {}
        """This round's schedule of each room, once the spans of all its members are in."""
        self.dropped = 0
        """Airspace messages dropped as malformed (a bad span, a progress out of range)."""
        self.stale = 0
        """Messages of another round, of a drone not in this one, or older than what the board has
        (reordered): ignored."""
        self._early: dict[int, dict[str, Any]] = {}
        """The newest message of each drone for a round this agent has not begun yet (it may be
        a moment behind the others): replayed when that round begins."""
        self.round_began: float | None = None
        self.schedule_s = 0.0
        """Seconds this board spent computing schedules, on its process's event loop."""
        self.version = 0
        """Counts the changes: a waiter that read it before looking misses none (``changed``)."""
        self._waiters: set[asyncio.Future[None]] = set()

    # ------------------------------------------------------------------ rounds
    def start_round(self, round_id: str, order: list[int]) -> None:
        """A new round (or the flight home at the end): its members in trip order, no spans yet."""
        self.round, self.order = round_id, list(order)
        self.claims, self.down, self.schedules = {}, set(), {}
        self.round_began = time.monotonic()
        early, self._early = self._early, {}
        for drone, body in early.items():
            if body.get("round") == round_id:
                self.feed(drone, body)
        self._bump()

    def feed(self, drone: int, body: dict[str, Any]) -> None:
        """One ``drone/<id>/airspace`` message (already checked to be from ``drone``)."""
        if body.get("round") != self.round:
            self.stale += 1  # another round's: late (harmless), or early (kept for when it begins)
            if isinstance(body.get("round"), str):
                self._early[drone] = body
            return
        if drone not in self.order:
            self.stale += 1  # not a member of this round (another partition's, or another room's round)
            return
        try:
            spans = [Span.from_wire(v) for v in body["spans"]]
            airborne = bool(body["airborne"])
            progress = int(body["progress"])
        except (KeyError, TypeError, ValueError):
            self.dropped += 1
            return
        claim = self.claims.get(drone)
        # Progress counts the spans of the trip the schedule holds (a parked drone's gained two).
        count = len(claim.trip.spans) if claim is not None else len(spans)
        if not -1 <= progress <= 2 * count:
            self.dropped += 1
            return
        if claim is None:
            self.claims[drone] = _Claim(Trip(spans, airborne), progress)
            self._try_schedule()
        elif progress > claim.progress:
            claim.progress = progress
        elif progress < claim.progress:
            self.stale += 1  # reordered: an older message; progress only grows
            return
        else:
            return
        if progress == 2 * count:
            self.down.add(drone)
        self._bump()

    def room(self, drone: int) -> str:
        return self.rooms.get(drone, "shared")

    def members_of(self, room: str) -> list[int]:
        return [d for d in self.order if self.room(d) == room]

    def schedule_of(self, drone: int) -> Schedule | None:
        return self.schedules.get(self.room(drone))

    @property
    def schedule(self) -> Schedule | None:
        """The schedule of the only room (tests and one-room missions); None until it is made."""
        return next(iter(self.schedules.values())) if len(self.schedules) == 1 else None

    def _try_schedule(self) -> None:
        for room in sorted({self.room(d) for d in self.order}):
            members = self.members_of(room)
            if room in self.schedules or not all(d in self.claims for d in members):
                continue
            trips = {d: self.claims[d].trip for d in members}
            # Trying orders costs ~4 ms each on the event loop (the paper's ten trips: ~20 ms for
            # the first, which works out the geometry): only while nobody is in the air (a held
            # drone's keeper must not wait for it). Every agent decides this alike.
            tries = 1 if any(t.airborne for t in trips.values()) else ORDERS_TRIED
            made = self._schedule(members, trips, tries)
            self.schedules[room] = made
            for drone in made.landed_in_place + made.parked:
                self.claims[drone].trip = made.trips[drone]  # the spans the others now wait for

    def _schedule(self, members: list[int], trips: dict[int, Trip], tries: int) -> Schedule:
        """``best_schedule``, timed (``schedule_s``): it runs on the event loop of the process that
        hosts this board (all its agents share it), and a hundred trips take a second or two."""
        began = time.perf_counter()
        made = best_schedule(members, trips, self.clearance_cm, self.gap_s, self.max_airborne, tries)
        self.schedule_s += time.perf_counter() - began
        return made

    def landed(self, drone: int) -> None:
        """``drone`` is on the ground for good (its ``landed``/``skipped`` event, or a failure on the ground)."""
        self.down.add(drone)
        self.frozen.pop(drone, None)
        self._bump()

    def freeze(self, drone: int) -> None:
        """``drone`` failed, or its agent left: it may still hover in its current span or a next one.

        Its current span and the next two: a leg's pieces are short, and a progress message may
        have been lost just before (it is republished with telemetry, not at once). It keeps them
        (across rounds) until a Tello that hears nothing has surely landed. One that never took
        off is simply down.
        """
        claim = self.claims.get(drone)
        if claim is None or claim.progress < 0:
            if claim is not None:
                self.landed(drone)
            return
        span = max(0, claim.progress // 2)
        segments = [(s.a, s.b) for s in claim.trip.spans[span : span + 3]]
        self.frozen[drone] = _Frozen(segments, time.monotonic() + FROZEN_S / self.time_factor)
        self._bump()

    # ------------------------------------------------------------------ answers
    def ended(self, drone: int, part: int) -> bool:
        if drone in self.down:
            return True
        frozen = self.frozen.get(drone)
        if frozen is not None and time.monotonic() >= frozen.until:
            return True  # it landed by itself by now
        claim = self.claims.get(drone)
        return claim is not None and claim.progress > part

    def _frozen_near(self, drone: int, span: int, made: Schedule) -> list[int]:
        """The frozen drones (of its room) whose space span ``span`` of ``drone`` would come near."""
        if not self.frozen:
            return []  # (the usual case: asked at every change of the board, so not laid out for nothing)
        now = time.monotonic()
        mine = parts(drone, made.trips[drone], 0.0)[2 * span : 2 * span + 2]
        return [
            other
            for other, frozen in self.frozen.items()
            if other != drone
            and self.room(other) == self.room(drone)
            and now < frozen.until
            and any(near(p.a, p.b, a, b, self.clearance_cm) for p in mine for a, b in frozen.segments)
        ]

    def may_start(self, drone: int, span: int) -> tuple[bool, str]:
        """Whether ``drone`` may start span ``span`` now, and if not, whom it waits for."""
        made = self.schedule_of(drone)
        if made is None:
            missing = [d for d in self.members_of(self.room(drone)) if d not in self.claims]
            return False, f"spans of drones {missing}"
        if drone not in made.after:
            return True, ""  # a member without spans: it does not fly this round
        if span >= len(made.after[drone]):
            return False, f"its span {span} is not in the schedule"  # a bug, never a free pass
        waiting = sorted({o for o, part in made.after[drone][span] if not self.ended(o, part)})
        frozen = self._frozen_near(drone, span, made)
        if waiting or frozen:
            who = ", ".join(str(d) for d in sorted(set(waiting) | set(frozen)))
            return False, f"drones {who}"
        return True, ""

    def may_take_off(self, drone: int) -> tuple[bool, str]:
        """Whether ``drone`` may take off now: its takeoff span is clear, and what the schedule put
        before its takeoff near its trip has ended (``Schedule.before_takeoff``)."""
        allowed, waiting_for = self.may_start(drone, 0)
        made = self.schedule_of(drone)
        if not allowed or made is None or drone not in made.after:
            return allowed, waiting_for
        late = made.before_takeoff(drone, self.ended)
        if late:
            return False, f"drones {', '.join(map(str, late))} (ahead of it on its way)"
        return True, ""

    def spans_overdue(self, drone: int) -> bool:
        return (
            self.schedule_of(drone) is None
            and self.round_began is not None
            and time.monotonic() - self.round_began > SPANS_WAIT_S
        )

    def landed_in_place(self, drone: int) -> bool:
        made = self.schedule_of(drone)
        return made is not None and drone in made.landed_in_place

    def _bump(self) -> None:
        self.version += 1
        for waiter in self._waiters:
            if not waiter.done():
                waiter.set_result(None)
        self._waiters.clear()

    async def changed(self, since: int, timeout: float) -> None:
        """Wait until something changed after ``version`` was ``since`` (or ``timeout`` real seconds passed)."""
        if self.version != since:
            return
        waiter: asyncio.Future[None] = asyncio.get_running_loop().create_future()
        self._waiters.add(waiter)
        try:
            await asyncio.wait_for(waiter, max(0.0, timeout))
        except TimeoutError:
            pass
        finally:
            self._waiters.discard(waiter)
