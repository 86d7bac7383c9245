"""The trip's decisions as pure functions of its state (``mission.flight.trip_rules``): no drone, no
event loop, microseconds each. The same decisions, driven by the async shell over a drone, are
tested in test_trip_policy (a fake drone) and test_safety / test_in_flight (the emulator)."""

from __future__ import annotations

import math

import pytest

from swarmsense.drivers.base import MIN_GO_CM
from swarmsense.mission.flight.trip_rules import (
    HOLDS_IN,
    LANDS_AT_ONCE_IN,
    UNPLANNED_PERCENT,
    Pack,
    TripRules,
    descent_to,
    go_steps,
)

PACK = Pack(capacity_j=15000.0, reserve_percent=15.0, drift_percent=30.0, hover_w=30.0, maneuver_w=32.0,
            ground_speed_mps=0.1)  # fmt: skip


def _rules(phase="flying", started=True, **state) -> TripRules:
    rules = TripRules(PACK)
    rules.state.phase, rules.state.started = phase, started
    for name, value in state.items():
        setattr(rules.state, name, value)
    return rules


def test_go_steps_start_where_the_drone_really_is_and_end_at_the_target():
    steps = go_steps((0.4, -0.3), (250.0, 40.0), 10.0)
    assert steps[-1].end == pytest.approx((250.4, 39.7))  # whole cm from where it is: no roundings add up
    assert all(max(abs(s.forward), abs(s.left)) > MIN_GO_CM for s in steps)
    assert all(math.hypot(s.forward, s.left) / 10.0 <= 15.0 + 0.2 for s in steps)  # each go within 15 s at 10 cm/s
    # forward is the map's +y (rows), left the map's -x (columns)
    assert sum(s.forward for s in steps) == 40 and sum(s.left for s in steps) == -250


def test_a_step_a_tello_cannot_fly_is_left_out():
    assert go_steps((100.0, 100.0), (110.0, 85.0), 10.0) == []  # the same cell: 10 and 15 cm
    assert descent_to(98, 80.0) == 0 and descent_to(120, 80.0) == 40 and descent_to(50, 80.0) == -30


def test_a_hold_is_taken_in_every_airborne_state_and_never_on_the_ground():
    for phase in HOLDS_IN:
        assert _rules(phase).request_hold()
    assert "waiting-airspace" in HOLDS_IN  # a drone waiting for the airspace holds where it hovers
    for phase in ("waiting", "landed", "failed"):
        rules = _rules(phase)
        assert not rules.request_hold() and not rules.state.hold_requested
    assert not _rules("flying", started=False).request_hold()


def test_a_land_all_lands_at_once_in_the_air_but_a_drone_waiting_for_the_airspace_lands_from_its_wait():
    assert {"flying", "sensing", "holding"} == LANDS_AT_ONCE_IN
    rules = _rules("waiting-airspace")
    assert not rules.land_now("land-all", emergency=False)
    assert rules.state.stop_reason == "land-all"
    assert rules.airspace(allowed=False, overdue=False, no_way=False) == "check reserve"
    assert rules.stop_reason_now(battery=90, home_m=1.0) == "land-all"  # the wait's next look ends it
    rules = _rules("sensing")
    assert rules.land_now("land-all", emergency=True) and rules.state.stop_reason == "emergency"


def test_the_airspace_verdicts_in_their_order():
    rules = _rules("flying")
    assert rules.airspace(allowed=True, overdue=True, no_way=True) == "no way through"
    assert rules.airspace(allowed=True, overdue=True, no_way=False) == "go"
    assert rules.airspace(allowed=False, overdue=True, no_way=False) == "overdue"
    rules.state.hold_requested = True
    assert rules.airspace(allowed=False, overdue=False, no_way=False) == "hold"
    parked = _rules("waiting-airspace", parked_up=True)
    assert parked.airspace(allowed=False, overdue=False, no_way=False) == "wait"  # not even at the reserve
    parked.state.stop_reason = "land-all"
    assert parked.airspace(allowed=False, overdue=False, no_way=False) == "stop"


def test_parking_climbs_and_descends_and_a_drone_still_up_only_descends():
    assert _rules().parking(parked=False) == []
    assert _rules().parking(parked=True) == [True, False]
    assert _rules(parked_up=True).parking(parked=True) == [False]


def test_how_a_stop_comes_down():
    assert _rules(started=False).stop_manner("land-all", shared_airspace=True, has_state=True) == "on the ground"
    assert _rules().stop_manner("battery reserve", shared_airspace=True, has_state=True) == "land here"
    assert _rules().stop_manner("battery reserve", shared_airspace=False, has_state=True) == "fly home and land"
    assert _rules().stop_manner("battery reserve", shared_airspace=True, has_state=False) == "fly home and land"
    stopped = _rules(stop_reason="land-all")
    assert stopped.stop_manner("land-all", shared_airspace=True, has_state=True) == "land now"


def test_the_reserve_grows_with_the_measured_drain_and_the_way_home():
    rules = _rules()
    rules.battery_start = 100
    assert not rules.below_reserve(16, home_m=3.0) and rules.below_reserve(15, home_m=3.0)
    rules.energy_planned_j = 2000.0
    battery = 44  # 8,400 J measured for 2,000 J planned: ~4x the model
    assert rules.drain_factor(battery) == pytest.approx((56 * 150 - UNPLANNED_PERCENT * 150) / 2000)
    assert not rules.below_reserve(battery, home_m=3.0)  # 15 % + 3 more home legs of 3 m (19 %) < 44 %
    assert rules.below_reserve(battery, home_m=10.0)  # 15 % + 64 %: it would empty on the way home
    assert rules.affordable(plan_j=1000.0, battery=battery)  # 4 x 1,000 J + the reserve fit in 6,600 J
    assert not rules.affordable(plan_j=1200.0, battery=battery)
    rules.energy_planned_j = 8000.0  # the same battery, as the model said: the plain reserve
    assert rules.drain_factor(battery) == 1.0 and not rules.below_reserve(battery, home_m=10.0)


def test_drift_is_reported_once_and_not_for_a_trip_that_only_took_longer():
    rules = _rules()
    rules.battery_start = 100
    rules.energy_planned_j = 3000.0
    assert not rules.drifted(battery=70, mission_s=100.0, cells_sensed=1)  # too early to tell
    slow = rules.drifted(battery=70, mission_s=200.0, cells_sensed=2)  # 4,500 J in 200 s: ~the least power
    assert not slow
    assert rules.drifted(battery=60, mission_s=100.0, cells_sensed=2)  # 6,000 J for 3,000 planned
    assert not rules.drifted(battery=50, mission_s=100.0, cells_sensed=3)  # once per trip


def test_a_held_drone_comes_down_at_the_reserve_unless_it_hovers_up_in_the_parking_layer():
    rules = _rules("holding", held=True)
    assert rules.hold_failsafe(battery=15, home_m=0.0) and not rules.hold_failsafe(battery=16, home_m=0.0)
    assert not rules.hold_failsafe(battery=None, home_m=0.0)
    rules.state.parked_up = True
    assert not rules.hold_failsafe(battery=5, home_m=0.0)
