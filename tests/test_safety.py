"""Safety: geofence, preflight checks, the battery failsafe, and land-all across processes."""

from __future__ import annotations

import asyncio
import subprocess
import sys
import time

import pytest
import worlds
from meshkit import emulated_drone, write_mission
from test_flight import Mission

from swarmsense.drivers.base import DroneError
from swarmsense.drivers.emulator import Faults
from swarmsense.mission.flight.executor import Flight, FlightIO
from swarmsense.mission.flight.safety import Geofence
from swarmsense.mission.model.mission_file import load_mission
from swarmsense.mission.model.plans import generate_plans

HOST = worlds.host(1)


def test_the_geofence_refuses_a_move_that_would_leave_the_map_plus_margin():
    fence = Geofence(168, 118, 30)
    fence.check(0, 0)
    fence.check(-30, 148)
    for x, y in ((-31, 0), (0, 149), (199, 10)):
        with pytest.raises(DroneError, match="geofence"):
            fence.check(x, y)
    # A pad on the margin itself (a large fleet's outer ring): a move home half a cm beyond is home.
    ringed = Geofence(168, 118, 30, home=(60, -30))
    ringed.check(60.4, -30.5)
    with pytest.raises(DroneError, match="geofence"):
        ringed.check(60, -36)
    with pytest.raises(DroneError, match="geofence"):
        Geofence(168, 118, 30).check(60.4, -30.5)


async def _fly_one_drone(tmp_path, battery_start=100, faults: Faults | None = None, speed=50.0):
    mission = load_mission(write_mission(tmp_path, drones=1, driver="emulator"))
    events = []
    async with emulated_drone(mission, HOST, speed, battery_start, faults) as (drone, emulator):
        plan = generate_plans(mission, 1)[0]
        flight = Flight(1, drone, mission, plan, speed, FlightIO(lambda kind, fields: events.append((kind, fields))))
        result = await flight.fly()
        return result, events, emulator, plan


@pytest.mark.slow
async def test_preflight_passes_on_a_healthy_drone_and_reports_its_checks(tmp_path):
    result, events, _, _ = await _fly_one_drone(tmp_path)
    assert result.status == "landed"
    checks = next(fields for kind, fields in events if kind == "preflight")
    assert checks["sdk"] == "30" and checks["serial"] == "0TQZEMU000" and checks["battery"] == 100


@pytest.mark.slow
async def test_a_battery_draining_fast_makes_the_drone_fly_home_and_land_at_the_reserve(tmp_path):
    result, events, emulator, plan = await _fly_one_drone(tmp_path, battery_start=60, faults=Faults(drain_factor=3.0))
    assert result.status == "stopped" and result.error == "battery reserve"
    assert [k for k, _ in events].count("battery-reserve") == 1 and events[-1][0] == "landed"
    assert len(result.visits) < len(plan.route)  # it did not finish the plan
    assert not emulator.flying and emulator.position_cm[:2] == pytest.approx([0, 0], abs=1)  # home, at the base
    turned = next(fields for kind, fields in events if kind == "battery-reserve")
    # The reserve is 15 %, raised for a 3x drain by 2 x the model's flight home from where it is: at
    # most 2 x the map's diagonal (2.05 m at 10 cm/s, 31.92 W: 4.3 % of the pack each). It turned
    # home there (checked between steps)...
    assert 5 <= turned["battery"] <= 15 + 2 * 4.4
    assert 0 < result.battery_end < turned["battery"]  # ...and landed before the pack was empty


@pytest.mark.slow
async def test_land_all_brings_every_airborne_drone_down_within_1_s(tmp_path):
    # An exact world keeps all three in the air together long enough (in a Tello-like one the
    # clearances for their errors stagger them: the first is nearly home when the third takes off).
    run = Mission(tmp_path, drones=3, max_airborne=3, profile="exact")
    sent: list[float] = []

    async def when_all_flying(mission: Mission, endpoints) -> None:
        took_off = {d for _, d, kind, _ in mission.events if kind == "takeoff"}
        if len(took_off) == 3 and not sent:
            sent.append(time.monotonic())
            await asyncio.create_subprocess_exec(
                sys.executable, "-m", "swarmsense", "land-all", mission.mission.mission.id,
                "--connect", endpoints[0], stdout=subprocess.DEVNULL,
            )  # fmt: skip

    ended = await run.run(on_event=when_all_flying)
    assert sent, "the drones never were all in the air"
    assert all(code == 0 for code, _ in ended.values()), ended
    # Timed from the command on the mesh (as the test's hub heard it, a millisecond or so after
    # it was put: an agent may even land first): the land-all process's own start (0.8-1.2 s of
    # imports here, more on a loaded machine) is the operator's wait, not the swarm's reaction.
    heard = next(t for t, body in run.controls if body.get("command") == "land-all")
    for drone in (1, 2, 3):
        commands = run.emulator_log(drone)["commands"]
        land = next(c for c in commands if c["command"] == "land")
        assert land["real_s"] - heard <= 1.0
        assert run.flight(drone)["status"] == "stopped" and run.flight(drone)["error"] == "land-all"
