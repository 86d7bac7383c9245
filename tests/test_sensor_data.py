"""Sensor data end to end on emulated drones: each sensed cell's picture, taken while the drone
hovers there, never one from before it settled; a lost stream costs the later pictures (named
and reasoned in the records and the report), never the trip."""

from __future__ import annotations

import csv
import json
import socket
import subprocess
import sys

import pytest
import worlds
from meshkit import best_cells, emulated_drone, write_mission

from swarmsense.drivers.emulator import Faults
from swarmsense.mission.flight.executor import Flight, FlightIO
from swarmsense.mission.model.mission_file import load_mission
from swarmsense.mission.model.plans import make_plan
from swarmsense.mission.model.power import power_model
from swarmsense.mission.model.sensing_image import write_map_png
from swarmsense.mission.results.centring import frame_offsets

pytestmark = pytest.mark.slow  # flights


async def test_a_lost_stream_leaves_the_later_cells_without_a_picture_and_the_trip_goes_on(tmp_path):
    mission = load_mission(write_mission(tmp_path, drones=1, driver="emulator"))
    power = power_model(mission.drone)
    plan = make_plan([4, 8, 12], mission, power, 13.0)  # the first column, 3 s apart: 0 -> 12 -> 8 -> 4
    saved: list[int] = []

    def save(cell: int, frame, extra):
        saved.append(frame.index)
        path = tmp_path / f"cell{cell}.png"

        async def write() -> None:
            path.write_bytes(frame.png())

        return str(path), write()

    # The stream dies 21 s into the flight: after cell 12's picture (~16 s, after its localisation),
    # before cell 8 (~31 s).
    async with emulated_drone(mission, worlds.host(1), 50.0, faults=Faults(video_loss_after_s=21.0)) as (drone, _):
        flight = Flight(1, drone, mission, plan, 50.0, FlightIO(None, True, save))
        trip = await flight.fly()
    assert trip.status == "landed", trip.error
    first, second, third = trip.visits
    assert first.frame is not None and first.frame_delay_s > 0
    write_map_png(mission, tmp_path / "map.png")
    assert [best for _, best, _ in best_cells(tmp_path, mission, [{"cell": first.cell, "frame": first.frame}])] == [
        first.cell
    ]
    assert [v.cell for v in trip.visits] == [12, 8, 4]
    # The last frame before the loss (over cell 12, or on the way) is never taken for cells 8 and 4.
    assert second.frame is None and third.frame is None
    assert second.frame_missing == third.frame_missing == "no frame"
    assert len(saved) == 1
    # The wait for a missing picture is bounded: 1 drone second past the 13 s hover, at least 0.05
    # real s (2.5 drone s at x50); the sensing itself is what was planned. So is the localisation's
    # wait for a frame to register: the settle and the latency, 1.3 s, the same 2.5 s, and once
    # more 2.5 s for a frame that is only late (``Localiser.look``'s ``again_s``).
    for visit in (second, third):
        assert visit.sensed_s == pytest.approx(13.0, abs=0.5)
        assert visit.fix is not None and visit.fix["fix"]["reason"] == "no frame"
        assert visit.sensing_from_s - visit.arrive_s < 1.3 + 2.5 + 2.5 + 1.0
        assert visit.leave_s - visit.sensing_from_s < 13.0 + 2.5 + 1.5


def test_launch_with_video_loss_says_which_cells_lack_a_picture(tmp_path):
    mission_path = write_mission(tmp_path, drones=3, driver="emulator", mission_id="pics")
    out = tmp_path / "run"
    done = subprocess.run(
        [sys.executable, "-m", "swarmsense", "launch", str(mission_path), "--speed", "50", "--out", str(out),
         "--inject", "video-loss:2:25"],
        capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    mission = load_mission(out / "mission.toml")
    document = json.loads((out / "results.json").read_text())
    assert all(d["flight"] == "landed" for d in document["drones"])  # every trip completed
    by_drone = {d["id"]: d["visits"] for d in document["drones"]}
    lost = [v for v in by_drone[2] if v["frame"] is None]
    assert lost and all(v["frame_missing"].startswith("no frame") for v in lost), lost
    assert by_drone[2][0]["frame"] is not None  # its first cell came before the loss
    for drone in (1, 3):
        assert all(v["frame"] for v in by_drone[drone])
    pictured = [v for visits in by_drone.values() for v in visits if v["frame"]]
    # Each shows its own cell: registered against map.png, taken near its centre (a Tello's world).
    offsets = frame_offsets(out, mission, pictured)
    assert max(offsets) < 10.0 and sorted(offsets)[len(offsets) // 2] < 2.0, offsets
    gaps = document["frames"]["without_picture"]
    assert document["frames"]["saved"] == len(pictured) and len(gaps) == len(lost)
    assert {(g["drone"], g["cell"], g["reason"]) for g in gaps} == {(2, v["cell"], "no frame") for v in lost}
    # The open data and the report say it too.
    with (out / "data" / "visits.csv").open() as handle:
        rows = [r for r in csv.DictReader(handle) if r["drone"] == "2"]
    assert sorted(int(r["cell"]) for r in rows if not r["frame"]) == sorted(v["cell"] for v in lost)
    page = (out / "report" / "index.html").read_text()
    assert "cells without a picture" in page and f"drone 2, run 1, cell {lost[0]['cell']}: no frame" in page
    assert "mosaic.png" in page and (out / "report" / "mosaic.png").is_file()
    for visit in pictured:
        assert (out / visit["frame"]).is_file() and visit["frame"].startswith("frames/drone-")


async def test_a_camera_that_cannot_start_costs_the_pictures_not_the_trip(tmp_path):
    mission = load_mission(write_mission(tmp_path, drones=1, driver="emulator"))
    power = power_model(mission.drone)
    plan = make_plan([4, 8], mission, power, 13.0)
    events: list[tuple[str, dict]] = []
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as taken:
        taken.bind(("", 0))  # another program holds the port the mission names for the video
        port = taken.getsockname()[1]
        async with emulated_drone(mission, worlds.host(2), 50.0, video_port=port) as (drone, _):
            io = FlightIO(lambda kind, fields: events.append((kind, fields)), True)
            flight = Flight(1, drone, mission, plan, 50.0, io)
            trip = await flight.fly()
    assert trip.status == "landed", trip.error
    assert [kind for kind, _ in events].count("video-failed") == 1
    assert [v.cell for v in trip.visits] == list(plan.route)
    for visit in trip.visits:
        assert visit.frame is None and visit.frame_missing.startswith("no video: ")
        assert f"video port {drone.video_port}" in visit.frame_missing
