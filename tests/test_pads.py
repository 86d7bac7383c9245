"""Pads: with several drones in the air each takes off from and lands on its own pad, laid out
apart around the map unless the mission gives them; the plans count the legs to and from it."""

from __future__ import annotations

import itertools
import math

import pytest
import worlds
from meshkit import emulated_drone, write_mission

from swarmsense.mission.flight.executor import Flight
from swarmsense.mission.model.grid import PAD, Grid, own_pad, pad_cm
from swarmsense.mission.model.mission_file import MissionError, load_mission, parse_mission
from swarmsense.mission.model.plans import generate_plans, make_plan
from swarmsense.mission.model.power import power_model
from swarmsense.mission.model.tour import shortest_tour


def _mission(tmp_path, drones: int, max_airborne: int, **execution):
    """The test mission as a document, without pads (loaded one at a time), then ``max_airborne``."""
    data = load_mission(write_mission(tmp_path, drones=drones, driver="emulator"))
    document = data.model_dump(mode="json", exclude_none=True)
    document["execution"].update(execution, max_airborne=max_airborne)
    return document


def test_parallel_trips_get_pads_of_their_own_apart_and_inside_the_geofence(tmp_path):
    mission = parse_mission(_mission(tmp_path, drones=10, max_airborne=10))
    pads = [mission.fleet.entry(d).pad_cm for d in mission.fleet.ids]
    assert mission.pads_laid_out == mission.fleet.ids
    margin = mission.execution.geofence_margin_cm
    for x, y in pads:
        assert -margin <= x <= mission.map.width_cm + margin and -margin <= y <= mission.map.height_cm + margin
        assert not (0 < x < mission.map.width_cm and 0 < y < mission.map.height_cm)  # beside the map, not on it
    closest = min(math.dist(a, b) for a, b in itertools.combinations(pads, 2))
    assert closest >= mission.execution.separation_cm
    assert pads[0][1] < 0  # the first ones along the base edge
    # The effective mission (the run folder's mission.toml) holds them: every process sees the same pads.
    again = parse_mission(__import__("tomllib").loads(mission.effective_toml()))
    assert [again.fleet.entry(d).pad_cm for d in again.fleet.ids] == pads


def test_one_drone_at_a_time_keeps_the_paper_s_single_pad_at_the_base(tmp_path):
    mission = parse_mission(_mission(tmp_path, drones=3, max_airborne=1))
    assert mission.pads_laid_out == [] and all(own_pad(mission, d) is None for d in mission.fleet.ids)
    assert pad_cm(mission, 1) == Grid.of(mission.map).centre_cm(mission.map.base_cell)


def test_pads_closer_than_the_separation_or_too_many_are_mission_errors(tmp_path):
    document = _mission(tmp_path, drones=3, max_airborne=3)
    document["fleet"]["drones"][0]["pad_cm"] = [10.0, -10.0]
    document["fleet"]["drones"][1]["pad_cm"] = [25.0, -10.0]
    with pytest.raises(MissionError, match=r"fleet\.drones: the pads of drones 1 and 2 are 15\.0 cm apart"):
        parse_mission(document)
    crowded = _mission(tmp_path, drones=3, max_airborne=3, separation_cm=200.0)
    with pytest.raises(MissionError, match=r"no room for 3 default pads"):
        parse_mission(crowded)


def test_a_plan_from_a_pad_counts_the_legs_to_and_from_it(tmp_path):
    mission = parse_mission(_mission(tmp_path, drones=2, max_airborne=2))
    grid, power = Grid.of(mission.map), power_model(mission.drone)
    pad = own_pad(mission, 2)
    from_base = make_plan([6, 9], mission, power, 13.0)
    from_pad = make_plan([6, 9], mission, power, 13.0, pad=pad)
    route, length = shortest_tour(PAD, [6, 9], grid.distances_with(pad))
    assert from_pad.route == tuple(route) and from_pad.distance_m == pytest.approx(length)
    first, last = grid.centre_cm(route[0]), grid.centre_cm(route[-1])
    legs = (math.dist(pad, first) + math.dist(last, pad)) / 100 + grid.distance_m(route[0], route[-1])
    assert from_pad.distance_m == pytest.approx(legs)
    assert from_pad.energy_j > from_base.energy_j  # the pad lies beside the map: farther than the base cell
    for plan in generate_plans(mission, 2):
        cells = list(plan.route)
        assert plan.distance_m == pytest.approx(shortest_tour(PAD, cells, grid.distances_with(pad))[1])


@pytest.mark.slow
async def test_a_trip_takes_off_from_its_pad_and_lands_back_on_it(tmp_path):
    document = _mission(tmp_path, drones=1, max_airborne=2)
    mission = parse_mission(document)
    pad = own_pad(mission, 1)
    power = power_model(mission.drone)
    plan = make_plan([4, 5], mission, power, 13.0, pad=pad)
    async with emulated_drone(mission, worlds.host(1), 50.0) as (drone, emulator):
        assert (emulator.pose.x, emulator.pose.y) == pytest.approx(pad)
        trip = await Flight(1, drone, mission, plan, 50.0).fly()
        assert trip.status == "landed", trip.error
        assert (emulator.pose.x, emulator.pose.y) == pytest.approx(pad, abs=1.0)  # back on its pad
        assert emulator.pose.z == 0
    assert [v.cell for v in trip.visits] == list(plan.route)
    assert trip.energy_planned_j == pytest.approx(plan.energy_j, rel=1e-6)
