"""The Tello driver (the real djitellopy 2.5.0) against the Tello SDK emulator over real UDP."""

from __future__ import annotations

import asyncio
import gc
import socket
import time

import numpy as np
import pytest

from drivers.base import DroneError, DroneUnresponsive
from drivers.emulator import EmulatedFleet, EmulatorConfig, Faults, PowerFigures
from drivers.state import StateError, format_state, parse_state
from drivers.tello import TelloDrone, TelloLink

POWER = PowerFigures(hover_w=31.8, maneuver_w=31.92, battery_j=15048.0, deviation=0.05)
HOST = "127.0.77.1"


def _config(**overrides) -> EmulatorConfig:
    settings = {"host": HOST, "power": POWER, "time_factor": 20.0}
    settings.update(overrides)
    return EmulatorConfig(**settings)


class _Rig:
    """One emulated drone and the driver flying it; the link binds any free local ports."""

    def __init__(self, **config) -> None:
        self.config = _config(**config)

    async def __aenter__(self):
        self.fleet = EmulatedFleet([self.config])
        await self.fleet.__aenter__()
        self.emulator = self.fleet.drones[self.config.host]
        self.link = TelloLink(0, 0, bind_host="127.0.0.1")
        self.drone = TelloDrone("test", self.config.host, self.link, time_factor=self.config.time_factor)
        return self

    async def __aexit__(self, *exc):
        await self.drone.close()
        self.link.close()
        await self.fleet.__aexit__(*exc)


def test_a_state_packet_parses_and_garbage_is_refused():
    state = parse_state(format_state(height_cm=42, battery=87, motor_time_s=12).encode())
    assert (state.height_cm, state.battery, state.motor_time_s) == (42, 87, 12)
    assert state.age() < 1
    for bad in (b"\xff\xfe", b"bat:xx;h:1;tof:1;time:1;", b"h:10;bat:50;", b"nonsense"):
        with pytest.raises(StateError):
            parse_state(bad)


async def test_the_driver_flies_an_emulated_drone_and_the_battery_drains():
    async with _Rig() as rig:
        await rig.drone.connect()
        assert await rig.drone.battery() == 100
        await rig.drone.set_speed(40)
        await rig.drone.takeoff()
        assert (await rig.drone.next_state()).height_cm == 80
        await rig.drone.down(40, 40)
        await rig.drone.move(np.int64(42), 0, 0, 10)  # numpy integers are cast, not refused
        await rig.drone.hover(20.0)
        await rig.drone.move(-42, 0, 0, 10)
        await rig.drone.land()
        await asyncio.sleep(0.1)
        assert rig.emulator.height_cm == 0 and not rig.emulator.flying
        commands = [e.command for e in rig.emulator.log]
        assert commands[:3] == ["command", f"port {rig.link.state_port} 11111", "speed 40"]
        assert commands.count("go 42 0 0 10") == 1 and commands.count("land") == 1
        assert await rig.drone.battery() < 100
        assert rig.emulator.energy_used_j > 0.9 * 32 * (3 + 1 + 4.2 + 20 + 4.2)


async def test_a_closed_drone_collected_later_does_not_unregister_the_next_drone_on_its_host():
    # Round 1's driver is closed, round 2 opens a new one for the same drone; when the garbage
    # collector finally takes round 1's, round 2's must keep working (djitellopy's destructor
    # would delete the host's entry from its module-wide table).
    async with _Rig() as rig:
        await rig.drone.connect()
        await rig.drone.close()
        rig.drone = TelloDrone("round 2", HOST, rig.link, time_factor=rig.config.time_factor)
        gc.collect()
        await rig.drone.connect()
        assert await rig.drone.query("sdk?") == "30"


async def test_a_lost_ok_never_makes_a_move_happen_twice():
    # Replies: 1 command, 2 port, 3 takeoff, 4 go (dropped), ...
    async with _Rig(faults=Faults(drop_replies=frozenset({4}))) as rig:
        await rig.drone.connect()
        await rig.drone.takeoff()
        await rig.drone.move(50, 0, 0, 50)
        await rig.drone.move(0, 50, 0, 50)
        await rig.drone.land()
        gos = rig.emulator.executed("go")
        assert [e.command for e in gos] == ["go 50 0 0 50", "go 0 50 0 50"]
        assert gos[0].reply == "(dropped)" and rig.drone.lost_replies == ["go 50 0 0 50"]
        assert rig.emulator.position_cm[:2] == pytest.approx([50, 50])


async def test_a_drone_that_stops_answering_is_reported_within_seconds():
    async with _Rig(time_factor=1.0, takeoff_s=1.0, faults=Faults(silent_after_s=2.0)) as rig:
        await rig.drone.connect()
        await rig.drone.takeoff()  # 1 s at a time factor of 1; the drone falls silent ~1 s later
        started = time.monotonic()
        with pytest.raises(DroneUnresponsive, match="no state"):
            await rig.drone.hover(60)
        silent_for = time.monotonic() - (rig.emulator.first_command_at + 2.0)
        assert silent_for < 2.5 and time.monotonic() - started < 5.0


async def test_the_takeoff_of_a_silent_drone_fails_instead_of_hanging():
    async with _Rig(time_factor=1.0, faults=Faults(silent_after_s=0.5)) as rig:
        await rig.drone.connect()
        await asyncio.sleep(0.6)
        started = time.monotonic()
        with pytest.raises(DroneUnresponsive):
            await rig.drone.takeoff()
        assert time.monotonic() - started < 3.0


async def test_arguments_are_range_checked_before_anything_is_sent():
    async with _Rig() as rig:
        await rig.drone.connect()
        sent = len(rig.emulator.log)
        for bad in ((10, 10, 10, 20), (600, 0, 0, 20), (50, 0, 0, 5), (50.5, 0, 0, 20)):
            with pytest.raises(DroneError):
                await rig.drone.move(*bad)
        with pytest.raises(DroneError):
            await rig.drone.down(10)
        assert len(rig.emulator.log) == sent


async def test_emergency_goes_out_while_a_long_move_occupies_the_worker():
    async with _Rig(time_factor=1.0, takeoff_s=0.5) as rig:
        await rig.drone.connect()
        await rig.drone.takeoff()
        move = asyncio.create_task(rig.drone.move(400, 0, 0, 10))  # 40 s
        await asyncio.sleep(0.3)
        await rig.drone.emergency()
        await asyncio.sleep(0.2)
        assert rig.emulator.executed("emergency") and not rig.emulator.flying
        with pytest.raises(DroneError, match="abandoned"):  # the move's wait ends too
            await asyncio.wait_for(move, 2.0)


async def test_a_malformed_state_datagram_does_not_end_the_state_stream():
    async with _Rig() as rig:
        await rig.drone.connect()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rogue:
            rogue.bind((HOST, 0))  # from the drone's address, as a corrupted packet would come
            rogue.sendto(b"\xffgarbage;;;", ("127.0.0.1", rig.link.state_port))
        await asyncio.sleep(0.3)
        assert rig.link.bad_datagrams >= 1
        assert (await rig.drone.next_state()).battery == 100


def _udp(sock: socket.socket, text: str) -> str:
    sock.sendto(text.encode(), (HOST, 8889))
    return sock.recv(1024).decode()


async def test_the_emulator_speaks_the_sdk_and_lands_by_itself_without_commands():
    async with EmulatedFleet([_config(autoland_s=0.5, time_factor=50.0)]) as fleet:
        emulator = fleet.drones[HOST]
        loop = asyncio.get_running_loop()
        with (
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock,
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as state,
        ):
            sock.bind(("127.0.0.1", 0))
            sock.settimeout(2)
            state.bind(("127.0.0.1", 0))
            state.settimeout(2)

            def ask(text: str) -> str:
                return _udp(sock, text)

            assert await loop.run_in_executor(None, ask, "takeoff") == "error"  # not in SDK mode yet
            assert await loop.run_in_executor(None, ask, "command") == "ok"
            assert await loop.run_in_executor(None, ask, "sdk?") == "30"
            assert await loop.run_in_executor(None, ask, "battery?") == "100"
            assert await loop.run_in_executor(None, ask, "flip x") == "unknown command: flip"
            assert await loop.run_in_executor(None, ask, "forward 30") == "error Motor stop"
            assert await loop.run_in_executor(None, ask, f"port {state.getsockname()[1]} 11112") == "ok"
            packet = await loop.run_in_executor(None, state.recv, 1024)
            assert parse_state(packet).battery == 100
            assert await loop.run_in_executor(None, ask, "takeoff") == "ok"
            assert await loop.run_in_executor(None, ask, "go 10 10 10 50") == "out of range"
            assert await loop.run_in_executor(None, ask, "speed 200") == "out of range"
            await asyncio.sleep(1.0)  # no command for longer than autoland_s
            assert not emulator.flying
            assert any("auto-land" in e.command for e in emulator.log)
