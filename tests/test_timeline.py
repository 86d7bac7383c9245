"""The mission's timeline from flight events: mission seconds on one clock for every drone."""

from __future__ import annotations

import pytest

from swarmsense.mission.results.timeline import time_factor, timeline
from swarmsense.mission.results.timeline_figure import timeline_figure


def _events(drone: int, start: float, kinds: list[tuple[float, str]]) -> list[dict]:
    """Flight events of ``drone`` at wall times ``start`` + the given real seconds."""
    return [{"event": "flight-event", "drone": drone, "kind": kind, "time": start + at} for at, kind in kinds]


def test_two_overlapping_trips_at_x50_make_one_mission_clock_and_a_gantt(tmp_path):
    trip = [(0.0, "takeoff"), (0.2, "cell-reached"), (0.46, "sensed"), (0.6, "landed")]
    one = [{"event": "mesh-open", "time": 999.0, "time_factor": 50.0}, *_events(1, 1000.0, trip)]
    two = _events(2, 1000.3, [(0.0, "takeoff"), (0.1, "cell-reached"), (0.2, "holding"), (0.3, "continued"),
                              (0.4, "cell-reached"), (0.5, "sensed"), (0.7, "landed")])  # fmt: skip
    # A failed drone: its lane ends at the failure, and it is no landing.
    three = _events(3, 1000.1, [(0.0, "takeoff"), (0.05, "failure")])
    when = timeline({1: one, 2: two, 3: three})
    assert time_factor({1: one}) == 50.0 and time_factor({2: two}) == 1.0
    assert when["mission_s"] == pytest.approx((1001.0 - 1000.0) * 50)  # drone 2 lands last, 1.0 s real later
    lane = when["drones"]["2"]
    assert [p["state"] for p in lane] == ["flying", "sensing", "holding", "flying", "sensing", "flying"]
    assert lane[0]["from_s"] == pytest.approx(15.0) and lane[-1]["to_s"] == pytest.approx(50.0)
    assert [p["state"] for p in when["drones"]["1"]] == ["flying", "sensing", "flying"]
    assert when["drones"]["3"] == [{"state": "flying", "from_s": pytest.approx(5.0), "to_s": pytest.approx(7.5)}]
    figure = timeline_figure(tmp_path / "timeline.png", {"timeline": when, "mission_s": when["mission_s"]})
    assert figure.stat().st_size > 5000


def test_a_run_that_never_took_off_has_no_mission_time():
    assert timeline({1: [{"event": "mesh-open", "time": 1.0}]}) == {"mission_s": None, "drones": {}}


def test_news_within_a_state_keeps_the_lane_and_the_landing():
    """A localisation, an energy drift or a parking climb happens within a state: before, any such
    event ended the lane there, and a mission whose drones localised had no mission time at all."""
    trip = [(0.0, "takeoff"), (0.2, "cell-reached"), (0.25, "localised"), (0.46, "sensed"), (0.5, "energy-drift"),
            (0.6, "landed")]  # fmt: skip
    when = timeline({1: [{"event": "mesh-open", "time": 999.0, "time_factor": 10.0}, *_events(1, 1000.0, trip)]})
    assert when["mission_s"] == pytest.approx(6.0)
    assert [p["state"] for p in when["drones"]["1"]] == ["flying", "sensing", "flying"]
