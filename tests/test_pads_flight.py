"""Station mode has no video: mission pads on the map fix a drone instead (``[[map.pads]]``), on a
Tello-like emulated drone, through the real driver over UDP."""

from __future__ import annotations

import asyncio
import math

import pytest
import worlds
from meshkit import emulated_drone, write_mission

from swarmsense.drivers.base import DroneError
from swarmsense.drivers.tello_body import TELLO
from swarmsense.mission.flight.executor import NO_VIDEO_IN_STATION_MODE, Flight, FlightIO
from swarmsense.mission.model.grid import Grid
from swarmsense.mission.model.mission_file import load_mission
from swarmsense.mission.model.plans import make_plan
from swarmsense.mission.model.power import power_model

pytestmark = pytest.mark.slow
PADS = ((1, 9), (2, 14))  # pads at the centres of cells 9 and 14; cell 6 has none


def _mission(tmp_path):
    path = write_mission(tmp_path, drones=1, driver="emulator")
    text = path.read_text().replace("{ id = 1 }", '{ id = 1, network = "station" }')
    grid = Grid.of(load_mission(path).map)
    for pad, cell in PADS:
        x, y = grid.centre_cm(cell)
        text += f"\n[[map.pads]]\nid = {pad}\nx_cm = {x}\ny_cm = {y}\n"
    path.write_text(text)
    return load_mission(path)


async def test_the_emulated_edu_reports_the_pad_in_sight_and_flies_by_it(tmp_path):
    mission = _mission(tmp_path)
    grid = Grid.of(mission.map)
    async with emulated_drone(mission, worlds.host(1), 20.0, profile=TELLO, seed=2) as (drone, emulator):
        await drone.mission_pads(True)
        await drone.takeoff()
        height = await drone.height_cm()
        await drone.down(height - 40, 40)
        x, y = grid.centre_cm(9)
        pose = emulator.body.pose
        await drone.move(round(y - pose.y), -round(x - pose.x), 0, 50)  # to about cell 9, a Tello's way
        await asyncio.sleep(0.3)  # (state packets come 10 times a real second)
        mid, px, py, pz = drone.latest().pad()
        truth = emulator.body.pose
        assert mid == 1 and abs(px - (truth.y - y)) <= 1 and abs(py + (truth.x - x)) <= 1 and abs(pz - truth.z) <= 1
        await drone.move_by_pad(0, 0, 40, 20, 1)  # right above pad 1, by the pad
        truth = emulator.body.pose
        assert math.dist((truth.x, truth.y), (x, y)) < 3.0 and truth.z == pytest.approx(40, abs=3)
        with pytest.raises(DroneError, match="No valid marker"):
            await drone.move_by_pad(0, 0, 40, 20, 2)  # pad 2 is not in sight from here
        await drone.land()


async def test_a_station_mode_flight_fixes_itself_on_the_pads_and_flies_on_by_dead_reckoning_elsewhere(tmp_path):
    mission = _mission(tmp_path)
    grid = Grid.of(mission.map)
    plan = make_plan([9, 14, 6], mission, power_model(mission.drone), 4.0)
    events: list[tuple[str, dict]] = []
    async with emulated_drone(mission, worlds.host(2), 50.0, profile=TELLO, seed=4) as (drone, emulator):
        flight = Flight(1, drone, mission, plan, 50.0, FlightIO(lambda k, f: events.append((k, f)), True))
        trip = await flight.fly()
        assert trip.status == "landed", trip.error
        takeoff = next(e.virtual_s for e in emulator.log if e.command == "takeoff")
        errors = {}
        for visit in trip.visits:
            due = takeoff + visit.sensing_from_s + mission.execution.frame_settle_s
            x, y, _, _ = emulator.body.pose_at(due, emulator.virtual_s)
            errors[visit.cell] = math.dist((x, y), grid.centre_cm(visit.cell))
        commands = [e.command for e in emulator.log]
    assert "mon" in commands and "mdirection 0" in commands
    by_cell = {v.cell: v for v in trip.visits}
    for pad, cell in PADS:
        fix = by_cell[cell].fix
        assert fix is not None and fix["fix"]["registered"] and fix["fix"]["by"] == f"pad {pad}", fix
        assert errors[cell] < 5.0, errors
    assert by_cell[6].fix is not None and by_cell[6].fix["fix"]["reason"] == "no pad in sight"
    assert all(v.frame is None and v.frame_missing == f"no video: {NO_VIDEO_IN_STATION_MODE}" for v in trip.visits)
    corrections = [c for c in commands if c.startswith("go ") and c.split()[-1].startswith("m")]
    assert len(corrections) == sum(1 for v in trip.visits if v.fix and v.fix["correction_cm"])
