"""Charging stations in the emulated world: a landed drone charges on its drone clock, a swap fills
its pack once, a full station makes the next drone wait, and the driver reads it all over UDP."""

from __future__ import annotations

import asyncio

import pytest
from conftest import EXAMPLES
from worlds import LOOPBACK

from swarmsense.drivers.emulator import EmulatedFleet
from swarmsense.drivers.stations import STATION_RADIUS_CM, ChargeSpot, ChargingFloor
from swarmsense.drivers.tello import TelloDrone, TelloLink, TelloTiming
from swarmsense.drivers.tello_body import EmulatorConfig, PowerFigures, TelloBody
from swarmsense.drivers.tello_sdk import motion_of
from swarmsense.mission.model.mission_file import load_mission
from swarmsense.mission.swarm.emulated_fleet import charge_spots, emulator_configs, place_fleet

POWER = PowerFigures(hover_w=30.0, maneuver_w=40.0, battery_j=15000.0, deviation=0.0)
CHARGER = ChargeSpot(0.0, 0.0, capacity=1, charge_w=15.0)
SWAPPER = ChargeSpot(100.0, 0.0, capacity=1, swap_s=60.0)


def _body(pad: tuple[float, float], battery: int, floor: ChargingFloor, name: str) -> TelloBody:
    body = TelloBody(EmulatorConfig(f"192.0.2.{name}", POWER, pad_cm=pad, battery_start=battery, drone_id=int(name)))
    body.floor = floor
    return body


def _wait(bodies: list[TelloBody], start: float, seconds: float) -> float:
    now = start
    for _ in range(int(seconds * 10)):
        now += 0.1
        for body in bodies:
            body.advance(now)
    return now


def test_a_drone_on_a_charging_station_charges_at_its_power_and_stops_at_full():
    floor = ChargingFloor((CHARGER,))
    on, beside = _body((0.0, 0.0), 50, floor, "1"), _body((0.0, STATION_RADIUS_CM + 5), 50, floor, "2")
    now = _wait([on, beside], 0.0, 100.0)
    assert on.energy_left_j == pytest.approx(7500.0 + 15.0 * 100.0, abs=15.0)  # 15 W for 100 drone s
    assert on.battery == 60 and beside.battery == 50
    _wait([on], now, 600.0)
    assert on.battery == 100 and on.energy_left_j == POWER.battery_j


def test_a_swap_station_fills_the_pack_once_its_swap_time_on_the_place_has_passed():
    floor = ChargingFloor((SWAPPER,))
    body = _body((100.0, 0.0), 30, floor, "1")
    now = _wait([body], 0.0, 59.0)
    assert body.battery == 30
    now = _wait([body], now, 2.0)
    assert body.battery == 100
    body.begin(motion_of(body, "takeoff", []), now, "takeoff")  # a flight drains it; a stay swaps once
    now = _wait([body], now, 10.0)
    assert body.flying and body.battery < 100 and floor.queues[0] == []


def test_a_drone_landing_on_a_full_station_waits_its_turn_then_charges():
    floor = ChargingFloor((SWAPPER,))
    first, second = _body((100.0, 0.0), 40, floor, "1"), _body((100.0, 5.0), 40, floor, "2")
    now = _wait([first, second], 0.0, 70.0)
    assert first.battery == 100 and second.battery == 40 and floor.waiting(0) == ["2"]
    first.begin(motion_of(first, "takeoff", []), now, "takeoff")
    now = _wait([first, second], now, 30.0)
    assert second.battery == 40 and floor.waiting(0) == []  # its place since the takeoff: 30 of 60 s
    _wait([first, second], now, 31.0)
    assert second.battery == 100


def test_a_drone_seen_after_one_that_landed_later_goes_ahead_and_the_other_starts_again():
    floor = ChargingFloor((SWAPPER,))
    assert floor.stand("2", 100.0, 0.0, landed_s=10.01, now_s=10.015) == 0  # seen first: on the place
    assert floor.stand("1", 100.0, 2.0, landed_s=10.0, now_s=10.02) == 0  # landed first: it goes ahead
    assert floor.stand("2", 100.0, 0.0, landed_s=10.01, now_s=10.03) is None and "2" not in floor.started
    assert floor.stand("1", 100.0, 80.0, landed_s=None, now_s=40.0) is None  # it took off
    assert floor.stand("2", 100.0, 0.0, landed_s=10.01, now_s=40.02) == 0 and floor.started["2"] == 40.02


def test_the_missions_stations_reach_the_emulated_drones_with_the_default_charging_power(tmp_path):
    text = (EXAMPLES / "charging.toml").read_text()
    assert "swap_s = 60.0\nmission_pad = 1\n" in text
    text = text.replace("swap_s = 60.0\nmission_pad = 1\n", "mission_pad = 1\n", 1)  # station 0: the default charge
    path = tmp_path / "m.toml"
    path.write_text(text)
    mission = load_mission(path)
    spots = charge_spots(mission)
    assert spots[0].swap_s is None and spots[0].charge_w == pytest.approx(15048.0 / 5400.0)  # a 90 min charge
    assert spots[1] == ChargeSpot(188.0, 40.0, 1, None, 60.0)
    placed, _claim = place_fleet(mission)
    assert all(config.stations == spots for config in emulator_configs(placed, 20.0))


@pytest.mark.slow
@pytest.mark.parametrize(("speed", "swap_s", "hover_s"), [(20.0, 60.0, 60.0), (1.0, 3.0, 0.0)])
async def test_the_driver_lands_on_a_swap_station_and_reads_the_full_battery_over_udp(tmp_path, speed, swap_s, hover_s):
    path = tmp_path / "m.toml"
    path.write_text((EXAMPLES / "charging.toml").read_text().replace("swap_s = 60.0", f"swap_s = {swap_s}"))
    mission, _held = place_fleet(load_mission(path), [1])
    config = emulator_configs(mission, speed, drones=[1])[0]
    station = mission.stations[1].pad_cm  # (across the map from drone 1's pad)
    async with EmulatedFleet([config]) as fleet:
        emulator = fleet.drones[config.host]
        link = TelloLink(0, 0, bind_host=LOOPBACK)
        drone = TelloDrone("test", emulator.address, link, timing=TelloTiming(speed))
        try:
            await drone.connect()
            await drone.takeoff()
            if hover_s:
                await drone.hover(hover_s)  # a minute of hovering: 1.9 kJ, 13 % of the pack
            x, y = emulator.body.pose.x, emulator.body.pose.y  # (the map frame)
            # map +y is the drone's forward at yaw 0, map +x its right: go <forward> <left> <up>
            await drone.move(round(station[1] - y), round(x - station[0]), 0, 100)
            await drone.land()
            low = await drone.battery()
            pose = emulator.body.pose
            assert low <= (88 if hover_s else 99)
            assert fleet.floor is not None and fleet.floor.spot_at(pose.x, pose.y) == 1
            await asyncio.sleep((swap_s + 2.0) / speed)  # on the place past the swap's time
            assert await drone.battery() == 100
            assert (await drone.next_state()).battery == 100
        finally:
            await drone.close()
            link.close()
