"""Flying a mission over slots, its parts without a flight: each slot's sorties between their places,
the trips of one slot apart from the next one's, the records a flown run keeps, bad missions.

The flights themselves (the emulated fleet, over UDP) are in ``test_slots_flown.py``.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import EXAMPLES

from swarmsense.mission.flight.deconflict import TripRoute, trip_spans
from swarmsense.mission.model.grid import pad_cm
from swarmsense.mission.model.mission_file import MissionError, load_mission
from swarmsense.mission.model.sorties import SortiePlan, slot_leg, slot_places, sortie_plans, standing
from swarmsense.mission.results.records import plan_from_json, plan_to_json, read_plans_json, write_plans_json
from swarmsense.mission.results.slot_results import add_slot_flights, most_at_once, sensed_index
from swarmsense.mission.swarm.emulated_fleet import floor_pads
from swarmsense.mission.swarm.monitor import MissionMonitor
from swarmsense.transport.envelope import pack
from swarmsense.transport.keys import KeySpace

CHARGING = EXAMPLES / "charging.toml"


def _charging_plan() -> tuple[object, SortiePlan]:
    """The charging example and a plan of drone 1 that lands on a station after its first sortie."""
    mission = load_mission(CHARGING)
    plans = sortie_plans(mission, 1)
    plan = next(p for p in plans if p.sorties[0].slot == 0 and p.sorties[0].station is not None)
    return mission, plan


def test_a_sortie_takes_off_where_the_last_one_landed_and_lands_on_its_station_with_its_pad():
    mission, plan = _charging_plan()
    first = plan.sorties[0]
    station = mission.stations[first.station]
    places = slot_places(mission, plan, 0, 1)
    assert places.takeoff == pad_cm(mission, 1) and places.landing == station.pad_cm
    assert places.landing_pad == station.mission_pad == first.station + 1
    after = slot_places(mission, plan, 1, 1)
    assert standing(plan, 1) == first.station and after.takeoff == station.pad_cm  # (it charged there)
    leg = slot_leg(mission, plan, 0)
    cells = mission.map.cells
    assert leg.route == first.cells and leg.energy_j == first.energy_j
    assert np.array_equal(leg.hover, plan.hover[:cells]) and leg.hover_s == float(plan.hover[:cells].sum())
    flown = {s.slot for s in plan.sorties}
    for slot in set(range(3)) - flown:  # a slot it stays on the ground: the stay plan
        assert slot_leg(mission, plan, slot).route == ()


def test_a_sorties_claims_end_with_the_landing_on_its_station_not_back_at_the_pad():
    pad, station = (-15.0, -15.0), (188.0, 40.0)
    spans = trip_spans(TripRoute(pad, [(105.0, 44.25)], [30.0], land=station), 50.0)
    assert spans[0].a == pad and spans[-1].b == station
    home = trip_spans(TripRoute(pad, [(105.0, 44.25)], [30.0]), 50.0)
    assert home[-1].b == pad  # (without ``land``: back home, as before)


def test_a_plan_over_slots_keeps_its_sorties_in_plans_json(tmp_path: Path):
    _, plan = _charging_plan()
    path = tmp_path / "plans.json"
    write_plans_json(path, [plan])
    back = read_plans_json(path)[0]
    assert isinstance(back, SortiePlan) and back.sorties == plan.sorties and back.route == plan.route
    one_slot = plan_from_json({k: v for k, v in plan_to_json(plan).items() if k != "sorties"})
    assert not isinstance(one_slot, SortiePlan) and "sorties" not in plan_to_json(one_slot)


def test_the_next_slots_events_wait_for_its_round_and_the_last_ones_do_not_count_in_it():
    """A drone taking off for slot 1 a moment before this agent ends slot 0 is kept for slot 1; a
    late event of slot 0 does not finish a drone's sortie of slot 1."""
    keys = KeySpace("charging")
    monitor = MissionMonitor(keys, [1, 2], cells=16)
    monitor.start_round(1, [1, 2], max_airborne=2, slot=0)
    monitor.feed(keys.event(2), pack("charging", 1, 0, 2, {"kind": "takeoff", "time_s": 0.0, "slot": 1}))
    assert monitor.airborne == set()
    monitor.feed(keys.event(1), pack("charging", 1, 0, 1, {"kind": "landed", "time_s": 9.0, "slot": 0}))
    assert monitor.finished == {1}
    monitor.start_round(1, [1, 2], max_airborne=2, slot=1)
    assert monitor.airborne == {2} and monitor.finished == set()
    monitor.feed(keys.event(1), pack("charging", 1, 0, 1, {"kind": "landed", "time_s": 9.0, "slot": 0}))
    assert monitor.finished == set()  # (slot 0's, late)


def test_a_stations_occupancy_counts_a_takeoff_before_a_landing_at_the_same_moment():
    assert most_at_once([(10.0, 50.0), (50.0, 90.0)]) == 1
    assert most_at_once([(10.0, 60.0), (50.0, 90.0)]) == 2
    assert most_at_once([(10.0, None), (20.0, None), (None, None)]) == 2


def test_flown_slots_are_summed_per_slot_from_the_sensed_events_and_sortie_records():
    records = {
        1: [{"event": "sortie", "run": 1, "slot": 0, "status": "landed", "cells": [0], "takeoff_s": 5.0,
             "landing_s": 60.0, "battery_takeoff": 100, "battery_landing": 40, "station": 0,
             "energy_measured_j": 9000.0, "energy_planned_j": 8800.0},
            {"event": "sortie", "run": 1, "slot": 1, "status": "landed", "cells": [1], "takeoff_s": 130.0,
             "landing_s": 190.0, "battery_takeoff": 100, "battery_landing": 45, "station": None,
             "energy_measured_j": 8500.0, "energy_planned_j": 8700.0}],
    }  # fmt: skip
    document = {
        "slots": [{"slot": k, "required_s": [30.0, 30.0], "planned_s": [30.0, 30.0], "inefficiency": 0.0}
                  for k in range(2)],
        "stations": [{"station": 0, "capacity": 1, "landings": []}],
        "drones": [{"id": 1, "sorties": [{"slot": 0}, {"slot": 1}]}],
        "sensed_s": [30.0, 0.0, 0.0, 30.0],
    }  # fmt: skip
    assert sensed_index({"cell": 1, "slot": 1}, 2) == 3 and sensed_index({"cell": 1}, 2) == 1
    add_slot_flights(document, records)
    assert [s["inefficiency"] for s in document["slots"]] == [0.5, 0.5]
    assert [s["energy_measured_j"] for s in document["slots"]] == [9000.0, 8500.0]
    first = document["drones"][0]["sorties"][0]
    assert first["on_station_s"] == 70.0 and first["charged_to"] == 100 and first["left_station_s"] == 130.0
    assert document["drones"][0]["sorties_planned"] == [{"slot": 0}, {"slot": 1}]
    assert document["stations"][0]["most_at_once"] == 1 and document["on_station_s"] == 70.0
    add_slot_flights(document, records)  # (again, as ``report`` refreshes it: the plan's figures kept)
    assert document["drones"][0]["sorties_planned"] == [{"slot": 0}, {"slot": 1}]
    assert json.dumps(document)  # (plain JSON)


def test_the_stations_mission_pads_lie_on_the_emulated_floor_with_the_maps():
    mission = load_mission(CHARGING)
    pads = floor_pads(mission)
    assert [(p.id, p.x_cm, p.y_cm) for p in pads] == [(1, -20.0, 40.0), (2, 188.0, 40.0)]


def test_the_live_map_of_a_mission_over_slots_is_the_slot_being_flown():
    mission = load_mission(CHARGING)
    needs = mission.slot_requirements()
    assert mission.map_summary()["required"] == needs[0] and mission.map_summary(2)["slot"] == 2
    assert mission.map_summary(2)["required"] == needs[2] and mission.map_summary()["slots"] == 3


def test_two_emulated_drones_on_one_address_are_refused_naming_the_field(tmp_path: Path, world):
    one = world.host(1)
    text = CHARGING.read_text().replace(
        "drones = [{ id = 1 }, { id = 2 }]", f'drones = [{{ id = 1, host = "{one}" }}, {{ id = 2, host = "{one}" }}]'
    )
    path = tmp_path / "m.toml"
    path.write_text(text)
    with pytest.raises(MissionError) as caught:
        load_mission(path)
    assert f"fleet.drones: drones 1 and 2 share host {one}" in str(caught.value)
    path.write_text(text.replace("[fleet]\n", '[fleet]\ndriver = "tello"\n'))
    assert load_mission(path).fleet.driver == "tello"  # (real Tellos on their own access points may share one)


def test_the_live_view_shows_the_slot_being_flown_and_a_charging_drone():
    from swarmsense.mission.live.dashboard import Dashboard

    mission = load_mission(CHARGING)
    dashboard = Dashboard("charging")
    body = {"state": "charging", "station": 0, "slot": 1, "slot_in_s": 12.0, "map": mission.map_summary(1)}
    dashboard.feed("swarmsense/charging/drone/1/telemetry", pack("charging", 1, 0, 1, body))
    state = dashboard.state()
    assert state["drones"][0]["state"] == "charging"
    assert (state["map"]["slot"], state["map"]["slots"]) == (1, 3)
    assert state["map"]["required"] == mission.slot_requirements()[1]
