"""The emulated Tello's body and its SDK table without a socket: motions, battery, auto-land and
refusals, advanced by a clock the test holds (drone seconds), in milliseconds."""

from __future__ import annotations

import itertools
import math

import pytest

from swarmsense.drivers.tello_body import TELLO, EmulatorConfig, Faults, Motion, PowerFigures, TelloBody
from swarmsense.drivers.tello_sdk import motion_of

POWER = PowerFigures(hover_w=30.0, maneuver_w=40.0, battery_j=15000.0, deviation=0.0)


def _body(**config) -> TelloBody:
    return TelloBody(EmulatorConfig("192.0.2.1", POWER, pad_cm=(100.0, 50.0), **config))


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
    body.sticks((0, 50, 0, 0), 3.0)  # forward at 50 cm/s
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


def _tello(seed: int = 0, **config) -> TelloBody:
    return _body(profile=TELLO, seed=seed, **config)


def _square(body: TelloBody) -> float:
    """Take off, then four ``forward 100`` + ``cw 90``; the end time."""
    body.advance(0.0)
    now = _fly(body, motion_of(body, "takeoff", []), 0.0)
    for _ in range(4):
        now = _fly(body, motion_of(body, "forward", ["100"]), now)
        now = _fly(body, motion_of(body, "cw", ["90"]), now)
    return now


def test_a_square_ends_exactly_on_the_pad_with_the_exact_profile_and_a_few_cm_off_as_a_tello():
    exact = _body()
    _square(exact)
    assert (exact.pose.x, exact.pose.y) == pytest.approx((100.0, 50.0), abs=1e-9)
    misses = []
    for seed in range(5):
        body = _tello(seed)
        _square(body)
        misses.append(math.dist((body.pose.x, body.pose.y), (100.0, 50.0)))
    assert all(0.1 < miss < 20.0 for miss in misses), misses  # off, by a plausible few cm
    assert len({round(m, 6) for m in misses}) == 5  # each seed its own
    again = _tello(3)
    _square(again)
    assert math.dist((again.pose.x, again.pose.y), (100.0, 50.0)) == pytest.approx(misses[3])  # repeatable


def test_a_tello_move_is_within_its_stated_error_and_a_hover_wanders():
    body = _tello(7)
    body.advance(0.0)
    now = _fly(body, motion_of(body, "takeoff", []), 0.0)
    assert now == pytest.approx(3.9) and 70.0 <= body.pose.z <= 100.0  # its takeoff, time and height
    y0 = body.pose.y
    now = _fly(body, motion_of(body, "forward", ["100"]), now)
    assert 90.0 <= body.pose.y - y0 <= 110.0 and body.pose.y - y0 != 100.0  # +-2 sd of 2.5 %
    here = (body.pose.x, body.pose.y)
    body.advance(now + 20.0)
    assert 0.0 < math.dist(here, (body.pose.x, body.pose.y)) <= 20.0 * 0.6 * math.sqrt(2) + 1e-9


def test_a_tello_that_lands_by_itself_descends_and_is_in_the_air_meanwhile():
    body = _tello()
    body.advance(0.0)
    now = _fly(body, motion_of(body, "takeoff", []), 0.0)
    z = body.pose.z
    body.fall_quiet(now)
    assert body.flying and body.busy and motion_of(body, "up", ["50"]) == "error busy"
    body.advance(now + 0.5)
    assert body.flying and 0 < body.pose.z < z
    tick = body.advance(now + z / 48.0 + 0.01)
    assert not body.flying and body.pose.z == 0.0 and tick.finished is None  # no reply: nobody asked


def test_the_true_track_is_sampled_while_airborne_and_the_past_pose_is_interpolated():
    body = _tello(2)
    end = _square(body)
    body.advance(end + 2.0)
    track = body.track(end + 2.0)
    times = [t for t, *_ in track]
    assert times[0] == pytest.approx(0.0) and times[-1] == pytest.approx(end + 2.0)
    assert len(track) >= 5 * (end + 2.0)  # at least 5 samples per drone second
    assert all(b > a for a, b in itertools.pairwise(times))
    x, y, _, yaw = body.pose_at(3.9 + 0.5, end + 2.0)  # half way through the first forward move (1 s)
    assert 45.0 < y - 50.0 < 55.0 and abs(x - 100.0) < 2.0 and yaw == pytest.approx(0.0)
    assert body.pose_at(end + 2.0, end + 2.0)[:3] == pytest.approx(track[-1][1:4], abs=0.01)


def test_a_tello_reads_near_90_c_on_the_ground():
    temps = [_tello(seed).temperatures for seed in range(10)]
    assert all(88 <= low <= 93 and 91 <= high <= 96 for low, high in temps)
    assert _body().temperatures == (55, 58)
