"""The take-off order (``mission/flight/turns.py``): several drones of one agent process wait on one
gate, and each one whose turn comes goes, whatever the others waiting beside it do."""

from __future__ import annotations

import asyncio

import pytest

from swarmsense.drivers.clock import Clock, FixedClock
from swarmsense.mission.flight.turns import TripGate


async def test_every_drone_whose_turn_came_goes_though_others_wait_on_the_same_gate():
    gate = TripGate([1, 2, 3, 4, 5], max_airborne=2)  # 3 after 1 has landed, 4 after 2, 5 after 3
    clock = FixedClock(50.0)
    # Waiting in this order, the later drones wake first and clear the gate's event before
    # drone 3 looks again: its turn must not be lost for that.
    later = [asyncio.create_task(gate.wait_turn(d, 10_000.0, clock)) for d in (5, 4)]
    third = asyncio.create_task(gate.wait_turn(3, 10_000.0, clock))
    await asyncio.sleep(0.01)
    gate.finish(1)
    await asyncio.wait_for(third, 1.0)
    assert not any(t.done() for t in later)
    gate.finish(2)
    await asyncio.wait_for(later[1], 1.0)
    assert not later[0].done()
    later[0].cancel()


async def test_a_turn_that_never_comes_ends_at_its_drone_time_bound():
    gate = TripGate([1, 2], max_airborne=1)
    with pytest.raises(TimeoutError, match=r"drones \[1\] to land"):
        await gate.wait_turn(2, 5.0, FixedClock(50.0))  # 0.1 s of real time


class _Hand(Clock):
    """Drone time moved by hand (its waits look again every few ms of real time)."""

    def __init__(self) -> None:
        super().__init__(factor=1000.0)
        self.t = 0.0

    def now(self) -> float:
        return self.t


async def test_the_bound_counts_from_the_last_drone_ahead_that_landed():
    gate, clock = TripGate([1, 2, 3, 4], max_airborne=1), _Hand()  # drone 4 waits for 1, 2 and 3
    waiting = asyncio.create_task(gate.wait_turn(4, 10.0, clock))
    for t, landed in ((8.0, 1), (16.0, 2)):  # each within 10 drone s of the one before
        clock.t = t
        gate.finish(landed)
        await asyncio.sleep(0.05)
        assert not waiting.done()  # 16 drone s waited in all, more than the bound: it waits on
    clock.t = 27.0  # 11 drone s since drone 2 landed
    with pytest.raises(TimeoutError, match=r"one of drones \[3\]"):
        await asyncio.wait_for(waiting, 1.0)


async def test_the_round_over_wait_counts_from_the_last_trip_that_ended():
    from swarmsense.mission.swarm.monitor import MissionMonitor
    from swarmsense.transport.keys import KeySpace

    monitor, clock = MissionMonitor(KeySpace("paper"), [1, 2, 3], cells=16), _Hand()
    monitor.start_round(1, [1, 2, 3], max_airborne=3)
    waiting = asyncio.create_task(monitor.wait_round_over(10.0, clock))
    for t, ended in ((8.0, 1), (16.0, 2)):
        clock.t = t
        monitor._finish(ended)
        await asyncio.sleep(0.05)
        assert not waiting.done()  # 16 drone s in all, but never 10 without a trip ending
    clock.t = 27.0
    assert await asyncio.wait_for(waiting, 1.0) is False  # 11 drone s since the last ending
    over = asyncio.create_task(monitor.wait_round_over(10.0, clock))
    monitor._finish(3)
    assert await asyncio.wait_for(over, 1.0) is True


async def test_a_stop_counts_only_flights_in_the_air_as_under_way(tmp_path):
    """A trip skipped for re-planning (or waiting for its turn) is on the ground: the stop ends the
    agent at once rather than letting it plan the next round."""
    from meshkit import write_mission

    from swarmsense.drivers.fake import FakeDrone, FakePower
    from swarmsense.mission.flight.executor import Flight
    from swarmsense.mission.model.mission_file import load_mission
    from swarmsense.mission.model.plans import generate_plans
    from swarmsense.mission.swarm.monitor import MissionMonitor
    from swarmsense.transport.keys import KeySpace

    mission = load_mission(write_mission(tmp_path, drones=2, driver="emulator"))
    monitor = MissionMonitor(KeySpace("meshtest"), [1, 2], cells=16)
    for d in (1, 2):
        fake = FakeDrone(FakePower(30.0, 30.0, 10_000.0))
        monitor.flights[d] = Flight(d, fake, mission, generate_plans(mission, d)[0], 1000.0)
    assert monitor.stop_here("stopped by the operator") is False  # both still on the ground
    assert all(f.stop_reason == "stopped by the operator" for f in monitor.flights.values())
    in_the_air = monitor.flights[2]
    in_the_air.state = "sensing"
    assert monitor.stop_here("stopped by the operator") is True
    assert in_the_air._landing is not None
    await asyncio.wait_for(in_the_air._landing, 5.0)  # (the landing it asked of the drone)
