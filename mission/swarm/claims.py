"""One drone's claims on the shared airspace: its spans for the round, its progress, on the mesh.

The flight reports each span it starts and each arrival (``begin``, ``arrived``, ``landed``);
every report is put on ``drone/<id>/airspace`` at once and fed to the agent's own board, and
the whole state is put again with every telemetry sample, so a lost message is replaced and a
late one (older progress) is ignored by the others' boards.
"""

from __future__ import annotations

from typing import Any

from swarmsense.mission.flight.deconflict import Trip
from swarmsense.mission.swarm.airspace_board import AirspaceBoard
from swarmsense.transport.bridge import Mesh
from swarmsense.transport.envelope import pack
from swarmsense.transport.keys import KeySpace


class DroneClaim:
    def __init__(self, board: AirspaceBoard, mesh: Mesh, keys: KeySpace, run: int, drone: int, trip: Trip) -> None:
        self.board = board
        self.mesh = mesh
        self.keys = keys
        self.run = run
        self.drone = drone
        self.round = board.round
        self.spans = trip.spans
        self.airborne = trip.airborne
        self.progress = -1
        self.messages = 0
        """Airspace messages this drone put on the mesh (republications included)."""
        self.changes = 0
        """Of them, the ones that said something new (a span begun, an arrival, a landing)."""

    def body(self) -> dict[str, Any]:
        return {
            "round": self.round,
            "spans": [s.to_wire() for s in self.spans],
            "airborne": self.airborne,
            "progress": self.progress,
        }

    def publish(self) -> None:
        """Put the whole state (again); the board of this agent hears it at once."""
        if self.board.round != self.round:
            return  # a later round began: this claim is over
        body = self.body()
        self.board.feed(self.drone, body)
        self.mesh.put(self.keys.airspace(self.drone), pack(self.keys.mission, self.run, 0, self.drone, body))
        self.messages += 1

    def _advance(self, progress: int) -> None:
        if progress > self.progress:
            self.progress = progress
            self.changes += 1
            self.publish()

    # ------------------------------------------------------------------ what the flight reports
    def may_start(self, span: int) -> tuple[bool, str]:
        if self.board.round != self.round:
            return False, "a new round"
        return self.board.may_start(self.drone, span)

    def summary(self) -> dict[str, Any]:
        """For the records: this drone's part of the schedule and what it cost on the mesh."""
        schedule = self.board.schedule_of(self.drone) if self.board.round == self.round else None
        mine = None if schedule is None else schedule.starts.get(self.drone)
        return {
            "round": self.round,
            "airspace": self.board.room(self.drone),
            "order": self.board.members_of(self.board.room(self.drone)),
            "spans": len(self.spans),
            "nominal_starts_s": None if mine is None else [round(t, 2) for t in mine],
            "nominal_end_s": None if schedule is None else round(schedule.end_s, 2),
            "waits": None if schedule is None else schedule.waits(self.drone),
            "landed_in_place": self.lands_in_place(),
            "parked": self.parked(),
            "messages": self.messages,
            "changes": self.changes,
            "dropped": self.board.dropped,
            "stale": self.board.stale,
            "schedule_s": round(self.board.schedule_s, 3),
        }

    def may_take_off(self) -> tuple[bool, str]:
        if self.board.round != self.round:
            return False, "a new round"
        return self.board.may_take_off(self.drone)

    def begin(self, span: int) -> None:
        self._advance(2 * span)

    def arrived(self, span: int) -> None:
        self._advance(2 * span + 1)

    def landed(self) -> None:
        held = self.board.claims.get(self.drone) if self.board.round == self.round else None
        self._advance(2 * len(held.trip.spans if held is not None else self.spans))  # (a parked trip has two more)

    def scheduled(self) -> bool:
        return self.board.round == self.round and self.board.schedule_of(self.drone) is not None

    def parked(self) -> bool:
        made = self.board.schedule_of(self.drone)
        return made is not None and self.drone in made.parked

    def overdue(self) -> bool:
        return self.board.spans_overdue(self.drone)

    def lands_in_place(self) -> bool:
        """The schedule found no way for this held drone's route: it lands where it hovers instead."""
        return self.board.landed_in_place(self.drone)

    @property
    def version(self) -> int:
        return self.board.version

    async def changed(self, since: int, timeout: float) -> None:
        await self.board.changed(since, timeout)
