"""A flight on a Tello-like emulated drone that sees where it is (``execution.localise``), and one that
does not: the true track (the emulator's) says where each cell's picture was really taken."""

from __future__ import annotations

import math

import pytest
import worlds
from meshkit import emulated_drone, write_mission

from swarmsense.drivers.tello_body import TELLO
from swarmsense.mission.flight.executor import Flight, FlightIO
from swarmsense.mission.model.grid import Grid
from swarmsense.mission.model.mission_file import load_mission
from swarmsense.mission.model.plans import make_plan
from swarmsense.mission.model.power import power_model

pytestmark = pytest.mark.slow
ROUTE = (4, 9, 14, 11, 6)


async def _fly(
    tmp_path, localise: bool, host: str, speed: float = 50.0, route: tuple[int, ...] = ROUTE, hover_s: float = 4.0
) -> tuple[list, list[float], list[tuple[str, dict]]]:
    """(visits, the true distance from each cell's centre when its picture was due, the events)."""
    folder = tmp_path / f"{'on' if localise else 'off'}-x{speed:g}"
    folder.mkdir()
    mission = load_mission(write_mission(folder, drones=1, driver="emulator",
                                         execution=f"localise = {'true' if localise else 'false'}"))  # fmt: skip
    plan = make_plan(list(route), mission, power_model(mission.drone), hover_s)
    events: list[tuple[str, dict]] = []
    async with emulated_drone(mission, host, speed, profile=TELLO, seed=4) as (drone, emulator):
        io = FlightIO(lambda kind, fields: events.append((kind, fields)), True)
        flight = Flight(1, drone, mission, plan, speed, io)
        trip = await flight.fly()
        assert trip.status == "landed", trip.error
        takeoff = next(e.virtual_s for e in emulator.log if e.command == "takeoff")
        body = emulator.body
        grid = Grid.of(mission.map)
        errors = []
        for visit in trip.visits:
            due = takeoff + visit.sensing_from_s + mission.execution.frame_settle_s
            x, y, _, _ = body.pose_at(due, emulator.virtual_s)
            errors.append(math.dist((x, y), grid.centre_cm(visit.cell)))
    return trip.visits, errors, events


async def test_a_drone_that_localises_senses_each_cell_within_a_few_cm_and_one_that_does_not_drifts(tmp_path):
    visits, errors, events = await _fly(tmp_path, True, worlds.host(1))
    assert sorted(v.cell for v in visits) == sorted(ROUTE)  # (in the shortest tour's order)
    for visit in visits:
        assert visit.fix is not None and visit.fix["fix"]["registered"], visit.fix
        assert visit.fix["fix"]["quality"] > 0.8 and visit.fix["frame_fix"]["registered"]
    corrections = [v.fix["correction_cm"] for v in visits if v.fix and v.fix["correction_cm"]]
    assert corrections, "a Tello-like drone ends some move more than 2 cm off"
    assert [kind for kind, _ in events].count("localised") == len(ROUTE)
    assert max(errors) < 5.0, errors
    # The cell's own frame, registered after the correction, agrees with the truth within a cm or so.
    for visit, error in zip(visits, errors, strict=True):
        assert visit.fix is not None and abs(visit.fix["frame_fix"]["offset_cm"] - error) < 2.0

    blind_visits, blind_errors, blind_events = await _fly(tmp_path, False, worlds.host(2))
    assert all(v.fix is None for v in blind_visits) and "localised" not in {k for k, _ in blind_events}
    assert max(blind_errors) > max(errors) + 2.0, (blind_errors, errors)


async def test_in_real_time_the_fix_and_its_correction_take_a_few_seconds_and_centre_the_cell(tmp_path):
    """At --speed 1, as real Tellos fly: one cell, the nearest to the pad."""
    visits, errors, _ = await _fly(tmp_path, True, worlds.host(3), speed=1.0, route=(4,), hover_s=2.0)
    (visit,) = visits
    assert visit.fix is not None and visit.fix["fix"]["registered"] and visit.fix["frame_fix"]["registered"]
    assert errors[0] < 5.0, errors
    # The settle and the latency (1.3 s), a frame, the registration, and a correction's bump if any.
    assert visit.sensing_from_s - visit.arrive_s < 1.3 + (4.0 if visit.fix["correction_cm"] else 1.0)
