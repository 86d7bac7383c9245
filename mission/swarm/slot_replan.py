"""Re-planning a mission over slots at a slot's boundary: where each drone starts the slots left.

A trigger during slot ``s`` lets the slot fly on; when its sorties have ended, every agent plans
the slots from ``s + 1`` among the members that can still fly (``MissionMonitor.usable``), each
of its drones from a ``SlotStart``: the station it stands on (every member's landing events say
who stands where: ``MissionMonitor.on_station``), the battery it read last, plus what the
station gives it before the next slot begins, and the seconds still required per slot (the
operator's new requirements, when a ``replan`` brought some, for every slot left). A drone that
flies no more and stands on a station keeps its place there for the rest of the mission
(``SlotStart.blocked``): no plan lands another drone on it.
"""

from __future__ import annotations

from dataclasses import replace

from swarmsense.mission.flight.executor import FlightResult
from swarmsense.mission.model.mission_file import Mission
from swarmsense.mission.model.sorties import SlotStart, charged_j, usable_at


def remaining_rows(mission: Mission, first: int, requirements: list[float] | None) -> tuple[tuple[float, ...], ...]:
    """Seconds required per slot and cell from slot ``first`` on (nothing before it: those slots are
    flown); ``requirements`` (one slot's, the operator's) replace every slot's left."""
    rows = mission.slot_requirements()
    return tuple(
        tuple(0.0 for _ in row) if slot < first else tuple(map(float, requirements or row))
        for slot, row in enumerate(rows)
    )


def battery_read(flights: list[FlightResult]) -> float:
    """The battery (%) a drone read last: its last sortie's landing, else its takeoff; 100 for a
    drone that never flew (it stood on its pad, full)."""
    for result in reversed(flights):
        for read in (result.battery_end, result.battery_start):
            if read is not None and read >= 0:
                return float(read)
    return 100.0


def slot_start(mission: Mission, boundary: SlotStart, station: int | None, percent: float, left_s: float) -> SlotStart:
    """Where the round of ``boundary`` (its first slot, what is left, its members, the blocked
    stations) starts a drone: on ``station`` (or its pad) with ``percent`` of its battery, charged
    for the ``left_s`` drone seconds until that slot begins. A swap that does not fit in them
    counts no charge (the flight waits on the station for the battery it needs)."""
    usable = usable_at(mission, percent)
    if station is not None:
        charged = charged_j(mission.stations[station], mission, usable, left_s)
        usable = usable if charged is None else charged
    return replace(boundary, usable_j=usable, station=station)
