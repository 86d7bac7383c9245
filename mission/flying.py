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
from pathlib import Path
from typing import Any

from drivers.base import DroneError
from drivers.tello import TelloDrone, TelloLink
from mission.config import Mission
from mission.flight import VERTICAL_SPEED_CM_S, Flight, FlightResult, TripGate
from mission.monitor import MissionMonitor
from mission.plans import Plan
from mission.records import RecordWriter, agent_dir
from transport.bridge import Inbox, Mesh
from transport.envelope import pack
from transport.keys import KeySpace

FINISHING_EVENTS = {"landed", "failure"}


def listen_for_trips(mesh: Mesh, keys: KeySpace) -> Inbox:
    """Subscribe to every drone's events, the operator's ``control`` and membership (before EPOS)."""
    inbox = mesh.inbox()
    mesh.subscribe(f"{keys.root}/drone/*/event", inbox)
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
) -> dict[int, FlightResult]:
    """Fly each hosted drone's selected plan in its turn; returns the flight results.

    ``order`` is the trip order: the members of the round that planned (default: the fleet).
    ``monitor`` follows the mission (trip order, land-all, re-planning triggers); without one,
    a monitor of this round alone is made from ``trip_inbox``.
    """
    execution = mission.execution
    hosted = sorted(selections)
    feeder = None
    if monitor is None:
        monitor = MissionMonitor(keys, mission.fleet.ids, mission.map.cells)
        feeder = asyncio.create_task(monitor.follow(trip_inbox))
    gate = monitor.start_round(run, order or mission.fleet.ids, execution.max_airborne)
    flights = monitor.flights
    command_port, state_port, _ = mission.fleet.ports(hosted[0])
    capture = execution.capture_frames if execution.capture_frames is not None else mission.fleet.driver == "tello"
    results: dict[int, FlightResult] = {}
    link = TelloLink.shared(command_port, state_port)
    drones: dict[int, TelloDrone] = {}
    try:
        for drone_id in hosted:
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
                )
                for d in hosted
            )
        )
        results = dict(zip(hosted, outcomes, strict=True))
    finally:
        if feeder is not None:
            feeder.cancel()
        for drone in drones.values():
            await drone.close()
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
) -> FlightResult:
    frames = agent_dir(out, drone_id) / "frames"

    def publish_event(kind: str, fields: dict[str, Any]) -> None:
        writer.write("flight-event", run=run, drone=drone_id, kind=kind, **fields)
        mesh.put(keys.event(drone_id), pack(keys.mission, run, 0, drone_id, {"kind": kind, **fields}))

    def save_frame(cell: int, image: bytes) -> str:
        frames.mkdir(parents=True, exist_ok=True)
        path = frames / f"cell-{cell}.png"
        path.write_bytes(image)
        return str(path.relative_to(agent_dir(out, drone_id)))

    flight = Flight(drone_id, drone, mission, plan, time_factor, publish_event, capture, save_frame)
    flights[drone_id] = flight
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
    document = result.to_json()  # every outcome is recorded: flown, skipped, failed before takeoff
    (agent_dir(out, drone_id) / "flight.json").write_text(json.dumps(document, indent=2) + "\n", encoding="utf-8")
    writer.write("flight", run=run, **document)
    return result


async def _trip(mission, drone_id, drone, plan, gate, flight, publish_event, time_factor, trigger) -> FlightResult:
    """Connect, wait for the turn (or stand down for a re-plan), and fly."""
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
    if trigger is not None and trigger() and flight.stop_reason is None:
        # The swarm re-plans before this drone's turn came: it stays and plans again.
        flight.state = "waiting"
        battery = await drone.battery()
        publish_event("skipped", {"time_s": 0.0, "reason": "re-planning", "battery": battery})
        return FlightResult(drone_id, "skipped", battery_start=battery, battery_end=battery, error="re-planning")
    return await flight.fly()  # a land-all before the turn came ends it before takeoff


def _sample(mesh: Mesh, keys: KeySpace, run: int, drone_id: int, flight: Flight, writer: RecordWriter) -> None:
    snapshot = flight.snapshot()
    writer.write("telemetry", run=run, drone=drone_id, **snapshot)
    mesh.put(keys.telemetry(drone_id), pack(keys.mission, run, 0, drone_id, snapshot))


async def _telemetry(
    mesh: Mesh, keys: KeySpace, run: int, drone_id: int, flight: Flight, writer: RecordWriter, hz: float
) -> None:
    while True:
        _sample(mesh, keys, run, drone_id, flight, writer)
        await asyncio.sleep(1.0 / hz)
