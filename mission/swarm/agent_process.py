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
import faulthandler
import json
import resource
import signal
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from swarmsense.agents.agent import EposAgent, IterationRecord
from swarmsense.agents.choice import mesh_params, mesh_protocol
from swarmsense.agents.costs import GlobalCost, local_costs, make_global_cost
from swarmsense.agents.mesh_bus import BusHooks, BusReport, MeshBus, RoundConfig, RoundFailed
from swarmsense.agents.params import EposParams
from swarmsense.agents.run import build_hosted_agents
from swarmsense.drivers.clock import Clock, FixedClock, SharedClock
from swarmsense.mission.model.generators import draw_plans, replan_plans
from swarmsense.mission.model.mission_file import Mission, MissionError
from swarmsense.mission.model.plans import Leftover, Plan, epos_inputs, epos_params
from swarmsense.mission.model.power import power_model
from swarmsense.mission.results.records import RecordWriter, agent_dir, plan_to_json, write_plans_json
from swarmsense.mission.swarm.records_feed import RecordsFeed
from swarmsense.mission.swarm.stopping import Stop, handle_stop_signals
from swarmsense.mission.swarm.telemetry import Outlet, send_telemetry
from swarmsense.transport.bridge import Mesh, MeshError
from swarmsense.transport.config import MeshConfig
from swarmsense.transport.envelope import pack
from swarmsense.transport.keys import KeySpace, agent_of

if TYPE_CHECKING:  # (the flight's modules are imported by an agent that flies, once its mesh is open)
    from swarmsense.agents.cohda import CohdaStepper  # (and COHDA's by an agent that runs it)
    from swarmsense.mission.flight.executor import Flight, FlightResult
    from swarmsense.mission.swarm.flying_phase import Hangar
    from swarmsense.mission.swarm.monitor import MissionMonitor

    Chooser = EposAgent | CohdaStepper
    """A hosted agent of a round, of either protocol: its ``agent``, ``selected`` plan and ``iteration``."""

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
    receipts: dict[int, str] = field(default_factory=dict)
    """Per hosted drone, how a recorder's copy of its folder ended (``RecordsFeed.receipt``)."""


def _hosted_plans(mission: Mission, drones: list[int], seed: int) -> dict[int, list[Plan]]:
    fleet = set(mission.fleet.ids)
    unknown = sorted(set(drones) - fleet)
    if unknown:
        raise MissionError(f"fleet.drones: drone {unknown[0]} is not in the mission's fleet ({sorted(fleet)})")
    if len(set(drones)) != len(drones):
        raise MissionError("--drone: a drone is given twice")
    return {d: draw_plans(mission, d, seed) for d in drones}


CASCADE_NOTE = (
    "the same kind of fault re-planned the rounds before: a sign of the host (a machine that cannot "
    "keep the time factor), not of the fleet; the others fly their plans on without re-planning"
)

STOPPED = "stopped by the operator"
"""Why a drone landed when its agent was told to stop (SIGINT, SIGTERM)."""


@dataclass(frozen=True)
class AgentOptions:
    """How an agent process runs, beyond what it plans and where (``swarmsense agent``'s flags)."""

    round_config: RoundConfig = field(default_factory=RoundConfig)
    seed: int | None = None
    """The plans' seed (None: the mission's)."""
    fly: bool = False
    time_factor: float = 1.0
    beta: float | None = None
    """EPOS's beta (None: the mission's)."""
    clock: SharedClock | None = None
    """An emulated fleet's shared clock (``--clock``): this process beats in it while it runs."""
    method: str = "epos"
    """The choice method: of the EPOS family (``agents.choice.mesh_params``: greedy runs at beta 1), or cohda."""


async def run_agents(
    mission: Mission,
    drones: list[int],
    mesh_config: MeshConfig,
    out: Path,
    options: AgentOptions | None = None,
    stop: Stop | None = None,
) -> AgentOutcome:
    """Plan, join the mesh, run the EPOS round for ``drones``, fly if asked, write the records.

    ``stop``: once requested, drones in the air land where they are (``landed (stopped by the
    operator)``) and the agent ends after they are down; with none in the air it ends at once
    (a drone held between rounds lands where it is)."""
    return await AgentProcess(mission, drones, mesh_config, out, options or AgentOptions(), stop).run()


class AgentProcess:
    """One agent process: its drones' plans, records and feeds, the mesh, the monitor, the rounds.

    ``run`` is the whole life: open the mesh, then rounds (plan with EPOS among the members,
    fly, re-plan while the mission allows), then bring the held drones home and close. Each
    step is a method; what the steps share lives here rather than in closures.
    """

    def __init__(
        self,
        mission: Mission,
        drones: list[int],
        mesh_config: MeshConfig,
        out: Path,
        options: AgentOptions,
        stop: Stop | None,
    ) -> None:
        self.mission, self.mesh_config, self.out, self.stop = mission, mesh_config, out, stop
        self.round_config = options.round_config
        self.fly = options.fly and mission.fleet.driver != "none"
        self.time_factor = options.time_factor
        self.clock = options.clock
        """The fleet's shared clock, which this process beats in (None: ``drone_clock`` is its own)."""
        self.drone_clock: Clock = options.clock if options.clock is not None else FixedClock(self.time_factor)
        self.seed = mission.plans.seed if options.seed is None else options.seed
        self.drones = list(drones)
        self.plans = _hosted_plans(mission, self.drones, self.seed)
        self.members = mission.fleet.ids
        self.method = options.method
        self.protocol = mesh_protocol(options.method)
        """How the round runs over the mesh: EPOS's tree (``MeshBus``) or COHDA's steps (``CohdaBus``)."""
        self.params = mesh_params(epos_params(mission, options.beta), options.method)
        self.target = np.asarray(mission.requirements(), dtype=np.float64)
        self.keys = KeySpace(mission.mission.id)
        self.writers: dict[int, RecordWriter] = {}
        self.feeds: dict[int, RecordsFeed] = {}
        """Each hosted drone's folder on the mesh too (``records_feed``), for a recorder elsewhere."""
        self._open_records()
        self.hosted = {d: epos_inputs(self.plans[d]) for d in self.drones}
        self.progress: dict[str, Any] = {
            "run": self.first_run,
            "iteration": -1,
            "iterations": self.params.num_iterations if self.protocol == "epos" else 1,  # (COHDA's: one choice)
        }
        self.run_id, self.reason, self.rounds_left = self.first_run, "initial", mission.execution.max_rounds
        self._cascades_logged = 0
        self.root = 0
        self.cost: GlobalCost | None = None
        self.outcome = AgentOutcome(0)
        self.battery_left: dict[int, int] = {}
        self.overrun: dict[int, float] = {}
        """Each drone's measured energy over its planned energy in its last flight (at least 1):
        its next plans must fit in the battery left divided by it (``_budget``)."""
        self.planning_s = 0.0
        self.next_slot = 0
        """A mission over slots: the first slot the next round plans and flies (``_next_slots``)."""
        self.slots_origin: float | None = None
        """Drone time the slots count from (the first choice's end); slot ``s`` begins ``s * slot_s`` later."""
        self.between: asyncio.Task | None = None
        """Telemetry of the held drones between two rounds."""
        self.bus: MeshBus | None = None
        """The round's bus (a ``CohdaBus`` is one too)."""
        self.monitor: MissionMonitor | None = None
        """The swarm's trips as this process hears them (an agent that flies)."""
        self.hangar: Hangar | None = None
        """This process's drones in flight (an agent that flies)."""

    @property
    def first_run(self) -> int:
        """The process's first round (``--run``): later rounds re-plan."""
        return self.round_config.run

    # ------------------------------------------------------------------ records
    def _open_records(self) -> None:
        for drone in self.drones:
            folder = agent_dir(self.out, drone)
            write_plans_json(folder / "plans.json", self.plans[drone])
            self.feeds[drone] = RecordsFeed(self.keys, drone, folder)
            self.writers[drone] = RecordWriter(folder / "records.jsonl", tee=self.feeds[drone].line)
            self.writers[drone].write(
                "planned", run=self.first_run, mission=self.mission.mission.id, drone=drone, seed=self.seed,
                beta=self.params.beta, plans=len(self.plans[drone]), members=self.members, method=self.method,
            )  # fmt: skip

    def log_all(self, event: str, **fields: Any) -> None:
        for writer in self.writers.values():
            writer.write(event, **fields)

    def _on_iteration(self, agent: EposAgent, record: IterationRecord) -> None:
        fields: dict[str, Any] = {
            "run": self.run_id,
            "t": record.iteration,
            "selected": record.selected,
            "local_cost": record.local_cost,
        }
        if agent.agent == self.root:
            assert self.cost is not None
            fields["global_response"] = record.global_response.tolist()
            fields["global_cost"] = self.progress["global_cost"] = self.cost.single(record.global_response)
        self.progress["iteration"] = max(self.progress["iteration"], record.iteration)
        self.writers[agent.agent].write("iteration", **fields)

    def _on_joined(self) -> None:
        self.log_all("joined", run=self.run_id, members=self.progress["members"])

    # ------------------------------------------------------------------ the life of the process
    async def run(self) -> AgentOutcome:
        beating = asyncio.create_task(self.clock.beating()) if self.clock is not None else None
        try:
            return await self._run()
        finally:
            if beating is not None:
                beating.cancel()
                with contextlib.suppress(asyncio.CancelledError):
                    await beating

    async def _run(self) -> AgentOutcome:
        try:
            self.mesh = await Mesh.open(self.mesh_config)
        except MeshError as exc:
            self.outcome = AgentOutcome(EXIT_ROUND_FAILED, str(exc))
            self._end_without_mesh(str(exc))
            return self.outcome
        except asyncio.CancelledError:  # stopped while it joins: its records still end with the outcome
            self._end_without_mesh(self._terminated() + " while the mesh opened")
            raise
        self.log_all("mesh-open", zid=self.mesh.zid, mode=self.mesh_config.mode, time_factor=self.time_factor)
        for feed in self.feeds.values():
            feed.open(self.mesh)
        feeding = asyncio.gather(*(feed.run() for feed in self.feeds.values()))
        follower = self._ready_to_fly() if self.fly else None
        self._take_stop_requests()
        try:
            await self._rounds_and_home()
        finally:
            if follower is not None:
                follower.cancel()
            feeding.cancel()
            # (Awaited: a cancelled gather left alone is "exception never retrieved" at exit.)
            with contextlib.suppress(asyncio.CancelledError):  # (a second stop: go on to the sweep)
                await asyncio.gather(feeding, *([follower] if follower is not None else []), return_exceptions=True)
            self._log_outcome()
            for feed in self.feeds.values():
                feed.sweep()  # the last lines (the process's outcome), and the whole folder once more
            await self._confirm_folders()
            self.outcome.clean_close = await self.mesh.close()
            for writer in self.writers.values():
                writer.close()
        return self.outcome

    def _terminated(self) -> str:
        """The outcome of a stop that cancelled the process (its exit code, as ``run_agents_blocking``
        gives it): a chaos run found 0 in the records of agents that exited 143."""
        signum = self.stop.signum if self.stop is not None and self.stop.signum is not None else signal.SIGTERM
        self.outcome.code, self.outcome.message = 128 + signum, f"terminated ({signal.Signals(signum).name})"
        return self.outcome.message

    def _end_without_mesh(self, reason: str) -> None:
        """The records of a process that never had its mesh: why, the outcome, closed."""
        self.log_all("failed", run=self.first_run, reason=reason)
        self._log_outcome()
        for writer in self.writers.values():
            writer.close()

    def _log_outcome(self) -> None:
        peak_mb = round(resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024, 1)  # (what a device pays)
        self.log_all("outcome", code=self.outcome.code, message=self.outcome.message, peak_rss_mb=peak_mb)

    async def _confirm_folders(self) -> None:
        """Wait (bounded) for a recorder to hold every folder (``outcome.receipts`` says how it went)."""
        with contextlib.suppress(asyncio.CancelledError):  # (a second stop: the folders are on disk)
            patient = self.stop is None or self.stop.signum is None  # (a stopped agent ends now)
            await asyncio.gather(*(feed.confirm(patient) for feed in self.feeds.values()))
        self.outcome.receipts = {drone: feed.receipt for drone, feed in self.feeds.items()}

    def _ready_to_fly(self) -> asyncio.Task:
        """The flight's side, imported and built once the mesh is open (so that the process joins
        sooner; an agent that only plans never loads it): the trips monitor and the hangar."""
        from swarmsense.mission.swarm.airspace_board import AirspaceBoard
        from swarmsense.mission.swarm.flying_phase import Hangar, listen_for_trips
        from swarmsense.mission.swarm.monitor import MissionMonitor

        execution = self.mission.execution
        board = None
        if execution.max_airborne > 1 and execution.deconflict:
            rooms = {e.id: e.airspace for e in self.mission.fleet.drones}
            board = AirspaceBoard(execution.clearance_cm, execution.max_airborne, self.time_factor, rooms=rooms)
        trips = listen_for_trips(self.mesh, self.keys)
        self.monitor = monitor = MissionMonitor(self.keys, self.mission.fleet.ids, self.mission.map.cells, board)
        monitor.slotted = self.mission.mission.slot_count > 1
        self.hangar = Hangar(self.mission, self.mesh, self.writers, self.out, self.drone_clock, monitor)
        return asyncio.create_task(monitor.follow(trips))

    def _take_stop_requests(self) -> None:
        main_task = asyncio.current_task()
        if self.stop is None:
            return

        def on_stop(signum: int) -> None:
            monitor = self.monitor
            airborne = sorted(monitor.airborne & set(self.drones)) if monitor is not None else []
            self.log_all("stopping", signal=signal.Signals(signum).name, airborne=airborne)
            if (monitor is None or not monitor.stop_here(STOPPED)) and main_task is not None:
                main_task.cancel()  # nothing of ours flying: end now (a held drone lands on the way out)

        self.stop.on_request = on_stop

    @property
    def held(self) -> dict[int, Flight]:
        """Hosted drones hovering in the air between rounds; they continue with the next round's plans."""
        return self.hangar.held if self.hangar is not None else {}

    async def _rounds_and_home(self) -> None:
        try:
            while await self._round():
                pass
            await _cancel(self.between)
            await self._bring_home()
            if self.fly:
                from swarmsense.mission.swarm.monitor import GRACE_S

                await asyncio.sleep(GRACE_S)  # let this agent's last events arrive before its token goes
            self._final_code()
        except RoundFailed as exc:
            await _cancel(self.between)
            flown = self.outcome.flights
            report = self.bus.report if self.bus else None
            self.outcome = AgentOutcome(EXIT_ROUND_FAILED, str(exc), report, flights=flown)
            await self._bring_home()
        except asyncio.CancelledError:
            self.log_all("failed", run=self.run_id, reason=self._terminated())
            await _cancel(self.between)
            for flight in self.held.values():
                flight.land_now(STOPPED)  # a drone held in the air lands where it is
            await self._bring_home()
            raise

    def _stopped(self) -> bool:
        return self.stop is not None and self.stop.signum is not None

    def _final_code(self) -> None:
        outcome = self.outcome
        failed = [d for d, fs in outcome.flights.items() if any(f.status == "failed" for f in fs)]
        if self.stop is not None and self.stop.signum is not None:
            outcome.code, outcome.message = 128 + self.stop.signum, f"{STOPPED}: every drone of this process is down"
            self.log_all("stopped", signal=signal.Signals(self.stop.signum).name)
        elif failed:
            outcome.code = EXIT_FLIGHT_FAILED
            outcome.message = "; ".join(
                f"drone {d}: {next(f.error for f in outcome.flights[d] if f.status == 'failed')}" for d in failed
            )

    # ------------------------------------------------------------------ one round
    async def _round(self) -> bool:
        """Plan (EPOS among the members), then fly; True if another round follows."""
        if self._stopped():
            return False  # (a stop that let the agent go on, to land a trip of the last round)
        run = self.run_id
        self.progress.update(run=run, iteration=-1, members=self.members)
        self.progress.pop("global_cost", None)
        self.log_all("round", run=run, members=self.members, reason=self.reason, target=list(map(float, self.target)))
        if run != self.first_run:
            await self._replan_inputs()
        for d in self.drones:
            write_plans_json(agent_dir(self.out, d) / f"plans-run{run}.json", self.plans[d])
        agents = await self._plan()
        if agents is None:
            return True  # a member was lost while planning: the survivors start the next round
        if self.hangar is None or self.monitor is None:
            return False  # planning only
        if self._stopped():
            # Stopped while this round planned (a trip of ours not ended kept the agent going: one
            # skipped for re-planning counts): its trips must not begin. Chaos seed 4058: round 3
            # planned after the stop and its drone took off 22 s after it.
            return False
        chosen = {a.agent: self.plans[a.agent][a.selected] for a in agents}
        if self.mission.mission.slot_count > 1:
            return await self._fly_slots(run, chosen)
        flights = await self.hangar.fly(run, chosen, self.monitor.trip_order(self.members))
        if self.held:  # telemetry of the drones hovering in the air goes on until the next round plans
            self.between = asyncio.create_task(self._planning_telemetry(sorted(self.held)))
        for d, flight in flights.items():
            self.outcome.flights.setdefault(d, []).append(flight)
            end = flight.battery_end if flight.battery_end is not None else flight.battery_start
            if end is not None and end >= 0:
                self.battery_left[d] = end
            if flight.energy_measured_j is not None and flight.energy_planned_j >= OVERRUN_MIN_J:
                self.overrun[d] = max(1.0, flight.energy_measured_j / flight.energy_planned_j)
        if self.stop is not None and self.stop.signum is not None:
            return False  # ours are down: the others' agents were told, or fly on without us
        return await self._next_round()

    async def _fly_slots(self, run: int, chosen: dict[int, Plan]) -> bool:
        """A mission over slots: its sorties slot after slot, from the round's first slot; True if
        a trigger re-plans the slots left (``slot_replan``), among whom ``_next_slots`` says."""
        from swarmsense.mission.model.sorties import SortiePlan
        from swarmsense.mission.swarm.slot_flights import fly_slots

        assert self.hangar is not None and self.monitor is not None
        plans = {d: plan for d, plan in chosen.items() if isinstance(plan, SortiePlan)}
        if self.slots_origin is None:
            self.slots_origin = self.drone_clock.now()
        order = self.monitor.trip_order(self.members)
        flown = await fly_slots(self.hangar, run, plans, order, self.slots_origin, self.next_slot)
        for d, results in flown.flights.items():
            self.outcome.flights.setdefault(d, []).extend(results)
        if flown.ended is None:
            return False
        slot, reason = flown.ended
        if await self._next_slots(slot, reason):
            return True
        for writer in self.writers.values():
            writer.write("slots-ended", run=run, slot=slot, reason=reason)
        return False

    async def _next_slots(self, slot: int, reason: str) -> bool:
        """After ``slot``'s sorties ended on a trigger: whether the swarm re-plans the slots left (as
        ``_next_round`` decides for one slot); the round plans from slot ``slot + 1``."""
        from swarmsense.mission.swarm.slot_replan import remaining_rows

        execution, monitor, mission = self.mission.execution, self.monitor, self.mission
        assert monitor is not None
        self._log_cascades()
        first = slot + 1
        if (reason != monitor.trigger or monitor.land_all or self._stopped() or not execution.replan
                or self.rounds_left <= 0 or first >= mission.mission.slot_count):  # fmt: skip
            return False
        rows = remaining_rows(mission, first, monitor.requirements)
        target = np.asarray([s for row in rows for s in row], dtype=np.float64)
        if not await self._replan_among(reason, target, slot=first):
            return False
        self.next_slot = first
        return True

    async def _replan_inputs(self) -> None:
        """Fewer drones: each hovers longer per cell so that the swarm keeps its sensing capacity;
        plans cover only the cells still to sense, within the battery left."""
        mission, run, seed, target = self.mission, self.run_id, self.seed, self.target
        if mission.mission.slot_count > 1:
            self._replan_slots()
            return
        hover = mission.plans.hover_seconds * len(mission.fleet.ids) / len(self.members)
        for d in self.drones:
            held = self.held.get(d)
            if held is not None:
                # Hovering in the air: it plans from its cell, with the battery it has now,
                # less the hover while this round plans (as long as the last one, plus 1 s).
                now = held.drone.latest()
                self.battery_left[d] = now.battery if now is not None else self.battery_left[d]
                usable = _budget(mission, self.battery_left[d], (self.planning_s + 1.0) * self.time_factor,
                                 self.overrun.get(d, 1.0))  # fmt: skip
                # Off the event loop: drawing plans for a nearly spent battery takes ~0.4 s
                # (most draws rejected), and the keeper must keep this drone in the air.
                # (Drones on the ground plan on the loop, as before: nothing to keep up.)
                left = Leftover(list(target), usable, held.cell)
                self.plans[d] = await asyncio.to_thread(replan_plans, mission, d, seed + run, hover, left)
            elif d in self.battery_left:
                usable = _budget(mission, self.battery_left[d], 0.0, self.overrun.get(d, 1.0))
                self.plans[d] = replan_plans(mission, d, seed + run, hover, Leftover(list(target), usable))
            else:
                self.plans[d] = draw_plans(mission, d, seed + run, hover)
            write_plans_json(agent_dir(self.out, d) / "plans.json", self.plans[d])
        self.hosted = {d: epos_inputs(self.plans[d]) for d in self.drones}

    def _replan_slots(self) -> None:
        """Plans over the slots left for each hosted drone, from where it stands (``slot_replan``):
        from ``next_slot`` (0: the first round lost a member while planning), for what ``target``
        still asks, among the members. A drone on a station that no plan fits cannot leave it for
        the slot its place there ends: the round is not run (``RoundFailed``), and every drone
        stays where it stands."""
        from swarmsense.mission.model.sorties import SlotStart, replan_sortie_plans
        from swarmsense.mission.swarm.slot_replan import battery_read, slot_start

        mission, monitor, first = self.mission, self.monitor, self.next_slot
        rows = tuple(map(tuple, self.target.reshape(mission.mission.slot_count, mission.map.cells).tolist()))
        blocked = monitor.blocked(self.members) if monitor is not None else ()
        boundary = SlotStart(first, 0.0, None, rows, tuple(self.members), blocked)
        standing = monitor.on_station if monitor is not None else {}
        left_s = 0.0
        if self.slots_origin is not None:
            left_s = max(0.0, self.slots_origin + first * float(mission.mission.slot_s or 0.0) - self.drone_clock.now())
        for d in self.drones:
            percent = battery_read(self.outcome.flights.get(d, []))
            start = slot_start(mission, boundary, standing.get(d), percent, left_s)
            plans = replan_sortie_plans(mission, d, self.seed + self.run_id, start)
            if not plans:
                raise RoundFailed(
                    f"run {self.run_id}: drone {d} on station {start.station} has no sortie that fits its battery"
                )
            self.plans[d] = list(plans)
            write_plans_json(agent_dir(self.out, d) / "plans.json", self.plans[d])
        self.hosted = {d: epos_inputs(self.plans[d]) for d in self.drones}

    async def _plan(self) -> list[Chooser] | None:
        """The round's choice over the mesh; None if a member was lost and the survivors plan again."""
        run, first = self.run_id, self.first_run
        config = self.round_config
        join_timeout = config.join_timeout if run == first else min(config.join_timeout, 15.0)
        this_round = replace(config, run=run, join_timeout=join_timeout)
        target = np.asarray(self.target, dtype=np.float64)
        params = round_params(self.params, run != first)
        self.root = max(self.members)
        hooks = BusHooks(self._on_iteration, self._on_joined)
        agents: list[Chooser]
        steppers: list[CohdaStepper] = []
        if self.protocol == "cohda":  # (the graph is seeded by the plans' seed, as ``plan --method cohda``'s)
            from swarmsense.agents.cohda import cohda_steppers
            from swarmsense.agents.cohda_bus import CohdaBus

            steppers = cohda_steppers(self.members, self.hosted, target, self.seed)
            self.cost = make_global_cost(params.global_cost, target, params.scaling, params.java_compat)
            self.bus, agents = CohdaBus(self.mesh, self.keys, steppers, self.members, this_round, hooks), [*steppers]
        else:
            epos, self.cost = build_hosted_agents(self.members, self.hosted, params, target)
            self.bus, agents = MeshBus(self.mesh, self.keys, epos, self.members, this_round, hooks), [*epos]
        bus = self.bus
        await _cancel(self.between)
        planning = asyncio.create_task(self._planning_telemetry(self.drones))
        planning_began = asyncio.get_running_loop().time()
        try:
            report = await bus.run()
        except RoundFailed as exc:
            self.log_all("failed", run=run, reason=str(exc), **_report_fields(bus.report))
            await self._survivors_plan_again(exc)
            return None
        finally:
            self.planning_s = asyncio.get_running_loop().time() - planning_began
            await _cancel(planning)
        self._planning_sample(self.drones, "waiting")
        if steppers:
            self._cohda_records(steppers, params)
        self._publish_selections(agents)
        self.outcome.report = report
        self.log_all("done", run=run, **_report_fields(report))
        for feed in self.feeds.values():  # the round's records out now, not at the next second's batch:
            feed.flush()  # an agent frozen 6 ms after its round had sent none of them (chaos seed 5069)
        return agents

    def _cohda_records(self, steppers: list[CohdaStepper], params: EposParams) -> None:
        """COHDA's choice as one iteration (t = 0), as ``plan --method cohda`` logs it: each agent's
        plan and local cost, and at the root the swarm's response (every plan, as COHDA's messages
        carried them, summed in member order: the in-process run's sum). A root whose knowledge
        is not its best selection (COHDA cut off at its step bound) writes no response: the run
        folder then sums the members' own plans and says so."""
        assert self.cost is not None
        for stepper in steppers:
            scores = local_costs(params.local_cost, self.hosted[stepper.agent][1])
            fields: dict[str, Any] = {"run": self.run_id, "t": 0, "selected": stepper.selected,
                                      "local_cost": float(scores[stepper.selected]), "steps": stepper.step}  # fmt: skip
            known, best = stepper.cohda.known, dict(stepper.cohda.best.selection if stepper.cohda.best else ())
            if stepper.agent == self.root and all(m in known and known[m].plan == best.get(m) for m in self.members):
                response = np.zeros(self.target.size)
                for member in self.members:
                    response = response + known[member].hover
                fields["global_response"] = response.tolist()
                fields["global_cost"] = self.progress["global_cost"] = self.cost.single(response)
            self.progress["iteration"] = 0
            self.writers[stepper.agent].write("iteration", **fields)

    async def _survivors_plan_again(self, exc: RoundFailed) -> None:
        """A member was lost while planning: the survivors start the next round among themselves
        (or ``exc`` goes on: no re-planning, no rounds left, or a silence rather than a loss)."""
        if not self.mission.execution.replan or self.rounds_left <= 0:
            raise exc
        self.rounds_left -= 1
        live = await live_members(self.mesh, self.keys, self.mesh_config.lease_ms / 1000.0 + 0.5)
        survivors = sorted((live & set(self.mission.fleet.ids)) | set(self.drones))
        if set(survivors) == set(self.members):
            raise exc  # nobody left: a silence, not a loss; re-planning the same round would not help
        self.members, self.run_id, self.reason = survivors, self.run_id + 1, str(exc)

    async def _next_round(self) -> bool:
        """After the flights: whether the swarm re-plans (a drone failed, landed at its reserve, an
        agent left, or the operator asked), and among whom."""
        execution, monitor = self.mission.execution, self.monitor
        assert monitor is not None  # (after a flight)
        await monitor.wait_round_over(execution.wait_timeout_s, self.drone_clock)
        self._log_cascades()
        if monitor.land_all or monitor.trigger is None or not execution.replan or self.rounds_left <= 0:
            return False
        target = monitor.remaining(monitor.requirements or self.mission.requirements())
        return await self._replan_among(monitor.trigger, target)

    def _log_cascades(self) -> None:
        monitor = self.monitor
        assert monitor is not None
        for cascade in monitor.cascades[self._cascades_logged :]:
            self.log_all("cascade", **cascade, note=CASCADE_NOTE)
        self._cascades_logged = len(monitor.cascades)

    async def _replan_among(self, reason: str, target: np.ndarray, **logged: Any) -> bool:
        """A re-planning round follows, for ``target``: among the live members whose drones can
        fly again (logged as ``replan``); False if nothing is left to sense or none of this
        process's drones can help."""
        monitor = self.monitor
        assert monitor is not None
        self.rounds_left -= 1
        self.reason, self.target = reason, target
        settle_s = monitor.settle_s(self.mesh_config.lease_ms / 1000.0)
        usable = monitor.usable(await live_members(self.mesh, self.keys, settle_s))
        remaining = float(target.sum())
        self.log_all("replan", run=self.run_id, reason=reason, usable=usable, remaining_s=remaining,
                     settle_s=settle_s, **logged)  # fmt: skip
        if not usable or remaining < 1e-6 or not set(self.drones) & set(usable):
            return False  # nothing left to sense, or none of this process's drones can help
        self.drones = [d for d in self.drones if d in usable]
        self.members, self.run_id = usable, self.run_id + 1
        return True

    # ------------------------------------------------------------------ what goes out
    async def _bring_home(self) -> None:
        """The drones still holding in the air when the mission ends for this process fly home and land."""
        if self.held and self.hangar is not None:
            landed = await self.hangar.bring_home(self.run_id)
            for d, result in landed.items():
                self.outcome.flights.setdefault(d, []).append(result)

    def _publish_selections(self, agents: list[Chooser]) -> None:
        mission, run = self.mission, self.run_id
        for agent in agents:
            chosen = self.plans[agent.agent][agent.selected]
            selection = {
                "mission": mission.mission.id,
                "run": run,
                "members": self.members,
                "drone": agent.agent,
                "plan_index": agent.selected,
                "plan": plan_to_json(chosen),
            }
            (agent_dir(self.out, agent.agent) / "selection.json").write_text(
                json.dumps(selection, indent=2) + "\n", encoding="utf-8"
            )
            body = pack(mission.mission.id, run, agent.iteration, agent.agent, selection)
            self.mesh.put(self.keys.plan(agent.agent), body)
            self.outcome.selections[agent.agent] = agent.selected

    async def _planning_telemetry(self, drones: list[int]) -> None:
        """While EPOS runs: each hosted drone's telemetry says "planning" and how far the round is
        (a drone holding in the air: its flight's state, "holding", with the round's progress)."""
        while True:
            self._planning_sample(drones, "planning")
            await asyncio.sleep(1.0 / self.mission.execution.telemetry_hz)

    def _planning_sample(self, drones: list[int], state: str) -> None:
        run = self.progress["run"]
        for drone in drones:
            flight = self.held.get(drone)
            if flight is not None:
                body = {**flight.snapshot(), "epos": dict(self.progress)}
            else:
                body = {"state": state, "epos": dict(self.progress), "map": self.mission.map_summary()}
            send_telemetry(Outlet(self.mesh, self.keys, self.writers[drone]), run, drone, body)


OVERRUN_MIN_J = 1500.0
"""A flight's measured over planned energy counts only past this much planned (ten of the battery's
whole percents: a reading's rounding is then a tenth of it at most)."""


def _budget(mission: Mission, battery_percent: int, hover_s: float, overrun: float = 1.0) -> float:
    """The plan energy a re-planned drone may spend: its battery above the reserve, less ``hover_s``
    of hovering, divided by ``overrun``: what its last flight measured over what it planned.

    A plan's energy is the power model's for its route and hovers; a flight also takes off, lands,
    localises at each cell, corrects, waits for the airspace, and its battery reads in whole
    percents. In the Tello-like world a flight measured about 1.3 times its plan, and a drone
    re-planned on its battery left alone landed at its reserve before its last cell, every round.
    """
    capacity = mission.drone.battery_energy_j
    usable = (battery_percent - mission.execution.battery_reserve_percent) / 100 * capacity
    return max(0.0, usable - power_model(mission.drone).hover_w * hover_s) / max(1.0, overrun)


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
        "away_s": round(report.away_s, 3),
        "resent": report.resent,
        "unheard": report.unheard,
    }


def run_agents_blocking(
    mission: Mission, drones: list[int], mesh_config: MeshConfig, out: Path, options: AgentOptions
) -> AgentOutcome:
    """``run_agents`` under ``asyncio.run``, with SIGINT and SIGTERM turned into a ``Stop``.

    A native crash prints every thread's Python stack to stderr (the agent's log): an agent here
    died of SIGSEGV mid-flight at x1 (exit -11 in ``logs/exits.json``) and left an empty log."""
    with contextlib.suppress(ValueError, OSError):  # (a stderr without a file: the CLI run in-process by a test)
        faulthandler.enable()
    stop = Stop()

    async def main() -> AgentOutcome:
        task = asyncio.current_task()
        assert task is not None

        def cancel(signum: int) -> None:  # before anything flies (``run_agents`` takes over)
            task.cancel()

        stop.on_request = cancel
        handle_stop_signals(stop, "agent")
        return await run_agents(mission, drones, mesh_config, out, options, stop)

    try:
        return asyncio.run(main())
    except asyncio.CancelledError:
        code = 128 + (stop.signum or signal.SIGTERM)
        return AgentOutcome(code, "terminated", clean_close=True)
