"""The emulated Tello's body and its SDK table without a socket: motions, battery, auto-land and
refusals, advanced by a clock the test holds (drone seconds), in milliseconds."""

from __future__ import annotations

import math

import pytest

from swarmsense.drivers.tello_body import EmulatorConfig, Faults, Motion, PowerFigures, TelloBody
from swarmsense.drivers.tello_sdk import motion_of

POWER = PowerFigures(hover_w=30.0, maneuver_w=40.0, battery_j=15000.0, deviation=0.0)


def _body(**config) -> TelloBody:
    return TelloBody(EmulatorConfig("127.0.0.1", POWER, pad_cm=(100.0, 50.0), **config))


def _fly(body: TelloBody, motion: Motion | str, now: float, token: object = "reply") -> float:
    """Start ``motion`` at ``now`` and advance in 0.1 s steps until its token comes back; the end time."""
    assert isinstance(motion, Motion), motion
    body.begin(motion, now, token)
    for _ in range(100_000):  # bounded: a motion of up to 10,000 s
        now = min(now + 0.1, now + body.until_motion_ends(now))
        if body.advance(now).finished is not None:
            return now
    raise AssertionError("the motion never ended")


def test_a_takeoff_then_a_go_end_exactly_where_told_each_answered_once():
    body = _body()
    body.advance(0.0)
    now = _fly(body, motion_of(body, "takeoff", []), 0.0, token="takeoff")
    assert body.flying and body.pose.z == pytest.approx(80.0) and now == pytest.approx(3.0)
    now = _fly(body, motion_of(body, "go", ["100", "0", "0", "50"]), now, token="go")
    assert now == pytest.approx(5.0)  # 100 cm at 50 cm/s
    assert (body.pose.x, body.pose.y) == pytest.approx((100.0, 150.0))  # forward is the map's +y at yaw 0
    assert not body.busy and body.velocity == (0.0, 0.0, 0.0)
    assert body.advance(now + 1.0).finished is None  # the token comes back once


def test_a_motion_is_refused_while_another_runs_and_on_the_ground():
    body = _body()
    assert motion_of(body, "forward", ["50"]) == "error Motor stop"
    body.begin(motion_of(body, "takeoff", []), 0.0, None)  # type: ignore[arg-type]
    assert motion_of(body, "forward", ["50"]) == "error busy"
    assert motion_of(body, "takeoff", []) == "error busy"
    body.advance(3.0)
    assert motion_of(body, "forward", ["10"]) == "out of range"  # 20-500 cm
    assert motion_of(body, "go", ["10", "10", "10", "50"]) == "out of range"  # every axis within 20 cm
    assert motion_of(body, "down", ["75"]) == "error"  # below 10 cm above the floor


def test_takeoff_is_refused_below_10_percent():
    body = _body(battery_start=9)
    assert motion_of(body, "takeoff", []) == "error"
    assert not body.flying


def test_the_battery_drains_at_hover_power_and_faster_while_moving():
    body = _body()
    body.advance(0.0)
    _fly(body, motion_of(body, "takeoff", []), 0.0)
    used = body.energy_used_j
    assert used == pytest.approx(40.0 * 3.0, rel=0.05)  # a motion at manoeuvre power
    body.advance(13.0)  # ten seconds of hovering
    assert body.energy_used_j - used == pytest.approx(300.0)
    assert body.motor_time_s == pytest.approx(13.0)


def test_a_worn_pack_drains_faster_and_a_sag_drops_the_battery_at_its_time():
    body = _body(faults=Faults(drain_factor=2.0, battery_sag=(5.0, 30)))
    body.advance(0.0)
    _fly(body, motion_of(body, "takeoff", []), 0.0)
    assert body.battery == 98  # 2 x 120 J of 15 kJ: 1.6 %
    body.advance(4.9)
    assert body.battery >= 97
    body.advance(5.0)
    assert body.battery <= 68  # 30 % at once


def test_an_empty_battery_brings_the_drone_down_where_it_is():
    body = _body(battery_start=12)  # 1,800 J: a minute of hovering
    body.advance(0.0)
    _fly(body, motion_of(body, "takeoff", []), 0.0)
    assert body.advance(50.0).fell is None and body.flying
    tick = body.advance(70.0)
    assert tick.fell is not None and not body.flying and body.pose.z == 0.0


@pytest.mark.parametrize("counted_from", ["finished", "received"])
def test_the_auto_land_counts_15_s_from_the_last_command_or_from_the_motion_end(counted_from):
    body = _body(autoland_from=counted_from)
    body.advance(0.0)
    body.quiet_since_s = 0.0  # the takeoff command arrived at 0; its motion ends at 3 s
    _fly(body, motion_of(body, "takeoff", []), 0.0)
    last_heard = 3.0 if counted_from == "finished" else 0.0
    assert not body.autoland_due(last_heard + 14.9) and body.autoland_due(last_heard + 15.1)
    body.quiet_since_s = 20.0  # a long motion commanded at 20 s
    body.begin(Motion(body.pose.copy(), 30.0, (0.0, 300.0, 0.0)), 20.0, None)
    # During it: the strict reading lands, the default one waits for the motion's end.
    assert body.autoland_due(36.0) is (counted_from == "received")


def test_sticks_move_the_drone_between_motions_and_a_command_takes_them_over():
    body = _body()
    body.advance(0.0)
    _fly(body, motion_of(body, "takeoff", []), 0.0)
    body.sticks((0, 50, 0, 0))  # forward at 50 cm/s
    body.advance(3.0)
    body.advance(5.0)
    assert body.pose.y == pytest.approx(150.0)  # 2 s x 50 cm/s from the pad's y = 50
    motion = motion_of(body, "cw", ["90"])
    assert body.rc == (0, 0, 0, 0) and isinstance(motion, Motion)
    _fly(body, motion, 5.0)
    assert body.pose.yaw == pytest.approx(90.0)
    x_before = body.pose.x
    _fly(body, motion_of(body, "forward", ["100"]), 7.0)
    assert body.pose.x == pytest.approx(x_before + 100.0) and math.isclose(body.pose.y, 150.0, abs_tol=1e-6)


def test_emergency_drops_the_drone_and_ends_its_motion_unanswered():
    body = _body()
    body.advance(0.0)
    _fly(body, motion_of(body, "takeoff", []), 0.0)
    body.begin(motion_of(body, "up", ["100"]), 3.0, "up")  # type: ignore[arg-type]
    body.advance(3.5)
    body.cut_motors(3.5)
    assert not body.flying and body.pose.z == 0.0 and not body.busy
    assert body.advance(10.0).finished is None and body.flight_changed_s == 3.5
