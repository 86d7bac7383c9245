"""Missions over time: slots, their requirements, charging stations, and the plans over them.

Plans over slots are chosen in one process here (``swarmsense plan``); flying them is in
``test_slot_flights.py`` (its parts) and ``test_slots_flown.py`` (launches).
"""

from __future__ import annotations

import hashlib
import json
from pathlib import Path

import numpy as np
import pytest
from conftest import EXAMPLES

from swarmsense.mission.cli import main
from swarmsense.mission.model.collective_plan import plan_mission
from swarmsense.mission.model.metrics import inefficiency
from swarmsense.mission.model.mission_file import MissionError, load_mission
from swarmsense.mission.model.sorties import SortiePlan, shared_part, sortie_plans, station_places

CHARGING = EXAMPLES / "charging.toml"
PAPER = EXAMPLES / "paper.toml"
DIGESTS = Path(__file__).parent / "data" / "paper_plan_sha256.json"


def _variant(tmp_path: Path, old: str, new: str, text: str | None = None) -> Path:
    text = CHARGING.read_text(encoding="utf-8") if text is None else text
    assert old in text
    path = tmp_path / "m.toml"
    path.write_text(text.replace(old, new, 1), encoding="utf-8")
    return path


def test_the_charging_example_has_three_slots_of_the_papers_cells_and_two_swap_stations():
    mission = load_mission(CHARGING)
    needs = mission.slot_requirements()
    assert mission.mission.slot_count == 3 and [len(row) for row in needs] == [16, 16, 16]
    assert mission.requirements() == needs[0] + needs[1] + needs[2]  # slot after slot: the plans' vector
    assert [s.swap_s for s in mission.stations] == [60.0, 60.0] and [s.capacity for s in mission.stations] == [1, 1]
    assert [s.mission_pad for s in mission.stations] == [1, 2]
    exact = plan_mission(mission, choice="optimum")  # the least energy that senses it all, of these plans
    assert inefficiency(exact.planned, exact.required) == 0.0
    energy = sum(plan.energy_j for plan in exact.selection.values())
    assert energy > 2 * len(mission.fleet.ids) * mission.drone.usable_energy_j  # > twice what they hold


@pytest.mark.parametrize(
    ("old", "new", "message"),
    [
        ("slot_s = 720.0", "", "mission.slot_s: a mission of 3 slots needs the drone seconds of each slot"),
        ("swap_s = 60.0\nmission_pad = 2", "swap_s = 60.0\nmission_pad = 1",
         "stations[1].mission_pad: pad 1 is on station 0 already"),
        ("slots = 3 ", "slots = 2 ", "map.requirements: 3 lists for 2 slots: give one list per slot"),
        ("swap_s = 60.0\nmission_pad = 1", "swap_s = 60.0\ncharge_w = 3.0\nmission_pad = 1",
         "stations[0].swap_s: give either charge_w"),
        ("pad_cm = [-20.0, 40.0]", "pad_cm = [-90.0, 40.0]", "stations[0].pad_cm: (-90, 40) cm is outside the"),
        ("pad_cm = [188.0, 40.0]", "pad_cm = [-20.0, 50.0]", "stations[1].pad_cm: 10.0 cm from station 0, closer"),
        ("capacity = 1\nswap_s", "capacity = 0\nswap_s", "stations[0].capacity: Input should be"),
        ("  [30, 0, 0, 0, 30, 0, 30, 30, 30, 30, 30, 30, 30, 30, 30, 30],\n]",
         "  [30, 0, 0, 0, 30, 0, 30, 30, 30, 30, 30, 30, 30, 30, 30],\n]",
         "map.requirements: slot 2 has 15 values for a 4 x 4 grid (16 cells)"),
        ("[30, 0, 0, 0, 30, 0, 30, 30, 30, 30, 30, 30, 30, 30, 30, 30],\n]",
         "[30, 0, 0, 0, 30, 0, 30, 30, 30, 30, 30, 30, 30, -1, 30, 30],\n]",
         "map.requirements: requirement of slot 2, cell 13 must be a finite number >= 0, got -1"),
    ],
)  # fmt: skip
def test_a_bad_mission_over_slots_names_the_field_and_the_problem(tmp_path, old, new, message):
    with pytest.raises(MissionError) as caught:
        load_mission(_variant(tmp_path, old, new))
    assert message in str(caught.value), str(caught.value)


def test_a_station_on_the_base_cell_where_the_drones_start_is_refused(tmp_path):
    text = CHARGING.read_text().replace("max_airborne = 2 ", "max_airborne = 1 ")  # (no pads: the base cell)
    path = _variant(tmp_path, "pad_cm = [-20.0, 40.0]", "pad_cm = [30.0, 20.0]", text)
    with pytest.raises(MissionError) as caught:
        load_mission(path)
    assert str(caught.value).endswith(
        "m.toml: stations[0].pad_cm: 10.4 cm from the base cell's centre, closer than execution.separation_cm (25 cm)"
    )


def test_stations_or_per_slot_lists_in_a_one_slot_mission_are_refused(tmp_path):
    text = PAPER.read_text(encoding="utf-8")
    stations = text + "\n[[stations]]\npad_cm = [-20.0, 40.0]\n"
    with pytest.raises(MissionError, match="stations: a mission of one slot has no time to charge in"):
        load_mission(_variant(tmp_path, "[mission]", "[mission]", stations))
    nested = tmp_path / "n.toml"
    nested.write_text(CHARGING.read_text().replace("slots = 3 ", "").replace("slot_s = 720.0", ""))
    with pytest.raises(MissionError, match=r"3 lists \(one per slot\) but mission.slots is not set"):
        load_mission(nested)


@pytest.mark.parametrize(
    ("rows", "message"),
    [
        ("cell,slot,seconds\n", "the first line must be the header slot,cell,seconds"),
        ("slot,cell,seconds\n3,4,10\n", "line 2: slot 3, cell 4 is outside slots 0..2, cells 0..15"),
        ("slot,cell,seconds\n0,4,10\n0,4,12\n", "line 3: slot 0, cell 4 is listed twice"),
        ("slot,cell,seconds\n0,four,10\n", "line 2: '0,four,10' is not slot,cell,seconds"),
        ("slot,cell,seconds\n0,4,-3\n", "line 2: seconds must be a finite number >= 0, got -3.0"),
        ("slot,cell,seconds\n0,4,0\n", "no cell requires sensing"),
    ],
)
def test_a_requirements_csv_is_read_per_slot_and_cell_and_its_mistakes_named_by_line(tmp_path, rows, message):
    lines = CHARGING.read_text().split("\n")
    start = next(i for i, line in enumerate(lines) if line.startswith("requirements = ["))
    text = "\n".join([*lines[:start], 'requirements_file = "demand.csv"', *lines[start + 5 :]])
    mission_path = _variant(tmp_path, "[map]", "[map]", text)
    (tmp_path / "demand.csv").write_text(rows)
    with pytest.raises(MissionError) as caught:
        load_mission(mission_path)
    assert "map.requirements_file" in str(caught.value) and message in str(caught.value), str(caught.value)
    (tmp_path / "demand.csv").write_text("slot,cell,seconds\n0,4,10\n2,15,7.5\n")
    needs = load_mission(mission_path).slot_requirements()
    assert needs[0][4] == 10 and needs[2][15] == 7.5 and sum(map(sum, needs)) == 17.5


def test_station_places_never_give_a_station_more_drones_than_it_holds_at_any_boundary(tmp_path):
    row = "  [30, 0, 0, 0, 30, 0, 30, 30, 30, 30, 30, 30, 30, 30, 30, 30],\n"
    text = (
        CHARGING.read_text()
        .replace("slots = 3 ", "slots = 5 ")
        .replace("requirements = [\n", "requirements = [\n" + 2 * row)
    )
    five = ", ".join(f"{{ id = {d} }}" for d in (1, 2, 3, 7, 9))
    two = "drones = [{ id = 1 }, { id = 2 }]"
    assert two in text
    text = text.replace(two, f"drones = [{five}]")
    text = text.replace("capacity = 1\nswap_s = 60.0", "capacity = 2\nswap_s = 60.0", 1)
    mission = load_mission(_variant(tmp_path, "[mission]", "[mission]", text))
    places = station_places(mission)
    for slot in range(4):
        for station, spec in enumerate(mission.stations):
            holders = [d for (d, s), k in places.items() if s == slot and k == station]
            assert len(holders) == spec.capacity  # 3 places for 5 drones: every place given, none twice
    assert not [key for key in places if key[1] == 4]  # nothing to charge for after the last slot
    # Every drone gets its turn: 3 places x 4 boundaries = 12 charges over 5 drones, 2 or 3 each.
    turns = [sum(1 for d, _ in places if d == drone) for drone in mission.fleet.ids]
    assert sorted(turns) == [2, 2, 2, 3, 3]
    # And the plans keep to them: a sortie lands on a station only where the drone holds a place.
    for drone in mission.fleet.ids:
        for plan in sortie_plans(mission, drone):
            for sortie in plan.sorties:
                if sortie.station is not None:
                    assert places[drone, sortie.slot] == sortie.station


def test_every_plan_over_the_slots_fits_its_battery_and_its_slots():
    mission = load_mission(CHARGING)
    floor = 100.0 * (1 - mission.drone.usable_battery_fraction)  # the pack's share no plan may use
    for drone in mission.fleet.ids:
        plans = sortie_plans(mission, drone)
        assert len(plans) == mission.plans.count and len({p.hover.tobytes() for p in plans}) > 20
        for plan in plans:
            assert isinstance(plan, SortiePlan) and plan.sorties and plan.hover.size == 3 * 16
            battery = 100.0
            for sortie in plan.sorties:
                assert sortie.battery_takeoff == pytest.approx(battery) and sortie.battery_landing >= floor - 1e-9
                assert sortie.slot * 720.0 == sortie.takeoff_s < sortie.landing_s <= (sortie.slot + 1) * 720.0
                hover = plan.hover[sortie.slot * 16 : (sortie.slot + 1) * 16]
                assert sorted(np.flatnonzero(hover).tolist()) == sorted(sortie.cells)
                battery = sortie.charged_to if sortie.charged_to is not None else sortie.battery_landing
            assert plan.energy_j == pytest.approx(sum(s.energy_j for s in plan.sorties))
    again, other_seed = sortie_plans(mission, 1), sortie_plans(mission, 1, 2)
    assert [p.hover.tobytes() for p in again] == [p.hover.tobytes() for p in sortie_plans(mission, 1)]  # reproducible
    assert [p.hover.tobytes() for p in other_seed] != [p.hover.tobytes() for p in again]


def test_a_shared_partition_tiles_each_slot_between_the_drones():
    mission = load_mission(CHARGING)
    for slot in range(3):
        for index in range(4):
            parts = [shared_part(mission, drone, slot, index, 1) for drone in mission.fleet.ids]
            assert all(p is not None for p in parts)
            cells = sorted(c for p in parts for c in p)  # type: ignore[union-attr]
            assert cells == [c for c, need in enumerate(mission.slot_requirements()[slot]) if need > 0]


def test_the_coordinated_choice_over_slots_beats_greedy_and_the_stations_matter(tmp_path):
    mission = load_mission(CHARGING)
    coordinated, greedy = plan_mission(mission), plan_mission(mission, choice="greedy")
    seen = {}
    for name, result in (("coordinated", coordinated), ("greedy", greedy)):
        seen[name] = inefficiency(result.planned, result.required)
    assert seen["coordinated"] < 0.15 and seen["greedy"] > 0.5, seen
    without = tmp_path / "none.toml"
    text = CHARGING.read_text()
    without.write_text(text[: text.index("[[stations]]")])
    alone = plan_mission(load_mission(without))
    assert inefficiency(alone.planned, alone.required) > 0.4  # one battery each: most of the demand unsensed
    assert all(s.station is None for plan in alone.selection.values() for s in plan.sorties)
    assert all(len(plan.sorties) == 1 for plan in alone.selection.values())


def test_plan_writes_each_slot_and_each_drones_sorties_into_results_json(tmp_path, capsys):
    out = tmp_path / "run"
    assert main(["plan", str(CHARGING), "--out", str(out)]) == 0
    document = json.loads((out / "results.json").read_text())
    assert [s["slot"] for s in document["slots"]] == [0, 1, 2]
    required = np.array(document["required_s"])
    for slot in document["slots"]:
        part = slice(slot["slot"] * 16, slot["slot"] * 16 + 16)
        assert slot["required_s"] == required[part].tolist()
        assert slot["inefficiency"] == pytest.approx(inefficiency(slot["planned_s"], slot["required_s"]))
    assert sum(s["energy_planned_j"] for s in document["slots"]) == pytest.approx(document["energy_planned_j"])
    for drone in document["drones"]:
        for sortie in drone["sorties"]:
            assert set(sortie) >= {"slot", "takeoff_s", "landing_s", "battery_takeoff", "battery_landing", "station"}
            until = (sortie["slot"] + 1) * 720.0 - sortie["landing_s"]
            assert sortie["on_station_s"] == (pytest.approx(until) if sortie["station"] is not None else 0.0)
        assert drone["on_station_s"] == pytest.approx(sum(s["on_station_s"] for s in drone["sorties"]))
    assert document["on_station_s"] > 0  # (the coordinated choice charges: one sortie each would leave most)
    landings = [(landing["slot"], s["station"]) for s in document["stations"] for landing in s["landings"]]
    assert len(landings) == len(set(landings))  # one drone per place and boundary (capacity 1 each)
    assert (out / "slots.png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"  # the maps, batteries and stations
    reloaded = load_mission(out / "mission.toml")  # the effective file: slots and stations as used
    assert reloaded.slot_requirements() == load_mission(CHARGING).slot_requirements()
    assert len(reloaded.stations) == 2


def test_init_writes_the_charging_example(tmp_path, capsys):
    target = tmp_path / "c.toml"
    assert main(["init", str(target), "--example", "charging"]) == 0
    assert target.read_text() == CHARGING.read_text()
    assert main(["init", str(tmp_path / "d.toml"), "--example", "charging", "--drones", "4"]) == 2


def test_a_one_slot_mission_plans_byte_for_byte_as_before_slots_existed(tmp_path):
    """``epos/`` and ``plans/`` of the paper's mission, against their digests taken at 8e45d00."""
    out = tmp_path / "run"
    assert main(["plan", str(PAPER), "--out", str(out)]) == 0
    digests = json.loads(DIGESTS.read_text())
    assert not (out / "slots.png").exists()
    found = {
        str(path.relative_to(out)): hashlib.sha256(path.read_bytes()).hexdigest()
        for folder in ("epos", "plans")
        for path in sorted((out / folder).iterdir())
    }
    assert found == digests
