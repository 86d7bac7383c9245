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
import time
from collections.abc import Awaitable
from pathlib import Path
from typing import Any

from swarmsense.drivers.base import DroneError
from swarmsense.drivers.frame import Frame
from swarmsense.drivers.tello import TelloDrone, TelloLink
from swarmsense.mission.flight.deconflict import trip_spans
from swarmsense.mission.flight.executor import AIRSPACE_POLL_S, VERTICAL_SPEED_CM_S, Flight, FlightResult
from swarmsense.mission.flight.turns import TripGate
from swarmsense.mission.model.mission_file import Mission
from swarmsense.mission.model.plans import Plan, home_plan
from swarmsense.mission.results.records import RecordWriter, agent_dir, run_folder_of
from swarmsense.mission.swarm.airspace_board import AirspaceBoard
from swarmsense.mission.swarm.claims import DroneClaim
from swarmsense.mission.swarm.monitor import MissionMonitor
from swarmsense.transport.bridge import Inbox, Mesh
from swarmsense.transport.envelope import pack
from swarmsense.transport.keys import KeySpace


def listen_for_trips(mesh: Mesh, keys: KeySpace) -> Inbox:
    """Subscribe to every drone's events, the operator's ``control`` and membership (before EPOS)."""
    inbox = mesh.inbox()
    mesh.subscribe(f"{keys.root}/drone/*/event", inbox)
    mesh.subscribe(f"{keys.root}/drone/*/airspace", inbox)
    mesh.subscribe(keys.control, inbox)
    mesh.watch_liveliness(keys.alive_all, inbox)
    return inbox


async def fly_hosted(
    mission: Mission,
    mesh: Mesh,
    keys: KeySpace,
    run: int,
    selections: dict[int, Plan],
    trip_inbox: Inbox,
    writers: dict[int, RecordWriter],
    out: Path,
    time_factor: float = 1.0,
    order: list[int] | None = None,
    monitor: MissionMonitor | None = None,
    held: dict[int, Flight] | None = None,
) -> dict[int, FlightResult]:
    """Fly each hosted drone's selected plan in its turn; returns the flight results.

    ``order`` is the trip order: the members of the round that planned (default: the fleet).
    ``monitor`` follows the mission (trip order, land-all, re-planning triggers); without one,
    a monitor of this round alone is made from ``trip_inbox``.

    ``held`` maps the hosted drones hovering in the air since the last round to their flights:
    they continue with their new plans from there. A drone that ends this round holding is put
    back in it (its connection stays open); the caller brings the ones left home at the end.
    """
    held = {} if held is None else held
    execution = mission.execution
    hosted = sorted(selections)
    feeder = None
    if monitor is None:
        monitor = MissionMonitor(keys, mission.fleet.ids, mission.map.cells)
        feeder = asyncio.create_task(monitor.follow(trip_inbox))
    gate = monitor.start_round(run, order or mission.fleet.ids, execution.max_airborne)
    flights = monitor.flights
    command_port, state_port, _ = mission.fleet.ports(hosted[0])
    capture = execution.capture_frames if execution.capture_frames is not None else mission.fleet.driver != "none"
    results: dict[int, FlightResult] = {}
    link = TelloLink.shared(command_port, state_port)
    drones: dict[int, TelloDrone] = {}
    try:
        for drone_id in hosted:
            if drone_id in held:
                drones[drone_id] = held[drone_id].drone  # type: ignore[assignment]
                continue
            entry = mission.fleet.entry(drone_id)
            drones[drone_id] = TelloDrone(
                f"drone {drone_id}",
                entry.host,
                link,
                video_port=mission.fleet.ports(drone_id)[2],
                time_factor=time_factor,
                keepalive_s=execution.keepalive_s,
            )
        outcomes = await asyncio.gather(
            *(
                _fly_one(
                    mission,
                    mesh,
                    keys,
                    run,
                    d,
                    drones[d],
                    selections[d],
                    gate,
                    writers[d],
                    out,
                    time_factor,
                    capture,
                    flights,
                    lambda: monitor.trigger is not None,
                    held.pop(d, None),
                    monitor.airspace,
                )
                for d in hosted
            )
        )
        results = dict(zip(hosted, outcomes, strict=True))
        for d in hosted:
            if flights[d].holding:
                held[d] = flights[d]
    finally:
        if feeder is not None:
            feeder.cancel()
        for drone_id, drone in drones.items():
            if drone_id not in held:
                await drone.close()
        if not held:
            link.close()
    return results


async def _fly_one(
    mission: Mission,
    mesh: Mesh,
    keys: KeySpace,
    run: int,
    drone_id: int,
    drone: TelloDrone,
    plan: Plan,
    gate: TripGate,
    writer: RecordWriter,
    out: Path,
    time_factor: float,
    capture: bool,
    flights: dict[int, Flight],
    trigger=None,
    flight: Flight | None = None,
    board: AirspaceBoard | None = None,
) -> FlightResult:
    run_folder = run_folder_of(out)
    frames = run_folder / "frames" / f"drone-{drone_id}"

    def publish_event(kind: str, fields: dict[str, Any]) -> None:
        writer.write("flight-event", run=run, drone=drone_id, kind=kind, **fields)
        mesh.put(keys.event(drone_id), pack(keys.mission, run, 0, drone_id, {"kind": kind, **fields}))

    def save_frame(cell: int, frame: Frame) -> tuple[str, Awaitable[None]]:
        """The frame as PNG in the run folder and as JPEG on the mesh, encoded off the event loop."""
        path = frames / f"run{run}-cell{cell}.png"
        time_s = flight.mission_s()

        async def keep() -> None:
            png, jpeg = await asyncio.to_thread(_encode, frame, path)
            body = {"cell": cell, "jpeg": jpeg, "width": frame.image.shape[1], "height": frame.image.shape[0],
                    "time_s": time_s, "png_bytes": png}  # fmt: skip
            mesh.put(keys.frame(drone_id), pack(keys.mission, run, 0, drone_id, body))

        return path.relative_to(run_folder).as_posix(), keep()

    if flight is None:
        flight = Flight(drone_id, drone, mission, plan, time_factor, publish_event, capture, save_frame)
    else:
        flight.on_event = publish_event  # a held flight continues: its events and frames now belong to this round
        flight.save_frame = save_frame
    flights[drone_id] = flight
    flight.airspace = None
    if board is not None:
        # The claim goes out before anything else (connecting may fail): every member's spans,
        # even an empty trip's, are what the others' schedules wait for.
        airborne = flight.holding
        points = [flight.grid.centre_cm(c) for c in plan.route]
        hovers = [float(plan.hover[c]) for c in plan.route]
        spans = trip_spans(flight.position, points, hovers, flight.pad, flight.speed_cm_s, airborne, flight.parked_up)
        flight.airspace = DroneClaim(board, mesh, keys, run, drone_id, spans, airborne)
        flight.airspace.publish()
    telemetry = asyncio.create_task(
        _telemetry(mesh, keys, run, drone_id, flight, writer, mission.execution.telemetry_hz)
    )
    try:
        result = await _trip(mission, drone_id, drone, plan, gate, flight, publish_event, time_factor, trigger)
    finally:
        await asyncio.sleep(0)  # one last telemetry sample shows the final state
        telemetry.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await telemetry
    _sample(mesh, keys, run, drone_id, flight, writer)
    if isinstance(flight.airspace, DroneClaim):
        writer.write("airspace", run=run, drone=drone_id, **flight.airspace.summary())
    document = result.to_json()  # every outcome is recorded: flown, skipped, failed before takeoff
    (agent_dir(out, drone_id) / "flight.json").write_text(json.dumps(document, indent=2) + "\n", encoding="utf-8")
    writer.write("flight", run=run, **document)
    return result


async def _trip(mission, drone_id, drone, plan, gate, flight, publish_event, time_factor, trigger) -> FlightResult:
    """Connect, wait for the turn (or stand down for a re-plan), and fly; a held drone continues."""
    if flight.holding:
        # Already in the air, first in the trip order: no turn to wait for. If the swarm re-plans
        # again already, it holds again at once (the new plan's first cell is not reached).
        if trigger is not None and trigger():
            flight.request_hold()
        return await flight.resume(plan)
    try:
        await drone.connect()
        await drone.set_speed(VERTICAL_SPEED_CM_S)
    except DroneError as exc:
        flight.state = "failed"
        publish_event("failure", {"time_s": 0.0, "reason": str(exc)})
        return FlightResult(drone_id, "failed", battery_start=-1, error=str(exc))
    if not plan.route:  # the "stay" plan of a re-planning round: nothing for this drone to do
        flight.state = "landed"
        battery = await drone.battery()
        publish_event("skipped", {"time_s": 0.0, "reason": "its plan is to stay on the ground"})
        return FlightResult(drone_id, "skipped", battery_start=battery, battery_end=battery, error="stays")
    try:
        await gate.wait_turn(drone_id, mission.execution.wait_timeout_s / time_factor)
    except TimeoutError as exc:
        flight.state = "failed"
        publish_event("failure", {"time_s": 0.0, "reason": str(exc)})
        return FlightResult(drone_id, "failed", battery_start=-1, error=str(exc))
    stand_down = await _wait_for_takeoff_airspace(flight, trigger)
    if stand_down is not None:
        flight.state = "landed"
        battery = await drone.battery()
        publish_event("skipped", {"time_s": 0.0, "reason": stand_down, "battery": battery})
        return FlightResult(drone_id, "skipped", battery_start=battery, battery_end=battery, error=stand_down)
    if trigger is not None and trigger() and flight.stop_reason is None:
        # The swarm re-plans before this drone's turn came: it stays and plans again.
        flight.state = "waiting"
        battery = await drone.battery()
        publish_event("skipped", {"time_s": 0.0, "reason": "re-planning", "battery": battery})
        return FlightResult(drone_id, "skipped", battery_start=battery, battery_end=battery, error="re-planning")
    return await flight.fly()  # a land-all before the turn came ends it before takeoff


async def _wait_for_takeoff_airspace(flight: Flight, trigger) -> str | None:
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
                began = time.monotonic()
                flight.on_event("takeoff-waiting", {"time_s": 0.0, "waiting_for": waiting_for})
            await claim.changed(version, AIRSPACE_POLL_S)
        return None
    finally:
        if began is not None:
            waited = (time.monotonic() - began) * flight.time_factor
            flight.takeoff_wait_s += waited
            flight.on_event("takeoff-clear", {"time_s": 0.0, "waited_s": waited})


async def bring_home(
    mission: Mission,
    mesh: Mesh,
    keys: KeySpace,
    run: int,
    held: dict[int, Flight],
    writers: dict[int, RecordWriter],
    out: Path,
    time_factor: float,
    monitor: MissionMonitor,
) -> dict[int, FlightResult]:
    """Fly the drones still holding in the air home and land them (no next round will come).

    A drone told to land (land-all, or the agent stopping) lands where it is. Each landing is a
    trip of ``run`` in the records like any other; then the drones' connections close. In a
    shared airspace the flights home are a round of their own: every drone holding anywhere in
    the swarm is a member, and the same schedule keeps them apart.
    """
    hosted = sorted(held)
    gate = TripGate(hosted)
    board = monitor.airspace
    if board is not None:
        board.start_round(f"{run}-home", sorted(monitor.holding | set(hosted)))
    trips = []
    for d in hosted:
        flight = held[d]
        home = home_plan(mission, flight.cell, d)
        args = (mission, mesh, keys, run, d, flight.drone, home, gate, writers[d], out, time_factor, False)
        trips.append(_fly_one(*args, monitor.flights, None, flight, board))
    outcomes = await asyncio.gather(*trips)
    link = TelloLink.shared(*mission.fleet.ports(hosted[0])[:2])  # the one this process's drones use
    for d in hosted:
        await held.pop(d).drone.close()
    link.close()
    return dict(zip(hosted, outcomes, strict=True))


def _encode(frame: Frame, path: Path) -> tuple[int, bytes]:
    """Write the PNG (full quality, for the record) and make the JPEG (small, for the mesh)."""
    path.parent.mkdir(parents=True, exist_ok=True)
    png = frame.png()
    path.write_bytes(png)
    return len(png), frame.jpeg()


def _sample(mesh: Mesh, keys: KeySpace, run: int, drone_id: int, flight: Flight, writer: RecordWriter) -> None:
    snapshot = flight.snapshot()
    writer.write("telemetry", run=run, drone=drone_id, **snapshot)
    mesh.put(keys.telemetry(drone_id), pack(keys.mission, run, 0, drone_id, snapshot))


async def _telemetry(
    mesh: Mesh, keys: KeySpace, run: int, drone_id: int, flight: Flight, writer: RecordWriter, hz: float
) -> None:
    while True:
        _sample(mesh, keys, run, drone_id, flight, writer)
        if flight.airspace is not None:
            flight.airspace.publish()  # again: a lost claim message is replaced within a sample
        await asyncio.sleep(1.0 / hz)
