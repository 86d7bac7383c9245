"""``swarmsense launch``: the whole mission on one machine, one agent process per drone.

The launcher starts the agent processes (``swarmsense agent``) and the emulated fleet, joins the
mesh itself as an observer (membership, the root's feedback for progress, the ``done`` tokens
for the end of the round), and when every process has exited has the run folder of
``swarmsense plan`` assembled from what the agents wrote (``results.assemble``): the same
``plans/``, ``epos/`` and ``results.json``, plus how the mesh did.

Nothing waits unboundedly: when one process fails, the others get ``grace_s`` to notice and
exit by themselves (they do, within the lease or a step timeout) before the rest are
killed; and the whole launch has a deadline derived from the round's timeouts.
"""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import resource
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from swarmsense.agents.mesh_bus import RoundConfig
from swarmsense.drivers.clock import ClockError, SharedClock
from swarmsense.mission.model.mission_file import Mission
from swarmsense.mission.results.assemble import IncompleteRun, Overrides, assemble
from swarmsense.mission.results.records import RecordWriter
from swarmsense.mission.swarm import pace
from swarmsense.mission.swarm.children import child_options
from swarmsense.mission.swarm.stopping import Stop, handle_stop_signals
from swarmsense.transport.bridge import Inbox, Mesh
from swarmsense.transport.config import MeshConfig
from swarmsense.transport.envelope import EnvelopeError, decode
from swarmsense.transport.folder_receipts import Receipts
from swarmsense.transport.keys import KeySpace
from swarmsense.transport.membership import Membership

LOOPBACK_ANY_PORT = "tcp/127.0.0.1:0"
ADDRESSES = "addresses.json"
"""The run folder's addresses file: where each emulated drone was (``model.addresses``)."""


AGENT_FAULTS = {"kill-agent": signal.SIGKILL, "freeze-agent": signal.SIGSTOP}
EMULATOR_FAULTS = {
    "drone-silent": "--silent-trip",
    "battery-sag": "--drain",
    "lose-reply": "--drop-reply",
    "video-loss": "--video-loss",
}


@dataclass(frozen=True)
class Injection:
    """One ``--inject`` fault: ``kind:drone:arg`` (see ``parse_injections``)."""

    kind: str
    drone: int
    arg: str


def parse_injections(specs: list[str], fleet: list[int]) -> list[Injection]:
    """``kill-agent:K:planning|flying``, ``freeze-agent:K:planning|flying``, ``drone-silent:K:SECONDS``,
    ``battery-sag:K:FACTOR``, ``lose-reply:K:N``, ``video-loss:K:SECONDS`` -> injections; ``ValueError``
    names a bad one."""
    injections = []
    for spec in specs:
        parts = spec.split(":")
        if len(parts) != 3 or parts[0] not in {**AGENT_FAULTS, **EMULATOR_FAULTS}:
            raise ValueError(
                f"--inject {spec!r}: expected kill-agent:K:planning|flying, freeze-agent:K:planning|flying, "
                "drone-silent:K:SECONDS, battery-sag:K:FACTOR, lose-reply:K:N or video-loss:K:SECONDS"
            )
        kind, drone, arg = parts
        if not drone.isdigit() or int(drone) not in fleet:
            raise ValueError(f"--inject {spec!r}: drone {drone} is not in the fleet")
        if kind in AGENT_FAULTS and arg not in ("planning", "flying"):
            raise ValueError(f"--inject {spec!r}: the phase must be planning or flying")
        if kind not in AGENT_FAULTS:
            try:
                float(arg)
            except ValueError:
                raise ValueError(f"--inject {spec!r}: {arg!r} is not a number") from None
        injections.append(Injection(kind, int(drone), arg))
    return injections


def emulator_flags(injections: list[Injection]) -> list[str]:
    flags = []
    for inj in injections:
        if inj.kind in EMULATOR_FAULTS:
            flags += [EMULATOR_FAULTS[inj.kind], f"{inj.drone}:{inj.arg}"]
    return flags


class LaunchFailed(RuntimeError):
    """The round did not complete; ``str()`` is the explanation for the user (several lines)."""


class LaunchStopped(RuntimeError):
    """The operator stopped the launch (SIGINT, SIGTERM): every agent landed its drones and ended.

    ``document`` is the run folder's ``results.json`` if the planning had completed (what flew),
    else None; ``str()`` says what happened, for the user.
    """

    def __init__(self, signum: int, document: dict[str, Any] | None, message: str) -> None:
        super().__init__(message)
        self.signum = signum
        self.document = document


STOP_GRACE_S = 20.0
"""Real seconds the agents get, after the operator's stop, to land their drones and end (plus
the longest landing on the drones' clock, ``STOP_LANDING_S``); then they are killed."""
AGENT_END_S = 6.0
"""Real seconds an agent gets, once its SIGTERM came at the end of the launch, before it is killed:
more than its own end after its outcome (the mesh's close, 2 s at most, and the interpreter's). At
2 s a CI run beside a CPU hog killed agents that had logged their outcome (exit -9)."""
STOP_LANDING_S = 30.0
"""Drone seconds a stopped drone takes at most to come down (the Tello's 15 s silence landing included)."""


PROCESSES_PER_CORE = 5
"""Agent processes ``launch`` runs per CPU core by default. Measured on 2 cores: 10 processes
(one per drone of the paper's fleet) plan at 5-7 ms per iteration; 30 at 25 ms; 60 lose living
members when their links' leases run out under the start-up load (``bench/scale.py``)."""


def usable_cores() -> int:
    """The CPU cores this process may run on (its affinity, which a container or ``taskset`` narrows)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def auto_agents_per_process(drones: int, cores: int | None = None) -> int:
    """Agents per process when ``--agents-per-process`` is not given: one per drone up to
    ``PROCESSES_PER_CORE`` processes per core, then as few per process as keep within that.

    One process per drone is the deployment model on devices; on one machine, beyond a few
    processes per core, Python start-up, Zenoh's threads and the links between every pair of
    peers (n x (n-1) / 2 of them) cost more than they show. Groups are consecutive ids: a
    parent's children in the EPOS tree mostly have ids next to its own, so most tree edges
    stay inside a process.
    """
    limit = PROCESSES_PER_CORE * (cores if cores is not None else usable_cores())
    return max(1, -(-drones // limit))


@dataclass
class LaunchOptions:
    mission_path: Path
    out: Path
    agents_per_process: int = 1
    """Drones per agent process (``auto_agents_per_process`` when the user gives none)."""
    mode: str = "peer"
    connect: tuple[str, ...] = ()
    listen: tuple[str, ...] = ()
    round: RoundConfig = field(default_factory=RoundConfig)
    seed: int | None = None
    grace_s: float = 10.0
    settings: dict[str, Any] = field(default_factory=dict)
    config_file: Path | None = None
    mesh: MeshConfig = field(default_factory=MeshConfig)
    """Scouting and lease for every session (the launcher's and the agents')."""
    plan_only: bool = True
    speed: float = 1.0
    """Time factor of an emulated fleet (the emulator's and the agents' clocks)."""
    beta: float | None = None
    method: str = "epos"
    """The choice method the agents run over the mesh, of the EPOS family (``cli.common.mesh_method``)."""

    def overrides(self) -> Overrides:
        """What the command line changed from the mission file, for the results."""
        return Overrides(self.beta, self.seed, self.method)

    emulator_args: list[str] = field(default_factory=list)
    """Extra ``swarmsense emulate`` flags (fault injection in tests)."""
    inject: list[Injection] = field(default_factory=list)
    """Faults to inject (``--inject``): agent faults by the launcher, drone faults by the emulator."""
    record: Path | None = None
    """Where ``run_launch`` records what the mesh carried about the drones (``watch --record``'s
    formats: MCAP for ``.mcap``): telemetry, events, pictures, plans, operator commands, membership."""
    web: Any = None
    """Where the live view is served to browsers while the mission runs (``run_launch``): a
    ``mission.live.web.WebAddress``, which the command line makes and serves (``live`` is a layer
    above this one, so only the command line names the type)."""
    shared_clock: bool = True
    """An emulated fleet's drone time is one clock (``drivers.clock``) that a stalled process
    holds: the factor asked is a target. False: each process keeps real time x the factor."""

    @property
    def clock_file(self) -> Path:
        return self.out / "logs" / "clock"

    @property
    def addresses_file(self) -> Path:
        """Where the emulated fleet says its drones are (``emulate --addresses``), in the run folder."""
        return self.out / ADDRESSES

    def clock_flag(self, number: int | None) -> list[str]:
        """``--clock FILE:N``: the emulator's (N: the agent processes) or agent process N's; [] for none."""
        if not self.shared_clock or self.plan_only or number is None:
            return []
        return ["--clock", f"{self.clock_file.resolve()}:{number}"]


class Recording(Protocol):
    """What ``launch`` records into (``live.watch``'s recorders; passed in, ``swarm`` imports no ``live``)."""

    def add(self, key: str, value: bytes | bool) -> None: ...
    def tick(self) -> None: ...


@dataclass
class Progress:
    """What the observer saw, for the progress bars."""

    joined: int = 0
    iteration: int = -1
    done: int = 0
    landed: set[int] = field(default_factory=set)
    """Drones whose trip ended (landed or failed)."""
    endpoint: str = ""
    """Where a ``swarmsense watch`` can connect to follow the mission."""
    time_factor: float | None = None
    """The factor the emulated fleet's clock achieved over the last second (None: no shared clock)."""


def flies(mission: Mission, options: LaunchOptions) -> bool:
    """Whether the launch flies the drones (not ``--plan-only``, and a fleet with a driver)."""
    return not options.plan_only and mission.fleet.driver != "none"


def process_groups(members: list[int], per_process: int) -> list[list[int]]:
    """Drones per process: consecutive ids, ``per_process`` at a time."""
    if per_process < 1:
        raise ValueError("--agents-per-process must be at least 1")
    return [members[i : i + per_process] for i in range(0, len(members), per_process)]


def agent_command(
    options: LaunchOptions, drones: list[int], connect: tuple[str, ...], slot: int | None = None
) -> list[str]:
    command = [sys.executable, "-m", "swarmsense", "agent", str(options.mission_path.resolve())]
    for drone in drones:
        command += ["--drone", str(drone)]
    command += ["--mode", options.mode, "--out", str((options.out / "agents").resolve())]
    for endpoint in connect:
        command += ["--connect", endpoint]
    if options.mode == "peer":
        command += ["--listen", LOOPBACK_ANY_PORT]
    if options.config_file is not None:
        command += ["--config", str(options.config_file.resolve())]
    if options.mesh.multicast_scouting:
        command.append("--multicast")
    command += ["--lease", str(options.mesh.lease_ms)]
    r = options.round
    command += [
        "--run",
        str(r.run),
        "--join-timeout",
        str(r.join_timeout),
        "--step-timeout",
        str(r.step_timeout),
        "--finish-timeout",
        str(r.finish_timeout),
    ]
    if options.seed is not None:
        command += ["--seed", str(options.seed)]
    if options.plan_only:
        command.append("--plan-only")
    else:
        command += ["--speed", str(options.speed)]
        command += options.clock_flag(slot)
        if options.addresses_file.is_file():
            command += ["--addresses", str(options.addresses_file.resolve())]
    if options.beta is not None:
        command += ["--beta", str(options.beta)]
    return [*command, "--method", options.method]


async def start_emulator(
    mission_path: Path, options: LaunchOptions, logs: Path, processes: int | None = None
) -> asyncio.subprocess.Process:
    """``swarmsense emulate`` for the fleet; returns once every emulated drone is bound.

    ``processes``: the agent processes that will follow the fleet's shared clock (None: no shared clock)."""
    command = [sys.executable, "-m", "swarmsense", "emulate", str(mission_path.resolve())]
    command += ["--speed", str(options.speed), "--log", str((options.out / "emulator.json").resolve())]
    command += ["--addresses", str(options.addresses_file.resolve())]
    command += options.emulator_args + emulator_flags(options.inject) + options.clock_flag(processes)
    with (logs / "emulator.log").open("wb") as sink:
        proc = await asyncio.create_subprocess_exec(
            *command, stdin=asyncio.subprocess.DEVNULL, stdout=asyncio.subprocess.PIPE, stderr=sink, **child_options()
        )
    assert proc.stdout is not None
    try:
        line = await asyncio.wait_for(proc.stdout.readline(), 30.0)
    except TimeoutError:
        line = b""
    if not line.startswith(b"emulating"):
        await _stop([proc])
        raise LaunchFailed(f"the emulator did not start: {_last_line(logs / 'emulator.log')}")
    return proc


async def launch(
    mission: Mission,
    options: LaunchOptions,
    on_progress: Callable[[Progress], None] | None = None,
    on_sample: Callable[[str, object], None] | None = None,
    recorder: Recording | None = None,
    stop: Stop | None = None,
) -> dict[str, Any]:
    """Run the mission with local agent processes; returns the ``results.json`` document.

    Raises ``LaunchFailed`` if the round failed. Flight failures do not raise: the run
    folder is written with the failed drones marked, and ``document["failed_drones"]`` lists them.
    ``on_sample(key, value)`` sees every telemetry and event sample, cell picture and membership
    change (a live view); ``recorder`` gets those and the plans and operator commands too.
    """
    # SIGINT and SIGTERM stop the mission: the agents are told (SIGTERM), land their drones where
    # they are and end; then the emulator stops and the run folder is written from their records.
    # ``stop`` (the caller's, to see a stop that comes after the mission, while it writes its report).
    stop = stop if stop is not None else Stop()
    stop_handlers = handle_stop_signals(stop, "launch")
    try:
        return await _launch(mission, options, stop, Watchers(on_progress, on_sample, recorder))
    finally:
        stop_handlers()


async def _launch(mission: Mission, options: LaunchOptions, stop: Stop, watchers: Watchers) -> dict[str, Any]:
    run = options.round.run
    flying = flies(mission, options)
    observer_config = MeshConfig(
        mode="client" if options.mode == "client" else "peer",
        listen=options.listen or ((LOOPBACK_ANY_PORT,) if options.mode == "peer" and not options.connect else ()),
        connect=options.connect,
        admin_space=True,
        config_file=options.config_file,
        settings=options.settings,
        multicast_scouting=options.mesh.multicast_scouting,
        lease_ms=options.mesh.lease_ms,
    )
    options.out.mkdir(parents=True, exist_ok=True)
    logs = options.out / "logs"
    logs.mkdir(exist_ok=True)
    options.addresses_file.unlink(missing_ok=True)  # (an earlier run's: never read as this fleet's)
    emulator = None
    began, cpu_before = time.monotonic(), _children_cpu_s()
    if flying and mission.fleet.driver == "emulator":
        followers = len(process_groups(mission.fleet.ids, options.agents_per_process))
        emulator = await start_emulator(options.mission_path, options, logs, followers)
    try:
        async with await Mesh.open(observer_config) as mesh:
            result = await LaunchObserver(mission, options, mesh, stop, watchers).observe()
    finally:
        if emulator is not None:  # (it waits for a drone still in the air to come down: bounded)
            await _stop([emulator], grace_s=5.0 + STOP_LANDING_S / options.speed)
    processes, epos_seconds, injected = result
    _write_exits(logs / EXITS_LOG, processes, injected)
    if stop.signum is not None:
        return _stopped(mission, options, processes, epos_seconds, flying, stop.signum)
    failures = [
        (drones, proc.returncode, err)
        for drones, proc, err in processes
        if proc.returncode not in (0, 4) and proc.pid not in injected
    ]
    if failures:
        lines = [f"run {run} failed ({len(failures)} of {len(processes)} agent processes did not complete):"]
        for drones, code, err in failures:
            lines.append(f"  drones {drones}: exit {code}: {_last_line(err)}")
        raise LaunchFailed("\n".join(lines))
    layout = {"processes": len(processes), "agents_per_process": options.agents_per_process, "mode": options.mode}
    try:
        document = assemble(mission, options.out, epos_seconds, layout, options.overrides(), flying)
    except IncompleteRun as exc:
        raise LaunchFailed(str(exc)) from None
    if emulator is not None and options.shared_clock:
        achieved = (document.get("time_factor") or {}).get("achieved_median")
        measured = pace.measure(_children_cpu_s() - cpu_before, time.monotonic() - began, len(mission.fleet.ids),
                                options.speed, achieved)  # fmt: skip
        if measured is not None:
            pace.save(measured)  # (for the next launch's warning: ``pace``)
    return document


EXITS_LOG = "exits.json"
"""In the run's ``logs/``: each agent process's drones and exit code (None: still running, then
killed), and whether a fault injection killed or froze it. What the chaos judge holds each agent's
``outcome`` record to."""


def _write_exits(path: Path, processes: list, injected: set[int]) -> None:
    rows = [{"drones": list(drones), "exit": proc.returncode, "injected": proc.pid in injected}
            for drones, proc, _ in processes]  # fmt: skip
    path.write_text(json.dumps(rows) + "\n", encoding="utf-8")


def _children_cpu_s() -> float:
    """CPU seconds of this process's ended children (the emulator and the agent processes)."""
    usage = resource.getrusage(resource.RUSAGE_CHILDREN)
    return usage.ru_utime + usage.ru_stime


def _stopped(mission, options, processes, epos_seconds, flying, signum: int) -> dict[str, Any]:
    """After the operator's stop: the run folder of what was planned and flown, then ``LaunchStopped``."""
    name = signal.Signals(signum).name
    killed = [drones for drones, proc, _ in processes if proc.returncode in (-signal.SIGKILL, None)]
    layout = {"processes": len(processes), "agents_per_process": options.agents_per_process, "mode": options.mode}
    try:
        document = assemble(mission, options.out, epos_seconds, layout, options.overrides(), flying)
    except IncompleteRun:
        document = None  # stopped while planning: the agents' records are all there is
    line = f"stopped by {name}: every agent landed its drones and ended"
    if killed:
        line = f"stopped by {name}: agents of drones {killed} did not end in time and were killed"
    if document is not None:
        document["stopped"] = {"signal": name, "killed": killed}
        (options.out / "results.json").write_text(json.dumps(document, indent=2) + "\n", encoding="utf-8")
    raise LaunchStopped(signum, document, line)


@dataclass
class Watchers:
    """Who else sees the launch: a progress line, a live view (every sample), a recorder."""

    on_progress: Callable[[Progress], None] | None = None
    on_sample: Callable[[str, object], None] | None = None
    recorder: Recording | None = None


AgentProcesses = list[tuple[list[int], asyncio.subprocess.Process, Path]]
"""Each agent process: its drones, the process, its log."""


class LaunchObserver:
    """Starts the agents, follows the round (and the flights) on the mesh, stops them when it ends.

    It ends when every agent process has ended, on the first failure past ``options.grace_s``, at
    the deadline derived from the round's timeouts, or after an operator's stop (forwarded to the
    agents, who land their drones) once the stop grace has run out.
    """

    def __init__(self, mission: Mission, options: LaunchOptions, mesh: Mesh, stop: Stop, watchers: Watchers) -> None:
        self.mission, self.options, self.mesh, self.stop, self.watchers = mission, options, mesh, stop, watchers
        self.keys = keys = KeySpace(mission.mission.id)
        self.run = run = options.round.run
        self.flying = flies(mission, options)
        self.alive = Membership.of(mission.fleet.ids)
        self.done = Membership.of(mission.fleet.ids)
        self.agent_faults = [i for i in options.inject if i.kind in AGENT_FAULTS]
        self.injected: set[int] = set()
        """pids of the processes hit by an agent fault"""
        self.processes: AgentProcesses = []
        self.progress = Progress()
        self.done_prefix, self.alive_prefix = keys.done_all(run)[:-1], keys.alive_all[:-1]
        self.down_key = keys.down(run, max(mission.fleet.ids))
        self.first_failure: float | None = None
        self.forwarded_at: float | None = None
        """When the operator's stop was passed on to the agents."""
        self.all_done_at: float | None = None
        self._deadline_at = 0.0
        """The deadline as first set (``observe`` lengthens it by the fleet clock's lag)."""
        self.last_event_at = time.monotonic()
        """When the last flight event came: a flying fleet's deadline counts from its last progress."""
        self.receipts = Receipts(keys)
        """What the recorder holds of each agent's folder (answered when an agent's feed ends)."""

    async def observe(self) -> tuple[AgentProcesses, float, set[int]]:
        """The agent processes (ended), the EPOS phase's seconds, the pids an agent fault hit."""
        connect = self.options.connect or tuple(await self.mesh.locators())
        inbox = self.mesh.inbox()
        self._subscribe(inbox)
        logs = self.options.out / "logs"
        injection_log = RecordWriter(logs / "injections.jsonl") if self.options.inject else None
        self.progress.endpoint = connect[0] if connect else ""
        await self._spawn(connect, logs)
        clock = self._fleet_clock()
        deadline = self._deadline()
        began = (time.monotonic(), clock.now()) if clock is not None else None
        try:
            while not self._over(deadline):
                if self.watchers.recorder is not None:
                    self.watchers.recorder.tick()
                if clock is not None and began is not None:
                    self.progress.time_factor = clock.achieved()
                    # The drone part of the deadline is on the fleet's clock: as long again as it lagged.
                    lag = (time.monotonic() - began[0]) - (clock.now() - began[1]) / clock.factor
                    deadline = max(deadline, self._deadline_at + lag)
                if self.flying:  # and as long as the drones make progress (a long fleet flies many waves)
                    since = self.mission.execution.wait_timeout_s / self.options.speed + 120.0
                    deadline = max(deadline, self.last_event_at + since)
                try:
                    key, value = await inbox.get(0.1)
                except TimeoutError:
                    continue
                self._take(key, value, injection_log)
        finally:
            await _stop((proc for _, proc, _ in self.processes), grace_s=AGENT_END_S)
            if injection_log is not None:
                injection_log.close()
        alive_at, done_at = self.alive.complete_at, self.all_done_at
        epos_seconds = (done_at - alive_at) if (done_at and alive_at) else float("nan")
        return self.processes, epos_seconds, self.injected

    def _fleet_clock(self) -> SharedClock | None:
        """The emulated fleet's clock, read only (the progress shows the factor it achieves)."""
        path = self.options.clock_file
        if not self.flying or not self.options.shared_clock or not path.is_file():
            return None
        try:
            return SharedClock.attach(path, None)
        except ClockError:
            return None

    def _subscribe(self, inbox: Inbox) -> None:
        mesh, keys, run, watchers = self.mesh, self.keys, self.run, self.watchers
        mesh.watch_liveliness(keys.alive_all, inbox)
        mesh.watch_liveliness(keys.done_all(run), inbox)
        mesh.subscribe(self.down_key, inbox)
        mesh.subscribe(f"{keys.root}/drone/*/event", inbox)
        if watchers.on_sample is not None or self.agent_faults or watchers.recorder is not None:
            mesh.subscribe(f"{keys.root}/drone/*/telemetry", inbox)
        if watchers.on_sample is not None or watchers.recorder is not None:
            mesh.subscribe(f"{keys.root}/drone/*/frame", inbox)
        if watchers.recorder is not None:
            mesh.subscribe(f"{keys.root}/drone/*/plan", inbox)
            mesh.subscribe(f"{keys.root}/drone/*/records", inbox)
            mesh.subscribe(keys.control, inbox)

    async def _spawn(self, connect: tuple[str, ...], logs: Path) -> None:
        emulated = self.mission.fleet.driver == "emulator"
        for slot, drones in enumerate(process_groups(self.mission.fleet.ids, self.options.agents_per_process)):
            err = logs / f"agents-{drones[0]}.log"
            with err.open("wb") as sink:
                proc = await asyncio.create_subprocess_exec(
                    *agent_command(self.options, drones, connect, slot if emulated else None),
                    stdin=asyncio.subprocess.DEVNULL,
                    stdout=sink,
                    stderr=sink,
                    **child_options(),
                )
            self.processes.append((drones, proc, err))

    def _deadline(self) -> float:
        r = self.options.round
        deadline = time.monotonic() + r.join_timeout + r.step_timeout * 3 + r.finish_timeout + 60.0
        if self.flying:
            deadline += self.mission.execution.wait_timeout_s / self.options.speed + 120.0
        self._deadline_at = deadline
        return deadline

    def _over(self, deadline: float) -> bool:
        """Whether to stop following: every agent ended, a failure's grace or the deadline passed,
        or the stop grace ran out (an operator's stop is forwarded here, once)."""
        processes, injected, options = self.processes, self.injected, self.options
        if not any(p.returncode is None and p.pid not in injected for _, p, _ in processes):
            return True
        now = time.monotonic()
        if self.stop.signum is not None:
            if self.forwarded_at is None:
                self.forwarded_at = now
                for _, proc, _ in processes:  # each lands its drones where they are, then ends
                    if proc.returncode is None:
                        with contextlib.suppress(ProcessLookupError):
                            proc.terminate()
            # Past the grace the finally of ``observe`` kills what is left.
            return now - self.forwarded_at > STOP_GRACE_S + STOP_LANDING_S / options.speed
        if self.first_failure is None and any(
            p.returncode not in (None, 0, 4) and p.pid not in injected for _, p, _ in processes
        ):
            self.first_failure = now
        return (self.first_failure is not None and now - self.first_failure > options.grace_s) or now > deadline

    def _take(self, key: str, value: bytes | bool, injection_log: RecordWriter | None) -> None:
        """One message from the mesh: to the recorder and the live view, then membership and progress."""
        watchers = self.watchers
        recorded = key.startswith(self.alive_prefix) or "/drone/" in key or key == self.keys.control
        if watchers.recorder is not None and recorded:
            watchers.recorder.add(key, value)
            self.receipts.answer(self.mesh, key, value)
        if key.endswith(("/plan", "/control")):
            return  # (only recorded)
        if watchers.on_sample is not None and (isinstance(value, bool) or "/drone/" in key):
            watchers.on_sample(key, value)
        telemetry = key.endswith("/telemetry")
        if self.agent_faults and not isinstance(value, bool) and telemetry:
            assert injection_log is not None  # (faults to inject: the log is open)
            _inject(self.agent_faults, key, value, self.processes, self.injected, injection_log)
        if isinstance(value, bool):
            if key.startswith(self.done_prefix):
                self.done.update(key, value)
                if self.done.all_seen and self.all_done_at is None:
                    self.all_done_at = time.monotonic()
            else:
                self.alive.update(key, value)
        elif not telemetry:
            if key.endswith("/event"):
                self.last_event_at = time.monotonic()
            self._follow_round(key, value)
        self.progress.joined = len(self.alive.present)
        self.progress.done = len(self.done.seen)
        if watchers.on_progress is not None:
            watchers.on_progress(self.progress)

    def _follow_round(self, key: str, value: bytes) -> None:
        """The round's progress: the root's iteration (its ``down`` messages), the drones down."""
        with contextlib.suppress(EnvelopeError):
            envelope = decode(value)
            if envelope.run == self.run and envelope.mission == self.keys.mission:
                if key == self.down_key:
                    self.progress.iteration = max(self.progress.iteration, envelope.iteration)
                elif envelope.body.get("kind") in ("landed", "failure"):
                    self.progress.landed.add(envelope.sender)


def _inject(agent_faults, key, value, processes, injected, log) -> None:
    """Hit the process of drone K with its fault once K's telemetry shows the phase asked for."""
    try:
        envelope = decode(value)
    except EnvelopeError:
        return
    state = envelope.body.get("state")
    iteration = (envelope.body.get("epos") or {}).get("iteration", -1)
    for fault in agent_faults:
        if fault.drone != envelope.sender:
            continue
        under_way = (fault.arg == "planning" and state == "planning" and iteration >= 2) or (
            fault.arg == "flying" and state in ("flying", "sensing")
        )
        proc = next((p for drones, p, _ in processes if fault.drone in drones), None)
        if not under_way or proc is None or proc.pid in injected or proc.returncode is not None:
            continue
        os.kill(proc.pid, AGENT_FAULTS[fault.kind])
        injected.add(proc.pid)
        log.write("injected", fault=f"{fault.kind}:{fault.drone}:{fault.arg}", pid=proc.pid, state=state)


async def _stop(processes, grace_s: float = 2.0) -> None:
    """SIGTERM what still runs (agents record why they stop), then SIGKILL what ignores it."""
    running = [p for p in processes if p.returncode is None]
    for proc in running:
        with contextlib.suppress(ProcessLookupError):
            proc.terminate()
    try:
        await asyncio.wait_for(asyncio.gather(*(p.wait() for p in running)), grace_s)
    except TimeoutError:
        for proc in running:
            if proc.returncode is None:
                with contextlib.suppress(ProcessLookupError):
                    proc.kill()
        await asyncio.gather(*(p.wait() for p in running))


def _last_line(path: Path) -> str:
    text = path.read_text(encoding="utf-8", errors="replace").strip().splitlines()
    return text[-1] if text else "(no output; killed)"
