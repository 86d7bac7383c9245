"""The agent process (``swarmsense agent``): plan locally, coordinate over the mesh, report.

One process per drone on a laptop or an edge device, or several drones per process for
scale tests. Its plans never leave it: only EPOS aggregates go on the mesh. Everything it
does is appended to ``agent-<id>/records.jsonl`` as it happens; the chosen plan goes to
``agent-<id>/selection.json`` and is published on ``drone/<id>/plan``.

Then, unless planning only, it flies the plan on its own drone in its turn (``swarm.flying_phase``)
and publishes telemetry and events.

Exit codes: 0 the round completed on every member (and every hosted drone landed); 3 the
round failed (a member left or the mesh went silent: the message says which); 4 a hosted
drone's flight failed (refused or unresponsive: the flight record says why); 2 a usage
error (bad mission, unknown drone).
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import signal
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Any

import numpy as np

from swarmsense.agents.agent import EposAgent, IterationRecord
from swarmsense.agents.mesh_bus import BusReport, MeshBus, RoundConfig, RoundFailed
from swarmsense.agents.params import EposParams
from swarmsense.agents.run import build_hosted_agents
from swarmsense.mission.flight.executor import Flight, FlightResult, map_summary
from swarmsense.mission.model.mission_file import Mission, MissionError
from swarmsense.mission.model.plans import Plan, epos_inputs, epos_params, generate_plans, replan_plans
from swarmsense.mission.model.power import power_model
from swarmsense.mission.results.records import RecordWriter, agent_dir, plan_to_json, write_plans_json
from swarmsense.mission.swarm.airspace_board import AirspaceBoard
from swarmsense.mission.swarm.flying_phase import bring_home, fly_hosted, listen_for_trips
from swarmsense.mission.swarm.monitor import GRACE_S, MissionMonitor
from swarmsense.mission.swarm.records_feed import RecordsFeed
from swarmsense.mission.swarm.stopping import Stop, handle_stop_signals
from swarmsense.transport.bridge import Mesh, MeshError
from swarmsense.transport.config import MeshConfig
from swarmsense.transport.envelope import pack
from swarmsense.transport.keys import KeySpace, agent_of

EXIT_ROUND_FAILED = 3
EXIT_FLIGHT_FAILED = 4


@dataclass
class AgentOutcome:
    """How the process ended: exit code, the one-line reason if it failed, and the bus report."""

    code: int
    message: str = ""
    report: BusReport | None = None
    selections: dict[int, int] = field(default_factory=dict)
    flights: dict[int, list[FlightResult]] = field(default_factory=dict)
    """Every trip of each hosted drone, one per round it flew in."""
    clean_close: bool = True


def _hosted_plans(mission: Mission, drones: list[int], seed: int) -> dict[int, list[Plan]]:
    fleet = set(mission.fleet.ids)
    unknown = sorted(set(drones) - fleet)
    if unknown:
        raise MissionError(f"fleet.drones: drone {unknown[0]} is not in the mission's fleet ({sorted(fleet)})")
    if len(set(drones)) != len(drones):
        raise MissionError("--drone: a drone is given twice")
    return {d: generate_plans(mission, d, seed) for d in drones}


STOPPED = "stopped by the operator"
"""Why a drone landed when its agent was told to stop (SIGINT, SIGTERM)."""


async def run_agents(
    mission: Mission,
    drones: list[int],
    mesh_config: MeshConfig,
    out: Path,
    round_config: RoundConfig | None = None,
    seed: int | None = None,
    fly: bool = False,
    time_factor: float = 1.0,
    beta: float | None = None,
    stop: Stop | None = None,
) -> AgentOutcome:
    """Plan, join the mesh, run the EPOS round for ``drones``, fly if asked, write the records.

    ``stop``: once requested, drones in the air land where they are (``landed (stopped by the
    operator)``) and the agent ends after they are down; with none in the air it ends at once
    (a drone held between rounds lands where it is)."""
    round_config = round_config or RoundConfig()
    if fly and mission.fleet.driver == "none":
        fly = False
    seed = mission.plans.seed if seed is None else seed
    plans = _hosted_plans(mission, drones, seed)
    members = mission.fleet.ids
    params = epos_params(mission, beta)
    required = np.asarray(mission.requirements(), dtype=np.float64)
    keys = KeySpace(mission.mission.id)
    writers: dict[int, RecordWriter] = {}
    feeds: dict[int, RecordsFeed] = {}
    """Each hosted drone's folder on the mesh too (``records_feed``), for a recorder elsewhere."""
    for drone in drones:
        folder = agent_dir(out, drone)
        write_plans_json(folder / "plans.json", plans[drone])
        feeds[drone] = RecordsFeed(keys, drone, folder)
        writers[drone] = RecordWriter(folder / "records.jsonl", tee=feeds[drone].line)
        writers[drone].write(
            "planned",
            run=round_config.run,
            mission=mission.mission.id,
            drone=drone,
            seed=seed,
            beta=params.beta,
            plans=len(plans[drone]),
            members=members,
        )
    hosted = {d: epos_inputs(plans[d]) for d in drones}
    state: dict[str, Any] = {}
    progress: dict[str, Any] = {"run": round_config.run, "iteration": -1, "iterations": params.num_iterations}

    def on_iteration(agent: EposAgent, record: IterationRecord) -> None:
        fields: dict[str, Any] = {
            "run": state["run"],
            "t": record.iteration,
            "selected": record.selected,
            "local_cost": record.local_cost,
        }
        if agent.agent == state["root"]:
            fields["global_response"] = record.global_response.tolist()
            fields["global_cost"] = progress["global_cost"] = state["cost"].single(record.global_response)
        progress["iteration"] = max(progress["iteration"], record.iteration)
        writers[agent.agent].write("iteration", **fields)

    def on_joined() -> None:
        for writer in writers.values():
            writer.write("joined", run=state["run"], members=progress["members"])

    def log_all(event: str, **fields: Any) -> None:
        for writer in writers.values():
            writer.write(event, **fields)

    outcome = AgentOutcome(0)
    try:
        mesh = await Mesh.open(mesh_config)
    except MeshError as exc:
        log_all("failed", run=round_config.run, reason=str(exc))
        for writer in writers.values():
            writer.close()
        return AgentOutcome(EXIT_ROUND_FAILED, str(exc))
    log_all("mesh-open", zid=mesh.zid, mode=mesh_config.mode, time_factor=time_factor)
    for feed in feeds.values():
        feed.mesh = mesh
        feed.flush()
    feeding = asyncio.gather(*(feed.run() for feed in feeds.values()))
    trips = listen_for_trips(mesh, keys) if fly else None
    execution = mission.execution
    run, reason, rounds_left = round_config.run, "initial", execution.max_rounds
    board = None
    if execution.max_airborne > 1 and execution.deconflict:
        rooms = {e.id: e.airspace for e in mission.fleet.drones}
        board = AirspaceBoard(execution.clearance_cm, execution.max_airborne, time_factor, rooms=rooms)
    monitor = MissionMonitor(keys, mission.fleet.ids, mission.map.cells, board)
    follower = asyncio.create_task(monitor.follow(trips)) if trips is not None else None
    main_task = asyncio.current_task()
    if stop is not None:

        def on_stop(signum: int) -> None:
            log_all("stopping", signal=signal.Signals(signum).name, airborne=sorted(monitor.airborne & set(drones)))
            if not monitor.stop_here(STOPPED) and main_task is not None:
                main_task.cancel()  # nothing of ours flying: end now (a held drone lands on the way out)

        stop.on_request = on_stop
    battery_left: dict[int, int] = {}
    held: dict[int, Flight] = {}
    """Hosted drones hovering in the air between rounds; they continue with the next round's plans."""
    planning_s = 0.0
    between: asyncio.Task | None = None
    """Telemetry of the held drones between two rounds."""
    target = required
    bus: MeshBus | None = None
    try:
        while True:  # a round: plan (EPOS among ``members``), then fly; re-plan while the mission allows
            this_round = replace(
                round_config,
                run=run,
                join_timeout=round_config.join_timeout
                if run == round_config.run
                else min(round_config.join_timeout, 15.0),
            )
            progress.update(run=run, iteration=-1, members=members)
            progress.pop("global_cost", None)
            log_all("round", run=run, members=members, reason=reason, target=list(map(float, target)))
            if run != round_config.run:
                # Fewer drones: each hovers longer per cell so that the swarm keeps its sensing
                # capacity; plans cover only the cells still to sense, within the battery left.
                stretch = len(mission.fleet.ids) / len(members)
                hover = mission.plans.hover_seconds * stretch
                for d in drones:
                    if d in held:
                        # Hovering in the air: it plans from its cell, with the battery it has now,
                        # less the hover while this round plans (as long as the last one, plus 1 s).
                        now = held[d].drone.latest()
                        battery_left[d] = now.battery if now is not None else battery_left[d]
                        usable = _budget(mission, battery_left[d], (planning_s + 1.0) * time_factor)
                        start = held[d].cell
                        # Off the event loop: drawing plans for a nearly spent battery takes ~0.4 s
                        # (most draws rejected), and the keeper must keep this drone in the air.
                        # (Drones on the ground plan on the loop, as before: nothing to keep up.)
                        plans[d] = await asyncio.to_thread(
                            replan_plans, mission, d, seed + run, hover, list(target), usable, start
                        )
                    elif d in battery_left:
                        usable = _budget(mission, battery_left[d], 0.0)
                        plans[d] = replan_plans(mission, d, seed + run, hover, list(target), usable)
                    else:
                        plans[d] = generate_plans(mission, d, seed + run, hover)
                    write_plans_json(agent_dir(out, d) / "plans.json", plans[d])
                hosted = {d: epos_inputs(plans[d]) for d in drones}
            for d in drones:
                write_plans_json(agent_dir(out, d) / f"plans-run{run}.json", plans[d])
            agents, cost = build_hosted_agents(
                members, hosted, round_params(params, run != round_config.run), np.asarray(target, dtype=np.float64)
            )
            root = max(members)
            state["run"], state["root"], state["cost"] = run, root, cost
            bus = MeshBus(mesh, keys, agents, members, this_round, on_iteration=on_iteration, on_joined=on_joined)
            await _cancel(between)
            planning = asyncio.create_task(
                _planning_telemetry(mesh, keys, mission, drones, progress, writers, execution.telemetry_hz, held)
            )
            planning_began = asyncio.get_running_loop().time()
            try:
                report = await bus.run()
            except RoundFailed as exc:
                # A member was lost while planning: the survivors start the next round among themselves.
                log_all("failed", run=run, reason=str(exc), **_report_fields(bus.report))
                if not execution.replan or rounds_left <= 0:
                    raise
                rounds_left -= 1
                live = await live_members(mesh, keys, mesh_config.lease_ms / 1000.0 + 0.5)
                survivors = sorted((live & set(mission.fleet.ids)) | set(drones))
                if set(survivors) == set(members):
                    raise  # nobody left: a silence, not a loss; re-planning the same round would not help
                members, run, reason = survivors, run + 1, str(exc)
                continue
            finally:
                planning_s = asyncio.get_running_loop().time() - planning_began
                await _cancel(planning)
            _planning_sample(mesh, keys, mission, drones, progress, writers, "waiting", held)
            _publish_selections(mission, mesh, keys, out, agents, plans, run, members, outcome)
            outcome.report = report
            log_all("done", run=run, **_report_fields(report))
            if not fly or trips is None:
                break
            chosen = {a.agent: plans[a.agent][a.selected] for a in agents}
            flights = await fly_hosted(
                mission,
                mesh,
                keys,
                run,
                chosen,
                trips,
                writers,
                out,
                time_factor,
                order=monitor.trip_order(members),
                monitor=monitor,
                held=held,
            )
            if held:  # telemetry of the drones hovering in the air goes on until the next round plans
                hz = execution.telemetry_hz
                between = asyncio.create_task(
                    _planning_telemetry(mesh, keys, mission, sorted(held), progress, writers, hz, held)
                )
            for d, flight in flights.items():
                outcome.flights.setdefault(d, []).append(flight)
                end = flight.battery_end if flight.battery_end is not None else flight.battery_start
                if end is not None and end >= 0:
                    battery_left[d] = end
            if stop is not None and stop.signum is not None:
                break  # ours are down: the others' agents were told, or fly on without us
            await monitor.wait_round_over(execution.wait_timeout_s / time_factor)
            if monitor.land_all or monitor.trigger is None or not execution.replan or rounds_left <= 0:
                break
            # The swarm re-plans: a drone failed, landed at its reserve, an agent left, or the operator asked.
            rounds_left -= 1
            reason = monitor.trigger
            settle_s = monitor.settle_s(mesh_config.lease_ms / 1000.0)
            live = await live_members(mesh, keys, settle_s)
            usable = sorted((live & set(mission.fleet.ids)) - monitor.failed)
            target = monitor.remaining(monitor.requirements or mission.requirements())
            log_all("replan", run=run, reason=reason, usable=usable, remaining_s=float(target.sum()), settle_s=settle_s)
            if not usable or float(target.sum()) < 1e-6 or not set(drones) & set(usable):
                break  # nothing left to sense, or none of this process's drones can help
            drones = [d for d in drones if d in usable]
            members, run = usable, run + 1
        await _cancel(between)
        await _bring_home(mission, mesh, keys, run, held, writers, out, time_factor, monitor, outcome)
        if fly:
            await asyncio.sleep(GRACE_S)  # let this agent's last events arrive before its token goes
        failed = [d for d, fs in outcome.flights.items() if any(f.status == "failed" for f in fs)]
        if stop is not None and stop.signum is not None:
            outcome.code, outcome.message = 128 + stop.signum, f"{STOPPED}: every drone of this process is down"
            log_all("stopped", signal=signal.Signals(stop.signum).name)
        elif failed:
            outcome.code = EXIT_FLIGHT_FAILED
            outcome.message = "; ".join(
                f"drone {d}: {next(f.error for f in outcome.flights[d] if f.status == 'failed')}" for d in failed
            )
    except RoundFailed as exc:
        await _cancel(between)
        flown = outcome.flights
        outcome = AgentOutcome(EXIT_ROUND_FAILED, str(exc), bus.report if bus else None, flights=flown)
        await _bring_home(mission, mesh, keys, run, held, writers, out, time_factor, monitor, outcome)
    except asyncio.CancelledError:
        log_all("failed", run=run, reason="terminated (SIGTERM or Ctrl-C)")
        await _cancel(between)
        for flight in held.values():
            flight.land_now(STOPPED)  # a drone held in the air lands where it is
        await _bring_home(mission, mesh, keys, run, held, writers, out, time_factor, monitor, outcome)
        raise
    finally:
        if follower is not None:
            follower.cancel()
        feeding.cancel()
        for feed in feeds.values():
            feed.sweep()  # the last lines (the process's outcome), and the whole folder once more
        outcome.clean_close = await mesh.close()
        for writer in writers.values():
            writer.close()
    return outcome


def _budget(mission: Mission, battery_percent: int, hover_s: float) -> float:
    """The energy a re-planned drone may spend: its battery above the reserve, less ``hover_s`` of hovering."""
    capacity = mission.drone.battery_energy_j
    usable = (battery_percent - mission.execution.battery_reserve_percent) / 100 * capacity
    return max(0.0, usable - power_model(mission.drone).hover_w * hover_s)


async def _bring_home(mission, mesh, keys, run, held, writers, out, time_factor, monitor, outcome) -> None:
    """The drones still holding in the air when the mission ends for this process fly home and land."""
    if held:
        landed = await bring_home(mission, mesh, keys, run, held, writers, out, time_factor, monitor)
        for d, result in landed.items():
            outcome.flights.setdefault(d, []).append(result)


def _publish_selections(mission, mesh, keys, out, agents, plans, run, members, outcome) -> None:
    for agent in agents:
        chosen = plans[agent.agent][agent.selected]
        selection = {
            "mission": mission.mission.id,
            "run": run,
            "members": members,
            "drone": agent.agent,
            "plan_index": agent.selected,
            "plan": plan_to_json(chosen),
        }
        (agent_dir(out, agent.agent) / "selection.json").write_text(
            json.dumps(selection, indent=2) + "\n", encoding="utf-8"
        )
        mesh.put(keys.plan(agent.agent), pack(mission.mission.id, run, agent.iteration, agent.agent, selection))
        outcome.selections[agent.agent] = agent.selected


REPLAN_GLOBAL_COST = "SQR"
"""The global cost of a re-planning round: the squared seconds still missing or sensed twice.

The first round uses the mission's (the paper's RSS over unit-length responses: the shape of
the map's demand, which the plans were drawn to supply). What is left to sense is an amount,
not a shape, and every drone of a re-planning round may also stay on the ground: under a
scaled cost, nobody flying scores 1 and a single plan of a few cells of a large map more (its
shape is far from the remainder's), so every agent stays and nothing more is sensed. Seen with
a hundred drones on a 10 x 10 map; with SQR the same round sends 88 of them (inefficiency 4.8 %).
"""


def round_params(params: EposParams, replanning: bool) -> EposParams:
    """The round's EPOS parameters: the mission's, with ``REPLAN_GLOBAL_COST`` when re-planning."""
    return replace(params, global_cost=REPLAN_GLOBAL_COST) if replanning else params


async def live_members(mesh: Mesh, keys: KeySpace, settle_s: float) -> set[int]:
    """The agents whose ``alive`` token is present once the lease of a lost one has surely run out."""
    await asyncio.sleep(settle_s)
    inbox = mesh.inbox()
    mesh.watch_liveliness(keys.alive_all, inbox)
    present: set[int] = set()
    deadline = asyncio.get_running_loop().time() + 0.3
    while (remaining := deadline - asyncio.get_running_loop().time()) > 0:
        try:
            key, value = await inbox.get(remaining)
        except TimeoutError:
            break
        agent = agent_of(key)
        if agent is not None:
            (present.add if value else present.discard)(agent)
    return present


async def _cancel(task: asyncio.Task | None) -> None:
    if task is not None:
        task.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await task


async def _planning_telemetry(mesh, keys, mission, drones, progress, writers, hz: float, held) -> None:
    """While EPOS runs: each hosted drone's telemetry says "planning" and how far the round is
    (a drone holding in the air: its flight's state, "holding", with the round's progress)."""
    while True:
        _planning_sample(mesh, keys, mission, drones, progress, writers, "planning", held)
        await asyncio.sleep(1.0 / hz)


def _planning_sample(mesh, keys, mission, drones, progress, writers, state: str, held) -> None:
    for drone in drones:
        if drone in held:
            body = {**held[drone].snapshot(), "epos": dict(progress)}
        else:
            body = {"state": state, "epos": dict(progress), "map": map_summary(mission)}
        writers[drone].write("telemetry", run=progress["run"], drone=drone, **body)
        mesh.put(keys.telemetry(drone), pack(keys.mission, progress["run"], 0, drone, body))


def _report_fields(report: BusReport) -> dict[str, Any]:
    return {
        "epos_seconds": report.epos_seconds if report.finished_s else None,
        "busy_seconds": report.busy_s,
        "cpu_seconds": report.cpu_s,
        "sent": report.sent,
        "sent_bytes": report.sent_bytes,
        "received": report.received,
        "received_bytes": report.received_bytes,
        "dropped": dict(report.dropped),
        "drop_examples": report.drop_examples,
        "returned": report.returned,
        "resent": report.resent,
    }


def run_agents_blocking(*args: Any, **kwargs: Any) -> AgentOutcome:
    """``run_agents`` under ``asyncio.run``, with SIGINT and SIGTERM turned into a ``Stop``."""

    stop = Stop()

    async def main() -> AgentOutcome:
        task = asyncio.current_task()
        assert task is not None
        stop.on_request = lambda signum: task.cancel()  # before anything flies (``run_agents`` takes over)
        handle_stop_signals(stop, "agent")
        return await run_agents(*args, **kwargs, stop=stop)

    try:
        return asyncio.run(main())
    except asyncio.CancelledError:
        code = 128 + (stop.signum or signal.SIGTERM)
        return AgentOutcome(code, "terminated", clean_close=True)
