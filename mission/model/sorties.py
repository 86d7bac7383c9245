"""Plans over time: a drone's sorties over the mission's slots, and the charging between them.

A mission of several slots (``[mission] slots``, ``slot_s``) requires sensing per slot and cell.
A drone's plan says, for each slot, whether it flies and which cells (a tour drawn as the
one-slot plans are: ``plans.min_cells`` to ``max_cells`` cells among those its slot requires,
``plans.hover_seconds`` each), and after which sorties it lands on a station to charge instead of
on its pad. The plan's vector is the hover seconds per slot and cell, slot after slot, which the
swarm's choice (EPOS, or any method) matches against the requirements as it does one slot's.

The stations' places are shared out beforehand, so that no choice of plans can put more drones
on a station than it holds: between slot ``s`` and ``s + 1`` (a *boundary*), the ``P`` places of
all stations go to ``P`` drones in turn (drone ranks ``s P``, ``s P + 1``, ... modulo the fleet),
and only a drone holding a place there may plan to charge then. A drone that charges lands its
slot-``s`` sortie on the station, charges until slot ``s + 1`` begins (or has its battery swapped)
and takes off from there; its next tour keeps its pad tour's order of cells, with the station
as the end it leaves from (and, if it charges again, the end it returns to).

A sortie's time and energy count what a flight spends beyond its hovers and travel
(``CELL_ALLOWANCE_S`` a cell, ``SORTIE_ALLOWANCE_S`` a sortie: settling, fixes, takeoff and
landing), as hovering. Planned as if each sortie takes off when its slot begins (a drone
landing later charges less: with ``charge_w`` the charge is the power times the time left in
the slot; a swap needs ``swap_s`` of it; flown, a drone waits on its station for the charge).
Each plan must keep its battery non-negative in usable energy, fit each sortie in its slot,
and is drawn reproducibly from (seed, drone); ``plans.count`` of them, so the choice's input
stays as large as a one-slot mission's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarmsense.mission.model.grid import Grid, pad_cm
from swarmsense.mission.model.mission_file import TELLO_FULL_CHARGE_S, Mission, MissionError, StationSpec
from swarmsense.mission.model.plans import MAX_DRAWS_PER_PLAN, Plan, agent_rng, draw_cells, make_plan, stay_plan

SHARED_P = 0.5
"""Chance that a drawn plan's sorties fly the drone's parts of one shared partition (the rest draw
their cells as one-slot plans do)."""
PARTITIONS = 4
"""Shared partitions per slot (each a different cut of the slot's cells into one part per drone):
few, so that each agent holds several plans of each, and the agents' plans of one match."""
FLY_P = 0.8
"""Chance that a drawn plan flies a slot it can (the rest of its slots it stays on the ground)."""
CHARGE_P = 0.8
"""Chance that a drawn plan charges at a place it holds, after a sortie that left its battery short of full."""
CELL_ALLOWANCE_S = 11.0
"""Drone seconds a flown sortie spends at each cell beyond its hover and its share of the travel:
the move's settle and reply, the fix by the frame, the battery readings. Measured 10-11 s a cell
at x50 on 2 cores (a fix's registration and each query take real milliseconds, which the factor
turns into drone seconds; at x1 it is a few seconds). Planned as hovering, in time and energy:
without it a sortie drawn to fit the battery came down at the reserve (12.8 kJ flown, 11.5 kJ planned)."""
SORTIE_ALLOWANCE_S = 20.0
"""Drone seconds a flown sortie spends beyond its cells: takeoff, the descent to the sensing
height, the landing and the battery's settle (measured 17-19 s at x50), planned as hovering."""


@dataclass(frozen=True)
class Sortie:
    """One planned flight in one slot, on the mission clock (drone seconds from its start)."""

    slot: int
    cells: tuple[int, ...]
    takeoff_s: float
    landing_s: float
    energy_j: float
    battery_takeoff: float
    """Battery (% of the pack, as the drone reports it) at takeoff, planned."""
    battery_landing: float
    station: int | None
    """The station (index in ``[[stations]]``) it lands on to charge; None: its own pad."""
    charged_to: float | None = None
    """Battery (%) it takes off with next, after the charge; None when it does not charge."""
    distance_m: float = 0.0
    travel_s: float = 0.0


@dataclass(frozen=True)
class SortiePlan(Plan):
    """A plan over the slots: ``hover`` is slots x cells long; ``route`` every sortie's cells in order."""

    sorties: tuple[Sortie, ...] = ()
    start: int | None = None
    """The station it stands on when its first slot begins (a re-planned plan's); None: its pad."""


@dataclass(frozen=True)
class SlotStart:
    """Where a re-planning round over slots starts a drone: the first slot still to fly, the usable
    energy it will have when that slot begins (a drone on a station counts the charge it gets by
    then), the station it stands on (None: its pad), the seconds still required per slot and cell
    (slots x cells, the slots before ``slot`` unused), and the round's members (the stations'
    places and the shared partitions are theirs)."""

    slot: int
    usable_j: float
    station: int | None
    remaining: tuple[tuple[float, ...], ...]
    members: tuple[int, ...]
    blocked: tuple[int, ...] = ()
    """Stations a drone that flies no more stands on: one place fewer each, for the rest of the mission."""


def station_places(
    mission: Mission, ranks: list[int] | None = None, blocked: tuple[int, ...] = (), first: int = 0
) -> dict[tuple[int, int], int]:
    """(drone, slot) -> station: who may charge after its sortie in that slot, and where (from slot
    ``first`` on, among ``ranks``: a re-planning round's members; ``blocked``: a place taken for good)."""
    places = [k for k, station in enumerate(mission.stations) for _ in range(station.capacity)]
    for k in blocked:
        if k in places:  # (more drones on a station than its places is not a plan's doing)
            places.remove(k)
    ranks = mission.fleet.ids if ranks is None else ranks
    given: dict[tuple[int, int], int] = {}
    for slot in range(first, mission.mission.slot_count - 1):
        for j, station in enumerate(places[: len(ranks)]):
            given[ranks[(slot * len(places) + j) % len(ranks)], slot] = station
    return given


def charge_w(station: StationSpec, mission: Mission) -> float:
    """The station's charging power: its own, or a Tello pack's full charge in ``TELLO_FULL_CHARGE_S``."""
    return station.charge_w if station.charge_w is not None else mission.drone.battery_energy_j / TELLO_FULL_CHARGE_S


def charged_j(station: StationSpec, mission: Mission, battery_j: float, time_s: float) -> float | None:
    """The usable energy after ``time_s`` on the station (None: a swap that does not fit in it)."""
    full = mission.drone.usable_energy_j
    if station.swap_s is not None:
        return full if station.swap_s <= time_s else None
    return min(full, battery_j + charge_w(station, mission) * max(0.0, time_s))


def _percent(mission: Mission, usable_j: float) -> float:
    """Usable energy left as the pack's percentage (the unusable share stays in the pack)."""
    pack = mission.drone.battery_energy_j
    return 100.0 - 100.0 * (mission.drone.usable_energy_j - usable_j) / pack


def _leg_m(a: tuple[float, float], b: tuple[float, float]) -> float:
    return math.dist(a, b) / 100.0


def _sortie_m(mission: Mission, tour: Plan, home: tuple[float, float], start: tuple[float, float],
              end: tuple[float, float]) -> float:  # fmt: skip
    """Metres of ``tour``'s cells in its order from ``start`` to ``end`` (the pad tour with its ends moved)."""
    grid = Grid.of(mission.map)
    first, last = grid.centre_cm(tour.route[0]), grid.centre_cm(tour.route[-1])
    inner = tour.distance_m - _leg_m(home, first) - _leg_m(last, home)
    return inner + _leg_m(start, first) + _leg_m(last, end)


def shared_part(
    mission: Mission, drone: int, slot: int, index: int, seed: int, start: SlotStart | None = None
) -> list[int] | None:
    """Drone ``drone``'s part of the slot's partition ``index``: the slot's cells in sectors around the
    map's centre (from an angle drawn from the seed), one sector per drone in rank order. Every agent
    computes the same partitions on its own, so plans from one partition tile the slot between the
    drones (which the choice can then take together); None when the part's size is outside
    ``plans.min_cells``..``max_cells`` (with ``start``: of what is left, among its members)."""
    rows = mission.slot_requirements() if start is None else start.remaining
    candidates = [cell for cell, need in enumerate(rows[slot]) if need > 1e-9]
    ranks = mission.fleet.ids if start is None else list(start.members)
    if not candidates:
        return None
    grid = Grid.of(mission.map)
    turn = float(np.random.default_rng(np.random.SeedSequence([seed, slot, index, 0x5107])).random())
    centre = (mission.map.width_cm / 2, mission.map.height_cm / 2)

    def angle(cell: int) -> float:
        x, y = grid.centre_cm(cell)
        return (math.atan2(y - centre[1], x - centre[0]) / (2 * math.pi) - turn) % 1.0

    ordered = sorted(candidates, key=lambda c: (angle(c), c))
    rank, count = ranks.index(drone), len(ranks)
    part = sorted(ordered[rank * len(ordered) // count : (rank + 1) * len(ordered) // count])
    spec = mission.plans
    return part if spec.min_cells <= len(part) <= spec.max_cells else None


class _Drawer:
    """Draws one drone's plans over the slots: what every draw needs, worked out once."""

    def __init__(self, mission: Mission, drone: int, seed: int, start: SlotStart | None = None) -> None:
        self.mission, self.drone, self.seed, self.start = mission, drone, seed, start
        self.power = mission.power_of(drone)
        self.home = pad_cm(mission, drone)
        self.slots, self.slot_s = mission.mission.slot_count, float(mission.mission.slot_s or 0.0)
        self.first = 0 if start is None else start.slot
        rows = mission.slot_requirements() if start is None else start.remaining
        self.candidates = [[c for c, need in enumerate(row) if need > 1e-9] for row in rows]
        if start is None:
            self.places = station_places(mission)
        else:
            self.places = station_places(mission, list(start.members), start.blocked, start.slot)
        self.parts = {
            (slot, k): shared_part(mission, drone, slot, k, seed, start)
            for slot in range(self.first, self.slots)
            for k in range(PARTITIONS)
        }
        self._tours: dict[tuple[int, ...], Plan] = {}

    def tour(self, slot: int, partition: int | None, rng: np.random.Generator) -> Plan | None:
        """A pad tour over cells the slot requires: the drone's part of shared partition ``partition``,
        or (None, or a part of a size the plans do not allow) cells drawn as one-slot plans draw them.
        None when the slot requires no cell."""
        spec, candidates = self.mission.plans, self.candidates[slot]
        if not candidates:
            return None
        cells = None if partition is None else self.parts[slot, partition]
        if cells is None:
            high = min(spec.max_cells, len(candidates))
            cells = draw_cells(rng, candidates, min(spec.min_cells, high), high)
        key = tuple(cells)
        if key not in self._tours:
            self._tours[key] = make_plan(cells, self.mission, self.power, spec.hover_seconds, pad=self.home)
        return self._tours[key]

    def draw(self, rng: np.random.Generator) -> SortiePlan | None:
        """One plan over the slots (a slot whose drawn sortie does not fit is a slot on the ground), or
        None: no sortie at all, or a drone on a station with no sortie that fits its next slot."""
        mission, start = self.mission, self.start
        battery, at = mission.drone.usable_energy_j, None  # (at: the station it stands on, or None: its pad)
        if start is not None:
            battery, at = start.usable_j, start.station
        hover = np.zeros(self.slots * mission.map.cells)
        sorties: list[Sortie] = []
        distance = travel = 0.0
        partition = int(rng.integers(PARTITIONS)) if rng.random() < SHARED_P else None
        for slot in range(self.first, self.slots):
            tour = self.tour(slot, partition, rng) if at is not None or rng.random() < FLY_P else None
            flown = None if tour is None else self._sortie(slot, tour, battery, at, rng)
            if flown is None:
                if at is not None:
                    return None  # (its place is the next drone's: it must fly on)
                continue
            sortie, length, travel_s, charged = flown
            sorties.append(sortie)
            hover[slot * mission.map.cells : (slot + 1) * mission.map.cells] = tour.hover  # type: ignore[union-attr]
            distance, travel = distance + length, travel + travel_s
            after = battery - sortie.energy_j
            battery, at = (after, None) if charged is None else (charged, sortie.station)
        if not sorties:
            return None  # (a plan that never flies: "stay" is a re-planning round's option, not a draw)
        route = tuple(c for sortie in sorties for c in sortie.cells)
        energy_j = float(sum(sortie.energy_j for sortie in sorties))
        stands = None if start is None else start.station
        return SortiePlan(route, hover, distance, travel, float(hover.sum()), energy_j, tuple(sorties), stands)

    def _sortie(
        self, slot: int, tour: Plan, battery: float, at: int | None, rng: np.random.Generator
    ) -> tuple[Sortie, float, float, float | None] | None:
        """The sortie of ``tour`` in ``slot`` from where the drone stands, ending on its station when
        it holds a place and charges: (sortie, metres, travel s, energy after the charge), or None
        when it does not fit the battery or the slot."""
        mission, power = self.mission, self.power
        station = self.places.get((self.drone, slot))
        charges = station is not None and rng.random() < CHARGE_P
        start = self.home if at is None else mission.stations[at].pad_cm
        end = mission.stations[station].pad_cm if charges and station is not None else self.home
        length = _sortie_m(mission, tour, self.home, start, end)
        travel_s = length / power.ground_speed_mps
        allowance_s = SORTIE_ALLOWANCE_S + CELL_ALLOWANCE_S * len(tour.route)
        energy = power.energy_j(length, tour.hover_s + allowance_s, len(tour.route))
        flight_s = travel_s + tour.hover_s + allowance_s
        if energy > battery or flight_s > self.slot_s:
            return None
        after, charged = battery - energy, None
        if charges and station is not None:
            charged = charged_j(mission.stations[station], mission, after, self.slot_s - flight_s)
            if charged is None:
                return None
        takeoff = slot * self.slot_s
        sortie = Sortie(slot, tour.route, takeoff, takeoff + flight_s, energy, _percent(mission, battery),
                        _percent(mission, after), station if charges else None,
                        None if charged is None else _percent(mission, charged), length, travel_s)  # fmt: skip
        return sortie, length, travel_s, charged


def sortie_in(plan: SortiePlan, slot: int) -> Sortie | None:
    """``plan``'s sortie in ``slot``, or None (the drone stays where it stands that slot)."""
    return next((s for s in plan.sorties if s.slot == slot), None)


def slot_leg(mission: Mission, plan: SortiePlan, slot: int) -> Plan:
    """What the drone flies in ``slot``: its sortie as a one-slot plan (cells, hovers, its planned
    length and energy), or the stay plan when it does not fly then."""
    cells = mission.map.cells
    sortie = sortie_in(plan, slot)
    if sortie is None:
        return stay_plan(cells)
    hover = np.array(plan.hover[slot * cells : (slot + 1) * cells], dtype=np.float64)
    return Plan(sortie.cells, hover, sortie.distance_m, sortie.travel_s, float(hover.sum()), sortie.energy_j)


def standing(plan: SortiePlan, slot: int) -> int | None:
    """The station the drone stands on when ``slot`` begins (its last sortie landed there, or a
    re-planned plan's start), or None."""
    before = [s for s in plan.sorties if s.slot < slot]
    return before[-1].station if before else plan.start


STATION_WAIT_MARGIN_S = 30.0
"""Drone seconds a drone waits on a station beyond its swap or its full charge, for its battery."""


def station_wait_s(mission: Mission, station: int) -> float:
    """The most a drone waits on ``station`` for its charge before it takes off: its swap time, or
    a full charge at its power, and a margin (a landing late in its slot may not have seen it done)."""
    spec = mission.stations[station]
    full_s = spec.swap_s if spec.swap_s is not None else mission.drone.battery_energy_j / charge_w(spec, mission)
    return full_s + STATION_WAIT_MARGIN_S


@dataclass(frozen=True)
class SortiePlaces:
    """Where a sortie takes off and lands (map frame, cm), and the mission pad on its landing
    station (None: its pad, or a station without one)."""

    takeoff: tuple[float, float]
    landing: tuple[float, float]
    landing_pad: int | None = None
    station: int | None = None
    """The station it lands on (index in ``[[stations]]``), or None: its pad."""


def slot_places(mission: Mission, plan: SortiePlan, slot: int, drone: int) -> SortiePlaces:
    """Where the drone takes off for its sortie in ``slot`` and where it lands: the station its last
    sortie landed on (one charges only before a slot it flies), else its pad; its station, else its pad."""
    home = pad_cm(mission, drone)
    on = standing(plan, slot)
    sortie = sortie_in(plan, slot)
    takeoff = home if on is None else mission.stations[on].pad_cm
    if sortie is None or sortie.station is None:
        return SortiePlaces(takeoff, home)
    station = mission.stations[sortie.station]
    return SortiePlaces(takeoff, station.pad_cm, station.mission_pad, sortie.station)


def sortie_plans(mission: Mission, drone: int, seed: int | None = None) -> list[SortiePlan]:
    """``plans.count`` plans over the slots for ``drone``; ``MissionError`` if too few fit."""
    spec = mission.plans
    seed = spec.seed if seed is None else seed
    rng = agent_rng(seed, drone)
    drawer = _Drawer(mission, drone, seed)
    plans: list[SortiePlan] = []
    for _ in range(MAX_DRAWS_PER_PLAN * spec.count):
        plan = drawer.draw(rng)
        if plan is not None:
            plans.append(plan)
            if len(plans) == spec.count:
                return plans
    raise MissionError(
        f"mission.slot_s: only {len(plans)} of {spec.count} plans over the slots of drone {drone} fit its battery "
        f"and {mission.mission.slot_s:g} s slots after {MAX_DRAWS_PER_PLAN * spec.count} draws"
    )


def replan_sortie_plans(mission: Mission, drone: int, seed: int, start: SlotStart) -> list[SortiePlan]:
    """A re-planning round's plans over the slots still to fly, from where ``start`` has the drone:
    "stay" (no sortie) first for a drone on its pad, then up to ``plans.count`` drawn plans (fewer
    when few fit what is left of its battery). A drone on a station has no stay: its place there is
    another drone's at a later boundary, so every plan of it flies the next slot; [] when none fits."""
    cells = mission.map.cells * mission.mission.slot_count
    plans: list[SortiePlan] = []
    if start.station is None:
        plans.append(SortiePlan((), np.zeros(cells), 0.0, 0.0, 0.0, 0.0))
    rng = agent_rng(seed, drone)
    drawer = _Drawer(mission, drone, seed, start)
    drawn = 0
    for _ in range(MAX_DRAWS_PER_PLAN * mission.plans.count):
        plan = drawer.draw(rng)
        if plan is not None:
            plans.append(plan)
            drawn += 1
            if drawn == mission.plans.count:
                break
    return plans


def usable_at(mission: Mission, battery_percent: float) -> float:
    """The usable energy of a battery reading (% of the pack): ``_percent``'s inverse."""
    return max(0.0, mission.drone.usable_energy_j - (100.0 - battery_percent) / 100.0 * mission.drone.battery_energy_j)
