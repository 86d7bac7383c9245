"""A living sensing map: trajectory files and their mistakes, the built-in street traffic,
requirements from traffic, the camera's vehicles and the detector that counts them, and the
run's detection figures (no processes: the fast tier)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import tomllib
from conftest import EXAMPLES

from swarmsense.drivers.camera import h264_round_trip
from swarmsense.drivers.downward import render_downward
from swarmsense.drivers.vehicles import TrafficClock, in_view, paint
from swarmsense.mission.flight.counting import count_vehicles
from swarmsense.mission.model.mission_file import MissionError, load_mission, parse_mission
from swarmsense.mission.model.sensing_image import camera_scene, write_traffic_png
from swarmsense.mission.model.streets import city_streets
from swarmsense.mission.model.traffic_files import fcd_rows, read_trajectories, write_trajectories
from swarmsense.mission.results.detection import detection, seen_at, totals

TRAFFIC = EXAMPLES / "traffic.toml"


def _mission(tmp_path: Path, **map_fields: object):
    """The traffic example with its ``[map]`` changed, read from ``tmp_path`` (its files beside it)."""
    data = tomllib.loads(TRAFFIC.read_text())
    data["map"].update(map_fields)
    for key, value in list(data["map"].items()):
        if value is None:
            del data["map"][key]
    return parse_mission(data, "m.toml", str(tmp_path))


def _csv(tmp_path: Path, text: str) -> str:
    (tmp_path / "vehicles.csv").write_text(text)
    return "vehicles.csv"


def test_a_trajectory_file_moves_each_vehicle_straight_between_its_rows_and_only_while_it_has_them(tmp_path):
    name = _csv(tmp_path, "vehicle,t_s,x_cm,y_cm\ncar,10,20,30\nbus,0,100,50\ncar,20,40,30\ncar,30,40,70\n")
    vehicles = _mission(tmp_path, traffic=name, requirements=[60] * 16).vehicles()
    assert vehicles is not None and vehicles.count == 2
    xy, _, index = vehicles.at(15.0)
    assert [vehicles.names[i] for i in index] == ["car"] and np.allclose(xy, [[30.0, 30.0]])
    xy, heading, _ = vehicles.at(25.0)
    assert np.allclose(xy, [[40.0, 50.0]]) and np.isclose(heading[0], np.pi / 2)  # (north, between its last rows)
    assert len(vehicles.at(30.0)[0]) == 1  # its last row counts
    assert len(vehicles.at(9.9)[0]) == 0 and len(vehicles.at(30.1)[0]) == 0  # before its first, after its last
    assert [vehicles.names[i] for i in vehicles.at(0.0)[2]] == ["bus"]  # a vehicle of one row: at its instant


@pytest.mark.parametrize(
    ("text", "said"),
    [
        ("vehicle,time,x_cm,y_cm\ncar,0,1,1\n", "line 1: the header must be vehicle,t_s,x_cm,y_cm"),
        ("vehicle,t_s,x_cm,y_cm\ncar,0,1\n", "line 2: 3 fields, expected 4"),
        ("vehicle,t_s,x_cm,y_cm\ncar,0,1,1\ncar,soon,1,1\n", "line 3: t_s: 'soon' is not a number"),
        ("vehicle,t_s,x_cm,y_cm\ncar,0,nan,1\n", "line 2: x_cm: must be finite"),
        ("vehicle,t_s,x_cm,y_cm\n,0,1,1\n", "line 2: vehicle: empty"),
        ("vehicle,t_s,x_cm,y_cm\ncar,5,1,1\ncar,5,2,2\n", "vehicle 'car' has two rows at t_s = 5"),
        ("vehicle,t_s,x_cm,y_cm\n", "no vehicle rows after the header"),
    ],
)
def test_a_bad_trajectory_file_is_one_line_naming_the_file_the_line_and_the_problem(tmp_path, text, said):
    name = _csv(tmp_path, text)
    with pytest.raises(MissionError) as caught:
        _mission(tmp_path, traffic=name, requirements=[60] * 16)
    assert f"m.toml: map.traffic: {tmp_path / name}" in str(caught.value) and said in str(caught.value)


def test_a_missing_trajectory_file_is_named(tmp_path):
    with pytest.raises(MissionError, match=r"map\.traffic: .*nowhere\.csv: cannot read it"):
        _mission(tmp_path, traffic="nowhere.csv", requirements=[60] * 16)


@pytest.mark.parametrize(
    ("fields", "said"),
    [
        ({"requirements": "busy"}, "requirements: 'busy': give a list, one list per slot, or \"traffic\""),
        ({"traffic": None}, 'requirements: "traffic" needs map.traffic'),
        ({"total_seconds": None}, 'total_seconds: required with requirements = "traffic"'),
        ({"image": "map.png"}, 'traffic: "builtin" drives the generated city map\'s streets'),
        ({"vehicle_cm": [2.0, 0.0]}, "vehicle_cm: (length, width) must be positive numbers"),
    ],
)
def test_a_traffic_setting_that_cannot_work_names_its_field(tmp_path, fields, said):
    with pytest.raises(MissionError) as caught:
        _mission(tmp_path, **fields)
    assert said in str(caught.value)


def test_the_builtin_traffic_drives_the_generated_streets_by_its_seed_and_varies_by_street_and_time():
    mission = load_mission(TRAFFIC)
    vehicles = mission.vehicles()
    assert vehicles is not None and mission.vehicles() is vehicles  # (made once)
    streets = city_streets(mission.map.width_cm, mission.map.height_cm)
    xy, _, _ = vehicles.at(300.0)
    quarter = streets.width_cm / 4
    for x, y in xy:  # every vehicle is in a lane: a quarter of a street's width off its middle
        lanes = [abs(abs(x - sx) - quarter) for sx in streets.xs_cm]
        lanes += [abs(abs(y - sy) - quarter) for sy in streets.ys_cm]
        assert min(lanes) < 1e-6
    again = _mission(Path(mission.source_dir))
    assert np.array_equal(again.vehicles().t0, vehicles.t0)  # type: ignore[union-attr]
    other = _mission(Path(mission.source_dir), traffic_seed=7).vehicles()
    assert other is not None and not np.array_equal(other.t0[:20], vehicles.t0[:20])
    counts = [len(vehicles.at(float(t))[0]) for t in range(0, 3600, 60)]
    assert max(counts) > 1.5 * min(counts)  # the flows wave over time
    per_street = [int(np.sum(np.abs(xy[:, 0] - sx) < streets.width_cm)) for sx in streets.xs_cm]
    assert len(set(per_street)) > 1


def test_requirements_from_traffic_spread_the_total_by_the_vehicle_seconds_in_each_cell(tmp_path):
    mission = load_mission(TRAFFIC)
    need = mission.requirements()
    assert len(need) == 16 and sum(need) == pytest.approx(720, abs=0.05)
    assert len(set(need)) > 4  # the cells differ with the streets that cross them
    slotted = _mission(Path(mission.source_dir))
    data = tomllib.loads(TRAFFIC.read_text())
    data["mission"].update(slots=3, slot_s=200.0)
    slotted = parse_mission(data, "m.toml", mission.source_dir)
    rows = slotted.slot_requirements()
    assert len(rows) == 3 and all(sum(r) == pytest.approx(720, abs=0.05) for r in rows)
    assert rows[0] != rows[1]  # each slot's own traffic
    assert "requirements = [" in slotted.effective_toml()  # (the run folder keeps the seconds derived)


def test_a_slot_without_vehicles_cannot_have_requirements_from_traffic(tmp_path):
    name = _csv(tmp_path, "vehicle,t_s,x_cm,y_cm\ncar,0,10,10\ncar,50,100,10\n")
    data = tomllib.loads(TRAFFIC.read_text())
    data["map"]["traffic"] = name
    data["mission"].update(slots=2, slot_s=100.0)
    with pytest.raises(MissionError, match=r'"traffic": no vehicle is on the map in slot 1 \(100-200 s\)'):
        parse_mission(data, "m.toml", str(tmp_path))


def test_the_camera_paints_the_vehicles_in_view_and_counts_those_whose_centre_it_sees():
    mission = load_mission(TRAFFIC)
    scene, vehicles = camera_scene(mission), mission.vehicles()
    assert vehicles is not None
    empty_cells, seen = 0, 0
    for t in (100.0, 400.0, 900.0):
        for cell in range(16):
            row, col = divmod(cell, 4)
            pose = ((col + 0.5) * 42, (row + 0.5) * 29.5, 40.0, 0.0)
            picture = render_downward(scene, *pose)
            painted, count = paint(picture, scene, pose, vehicles, t)
            assert count == in_view(scene, pose, vehicles, t)
            assert count == 0 or not np.array_equal(painted, picture)  # (none in view: perhaps one at an edge)
            empty_cells += count == 0
            seen += count
    assert seen > 48 and empty_cells < 48


def test_the_traffic_clock_stands_still_until_the_first_takeoff():
    clock = TrafficClock(load_mission(TRAFFIC).vehicles())  # type: ignore[arg-type]
    assert clock.traffic_s(50.0) == 0.0
    clock.took_off(60.0)
    clock.took_off(70.0)  # (another drone: the traffic is the fleet's)
    assert clock.traffic_s(100.0) == 40.0 and clock.traffic_s(55.0) == 0.0


def test_the_detector_counts_the_vehicles_of_h264_frames_from_a_height_it_misread_and_says_when_it_cannot():
    mission = load_mission(TRAFFIC)
    scene, vehicles = camera_scene(mission), mission.vehicles()
    assert vehicles is not None
    rng = np.random.default_rng(5)
    poses, truths, pictures = [], [], []
    for _ in range(40):
        row, col = divmod(int(rng.integers(16)), 4)
        pose = ((col + 0.5) * 42 + rng.normal(0, 2), (row + 0.5) * 29.5 + rng.normal(0, 2),
                40 * (1 + rng.uniform(-0.08, 0.08)), rng.normal(0, 1))  # fmt: skip
        picture, true = paint(render_downward(scene, *pose), scene, pose, vehicles, float(rng.uniform(0, 3000)))
        poses.append(((col + 0.5) * 42, (row + 0.5) * 29.5))
        truths.append(true)
        pictures.append(picture)
    counts = [count_vehicles(frame, scene, belief, 40.0, mission.vehicle_size()) for frame, belief in
              zip(h264_round_trip(pictures), poses, strict=True)]  # fmt: skip
    rows = [{"counted": c.vehicles, "true": t, "missing": c.reason} for c, t in zip(counts, truths, strict=True)]
    figures = totals(rows)
    assert figures["counted_visits"] >= 36 and figures["accuracy"] >= 0.9, figures
    plain = count_vehicles(np.full((240, 320), 128, np.uint8), scene, poses[0], 40.0, mission.vehicle_size())
    assert plain.vehicles is None and plain.reason == "not aligned: plain"


def test_detection_figures_count_misses_and_false_counts_per_visit_and_cell():
    visit = {"cell": 3, "frame_drone_s": 1.0, "vehicles_missing": None}
    records = {1: [{"event": "flight", "run": 1, "visits": [
        {**visit, "vehicles": 2, "vehicles_true": 3}, {**visit, "vehicles": 4, "vehicles_true": 3},
        {**visit, "cell": 5, "vehicles": 1, "vehicles_true": 1},
        {**visit, "cell": 5, "vehicles": None, "vehicles_true": 2, "vehicles_missing": "no frame"},
        {"cell": 6, "vehicles": None, "vehicles_missing": None},  # (a map without traffic: no count asked)
    ]}]}  # fmt: skip
    found = detection(records)
    assert found is not None
    figures = ("visits", "counted_visits", "vehicles_true", "misses", "false_counts")
    assert [found[k] for k in figures] == [4, 3, 7, 1, 1]
    assert found["accuracy"] == round(1 - 2 / 7, 4) and found["without_count"] == {"no frame": 1}
    assert [(c["cell"], c["visits"], c["vehicles_counted"]) for c in found["cells"]] == [(3, 2, 6), (5, 2, 1)]
    assert detection({1: [{"event": "flight", "visits": [{"cell": 1}]}]}) is None
    assert seen_at([(1.0, 2), (3.0, 5)], 2.9) == 2 and seen_at([(1.0, 2), (3.0, 5)], 3.0) == 5
    assert seen_at([(1.0, 2)], 0.5) is None


def test_sumo_fcd_becomes_a_trajectory_file_on_the_map_that_a_mission_reads(tmp_path):
    (tmp_path / "fcd.xml").write_text(
        '<fcd-export>\n <timestep time="10.00">\n  <vehicle id="a" x="0.00" y="20.00" angle="90" speed="5"/>\n'
        ' </timestep>\n <timestep time="12.00">\n  <vehicle id="a" x="10.00" y="20.00" angle="90" speed="5"/>\n'
        '  <vehicle id="b" x="50.00" y="0.00" angle="0" speed="5"/>\n </timestep>\n</fcd-export>\n'
    )
    rows = fcd_rows(tmp_path / "fcd.xml", (168.0, 118.0))
    assert rows[0] == ("a", 0.0, 0.0, 20.0 * 168 / 50) and rows[-1] == ("b", 2.0, 168.0, 0.0)  # (50 m wide: fitted)
    assert fcd_rows(tmp_path / "fcd.xml", (168.0, 118.0), cm_per_m=2.0, time_scale=3.0)[1] == ("a", 6.0, 20.0, 40.0)
    write_trajectories(tmp_path / "vehicles.csv", rows)
    assert set(read_trajectories(tmp_path / "vehicles.csv")) == {"a", "b"}
    vehicles = _mission(tmp_path, traffic="vehicles.csv", requirements=[60] * 16).vehicles()
    assert vehicles is not None and vehicles.count == 2
    (tmp_path / "bad.xml").write_text("<fcd-export><timestep time='0'><vehicle id='a'/></timestep>")
    with pytest.raises(ValueError, match=r"bad\.xml"):
        fcd_rows(tmp_path / "bad.xml", (168.0, 118.0))


def test_the_traffic_picture_shows_the_map_with_its_vehicles(tmp_path):
    path = write_traffic_png(load_mission(TRAFFIC), tmp_path / "traffic.png")
    from PIL import Image

    with Image.open(path) as picture:
        assert picture.size[0] == 3 * 480 and picture.size[1] > 2 * 16
    assert write_traffic_png(load_mission(EXAMPLES / "paper.toml"), tmp_path / "none.png") is None


def test_a_frame_message_carries_its_count_to_the_live_views_and_a_malformed_one_is_counted():
    from swarmsense.drivers.frame import Frame
    from swarmsense.mission.live.dashboard import Dashboard
    from swarmsense.transport.envelope import pack
    from swarmsense.transport.keys import KeySpace

    keys, jpeg = KeySpace("traffic"), Frame(np.full((240, 320), 90, np.uint8), 0.0, 1).jpeg()
    dashboard = Dashboard(keys.mission)
    dashboard.feed(keys.frame(2), pack(keys.mission, 1, 0, 2, {"cell": 6, "jpeg": jpeg, "vehicles": 3}))
    dashboard.feed(keys.frame(2), pack(keys.mission, 1, 0, 2, {"cell": 7, "jpeg": jpeg, "vehicles": "many"}))
    dashboard.feed(keys.frame(2), pack(keys.mission, 1, 0, 2, {"cell": 8, "jpeg": jpeg}))  # (a map without traffic)
    frames = [d["frame"] for d in dashboard.state()["drones"]]
    assert frames == [{"cell": 8, "time_s": None, "vehicles": None}] and dashboard.ignored == 1
    assert dashboard.drones[2].frames == 2
