"""Missions over slots flown by ``launch`` on emulated drones over UDP: sorties slot after slot,
landings on the stations (centred on their mission pads), swaps, takeoffs from the stations.

The charging example at x50 (coordinated by COHDA over the mesh: the method that tiles its slots,
``docs/benchmarks.md``), and a small mission at x1, since acceleration hides timing bugs.
"""

from __future__ import annotations

import csv
import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import EXAMPLES, cpu_share
from worlds import emulated

from swarmsense.mission.model.mission_file import load_mission
from swarmsense.mission.results.records import read_records

CHARGING = EXAMPLES / "charging.toml"
CLI = [sys.executable, "-m", "swarmsense"]


def _launch(mission: Path, out: Path, *extra: str) -> dict:
    done = subprocess.run(
        [*CLI, "launch", str(mission), "--out", str(out), "--no-record", *extra],
        capture_output=True, text=True, timeout=400,
    )  # fmt: skip
    assert done.returncode == 0, done.stdout[-3000:] + done.stderr[-3000:]
    return json.loads((out / "results.json").read_text())


def _events(out: Path, drone: int, kind: str) -> list[dict]:
    records = read_records(out / "agents" / f"agent-{drone}" / "records.jsonl")
    return [r for r in records if r["event"] == "flight-event" and r.get("kind") == kind]


@pytest.fixture(scope="session")  # (once a worker: its tests are grouped on one)
def charging(tmp_path_factory) -> tuple[Path, dict]:
    out = tmp_path_factory.mktemp("charging") / "run"
    with cpu_share():  # (a module's fixture runs before a test's slot is taken)
        return out, _launch(CHARGING, out, "--speed", "50", "--method", "cohda")


@pytest.mark.xdist_group("charging-flown")
@pytest.mark.slow
def test_the_charging_example_flown_senses_every_slot_within_the_reserve_and_the_stations(charging):
    out, document = charging
    mission = load_mission(CHARGING)
    assert [s["inefficiency"] <= 0.05 for s in document["slots"]] == [True, True, True], document["slots"]
    slot_s, reserve = mission.mission.slot_s, mission.execution.battery_reserve_percent
    for drone in document["drones"]:
        planned, flown = drone["sorties_planned"], drone["sorties"]
        assert [s["slot"] for s in flown] == [s["slot"] for s in planned]  # every planned sortie flown
        for sortie, plan in zip(flown, planned, strict=True):
            assert sortie["status"] == "landed" and sortie["station"] == plan["station"]
            assert sortie["battery_landing"] >= reserve  # no drone below its reserve at any landing
            assert sortie["takeoff_s"] >= sortie["slot"] * slot_s  # never before its slot begins
            if sortie["station"] is not None:  # swapped on the station: it took off full
                assert sortie["charged_to"] == 100 and sortie["on_station_s"] > 0
        assert all(e["centred"] for e in _events(out, drone["id"], "station-pad"))
        landed_on = [s for s in flown if s["station"] is not None]
        assert len(_events(out, drone["id"], "station-pad")) == len(landed_on) > 0
    for station in document["stations"]:
        assert 1 <= station["most_at_once"] <= station["capacity"]
    emulator = json.loads((out / "emulator.json").read_text())
    assert emulator["airspace"]["conflicts"] == [] and emulator["airspace"]["checks"] > 0
    assert 0 < document["mission_s"] <= mission.mission.slot_count * slot_s + 300
    assert document["on_station_s"] == sum(d["on_station_s"] for d in document["drones"]) > 0


@pytest.mark.xdist_group("charging-flown")
@pytest.mark.slow
def test_a_flown_mission_over_slots_leaves_its_slots_figure_and_a_slot_column(charging):
    out, document = charging
    assert (out / "report" / "slots.png").stat().st_size > 10_000
    assert not (out / "report" / "sensing_map.png").exists()  # (one map of 48 cells would mean nothing)
    with (out / "data" / "visits.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert {row["slot"] for row in rows} == {"0", "1", "2"}
    frames = sorted(p.name for p in (out / "frames" / "drone-1").iterdir())
    assert frames and all("-slot" in name for name in frames)  # (a cell is sensed once a slot)
    assert json.loads((out / "results.json").read_text())["slots"] == document["slots"]
    telemetry = read_records(out / "agents" / "agent-1" / "records.jsonl")
    assert any(r["event"] == "telemetry" and r.get("state") == "charging" for r in telemetry)


X1_MISSION = """\
[mission]
id = "slots-x1"
slots = 2
slot_s = 60.0

[map]
width_cm = 168.0
height_cm = 118.0
rows = 4
cols = 4
requirements = [
  [0, 0, 0, 0, 0, 3, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0],
  [0, 0, 0, 0, 0, 3, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0],
]

[plans]
count = 4
hover_seconds = 3.0
min_cells = 1
max_cells = 1

[fleet]
drones = [{ id = 1 }]

[[stations]]
pad_cm = [-20.0, 40.0]
capacity = 1
swap_s = 5.0
mission_pad = 1
"""


@pytest.mark.slow
@pytest.mark.light  # (real time: one drone that waits, 90 s)
def test_a_mission_over_slots_flown_in_real_time_lands_swaps_and_takes_off_from_its_station(tmp_path):
    mission = tmp_path / "x1.toml"
    mission.write_text(X1_MISSION)
    out = tmp_path / "run"
    document = _launch(mission, out, "--speed", "1")
    sorties = document["drones"][0]["sorties"]
    assert [(s["slot"], s["status"], s["station"]) for s in sorties] == [(0, "landed", 0), (1, "landed", None)]
    assert sorties[1]["takeoff_s"] >= 60.0 and sorties[1]["battery_takeoff"] == 100  # swapped in 5 s
    assert [s["inefficiency"] for s in document["slots"]] == [0.0, 0.0]
    (centred,) = _events(out, 1, "station-pad")
    assert centred["centred"] and centred["slot"] == 0
    pose = emulated(json.loads((out / "emulator.json").read_text()), 1)["pose_cm"]
    assert pose[2] == 0.0  # down, at the end


@pytest.mark.slow
@pytest.mark.heavy
def test_a_drone_lost_in_slot_0_is_re_planned_around_from_where_the_other_stands(tmp_path):
    """Drone 2's battery drains twice as fast: its energy drifts, then it lands at its reserve in
    slot 0. Nobody holds: slot 0 flies on, and at its end drone 1 re-plans slots 1 and 2 alone,
    from where it stands (the station it landed on, charged), and flies them."""
    out = tmp_path / "run"
    document = _launch(CHARGING, out, "--speed", "50", "--method", "cohda", "--inject", "battery-sag:2:2")
    mission = load_mission(CHARGING)
    rounds = document["rounds"]
    assert [r["completed"] for r in rounds] == [True, True] and "drone 2" in rounds[1]["reason"]
    records = {d: read_records(out / "agents" / f"agent-{d}" / "records.jsonl") for d in (1, 2)}
    sorties = {d: [r for r in records[d] if r["event"] == "sortie"] for d in (1, 2)}
    assert [(s["run"], s["slot"]) for s in sorties[2]] == [(1, 0)]  # it flies no more
    assert [(s["run"], s["slot"]) for s in sorties[1]] == [(1, 0), (2, 1), (2, 2)]
    (replan,) = [r for r in records[1] if r["event"] == "replan"]
    assert replan["slot"] == 1 and replan["usable"] == [1]
    plans = json.loads((out / "agents" / "agent-1" / "plans-run2.json").read_text())
    stood_on = sorties[1][0]["station"]
    assert all(p.get("start") == stood_on and all(s["slot"] >= 1 for s in p["sorties"]) for p in plans)
    if stood_on is not None:
        assert all(p["sorties"] for p in plans)  # on a station: no stay, its place is another's later
    reserve = mission.execution.battery_reserve_percent
    assert all(s["battery_landing"] >= reserve for s in sorties[1] if s["status"] == "landed")
    assert all(s["status"] == "landed" for s in sorties[1])
    # Without the re-plan the slots would end here and slots 1 and 2 go unsensed.
    assert all(slot["inefficiency"] < 1.0 for slot in document["slots"][1:]), document["slots"]
    assert [e["drone"] for e in document["earlier_sorties"]] == [2]
    for station in document["stations"]:
        assert station["most_at_once"] <= station["capacity"]
    emulator = json.loads((out / "emulator.json").read_text())
    assert emulator["airspace"]["conflicts"] == []
