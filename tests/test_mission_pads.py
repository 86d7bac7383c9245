"""Mission pads: what a Tello EDU's downward camera recognises, and the mission's ``[[map.pads]]``."""

from __future__ import annotations

import re

import pytest
from meshkit import write_mission

from swarmsense.drivers.mission_pads import MissionPad, from_pad, seen, to_pad, view_half_cm
from swarmsense.drivers.state import StatePacket, parse_state
from swarmsense.mission.model.mission_file import MissionError, load_mission


def test_a_pad_is_recognised_from_30_to_120_cm_over_a_square_that_grows_with_height():
    assert view_half_cm(30.0) == pytest.approx(20.0) and view_half_cm(120.0) == pytest.approx(50.0)
    assert view_half_cm(40.0) == pytest.approx(70.0 / 3)  # 46.7 cm across at the paper's 40 cm
    assert view_half_cm(29.0) is None and view_half_cm(121.0) is None
    pads = (MissionPad(1, 21.0, 14.75), MissionPad(2, 63.0, 14.75))
    assert seen(pads, 30.0, 20.0, 40.0) == pads[0]  # 9 cm and 33 cm away: the nearer one
    assert seen(pads, 42.0, 14.75, 40.0) == pads[0]  # half way, 21 cm from each: the lower id
    assert seen(pads, 21.0, 44.25, 40.0) is None  # 29.5 cm off: out of sight from 40 cm
    assert seen(pads, 21.0, 44.25, 100.0) == pads[0]  # but in sight from 1 m
    assert seen(pads, 21.0, 14.75, 20.0) is None  # too low


def test_the_pads_frame_is_the_drones_before_takeoff_and_goes_both_ways():
    pad = MissionPad(3, 100.0, 50.0)
    assert to_pad(pad, 100.0, 60.0) == (10.0, 0.0)  # +y on the map: the pad's x (forward)
    assert to_pad(pad, 90.0, 50.0) == (0.0, 10.0)  # -x on the map: the pad's y (left)
    for point in ((103.5, 47.25), (80.0, 70.0)):
        assert from_pad(pad, *to_pad(pad, *point)) == pytest.approx(point)


def test_the_state_packet_says_which_pad_is_in_sight_and_where_the_drone_is_from_it():
    seen_one = parse_state(StatePacket(40, 80, 12, yaw=2, pads=True, pad=(3, -4, 7, 40)).text())
    assert seen_one.pad() == (3, -4.0, 7.0, 40.0) and seen_one.values["mid"] == 3
    assert parse_state(StatePacket(40, 80, 12, pads=True).text()).pad() is None  # on, none in sight: mid -1
    off = parse_state(StatePacket(40, 80, 12, pad=(3, -4, 7, 40)).text())  # pads off: mid -2 whatever lies below
    assert off.pad() is None and off.values["mid"] == -2


@pytest.mark.parametrize(
    ("pads", "message"),
    [
        ("[[map.pads]]\nid = 3\nx_cm = 21\ny_cm = 14.75\n[[map.pads]]\nid = 3\nx_cm = 63\ny_cm = 14.75\n",
         "pad 3 is on the map twice"),
        ("[[map.pads]]\nid = 2\nx_cm = 200\ny_cm = 14.75\n", "pad 2 at (200, 14.75) is off the 168 x 118 cm map"),
        ("[[map.pads]]\nid = 9\nx_cm = 21\ny_cm = 14.75\n", "map.pads[0].id: Input should be less than or equal to 8"),
    ],
)  # fmt: skip
def test_a_bad_pad_in_the_mission_names_the_field_and_the_problem(tmp_path, pads, message):
    path = write_mission(tmp_path, drones=1, driver="emulator")
    path.write_text(path.read_text() + "\n" + pads)
    with pytest.raises(MissionError, match=re.escape(message)):
        load_mission(path)


def test_pads_on_the_map_are_read_from_the_mission(tmp_path):
    path = write_mission(tmp_path, drones=1, driver="emulator")
    path.write_text(path.read_text() + "\n[[map.pads]]\nid = 1\nx_cm = 21\ny_cm = 14.75\n")
    (pad,) = load_mission(path).map.pads
    assert (pad.id, pad.x_cm, pad.y_cm) == (1, 21.0, 14.75)
