"""Several drones in the air at once, kept apart by the agents themselves (``flight.deconflict``).

Whole launches on emulated drones; the emulator's one airspace logs every conflict (two airborne
drones closer than 25 cm and within 60 cm of height), so a test that flew them into each other
would see it. Two drones meet head-on on a line; the paper's ten fly at once; one goes silent.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import EXAMPLES
from worlds import emulated

from swarmsense.mission.model.grid import pad_cm
from swarmsense.mission.model.mission_file import load_mission
from swarmsense.mission.results.records import read_records

pytestmark = pytest.mark.slow  # whole launches

HEAD_ON = """
[mission]
id = "headon"

[map]
width_cm = 120
height_cm = 40
rows = 1
cols = 2
sensing_height_cm = 40
base_cell = 0
requirements = [{hover}, {hover}]

[drone]
ground_speed_mps = {speed}

[plans]
count = 1
min_cells = 2
max_cells = 2
hover_seconds = {hover}

[epos]
iterations = 3

[fleet]
driver = "emulator"
drones = [
  {{ id = 1, pad_cm = [-20.0, 20.0] }},
  {{ id = 2, pad_cm = [140.0, 20.0] }},
]

[execution]
max_airborne = 2
deconflict = {deconflict}
"""
"""Two cells on a line, a pad beyond each end: each drone visits both cells, so each flies the
whole line, one from each end: at the same time they would meet head-on."""


def _launch(mission: Path, out: Path, speed: str, *extra: str) -> subprocess.CompletedProcess:
    command = [sys.executable, "-m", "swarmsense", "launch", str(mission), "--speed", speed, "--out", str(out), *extra]
    return subprocess.run(command, capture_output=True, text=True, timeout=600)


def _head_on(tmp_path: Path, deconflict: bool, speed: str, hover: float = 13.0, ground_mps: float = 0.1):
    mission = tmp_path / "headon.toml"
    text = HEAD_ON.format(hover=hover, speed=ground_mps, deconflict=str(deconflict).lower())
    mission.write_text(text)
    out = tmp_path / "run"
    done = _launch(mission, out, speed)
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads((out / "emulator.json").read_text())["airspace"], out


def _kinds(out: Path, drone: int) -> list[str]:
    records = read_records(out / "agents" / f"agent-{drone}" / "records.jsonl")
    return [r["kind"] for r in records if r["event"] == "flight-event"]


def _airborne_at_once(document: dict) -> int:
    """The most drones in the air at one moment, from the timeline."""
    moments = []
    for bars in document["timeline"]["drones"].values():
        if bars:
            moments += [(bars[0]["from_s"], 1), (bars[-1]["to_s"], -1)]
    most = now = 0
    for _, step in sorted(moments, key=lambda m: (m[0], m[1])):
        now += step
        most = max(most, now)
    return most


def test_two_drones_meeting_head_on_one_waits_and_they_never_conflict(tmp_path):
    airspace, out = _head_on(tmp_path, deconflict=True, speed="50")
    assert airspace["conflicts"] == []
    assert airspace["min_separation_cm"] is None or airspace["min_separation_cm"] >= 25
    document = json.loads((out / "results.json").read_text())
    assert [d["flight"] for d in document["drones"]] == ["landed", "landed"]
    # Drone 2 (later in the trip order) is the one that waits: on its pad, or hovering.
    waited = [k for k in _kinds(out, 2) if k in ("takeoff-waiting", "waiting-airspace")]
    assert waited and not [k for k in _kinds(out, 1) if k in ("takeoff-waiting", "waiting-airspace")]
    assert _airborne_at_once(document) == 2  # and yet both were in the air together
    # Each flew exactly the pieces it claimed: one ``go`` a piece, every span but the takeoff; its
    # three legs are more than three pieces (60 cm between the cells are two, 110 cm three).
    log = json.loads((out / "emulator.json").read_text())
    for drone in (1, 2):
        records = read_records(out / "agents" / f"agent-{drone}" / "records.jsonl")
        (claim,) = [r for r in records if r["event"] == "airspace"]
        gos = [c["command"] for c in emulated(log, drone)["commands"] if c["command"].startswith("go ")]
        fixes = [r for r in records if r["event"] == "flight-event" and r["kind"] == "localised"]
        corrections = sum(1 for r in fixes if r["correction_cm"])  # (a go each, within the cell)
        assert claim["spans"] > 4 and len(gos) == claim["spans"] - 1 + corrections, gos


def test_the_same_drones_without_deconfliction_conflict(tmp_path):
    airspace, _ = _head_on(tmp_path, deconflict=False, speed="50")
    assert airspace["conflicts"], "head-on without deconfliction should have met"
    assert {tuple(c["drones"]) for c in airspace["conflicts"]} == {(1, 2)}


@pytest.mark.light  # (real time)
def test_two_drones_meeting_head_on_in_real_time_never_conflict(tmp_path):
    """At --speed 1 (as real Tellos fly): short hovers and 30 cm/s legs keep it under a minute."""
    airspace, out = _head_on(tmp_path, deconflict=True, speed="1", hover=3.0, ground_mps=0.3)
    assert airspace["conflicts"] == []
    document = json.loads((out / "results.json").read_text())
    assert [d["flight"] for d in document["drones"]] == ["landed", "landed"]
    assert _airborne_at_once(document) == 2


@pytest.fixture
def paper_all_at_once(tmp_path: Path) -> Path:
    path = tmp_path / "paper10.toml"
    path.write_text((EXAMPLES / "paper.toml").read_text() + "\n[execution]\nmax_airborne = 10\n")
    return path


@pytest.mark.heavy
def test_the_papers_ten_drones_fly_at_once_without_a_conflict(tmp_path, paper_all_at_once):
    out = tmp_path / "run"
    done = _launch(paper_all_at_once, out, "50")
    assert done.returncode == 0, done.stderr[-3000:]
    airspace = json.loads((out / "emulator.json").read_text())["airspace"]
    assert airspace["conflicts"] == [] and airspace["min_separation_cm"] >= 25
    document = json.loads((out / "results.json").read_text())
    assert all(d["flight"] == "landed" for d in document["drones"]) and len(document["drones"]) == 10
    assert document["final_inefficiency"] <= 0.05
    # Each drone's clearance grows by what it may have erred since its last fix (a Tello-like world):
    # fewer fly at once than in an exact one (5-6), but they do overlap.
    assert _airborne_at_once(document) >= 3
    flown = sum(d["time_s"] for d in document["drones"])
    assert document["mission_s"] < 0.8 * flown  # the trips overlapped in time
    assert all("waiting_airspace_s" in d and "takeoff_wait_s" in d for d in document["drones"])
    # Every agent's records end with its outcome, and no log holds a traceback (a cancelled task's
    # "exception was never retrieved" was in every agent's log).
    for records in (out / "agents").glob("agent-*/records.jsonl"):
        assert json.loads(records.read_text().splitlines()[-1])["event"] == "outcome", records
    for log in (out / "logs").glob("*.log"):
        text = log.read_text()
        assert "Traceback" not in text and "never retrieved" not in text, (log.name, text[-1500:])
    records = read_records(out / "agents" / "agent-1" / "records.jsonl")
    (claim,) = [r for r in records if r["event"] == "airspace"]
    assert claim["dropped"] == 0 and claim["nominal_end_s"] > 0 and claim["order"] == list(range(1, 11))
    # Every drone is down near its pad: a fix at its last cell, then a Tello's leg home (5 % off at
    # most, and its hover's wander). (Exactly on it, to the rounding of one go, in the exact world:
    # tests/test_trip_rules.py.)
    mission = load_mission(out / "mission.toml")
    log = json.loads((out / "emulator.json").read_text())
    for entry in mission.fleet.drones:
        x, y, z = emulated(log, entry.id)["pose_cm"]
        assert z == 0 and math.dist((x, y), pad_cm(mission, entry.id)) <= 15.0, (entry.id, x, y)


@pytest.mark.heavy
def test_a_drone_gone_silent_keeps_its_space_and_the_others_finish(tmp_path, paper_all_at_once):
    out = tmp_path / "run"
    done = _launch(paper_all_at_once, out, "50", "--inject", "drone-silent:5:20")
    airspace = json.loads((out / "emulator.json").read_text())["airspace"]
    assert airspace["conflicts"] == [], airspace["conflicts"]
    document = json.loads((out / "results.json").read_text())
    assert document["failed_drones"] == [5], done.stderr[-2000:]
    others = [d for d in document["drones"] if d["id"] != 5]
    # Each of the others landed, or had the plan to stay on the ground in the re-planning round
    # (its squared-seconds cost may leave a drone home when the rest cover what drone 5 left).
    assert all(d["flight"] in ("landed", "skipped") for d in others) and len(others) == 9
    assert sum(d["flight"] == "landed" for d in others) >= 6
    assert document["final_inefficiency"] <= 0.10
    assert any("drone 5 failed" in r["reason"] for r in document["rounds"][1:])
