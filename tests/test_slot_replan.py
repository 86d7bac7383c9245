"""Re-planning a mission over slots, without a flight: plans from where each drone stands, the
stations a drone that flies no more keeps, the slot flown on through a trigger.

The flown re-plan (the emulated fleet, a battery that sags) is in ``test_slots_flown.py``.
"""

from __future__ import annotations

import numpy as np
from conftest import EXAMPLES

from swarmsense.mission.flight.executor import FlightResult
from swarmsense.mission.model.mission_file import load_mission
from swarmsense.mission.model.sorties import (
    SlotStart,
    replan_sortie_plans,
    slot_places,
    standing,
    station_places,
    usable_at,
)
from swarmsense.mission.results.records import plan_from_json, plan_to_json
from swarmsense.mission.swarm.monitor import MissionMonitor
from swarmsense.mission.swarm.slot_replan import battery_read, remaining_rows, slot_start
from swarmsense.transport.envelope import pack
from swarmsense.transport.keys import KeySpace

CHARGING = EXAMPLES / "charging.toml"


def test_a_drone_on_a_station_is_re_planned_to_leave_it_in_the_next_slot_and_never_to_stay():
    mission = load_mission(CHARGING)
    rows = remaining_rows(mission, 1, None)
    percent = battery_read([FlightResult(1, "landed", battery_start=100, battery_end=35)])
    assert percent == 35.0
    start = slot_start(mission, SlotStart(1, 0.0, None, rows, (1,)), 0, percent, 400.0)
    assert start.usable_j == mission.drone.usable_energy_j  # the 60 s swap fits in the 400 s left
    plans = replan_sortie_plans(mission, 1, 7, start)
    assert len(plans) == mission.plans.count
    cells = mission.map.cells
    for plan in plans:
        assert plan.sorties[0].slot == 1 and standing(plan, 1) == 0  # off the station it stands on
        assert slot_places(mission, plan, 1, 1).takeoff == mission.stations[0].pad_cm
        assert not plan.hover[:cells].any()  # slot 0 is flown: nothing planned in it
        back = plan_from_json(plan_to_json(plan))
        assert back.start == 0 and back.sorties == plan.sorties  # (plans.json keeps where it starts)
    # Alone now, it holds the first place at each boundary left (slot 1's: station 0).
    assert station_places(mission, [1], (), 1) == {(1, 1): 0}


def test_a_drone_on_its_pad_may_stay_and_a_low_battery_is_planned_as_it_is():
    mission = load_mission(CHARGING)
    rows = remaining_rows(mission, 1, None)
    low = slot_start(mission, SlotStart(1, 0.0, None, rows, (1, 2)), None, 40.0, 400.0)
    assert low.usable_j == usable_at(mission, 40.0)  # on its pad: no charge
    plans = replan_sortie_plans(mission, 2, 7, low)
    assert plans[0].route == () and not plans[0].hover.any()  # stay
    for plan in plans[1:]:
        assert sum(s.energy_j for s in plan.sorties[:1]) <= low.usable_j
        assert plan.sorties[0].battery_takeoff == 40.0


def test_a_station_that_a_drone_flying_no_more_stands_on_is_planned_for_nobody():
    mission = load_mission(CHARGING)
    assert set(station_places(mission, [1, 2], (0,), 1).values()) == {1}  # station 0 is taken for good
    rows = remaining_rows(mission, 1, None)
    start = SlotStart(1, mission.drone.usable_energy_j, None, rows, (1,), (0,))
    for plan in replan_sortie_plans(mission, 1, 7, start):
        assert all(s.station != 0 for s in plan.sorties)


def test_the_operators_new_requirements_replace_every_slot_left():
    mission = load_mission(CHARGING)
    new = [60.0] * mission.map.cells
    rows = remaining_rows(mission, 2, new)
    assert rows[0] == rows[1] == (0.0,) * mission.map.cells and rows[2] == tuple(new)
    assert remaining_rows(mission, 1, None)[1] == tuple(map(float, mission.slot_requirements()[1]))
    assert battery_read([]) == 100.0  # never flown: full on its pad
    skipped = FlightResult(1, "skipped", battery_start=-1)
    assert battery_read([FlightResult(1, "landed", battery_start=90, battery_end=52), skipped]) == 52.0


def test_a_trigger_during_a_slot_holds_nobody_and_every_landing_on_a_station_is_known():
    keys = KeySpace("charging")
    monitor = MissionMonitor(keys, [1, 2], cells=16)
    monitor.slotted = True
    gate = monitor.start_round(1, [1, 2], max_airborne=1, slot=0)
    monitor.feed(keys.event(1), pack("charging", 1, 0, 1, {"kind": "takeoff", "time_s": 0.0, "slot": 0}))
    monitor.feed(keys.event(2), pack("charging", 1, 0, 2, {"kind": "energy-drift", "time_s": 5.0, "slot": 0}))
    assert monitor.trigger is not None and not gate.stopped  # drone 2 still takes its turn
    monitor.feed(keys.event(1), pack("charging", 1, 0, 1, {"kind": "landed", "time_s": 9.0, "slot": 0, "station": 1}))
    assert monitor.on_station == {1: 1}
    monitor.feed(keys.event(2), pack("charging", 1, 0, 2, {"kind": "failure", "time_s": 9.0, "slot": 0}))
    assert monitor.blocked(monitor.usable({1, 2})) == () and monitor.blocked([2]) == (1,)
    monitor.start_round(2, [1], max_airborne=1, slot=1)
    monitor.feed(keys.event(1), pack("charging", 2, 0, 1, {"kind": "takeoff", "time_s": 0.0, "slot": 1}))
    assert monitor.on_station == {}  # it left the station
    assert np.isclose(usable_at(load_mission(CHARGING), 100.0), load_mission(CHARGING).drone.usable_energy_j)
