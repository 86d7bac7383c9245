"""The flying phase of a mission over slots: each slot's sorties flown as a round of trips of its own.

A plan over slots (``model.sorties``) says, per slot, whether the drone flies, which cells, and
whether it lands on a station to charge. The hangar flies slot after slot: slot ``s`` begins
``s * slot_s`` drone seconds after this agent's choice ended (every agent of an emulated fleet
reads one clock; real Tellos fly at x1, so the agents' few real milliseconds apart are
milliseconds), and not before every member's sortie of slot ``s - 1`` ended (the monitor's round),
so a slot's sorties share the airspace only with each other. Each slot is a round of the trip
order and of the airspace (``"<run>.<slot>"``): every member claims its spans, the sortie's
takeoff at its pad or at the station it charged on and its landing at its station or its pad,
and the same schedule keeps them apart; a drone that does not fly a slot claims none (the stay
plan). The stations' places were shared out when the plans were drawn, so no two drones plan
one place at one boundary.

A re-planning trigger (a failure, a landing at the reserve, an agent lost, energy drift, an
operator's ``replan``) does not hold anyone: the slot flies on as planned (``monitor.slotted``),
and at its end the agents re-plan the slots left from where each drone stands
(``slot_replan``). A land-all or a stop ends the slots, as does a drone of this process whose
sortie did not land, or did not stay, where its plan has it: flown from there, its dead reckoning
would start from the wrong place.
"""

from __future__ import annotations

import asyncio
from dataclasses import dataclass
from typing import Any

from swarmsense.mission.flight.executor import FlightResult
from swarmsense.mission.model.mission_file import Mission
from swarmsense.mission.model.sorties import SortiePlan, slot_leg, slot_places, sortie_in, standing, station_wait_s
from swarmsense.mission.results.records import RecordWriter
from swarmsense.mission.swarm.flying_phase import Hangar, SlotTrips
from swarmsense.mission.swarm.telemetry import Outlet, send_telemetry


@dataclass
class SlotsFlown:
    """What ``fly_slots`` flew: each hosted drone's sorties in order, and where it stopped."""

    flights: dict[int, list[FlightResult]]
    ended: tuple[int, str] | None = None
    """(the last slot flown, why no more are), or None: every slot was flown (or a stop came)."""


async def fly_slots(
    hangar: Hangar, run: int, plans: dict[int, SortiePlan], order: list[int], origin: float, first: int = 0
) -> SlotsFlown:
    """Fly the slots from ``first`` of the hosted drones' ``plans`` in turn (slot ``s`` begins
    ``origin + s * slot_s`` on the drone clock): each drone's trips, in order."""
    mission, monitor, clock = hangar.mission, hangar.monitor, hangar.clock
    slot_s = float(mission.mission.slot_s or 0.0)
    flown = SlotsFlown({d: [] for d in plans})
    for slot in range(first, mission.mission.slot_count):
        if not await _until(hangar, run, plans, slot, origin + slot * slot_s):
            break
        legs = {d: slot_leg(mission, plan, slot) for d, plan in plans.items()}
        places = {d: slot_places(mission, plan, slot, d) for d, plan in plans.items()}
        charge = {d: station_wait_s(mission, k) for d, plan in plans.items() if (k := standing(plan, slot)) is not None}
        results = await hangar.fly(run, legs, order, SlotTrips(slot, places, charge))
        for drone, result in results.items():
            flown.flights[drone].append(result)
            if legs[drone].route:
                record = sortie_record(mission, plans[drone], slot, result, _took_off(hangar, drone, origin))
                hangar.writers[drone].write("sortie", run=run, **record)
        await monitor.wait_round_over(mission.execution.wait_timeout_s, clock)
        ended = _why_slots_end(hangar, results, {d for d, leg in legs.items() if leg.route})
        if ended is not None:
            flown.ended = (slot, ended)
            break
    return flown


def _took_off(hangar: Hangar, drone: int, origin: float) -> float | None:
    flight = hangar.monitor.flights.get(drone)
    at = None if flight is None else flight.took_off_at
    return None if at is None else at - origin


def sortie_record(
    mission: Mission, plan: SortiePlan, slot: int, result: FlightResult, takeoff_s: float | None
) -> dict[str, Any]:
    """One flown sortie as the records keep it: on the mission clock (drone seconds since the
    choice ended), the batteries read at takeoff and landing, and the station it landed on (null:
    its pad, or it did not land as planned)."""
    planned = sortie_in(plan, slot)
    assert planned is not None
    landed = result.status == "landed"
    return {
        "slot": slot,
        "status": result.status,
        "cells": list(planned.cells),
        "takeoff_s": takeoff_s,
        "landing_s": None if takeoff_s is None or not landed else takeoff_s + result.time_s,
        "battery_takeoff": result.battery_start if result.battery_start >= 0 else None,
        "battery_landing": result.battery_end,
        "station": planned.station if landed else None,
        "energy_measured_j": result.energy_measured_j,
        "energy_planned_j": planned.energy_j,
    }


def _why_slots_end(hangar: Hangar, results: dict[int, FlightResult], flying: set[int]) -> str | None:
    """Why no more slots are flown after this one, as planned (None: the next one is; a trigger: the
    slots left are re-planned). A hosted drone of ``flying`` whose sortie did not land (skipped
    too: for want of the airspace's claims, say) is not where any plan has it take off, and ends
    them, unless it flies no more (``monitor.failed``: the reserve's landing, a failure)."""
    monitor = hangar.monitor
    if monitor.land_all:
        return "land-all"
    expected = {d: "landed" if d in flying else "skipped" for d in results}
    astray = [d for d, r in results.items() if r.status != expected[d]]
    # A re-plan leaves out a drone that flies no more; without one (a cascade raised no trigger)
    # its plan's next sortie would take off from where it did not land.
    ends = [d for d in astray if d not in monitor.failed] or (astray if monitor.trigger is None else [])
    return f"drone {ends[0]}'s sortie ended {results[ends[0]].status}" if ends else monitor.trigger


async def _until(hangar: Hangar, run: int, plans: dict[int, SortiePlan], slot: int, start: float) -> bool:
    """Wait on the ground for the slot's start (drone time), each drone's telemetry (at the
    mission's rate) saying whether it charges (and on which station) or waits; False if the
    mission is stopped meanwhile (looked at with every sample)."""
    clock, monitor = hangar.clock, hangar.monitor
    while (left := start - clock.now()) > 0:
        if monitor.land_all:
            return False
        for drone, plan in plans.items():
            _waiting_sample(hangar, run, drone, plan, slot, left)
        await asyncio.sleep(min(1.0 / hangar.mission.execution.telemetry_hz, max(left / clock.factor, 0.002)))
    return not monitor.land_all


def _waiting_sample(hangar: Hangar, run: int, drone: int, plan: SortiePlan, slot: int, left: float) -> None:
    station = standing(plan, slot)
    body = {"state": "waiting" if station is None else "charging", "station": station, "slot": slot,
            "slot_in_s": round(left, 1), "map": hangar.mission.map_summary(slot)}  # fmt: skip
    writer: RecordWriter = hangar.writers[drone]
    send_telemetry(Outlet(hangar.mesh, hangar.keys, writer), run, drone, body)
