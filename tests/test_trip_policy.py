"""The flight's decisions, on an in-process fake drone: no socket, milliseconds a trip.

Which command comes next, when a drone holds, flies home, lands where it is or fails: the
executor decides, and these tests check the decisions. That the same commands reach a Tello
correctly over UDP is checked against the SDK emulator by the slow tests (test_safety,
test_in_flight, test_flight).
"""

from __future__ import annotations

import asyncio
import math
import time

import pytest
from meshkit import write_mission

from swarmsense.drivers.base import LONGEST_SILENCE_S, Drone
from swarmsense.drivers.fake import FakeDrone, FakePower
from swarmsense.mission.flight.executor import AIRSPACE_POLL_S, FIX_TRIES, Flight, FlightIO
from swarmsense.mission.model.mission_file import Mission, load_mission
from swarmsense.mission.model.plans import Plan, generate_plans, make_plan

FACTOR = 1000.0


@pytest.fixture
def mission(tmp_path) -> Mission:
    return load_mission(write_mission(tmp_path, drones=1, driver="emulator"))


def _fake(mission: Mission, **kwargs) -> FakeDrone:
    power = mission.power_of(1)
    pack = FakePower(power.hover_w, power.maneuver_w, mission.drone.battery_energy_j)
    return FakeDrone(pack, time_factor=FACTOR, **kwargs)


def _flight(mission: Mission, drone: Drone, events: list, plan_index: int = 0) -> Flight:
    plan = generate_plans(mission, 1)[plan_index]
    return Flight(1, drone, mission, plan, FACTOR, FlightIO(lambda kind, fields: events.append((kind, fields))))


def _at_pad(drone: FakeDrone) -> bool:
    return drone.position_cm[:2] == pytest.approx([0.0, 0.0], abs=1.0)


class StuckClaim:
    """A shared airspace whose schedule lets spans before ``block_from`` go, and never the rest."""

    def __init__(self, block_from: int) -> None:
        self.block_from = block_from
        self.begun: list[int] = []
        self.landed_here = False

    @property
    def version(self) -> int:
        return 0

    def may_take_off(self) -> tuple[bool, str]:
        return True, ""

    def may_start(self, span: int) -> tuple[bool, str]:
        return span < self.block_from, "drone 2"

    def scheduled(self) -> bool:
        return True

    def parked(self) -> bool:
        return False

    def begin(self, span: int) -> None:
        self.begun.append(span)

    def arrived(self, span: int) -> None:
        pass

    def landed(self) -> None:
        self.landed_here = True

    def overdue(self) -> bool:
        return False

    def lands_in_place(self) -> bool:
        return False

    async def changed(self, since: int, timeout: float) -> None:
        await asyncio.sleep(timeout)


async def test_a_plan_is_flown_cell_by_cell_each_motion_once_and_lands_on_its_pad(mission):
    drone, events = _fake(mission), []
    flight = _flight(mission, drone, events)
    result = await flight.fly()
    kinds = [k for k, _ in events]
    assert result.status == "landed" and not drone.flying and _at_pad(drone)
    assert [v.cell for v in result.visits] == list(flight.plan.route)
    assert kinds[:2] == ["preflight", "takeoff"] and kinds[-1] == "landed"
    assert kinds.count("cell-reached") == kinds.count("sensed") == len(flight.plan.route)
    assert len(drone.sent("takeoff")) == 1 and len(drone.sent("land")) == 1
    for _, command in drone.commands:  # no motion longer than the Tello's silence allows
        if command.startswith("go "):
            x, y, _, speed = map(int, command.split()[1:])
            assert math.hypot(x, y) / speed <= LONGEST_SILENCE_S + 1e-9
    for visit in result.visits:  # each cell's seconds in full (more only by the host's lateness, x1000 here)
        assert visit.sensed_s >= float(flight.plan.hover[visit.cell]) - 1e-6


async def test_preflight_refuses_a_takeoff_without_battery_for_the_plan_and_its_reserve(mission):
    drone, events = _fake(mission, battery_start=25), []
    result = await _flight(mission, drone, events).fly()
    assert result.status == "failed" and result.error.startswith("preflight battery: 25 %")
    assert events[0][0] == "preflight-failed" and events[0][1]["check"] == "battery"
    assert not drone.sent("takeoff")


async def test_a_pack_that_sags_makes_the_drone_fly_home_and_land_at_the_reserve(mission):
    drone, events = _fake(mission, drain=6.0), []
    result = await _flight(mission, drone, events).fly()
    kinds = [k for k, _ in events]
    assert result.status == "stopped" and result.error == "battery reserve"
    assert "battery-reserve" in kinds and kinds[-1] == "landed"
    assert not drone.flying and _at_pad(drone)  # home first, then down
    assert result.battery_end is not None and result.battery_end <= mission.execution.battery_reserve_percent + 2


async def test_a_refused_motion_fails_the_trip_and_asks_for_one_landing(mission):
    drone, events = _fake(mission, refuse={"go": "error Motor stop"}), []
    result = await _flight(mission, drone, events).fly()
    assert result.status == "failed" and "refused" in (result.error or "")
    assert [k for k, _ in events][-1] == "failure"
    assert len(drone.sent("go")) == 1  # refused once, never resent
    assert len(drone.sent("land")) == 1


async def test_a_drone_that_stops_answering_is_a_failure_within_a_bound(mission):
    drone, events = _fake(mission, silent_after=8), []
    result = await asyncio.wait_for(_flight(mission, drone, events).fly(), 5.0)
    assert result.status == "failed" and "no " in (result.error or "")
    assert "failure" in [k for k, _ in events]


async def test_a_hold_request_while_waiting_for_the_airspace_holds_the_drone_where_it_hovers(mission):
    """The explicit rule (``HOLDS_IN``): a re-plan reaches a drone waiting for the airspace too."""
    drone, events = _fake(mission), []
    flight = _flight(mission, drone, events)
    claim = StuckClaim(block_from=3)  # the takeoff, the base cell, a piece of the next leg, then stuck
    flight.airspace = claim

    def on_event(kind: str, fields: dict) -> None:
        events.append((kind, fields))
        if kind == "waiting-airspace":
            flight.request_hold()  # the swarm re-plans while this drone waits for drone 2

    flight.on_event = on_event
    held = await asyncio.wait_for(flight.fly(), 5.0)  # (without the rule: a wait with no end)
    kinds = [k for k, _ in events]
    assert held.status == "holding" and flight.holding and drone.flying
    assert kinds.index("waiting-airspace") < kinds.index("airspace-clear") < kinds.index("holding")
    assert claim.begun == [0, 1, 2] and held.waiting_airspace_s > 0
    flight.airspace = None  # the next round: the air to itself
    home = await asyncio.wait_for(flight.go_home(), 5.0)
    assert home.status == "landed" and not drone.flying and _at_pad(drone)
    assert len(drone.sent("takeoff")) == 1  # held in the air, never landed in between


async def test_a_land_all_while_waiting_for_the_airspace_lands_where_it_hovers(mission):
    drone, events = _fake(mission), []
    flight = _flight(mission, drone, events)
    flight.airspace = StuckClaim(block_from=3)
    waiting = asyncio.Event()

    def on_event(kind: str, fields: dict) -> None:
        events.append((kind, fields))
        if kind == "waiting-airspace":
            waiting.set()

    flight.on_event = on_event
    trip = asyncio.ensure_future(flight.fly())
    await asyncio.wait_for(waiting.wait(), 5.0)
    flight.land_now("land-all")
    result = await asyncio.wait_for(trip, 5.0 + AIRSPACE_POLL_S)
    assert result.status == "stopped" and result.error == "land-all"
    assert not drone.flying and not _at_pad(drone)  # where it waited, not at its pad
    assert drone.sent("stop") and len(drone.sent("land")) == 1


async def _held_flight(mission: Mission, then):
    """Fly drone 1's first plan on the fake, ask it to hold at its second cell, then ``then(flight, drone)``."""
    drone, events = _fake(mission), []
    flight = _flight(mission, drone, events)

    def on_event(kind: str, fields: dict) -> None:
        events.append((kind, fields))
        if kind == "cell-reached" and sum(k == "cell-reached" for k, _ in events) == 2:
            flight.request_hold()  # mid-hover at the second cell: the hover is cut short

    flight.on_event = on_event
    held = await asyncio.wait_for(flight.fly(), 5.0)
    await asyncio.sleep(0.05)  # 50 drone seconds of holding
    second = await asyncio.wait_for(then(flight, drone), 5.0)
    return held, second, events, drone


def _next_plan(mission: Mission, flight: Flight) -> Plan:
    return make_plan([15, 12], mission, mission.power_of(1), 13.0, start=flight.cell)


async def test_a_held_flight_hovers_in_place_then_flies_its_new_plan_without_landing(mission):
    async def resume(flight, drone):
        return await flight.resume(_next_plan(mission, flight))

    held, second, events, drone = await _held_flight(mission, resume)
    kinds = [k for k, _ in events]
    plan = generate_plans(mission, 1)[0]
    assert held.status == "holding" and [v.cell for v in held.visits] == list(plan.route[:2])
    assert held.visits[1].sensed_s < plan.hover[plan.route[1]]  # the hover was cut short for the re-plan
    hold = next(f for k, f in events if k == "holding")
    assert hold["cell"] == plan.route[1] and held.battery_end == hold["battery"]
    assert kinds.index("holding") < kinds.index("continued") and kinds.count("takeoff") == 1
    assert second.status == "landed" and sorted(v.cell for v in second.visits) == [12, 15]
    # The hovering while it waited counts in the continued leg's measured energy.
    assert second.battery_start == held.battery_end > second.battery_end
    assert "energy-drift" not in kinds  # the hovering in place is expected energy, not a drift
    assert len(drone.sent("takeoff")) == 1 and len(drone.sent("land")) == 1
    assert not drone.flying and _at_pad(drone)


async def test_a_land_all_while_holding_lands_the_drone_where_it_hovers(mission):
    async def land_all(flight, drone):
        flight.land_now("land-all")
        return await flight.go_home()

    held, second, events, drone = await _held_flight(mission, land_all)
    assert held.status == "holding"
    assert second.status == "stopped" and second.error == "land-all"
    assert events[-1][0] == "landed" and not drone.flying
    assert not _at_pad(drone)  # where it hovered, not at the base
    assert len(drone.sent("land")) == 1


async def test_a_land_all_whose_landing_is_refused_says_so_in_the_flights_result(mission):
    """The landing ``land_now`` starts is awaited: its failure is the flight's error, not a warning
    about an exception nobody retrieved."""

    async def land_all(flight, drone):
        drone.refuse["land"] = "error Motor stop"
        flight.land_now("land-all")
        return await flight.go_home()

    held, second, _, _ = await _held_flight(mission, land_all)
    assert held.status == "holding" and second.status == "stopped"
    assert second.error is not None and second.error.startswith("land-all; then:") and "refused" in second.error


async def test_a_battery_at_the_reserve_while_holding_flies_home_without_waiting_for_a_plan(mission):
    async def sag_then_resume(flight, drone):
        drone.sag_to(14.0)  # the pack sags below the reserve while the swarm re-plans
        for _ in range(100):  # bounded: the failsafe lands it within drone seconds
            if not drone.flying:
                break
            await asyncio.sleep(0.01)
        landed_before_resume = not drone.flying
        return await flight.resume(_next_plan(mission, flight)), landed_before_resume

    held, (second, landed_before_resume), events, drone = await _held_flight(mission, sag_then_resume)
    kinds = [k for k, _ in events]
    assert held.status == "holding" and landed_before_resume
    assert second.status == "stopped" and second.error == "battery reserve" and not second.visits
    assert "battery-reserve" in kinds[kinds.index("holding") :]
    assert events[-1][0] == "landed" and events[-1][1]["reason"] == "battery reserve"
    assert _at_pad(drone) and len(drone.sent("takeoff")) == 1  # it flew home first, then down


async def test_a_drone_in_station_mode_is_not_asked_for_video_and_every_visit_says_why(tmp_path):
    path = write_mission(tmp_path, drones=1, driver="emulator")
    path.write_text(path.read_text().replace("{ id = 1 }", '{ id = 1, network = "station" }'))
    mission = load_mission(path)
    assert mission.fleet.entry(1).network == "station"
    drone, events = _fake(mission), []
    flight = _flight(mission, drone, events)
    flight.capture_frames = True
    result = await asyncio.wait_for(flight.fly(), 5.0)
    assert result.status == "landed" and not drone.sent("streamon")
    assert result.visits and all("station mode" in (v.frame_missing or "") for v in result.visits)
    assert ("video-failed", {"time_s": 0.0, "reason": flight.video_error}) in events


def _seeing(mission: Mission, drone: FakeDrone, flight: Flight, off_cm: tuple[float, float]) -> None:
    """The fake's camera shows the map from ``off_cm`` beyond where the flight believes it is: a
    drone that keeps drifting that far between its looks."""
    from swarmsense.drivers.downward import render_downward
    from swarmsense.drivers.frame import Frame
    from swarmsense.mission.model.sensing_image import camera_scene

    scene = camera_scene(mission)

    async def frame_after(since: float, timeout: float) -> Frame:
        x, y = flight._flown
        return Frame(render_downward(scene, x + off_cm[0], y + off_cm[1], 40.0, 0.0), time.monotonic(), 1)

    drone.frame_after = frame_after  # type: ignore[method-assign]


async def test_a_held_drone_looks_again_and_flies_back_while_the_swarm_re_plans(mission):
    """A hold's wander must not add up: held 40 s unfixed, a drone drifted 21.6 cm, beyond its next
    fix's reach, and flew its next round 40 cm off its claims (a CI run's airspace conflict)."""
    drone, events = _fake(mission, height_after_takeoff_cm=30, camera=True), []  # (its ToF reads 40 cm at 30)
    flight = Flight(1, drone, mission, generate_plans(mission, 1)[0], FACTOR, FlightIO(
        lambda kind, fields: events.append((kind, fields)), capture_frames=True))  # fmt: skip
    _seeing(mission, drone, flight, (0.0, 0.0))

    def on_event(kind: str, fields: dict) -> None:
        events.append((kind, fields))
        if kind == "cell-reached" and sum(k == "cell-reached" for k, _ in events) == 2:
            flight.request_hold()

    flight.on_event = on_event
    held = await asyncio.wait_for(flight.fly(), 5.0)
    assert held.status == "holding"
    _seeing(mission, drone, flight, (8.0, -3.0))  # it wanders while it holds
    moves_before = len(drone.sent("go"))
    await asyncio.sleep(0.1)  # 100 drone seconds of holding (a registration takes ~20 of them at x1000)
    second = await asyncio.wait_for(flight.go_home(), 5.0)
    looks = [f for k, f in events[events.index(("holding", next(f for k, f in events if k == "holding"))):]
             if k == "localised" and f.get("hold")]  # fmt: skip
    assert len(looks) >= 2 and all(f["fix"]["registered"] for f in looks)
    assert all(f["fix"]["offset_cm"] == pytest.approx(8.5, abs=0.5) and f["correction_cm"] for f in looks)
    assert len(drone.sent("go")) > moves_before + len(looks) - 1  # each look's way back, then home
    assert second.status == "landed" and len(drone.sent("takeoff")) == 1


async def test_a_drone_without_a_fix_beyond_its_claims_lands_where_it_is(mission):
    """In a shared airspace the claims count on a fix at every cell: a drone that finds none in
    ``FIX_TRIES`` looks and may be further off than they allow stops; it does not fly on blind."""
    drone, events = _fake(mission, height_after_takeoff_cm=30, camera=True), []  # no frame ever comes
    flight = Flight(1, drone, mission, generate_plans(mission, 1)[0], FACTOR, FlightIO(
        lambda kind, fields: events.append((kind, fields)), capture_frames=True))  # fmt: skip
    claim = StuckClaim(block_from=10**6)  # (a schedule that lets every span go)
    flight.airspace = claim
    result = await asyncio.wait_for(flight.fly(), 5.0)
    assert result.status == "stopped" and (result.error or "").startswith("position lost: no fix at cell")
    looks = [f for k, f in events if k == "localised"]
    assert len(looks) % FIX_TRIES == 0 and all(f["fix"]["reason"] == "no frame" for f in looks)
    assert claim.landed_here and not drone.flying and not _at_pad(drone)
    assert len(drone.sent("land")) == 1
    # With the air to itself (no claims to keep), the same drone flies its plan on dead reckoning.
    alone, alone_events = _fake(mission, height_after_takeoff_cm=30, camera=True), []
    own = Flight(1, alone, mission, generate_plans(mission, 1)[0], FACTOR, FlightIO(
        lambda kind, fields: alone_events.append((kind, fields)), capture_frames=True))  # fmt: skip
    flown = await asyncio.wait_for(own.fly(), 5.0)
    assert flown.status == "landed" and [v.cell for v in flown.visits] == list(own.plan.route)
    assert sum(k == "localised" for k, _ in alone_events) == len(own.plan.route)  # one look a cell


async def test_the_seconds_a_lost_reply_was_waited_out_count_as_hovering_in_no_plan(mission):
    """A lost reply holds the drone's next command for up to 13.5 drone seconds, which it hovers, in
    no plan. Uncounted, one such wait put a demo drone's measured energy 26 % over what its flight
    expected (the CI bound: 25 %); the emulator loses 0.3 % of replies, as a Tello's link does."""
    clean = await asyncio.wait_for(_flight(mission, _fake(mission), []).fly(), 5.0)
    lossy, events = _fake(mission), []
    flight = _flight(mission, lossy, events)

    def on_event(kind: str, fields: dict) -> None:
        events.append((kind, fields))
        if kind == "cell-reached":  # the driver waited out a lost reply at every cell
            lossy.reply_lost_s += 13.5

    flight.on_event = on_event
    result = await asyncio.wait_for(flight.fly(), 5.0)
    cells = sum(k == "cell-reached" for k, _ in events)
    assert result.status == clean.status == "landed" and cells == len(flight.plan.route)
    hover_w = mission.power_of(1).hover_w
    assert result.energy_unplanned_j - clean.energy_unplanned_j == pytest.approx(hover_w * 13.5 * cells)
    assert result.energy_planned_j == pytest.approx(clean.energy_planned_j)
