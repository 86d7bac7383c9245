"""The Tello driver (the real djitellopy 2.5.0) against the Tello SDK emulator over real UDP."""

from __future__ import annotations

import asyncio
import gc
import itertools
import socket
import threading
import time

import numpy as np
import pytest
import worlds
from worlds import LOOPBACK

from swarmsense.drivers.base import DroneError, DroneUnresponsive
from swarmsense.drivers.emulator import EmulatedFleet, EmulatorConfig, Faults, PowerFigures
from swarmsense.drivers.state import StateError, StatePacket, parse_state
from swarmsense.drivers.tello import TelloDrone, TelloLink, TelloTiming

POWER = PowerFigures(hover_w=31.8, maneuver_w=31.92, battery_j=15048.0, deviation=0.05)
HOST = worlds.host(1)


def _config(**overrides) -> EmulatorConfig:
    settings = {"host": HOST, "port": 0, "power": POWER, "time_factor": 20.0}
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
        self.link = TelloLink(0, 0, bind_host=LOOPBACK)
        self.drone = TelloDrone("test", self.emulator.address, self.link, timing=TelloTiming(self.config.time_factor))
        return self

    async def __aexit__(self, *exc):
        await self.drone.close()
        self.link.close()
        await self.fleet.__aexit__(*exc)


def test_a_state_packet_parses_and_garbage_is_refused():
    state = parse_state(StatePacket(height_cm=42, battery=87, motor_time_s=12).text().encode())
    assert (state.height_cm, state.battery, state.motor_time_s) == (42, 87, 12)
    assert state.age() < 1
    for bad in (b"\xff\xfe", b"bat:xx;h:1;tof:1;time:1;", b"h:10;bat:50;", b"nonsense"):
        with pytest.raises(StateError):
            parse_state(bad)


@pytest.mark.slow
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
        assert commands[:3] == ["command", f"port {rig.link.state_port} {rig.drone.video_port}", "speed 40"]
        assert commands.count("go 42 0 0 10") == 1 and commands.count("land") == 1
        assert await rig.drone.battery() < 100
        assert rig.emulator.energy_used_j > 0.9 * 32 * (3 + 1 + 4.2 + 20 + 4.2)


@pytest.mark.slow
async def test_a_closed_drone_collected_later_does_not_unregister_the_next_drone_on_its_host():
    # Round 1's driver is closed, round 2 opens a new one for the same drone; when the garbage
    # collector finally takes round 1's, round 2's must keep working (djitellopy's destructor
    # would delete the host's entry from its module-wide table).
    async with _Rig() as rig:
        await rig.drone.connect()
        await rig.drone.close()
        rig.drone = TelloDrone("round 2", rig.emulator.address, rig.link, timing=TelloTiming(rig.config.time_factor))
        gc.collect()
        await rig.drone.connect()
        assert await rig.drone.query("sdk?") == "30"


@pytest.mark.slow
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
        # Its wait (6.5 drone s for a 1 s move) past the move itself was hovering in no plan.
        assert rig.drone.reply_lost_s == pytest.approx(6.5 - 1.0, abs=0.5)


@pytest.mark.slow
async def test_a_reply_lost_by_its_command_word_is_the_first_of_that_word_only():
    # However many replies come before it (a keepalive of a busy host, a query resent), the fault
    # names the command: the first `go` loses its `ok`, the second keeps it.
    async with _Rig(faults=Faults(drop_first_reply_to=frozenset({"go"}))) as rig:
        await rig.drone.connect()
        await rig.drone.query("battery?")
        await rig.drone.takeoff()
        await rig.drone.move(50, 0, 0, 50)
        await rig.drone.move(0, 50, 0, 50)
        await rig.drone.land()
        assert [e.reply for e in rig.emulator.executed("go")] == ["(dropped)", "ok"]
        assert rig.drone.lost_replies == ["go 50 0 0 50"]


@pytest.mark.slow
async def test_the_time_a_command_waits_behind_a_lost_keepalive_reply_is_counted_as_hover():
    """A keepalive's reply lost while the drone hovers: the worker waits it out (13.5 drone s), and
    a move asked meanwhile goes out only after it and the resync. That wait is hovering no plan
    holds (``reply_lost_s``): uncounted, it put a demo drone 26 % over its expected energy."""
    async with _Rig(faults=Faults(drop_first_reply_to=frozenset({"keepalive"}))) as rig:  # x20
        await rig.drone.connect()
        await rig.drone.takeoff()
        assert rig.drone.reply_lost_s == 0.0
        for _ in range(200):  # bounded (10 s): until the first keepalive went out
            if rig.emulator.executed("keepalive"):
                break
            await asyncio.sleep(0.05)
        asked = rig.drone.clock.now()
        await rig.drone.move(40, 0, 0, 20)  # behind the keepalive's lost reply
        waited = rig.drone.clock.now() - asked - 2.0  # (less the 2 s move)
        await rig.drone.land()
        assert next(e.reply for e in rig.emulator.executed("keepalive")) == "(dropped)"
        assert [e.command for e in rig.emulator.executed("go")] == ["go 40 0 0 20"]
        assert 5.0 < rig.drone.reply_lost_s <= waited + 0.5


@pytest.mark.slow
async def test_a_late_ok_is_never_taken_for_the_next_commands_reply():
    """The link holds the go's ``ok`` (reply 4) until after the driver's wait for it expired, and
    every reply behind it: the driver makes sure of the drone (at rest, then ``battery?``, skipping
    the late ``ok``) before it sends again; the go is not resent, the next move gets its own ``ok``."""
    async with _Rig(faults=Faults(late_replies=((4, 10.0),))) as rig:  # x20: 0.5 s of real time
        await rig.drone.connect()
        await rig.drone.takeoff()
        await rig.drone.move(42, 0, 0, 10)  # 4.2 drone s; its wait ends 11.3 drone s after the send
        await rig.drone.move(0, 42, 0, 10)
        await rig.drone.land()
        gos = rig.emulator.executed("go")
        assert [e.command for e in gos] == ["go 42 0 0 10", "go 0 42 0 10"]
        assert gos[0].reply == "ok (late: 10 s)" and gos[1].reply == "ok"
        assert rig.drone.lost_replies == ["go 42 0 0 10"] and rig.drone.late_replies == ["ok"]
        assert rig.drone.reply_lost_s == pytest.approx(11.3 - 4.2, abs=0.5)  # the wait past the move
        assert rig.drone.resyncs == 1
        assert len(rig.emulator.executed("battery?")) == 1  # the resync's answers the lost reply's question
        assert rig.emulator.position_cm[:2] == pytest.approx([42, 42])


@pytest.mark.slow
async def test_a_drone_that_stops_answering_is_reported_within_seconds():
    async with _Rig(time_factor=1.0, takeoff_s=1.0, faults=Faults(silent_after_s=2.0)) as rig:
        await rig.drone.connect()
        await rig.drone.takeoff()  # 1 s at a time factor of 1; the drone falls silent ~1 s later
        started = time.monotonic()
        with pytest.raises(DroneUnresponsive, match="no state"):
            await rig.drone.hover(60)
        silent_since = rig.emulator.clock.epoch + rig.emulator.body.first_command_s + 2.0  # x1: virtual = real seconds
        silent_for = time.monotonic() - silent_since
        assert silent_for < 2.5 and time.monotonic() - started < 5.0


@pytest.mark.slow
async def test_the_takeoff_of_a_silent_drone_fails_instead_of_hanging():
    async with _Rig(time_factor=1.0, faults=Faults(silent_after_s=0.5)) as rig:
        await rig.drone.connect()
        await asyncio.sleep(0.6)
        started = time.monotonic()
        with pytest.raises(DroneUnresponsive):
            await rig.drone.takeoff()
        assert time.monotonic() - started < 3.0


@pytest.mark.slow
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


@pytest.mark.slow
async def test_emergency_goes_out_while_a_long_move_occupies_the_worker():
    async with _Rig(time_factor=1.0, takeoff_s=0.5) as rig:
        await rig.drone.connect()
        await rig.drone.takeoff()
        move = asyncio.create_task(rig.drone.move(100, 0, 0, 10))  # 10 s, the longest motion allowed
        await asyncio.sleep(0.3)
        await rig.drone.emergency()
        await asyncio.sleep(0.2)
        assert rig.emulator.executed("emergency") and not rig.emulator.flying
        with pytest.raises(DroneError, match="abandoned"):  # the move's wait ends too
            await asyncio.wait_for(move, 2.0)


@pytest.mark.slow
async def test_a_malformed_state_datagram_does_not_end_the_state_stream():
    async with _Rig() as rig:
        await rig.drone.connect()
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as rogue:
            rogue.bind((HOST, 0))  # from the drone's address, as a corrupted packet would come
            rogue.sendto(b"\xffgarbage;;;", (LOOPBACK, rig.link.state_port))
        await asyncio.sleep(0.3)
        assert rig.link.bad_datagrams >= 1
        assert (await rig.drone.next_state()).battery == 100


def _udp(sock: socket.socket, text: str, to: tuple[str, int]) -> str:
    sock.sendto(text.encode(), to)
    return sock.recv(1024).decode()


@pytest.mark.slow
async def test_the_emulator_speaks_the_sdk_and_lands_by_itself_without_commands():
    async with EmulatedFleet([_config(time_factor=50.0)]) as fleet:  # 15 virtual s = 0.3 real s
        emulator = fleet.drones[HOST]
        loop = asyncio.get_running_loop()
        with (
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock,
            socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as state,
        ):
            sock.bind((LOOPBACK, 0))
            sock.settimeout(2)
            state.bind((LOOPBACK, 0))
            state.settimeout(2)

            def ask(text: str) -> str:
                return _udp(sock, text, emulator.address)

            assert await loop.run_in_executor(None, ask, "takeoff") == "error"  # not in SDK mode yet
            assert await loop.run_in_executor(None, ask, "command") == "ok"
            assert await loop.run_in_executor(None, ask, "sdk?") == "30"
            assert await loop.run_in_executor(None, ask, "battery?") == "100"
            assert await loop.run_in_executor(None, ask, "flip f") == "error Motor stop"  # on the ground
            assert await loop.run_in_executor(None, ask, "dance") == "unknown command: dance"
            assert await loop.run_in_executor(None, ask, "forward 30") == "error Motor stop"
            assert await loop.run_in_executor(None, ask, f"port {state.getsockname()[1]} 11112") == "ok"
            packet = await loop.run_in_executor(None, state.recv, 1024)
            assert parse_state(packet).battery == 100
            assert await loop.run_in_executor(None, ask, "takeoff") == "ok"
            assert await loop.run_in_executor(None, ask, "go 10 10 10 50") == "out of range"
            assert await loop.run_in_executor(None, ask, "speed 200") == "out of range"
            await asyncio.sleep(1.0)  # 50 virtual seconds without a command
            assert not emulator.flying
            landed = next(e for e in emulator.log if "auto-land" in e.command)
            speed = next(e for e in emulator.log if e.command == "speed 200")
            assert 15.0 <= landed.virtual_s - speed.virtual_s <= 16.5  # on the drone's clock: 0.3 s real


# ---------------------------------------------------------------------- the 15 s auto-land, on drone time


@pytest.mark.slow
@pytest.mark.parametrize("reading", ["finished", "received"])
async def test_the_auto_land_counts_drone_seconds_from_the_end_or_the_arrival_of_a_motion(reading):
    # A 10 s ``forward 100`` (at 10 cm/s), then silence: under "finished" the drone lands 15 s
    # after the motion ended, under "received" 15 s after the command arrived (5 s after the end).
    async with _Rig(time_factor=50.0, autoland_from=reading) as rig:
        rig.drone.keepalive_s = None  # nothing keeps it up: the rule alone decides
        await rig.drone.connect()
        await rig.drone.set_speed(10)
        await rig.drone.takeoff()
        await rig.drone._motion("forward 100", 100, 10)
        start = rig.emulator.body.quiet_since_s  # where the emulator's count starts
        sent = next(e for e in rig.emulator.log if e.command == "forward 100").virtual_s
        if reading == "finished":
            assert start >= sent + 10.0  # the motion's end
        else:
            assert start == sent
        for _ in range(100):  # bounded: 15 virtual seconds are 0.3 s here
            if not rig.emulator.flying:
                break
            await asyncio.sleep(0.02)
        landed = next(e for e in rig.emulator.log if "auto-land" in e.command).virtual_s
        assert 15.0 <= landed - start <= 16.5


@pytest.mark.slow
@pytest.mark.parametrize("reading", ["finished", "received"])
async def test_the_keeper_holds_an_accelerated_drone_up_through_a_minute_of_hovering(reading):
    async with _Rig(time_factor=50.0, autoland_from=reading) as rig:
        await rig.drone.connect()
        await rig.drone.takeoff()
        await rig.drone.move(100, 0, 0, 10)  # 10 s: a keepalive falls due during it
        await rig.drone.hover(60.0)  # 1.2 s real, 4 auto-land periods
        assert rig.emulator.flying
        await rig.drone.land()
        assert not any("auto-land" in e.command for e in rig.emulator.log)
        sent = [e for e in rig.emulator.log if e.command == "keepalive"]
        assert 10 <= len(sent) == rig.drone.keepalives <= 16  # every 5 drone seconds of the 70
        # Two commands never further apart than the longest motion (+ a round trip), in drone time.
        arrivals = [e.virtual_s for e in rig.emulator.log if not e.command.startswith("(")]
        assert max(b - a for a, b in itertools.pairwise(arrivals)) < 11.0
        assert rig.drone.longest_silence_s < 11.0


@pytest.mark.slow
async def test_a_busy_event_loop_does_not_silence_the_drone():
    """The keeper is a thread: the agent's loop held up for 0.6 s (30 drone s at x50: a schedule
    computed, a host short of CPU) and the drone, on an emulator running apart, stays up."""
    loop = asyncio.new_event_loop()
    thread = threading.Thread(target=loop.run_forever, name="emulator-loop", daemon=True)
    thread.start()
    config = _config(time_factor=50.0)
    fleet = EmulatedFleet([config])
    asyncio.run_coroutine_threadsafe(fleet.__aenter__(), loop).result(5.0)
    link = TelloLink(0, 0, bind_host=LOOPBACK)
    emulator = fleet.drones[config.host]
    drone = TelloDrone("test", emulator.address, link, timing=TelloTiming(50.0))
    try:
        await drone.connect()
        await drone.takeoff()
        before = drone.keepalives
        time.sleep(0.6)  # the event loop does nothing else meanwhile
        assert drone.keepalives - before >= 4  # every 5 drone s of the 30
        assert emulator.flying and not any("auto-land" in e.command for e in emulator.log)
        await drone.land()
    finally:
        await drone.close()
        link.close()
        asyncio.run_coroutine_threadsafe(fleet.__aexit__(None, None, None), loop).result(5.0)
        loop.call_soon_threadsafe(loop.stop)
        thread.join(5.0)
        loop.close()


@pytest.mark.slow
async def test_a_command_that_came_while_the_emulator_was_busy_counts():
    """A tick that runs before the emulator reads its socket (its loop was held up) does not land
    a drone whose keepalive is waiting there, unread: the drone heard it in time."""
    async with _Rig(time_factor=50.0) as rig:
        rig.drone.keepalive_s = None  # sent by hand here
        await rig.drone.connect()
        await rig.drone.takeoff()
        time.sleep(0.2)  # 10 drone s, this loop (the emulator's too) held up
        rig.drone._sent("keepalive")  # arrives in time ...
        time.sleep(0.15)  # ... and waits unread: 17.5 drone s since the takeoff's end
        rig.emulator._land_if_quiet(rig.emulator.virtual_s)  # the tick that comes first
        assert rig.emulator.flying
        for _ in range(50):  # bounded: the loop reads it now
            if rig.emulator.executed("keepalive"):
                break
            await asyncio.sleep(0.005)
        assert rig.emulator.flying and rig.emulator.executed("keepalive")
        for _ in range(100):  # and without another command it lands 15 drone s later (0.3 s)
            if not rig.emulator.flying:
                break
            await asyncio.sleep(0.02)
        assert not rig.emulator.flying


@pytest.mark.slow
async def test_a_command_that_came_after_the_deadline_does_not_save_the_drone_though_it_waits_unread():
    """No more forgiving than a Tello: the unread keepalive's arrival time is what counts."""
    async with _Rig(time_factor=50.0) as rig:
        rig.drone.keepalive_s = None  # sent by hand here
        await rig.drone.connect()
        await rig.drone.takeoff()
        time.sleep(0.34)  # 17 drone s, this loop (the emulator's too) held up: past the 15 s
        rig.drone._sent("keepalive")  # arrives too late ...
        time.sleep(0.02)  # ... and waits unread
        rig.emulator._land_if_quiet(rig.emulator.virtual_s)
        assert not rig.emulator.flying


@pytest.mark.slow
async def test_without_keepalives_a_hovering_drone_lands_by_itself():
    async with _Rig(time_factor=50.0) as rig:
        rig.drone.keepalive_s = None
        await rig.drone.connect()
        await rig.drone.takeoff()
        await rig.drone.hover(30.0)
        assert not rig.emulator.flying and any("auto-land" in e.command for e in rig.emulator.log)


@pytest.mark.slow
async def test_a_motion_longer_than_ten_drone_seconds_is_refused_before_it_is_sent():
    async with _Rig() as rig:
        await rig.drone.connect()
        await rig.drone.takeoff()
        sent = len(rig.emulator.log)
        with pytest.raises(DroneError, match="split it"):
            await rig.drone.move(150, 0, 0, 10)  # 15 s at 10 cm/s
        assert len(rig.emulator.log) == sent
        await rig.drone.land()


@pytest.mark.slow
async def test_the_height_after_takeoff_comes_from_a_query_not_from_the_next_state_packet():
    async with _Rig(time_factor=50.0) as rig:
        await rig.drone.connect()
        await rig.drone.takeoff()
        assert await rig.drone.height_cm() == 80
        await rig.drone.land()


@pytest.mark.slow
@pytest.mark.parametrize("speed", [1.0, 50.0])
async def test_state_packets_come_at_10_hz_of_real_time_at_any_speed_and_only_after_command(speed):
    async with _Rig(time_factor=speed) as rig:
        received: list[float] = []

        def count(state, driver=rig.drone._on_state):
            received.append(state.received)
            driver(state)

        rig.drone._mailbox.on_state = count
        with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
            sock.bind((LOOPBACK, 0))
            sock.sendto(f"port {rig.link.state_port} 11111".encode(), rig.emulator.address)  # not in SDK mode
            await asyncio.sleep(0.5)
            assert not received
        await rig.drone.connect()
        received.clear()
        await asyncio.sleep(2.0)
        assert 17 <= len(received) <= 22, (speed, len(received))
