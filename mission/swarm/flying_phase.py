"""The flying phase of an agent process: connect its drones, wait for their turn, fly, report.

Trips are coordinated over the mesh: every agent publishes its drone's events on
``drone/<id>/event`` and listens to everybody's, so the take-off order (``TripGate``) needs
no coordinator. Telemetry (battery, height, cell, state, sensed seconds, planned and measured
energy) goes to ``drone/<id>/telemetry`` at ``execution.telemetry_hz`` and into the agent's
records.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections.abc import Awaitable, Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from swarmsense.drivers.base import Drone, DroneError
from swarmsense.drivers.clock import Clock
from swarmsense.drivers.frame import Frame
from swarmsense.mission.flight.deconflict import Trip as Claimed
from swarmsense.mission.flight.deconflict import TripRoute, trip_spans
from swarmsense.mission.flight.executor import (
    AIRSPACE_POLL_S,
    VERTICAL_SPEED_CM_S,
    Flight,
    FlightIO,
    FlightResult,
)
from swarmsense.mission.flight.trip_rules import FlightState
from swarmsense.mission.flight.turns import TripGate
from swarmsense.mission.model.mission_file import Mission
from swarmsense.mission.model.plans import Plan, home_plan
from swarmsense.mission.model.sorties import SortiePlaces
from swarmsense.mission.results.records import RecordWriter, agent_dir, run_folder_of
from swarmsense.mission.swarm.airspace_board import AirspaceBoard
from swarmsense.mission.swarm.claims import DroneClaim
from swarmsense.mission.swarm.monitor import MissionMonitor
from swarmsense.mission.swarm.telemetry import Outlet, send_telemetry
from swarmsense.transport.bridge import Inbox, Mesh
from swarmsense.transport.envelope import pack
from swarmsense.transport.keys import KeySpace

if TYPE_CHECKING:  # (djitellopy, and PyAV under it, when a drone is first connected: not to plan)
    from swarmsense.drivers.tello import TelloDrone, TelloLink


def listen_for_trips(mesh: Mesh, keys: KeySpace) -> Inbox:
    """Subscribe to every drone's events, the operator's ``control`` and membership (before EPOS)."""
    inbox = mesh.inbox()
    mesh.subscribe(f"{keys.root}/drone/*/event", inbox)
    mesh.subscribe(f"{keys.root}/drone/*/airspace", inbox)
    mesh.subscribe(keys.control, inbox)
    mesh.watch_liveliness(keys.alive_all, inbox)
    return inbox


@dataclass
class Trip:
    """One hosted drone's trip of a round: what ``Hangar._fly_one`` needs besides the hangar."""

    run: int
    drone_id: int
    drone: Drone
    plan: Plan
    gate: TripGate
    capture: bool
    trigger: Callable[[], bool] | None = None
    """Whether the swarm re-plans already (then a drone on the ground stands down)."""
    flight: Flight | None = None
    """A flight held in the air since the last round (it continues), or None (a new one)."""
    board: AirspaceBoard | None = None
    slot: int | None = None
    """A mission over slots: the slot this trip is the sortie of (its events say it)."""
    places: SortiePlaces | None = None
    """A sortie's takeoff and landing places (its pad or a station), or None: its pad both."""
    charge_s: float = 0.0
    """A sortie taking off from a station: how long (drone s) it may wait there for its battery to
    cover the plan and the reserve (the station's swap or charge not done yet); 0: no wait."""


@dataclass(frozen=True)
class SlotTrips:
    """One slot's trips of a mission over slots: the slot, and each drone's takeoff and landing places."""

    slot: int
    places: dict[int, SortiePlaces]
    charge_s: dict[int, float]
    """Per drone on a station: the most it waits there for its charge before taking off."""


class Hangar:
    """An agent process's drones across the mission's rounds: connected, flown, held, brought home.

    ``held`` maps the hosted drones hovering in the air since the last round to their flights:
    they continue with their new plans from there. A drone that ends a round holding is put
    back in it (its connection stays open); ``bring_home`` lands the ones left at the end.
    """

    def __init__(
        self,
        mission: Mission,
        mesh: Mesh,
        writers: dict[int, RecordWriter],
        out: Path,
        clock: Clock,
        monitor: MissionMonitor,
    ) -> None:
        self.mission = mission
        self.mesh = mesh
        self.keys = KeySpace(mission.mission.id)
        self.writers = writers
        self.out = out
        self.time_factor = clock.factor
        self.clock = clock
        """The drones' clock (an emulated fleet's shared one, or real time x the factor)."""
        self.monitor = monitor
        """Follows the mission (trip order, land-all, re-planning triggers, the shared airspace)."""
        self.held: dict[int, Flight] = {}

    async def fly(
        self, run: int, selections: dict[int, Plan], order: list[int], sorties: SlotTrips | None = None
    ) -> dict[int, FlightResult]:
        """Fly each hosted drone's selected plan in its turn (``order``: the round's members); with
        ``sorties``, the plans are one slot's sorties, each between its places."""
        mission, monitor = self.mission, self.monitor
        execution = mission.execution
        hosted = sorted(selections)
        slot = None if sorties is None else sorties.slot
        gate = monitor.start_round(run, order or mission.fleet.ids, execution.max_airborne, slot)
        capture = execution.capture_frames if execution.capture_frames is not None else mission.fleet.driver != "none"
        results: dict[int, FlightResult] = {}
        link = self._link(hosted[0])
        drones: dict[int, Drone] = {}
        try:
            for drone_id in hosted:
                held = self.held.get(drone_id)
                drones[drone_id] = held.drone if held is not None else self._connect(drone_id, link)
            # A trigger skips a trip still on the ground for the re-planning round; over slots the
            # slot flies on (``monitor.slotted``) and only the land-all and a stop end a trip early.
            skips = None if monitor.slotted else (lambda: monitor.trigger is not None)
            trips = [
                Trip(run, d, drones[d], selections[d], gate, capture, skips,
                     self.held.pop(d, None), monitor.airspace, slot,
                     None if sorties is None else sorties.places.get(d),
                     0.0 if sorties is None else sorties.charge_s.get(d, 0.0))
                for d in hosted
            ]  # fmt: skip
            outcomes = await asyncio.gather(*(self._fly_one(trip) for trip in trips))
            results = dict(zip(hosted, outcomes, strict=True))
            for d in hosted:
                if monitor.flights[d].holding:
                    self.held[d] = monitor.flights[d]
        finally:
            await self._let_go(drones, link)
        return results

    async def _let_go(self, drones: dict[int, Drone], link: TelloLink) -> None:
        """Close the connections of the drones that are not held in the air, and the shared link
        once no drone of this process is held."""
        for drone_id, drone in drones.items():
            if drone_id not in self.held:
                await drone.close()
        if not self.held:
            link.close()

    def _link(self, drone_id: int) -> TelloLink:
        """The command and state sockets this process's drones share (``drone_id``'s ports: the
        process's first drone). The driver's import (djitellopy, PyAV) comes with it, not before."""
        from swarmsense.drivers.tello import TelloLink

        return TelloLink.shared(*self.mission.fleet.ports(drone_id)[:2])

    def _connect(self, drone_id: int, link: TelloLink) -> TelloDrone:
        from swarmsense.drivers.tello import TelloDrone, TelloTiming

        return TelloDrone(
            f"drone {drone_id}",
            self.mission.fleet.address(drone_id),
            link,
            video_port=self.mission.fleet.ports(drone_id)[2],
            timing=TelloTiming(self.time_factor, keepalive_s=self.mission.execution.keepalive_s, clock=self.clock),
        )

    async def bring_home(self, run: int) -> dict[int, FlightResult]:
        """Fly the drones still holding in the air home and land them (no next round will come).

        A drone told to land (land-all, or the agent stopping) lands where it is. Each landing is a
        trip of ``run`` in the records like any other; then the drones' connections close. In a
        shared airspace the flights home are a round of their own: every drone holding anywhere in
        the swarm is a member, and the same schedule keeps them apart.
        """
        hosted = sorted(self.held)
        if not hosted:
            return {}
        gate = TripGate(hosted)
        board = self.monitor.airspace
        if board is not None:
            board.start_round(f"{run}-home", sorted(self.monitor.holding | set(hosted)))
        trips = []
        for d in hosted:
            flight = self.held[d]
            home = home_plan(self.mission, flight.cell, d)
            trips.append(self._fly_one(Trip(run, d, flight.drone, home, gate, False, None, flight, board)))
        outcomes = await asyncio.gather(*trips)
        link = self._link(hosted[0])
        await self._let_go({d: self.held.pop(d).drone for d in hosted}, link)
        return dict(zip(hosted, outcomes, strict=True))

    async def _fly_one(self, trip: Trip) -> FlightResult:
        writer = self.writers[trip.drone_id]
        flight = self._flight_of(trip)
        telemetry = asyncio.create_task(self._telemetry(trip.run, flight, writer))
        try:
            result = await _trip(trip, flight, self.mission.execution.wait_timeout_s)
        finally:
            await asyncio.sleep(0)  # one last telemetry sample shows the final state
            telemetry.cancel()
            with contextlib.suppress(asyncio.CancelledError):
                await telemetry
        self._sample(trip.run, flight, writer)
        if isinstance(flight.airspace, DroneClaim):
            writer.write("airspace", run=trip.run, drone=trip.drone_id, **flight.airspace.summary())
        document = result.to_json()  # every outcome is recorded: flown, skipped, failed before takeoff
        folder = agent_dir(self.out, trip.drone_id)
        (folder / "flight.json").write_text(json.dumps(document, indent=2) + "\n", encoding="utf-8")
        writer.write("flight", run=trip.run, **document, **({} if trip.slot is None else {"slot": trip.slot}))
        return result

    def _flight_of(self, trip: Trip) -> Flight:
        """The trip's flight (a held one continues: its events and frames now belong to this round),
        its airspace claim published before anything else (connecting may fail): every member's
        spans, even an empty trip's, are what the others' schedules wait for."""
        publish_event = self._event_sink(trip)
        flight = trip.flight
        if flight is None:
            io = FlightIO(publish_event, trip.capture)
            flight = Flight(trip.drone_id, trip.drone, self.mission, trip.plan, self.time_factor, io)
            if trip.places is not None:
                places = trip.places
                flight.between(places.takeoff, places.landing, places.landing_pad, places.station)
            flight.slot = trip.slot
        else:
            flight.on_event = publish_event
        flight.save_frame = self._frame_sink(trip, flight)
        self.monitor.flights[trip.drone_id] = flight
        flight.airspace = None
        if trip.board is not None:
            plan, airborne = trip.plan, flight.holding
            points = [flight.grid.centre_cm(c) for c in plan.route]
            hovers = [float(plan.hover[c]) for c in plan.route]
            start = flight.position if airborne else None
            takeoff = flight.pad if trip.places is None else trip.places.takeoff
            route = TripRoute(takeoff, points, hovers, start, up=flight.parked_up, land=flight.pad)
            overhead, drift = flight.claim_terms()
            claimed = Claimed(trip_spans(route, flight.speed_cm_s, overhead_s=overhead, drift=drift), airborne)
            claim = DroneClaim(trip.board, self.mesh, self.keys, trip.run, trip.drone_id, claimed)
            claim.publish()
            flight.airspace = claim
        return flight

    def _event_sink(self, trip: Trip) -> Callable[[str, dict[str, Any]], None]:
        writer, keys, run, drone_id = self.writers[trip.drone_id], self.keys, trip.run, trip.drone_id
        slot = {} if trip.slot is None else {"slot": trip.slot}

        def publish_event(kind: str, fields: dict[str, Any]) -> None:
            fields = {**fields, **slot}
            writer.write("flight-event", run=run, drone=drone_id, kind=kind, **fields)
            self.mesh.put(keys.event(drone_id), pack(keys.mission, run, 0, drone_id, {"kind": kind, **fields}))

        return publish_event

    def _frame_sink(
        self, trip: Trip, flight: Flight
    ) -> Callable[[int, Frame, dict[str, Any]], tuple[str, Awaitable[None]]]:
        run_folder = run_folder_of(self.out)
        frames = run_folder / "frames" / f"drone-{trip.drone_id}"
        keys, run, drone_id = self.keys, trip.run, trip.drone_id

        def save_frame(cell: int, frame: Frame, extra: dict[str, Any]) -> tuple[str, Awaitable[None]]:
            """The frame as PNG in the run folder and as JPEG on the mesh, encoded off the event loop;
            ``extra`` goes with it on the mesh (the vehicles counted in it)."""
            slot = "" if trip.slot is None else f"-slot{trip.slot}"  # (a cell is sensed in every slot)
            path = frames / f"run{run}{slot}-cell{cell}.png"
            time_s = flight.mission_s()

            async def keep() -> None:
                png, jpeg = await asyncio.to_thread(_encode, frame, path)
                body = {"cell": cell, "jpeg": jpeg, "width": frame.image.shape[1], "height": frame.image.shape[0],
                        "time_s": time_s, "png_bytes": png, **extra}  # fmt: skip
                self.mesh.put(keys.frame(drone_id), pack(keys.mission, run, 0, drone_id, body))

            return path.relative_to(run_folder).as_posix(), keep()

        return save_frame

    def _sample(self, run: int, flight: Flight, writer: RecordWriter) -> None:
        send_telemetry(Outlet(self.mesh, self.keys, writer), run, flight.drone_id, flight.snapshot())

    async def _telemetry(self, run: int, flight: Flight, writer: RecordWriter) -> None:
        while True:
            self._sample(run, flight, writer)
            if isinstance(flight.airspace, DroneClaim):
                flight.airspace.publish()  # again: a lost claim message is replaced within a sample
            await asyncio.sleep(1.0 / self.mission.execution.telemetry_hz)


async def _trip(trip: Trip, flight: Flight, wait_timeout: float) -> FlightResult:
    """Connect, wait for the turn (or stand down for a re-plan), and fly; a held drone continues."""
    trigger, drone, drone_id = trip.trigger, trip.drone, trip.drone_id
    publish_event = flight.on_event
    if flight.holding:
        # Already in the air, first in the trip order: no turn to wait for. If the swarm re-plans
        # again already, it holds again at once (the new plan's first cell is not reached).
        if trigger is not None and trigger():
            flight.request_hold()
        return await flight.resume(trip.plan)
    try:
        await drone.connect()
        await drone.set_speed(VERTICAL_SPEED_CM_S)
    except DroneError as exc:
        flight.state = "failed"
        publish_event("failure", {"time_s": 0.0, "reason": str(exc)})
        return FlightResult(drone_id, "failed", battery_start=-1, error=str(exc))
    if not trip.plan.route:  # the "stay" plan of a re-planning round: nothing for this drone to do
        return await _skipped(flight, "its plan is to stay on the ground", "stays", with_battery=False)
    try:
        await trip.gate.wait_turn(drone_id, wait_timeout, flight.clock)
    except TimeoutError as exc:
        flight.state = "failed"
        publish_event("failure", {"time_s": 0.0, "reason": str(exc)})
        return FlightResult(drone_id, "failed", battery_start=-1, error=str(exc))
    if trip.charge_s > 0:
        await _wait_for_charge(flight, trip.charge_s, trigger)
    stand_down = await _wait_for_takeoff_airspace(flight, trigger)
    if stand_down is not None:
        return await _skipped(flight, stand_down, stand_down)
    if trigger is not None and trigger() and flight.stop_reason is None:
        # The swarm re-plans before this drone's turn came: it stays and plans again.
        return await _skipped(flight, "re-planning", "re-planning", state="waiting")
    return await flight.fly()  # a land-all before the turn came ends it before takeoff


async def _skipped(
    flight: Flight, reason: str, error: str, state: FlightState = "landed", with_battery: bool = True
) -> FlightResult:
    """A trip that stays on the ground: the event says why (and the battery, unless ``with_battery``)."""
    flight.state = state
    battery = await flight.drone.battery()
    fields: dict[str, Any] = {"time_s": 0.0, "reason": reason}
    if with_battery:
        fields["battery"] = battery
    flight.on_event("skipped", fields)
    return FlightResult(flight.drone_id, "skipped", battery_start=battery, battery_end=battery, error=error)


async def _wait_for_takeoff_airspace(flight: Flight, trigger: Callable[[], bool] | None) -> str | None:
    """On the ground, wait until the takeoff span is clear; a reason to stand down instead, or None.

    A re-plan or a land-all meanwhile ends the wait (the caller handles those as before); so
    does a round whose members' spans never all came (the drone stays on the ground).
    """
    claim = flight.airspace
    began: float | None = None
    try:
        while claim is not None:
            version = claim.version
            allowed, waiting_for = claim.may_take_off()
            if allowed or flight.stop_reason is not None or (trigger is not None and trigger()):
                return None
            if claim.overdue():
                return f"airspace: no word from {waiting_for}"
            if began is None:
                began = flight.clock.now()
                flight.on_event("takeoff-waiting", {"time_s": 0.0, "waiting_for": waiting_for})
            await claim.changed(version, AIRSPACE_POLL_S)
        return None
    finally:
        if began is not None:
            waited = flight.clock.now() - began  # drone seconds (a held clock holds this wait too)
            flight.takeoff_wait_s += waited
            flight.on_event("takeoff-clear", {"time_s": 0.0, "waited_s": waited})


async def _wait_for_charge(flight: Flight, bound_s: float, trigger: Callable[[], bool] | None) -> None:
    """On a station: until the battery covers the plan and the reserve (a swap or a charge that
    the slot's start did not see done), ``bound_s`` drone seconds at most; then the preflight
    decides (and names the battery if it is still short). A re-plan or a land-all ends the wait;
    so does a drone that does not answer (the preflight asks again, and fails it in its records)."""
    capacity = flight.mission.drone.battery_energy_j
    needed = flight.plan.energy_j + flight.reserve_percent / 100 * capacity
    began = flight.clock.now()
    waited: int | None = None  # (the battery when the wait began; None: no wait)
    try:
        while flight.clock.now() - began < bound_s and flight.stop_reason is None and not (trigger and trigger()):
            battery = await flight.drone.battery()
            if battery / 100 * capacity >= needed:
                break
            if waited is None:
                waited = battery
                flight.on_event("charging", {"time_s": 0.0, "battery": battery})
            await asyncio.sleep(
                max(1.0 / flight.clock.factor, 0.1)
            )  # (a query a drone second; 10 a real second at most)
    except DroneError:
        return
    if waited is not None:
        flight.on_event("charged", {"time_s": 0.0, "from": waited, "waited_s": flight.clock.now() - began})


def _encode(frame: Frame, path: Path) -> tuple[int, bytes]:
    """Write the PNG (full quality, for the record) and make the JPEG (small, for the mesh)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    png = frame.png()
    path.write_bytes(png)
    return len(png), frame.jpeg()
