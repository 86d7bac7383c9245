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
import signal
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Protocol

from swarmsense.agents.mesh_bus import RoundConfig
from swarmsense.mission.model.mission_file import Mission
from swarmsense.mission.results.assemble import IncompleteRun, assemble
from swarmsense.mission.results.records import RecordWriter
from swarmsense.mission.swarm.children import child_options
from swarmsense.mission.swarm.stopping import Stop, handle_stop_signals
from swarmsense.transport.bridge import Mesh
from swarmsense.transport.config import MeshConfig
from swarmsense.transport.envelope import EnvelopeError, decode
from swarmsense.transport.keys import KeySpace
from swarmsense.transport.membership import Membership

LOOPBACK_ANY_PORT = "tcp/127.0.0.1:0"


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
    emulator_args: list[str] = field(default_factory=list)
    """Extra ``swarmsense emulate`` flags (fault injection in tests)."""
    inject: list[Injection] = field(default_factory=list)
    """Faults to inject (``--inject``): agent faults by the launcher, drone faults by the emulator."""
    record: Path | None = None
    """Where ``run_launch`` records what the mesh carried about the drones (``watch --record``'s
    formats: MCAP for ``.mcap``): telemetry, events, pictures, plans, operator commands, membership."""
    web: tuple[str, int] | None = None
    """(host, port) of the live view in a browser, served while the mission runs (``run_launch``)."""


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


def process_groups(members: list[int], per_process: int) -> list[list[int]]:
    """Drones per process: consecutive ids, ``per_process`` at a time."""
    if per_process < 1:
        raise ValueError("--agents-per-process must be at least 1")
    return [members[i : i + per_process] for i in range(0, len(members), per_process)]


def agent_command(options: LaunchOptions, drones: list[int], connect: tuple[str, ...]) -> list[str]:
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
    if options.beta is not None:
        command += ["--beta", str(options.beta)]
    return command


async def start_emulator(mission_path: Path, options: LaunchOptions, logs: Path) -> asyncio.subprocess.Process:
    """``swarmsense emulate`` for the fleet; returns once every emulated drone is bound."""
    command = [sys.executable, "-m", "swarmsense", "emulate", str(mission_path.resolve())]
    command += ["--speed", str(options.speed), "--log", str((options.out / "emulator.json").resolve())]
    command += options.emulator_args + emulator_flags(options.inject)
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
) -> dict[str, Any]:
    """Run the mission with local agent processes; returns the ``results.json`` document.

    Raises ``LaunchFailed`` if the round failed. Flight failures do not raise: the run
    folder is written with the failed drones marked, and ``document["failed_drones"]`` lists them.
    ``on_sample(key, value)`` sees every telemetry and event sample, cell picture and membership
    change (a live view); ``recorder`` gets those and the plans and operator commands too.
    """
    # SIGINT and SIGTERM stop the mission: the agents are told (SIGTERM), land their drones where
    # they are and end; then the emulator stops and the run folder is written from their records.
    stop = Stop()
    stop_handlers = handle_stop_signals(stop, "launch")
    try:
        return await _launch(mission, options, stop, on_progress, on_sample, recorder)
    finally:
        stop_handlers()


async def _launch(mission, options, stop, on_progress, on_sample, recorder) -> dict[str, Any]:
    members = mission.fleet.ids
    groups = process_groups(members, options.agents_per_process)
    keys = KeySpace(mission.mission.id)
    run = options.round.run
    flying = not options.plan_only and mission.fleet.driver != "none"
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
    emulator = None
    if flying and mission.fleet.driver == "emulator":
        emulator = await start_emulator(options.mission_path, options, logs)
    try:
        async with await Mesh.open(observer_config) as mesh:
            result = await _observe(
                mission, options, mesh, keys, run, groups, logs, flying, on_progress, on_sample, recorder, stop
            )
    finally:
        if emulator is not None:  # (it waits for a drone still in the air to come down: bounded)
            await _stop([emulator], grace_s=5.0 + STOP_LANDING_S / options.speed)
    processes, epos_seconds, injected = result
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
        return assemble(mission, options.out, epos_seconds, layout, options.beta, options.seed, flying)
    except IncompleteRun as exc:
        raise LaunchFailed(str(exc)) from None


def _stopped(mission, options, processes, epos_seconds, flying, signum: int) -> dict[str, Any]:
    """After the operator's stop: the run folder of what was planned and flown, then ``LaunchStopped``."""
    name = signal.Signals(signum).name
    killed = [drones for drones, proc, _ in processes if proc.returncode in (-signal.SIGKILL, None)]
    layout = {"processes": len(processes), "agents_per_process": options.agents_per_process, "mode": options.mode}
    try:
        document = assemble(mission, options.out, epos_seconds, layout, options.beta, options.seed, flying)
    except IncompleteRun:
        document = None  # stopped while planning: the agents' records are all there is
    line = f"stopped by {name}: every agent landed its drones and ended"
    if killed:
        line = f"stopped by {name}: agents of drones {killed} did not end in time and were killed"
    if document is not None:
        document["stopped"] = {"signal": name, "killed": killed}
        (options.out / "results.json").write_text(json.dumps(document, indent=2) + "\n", encoding="utf-8")
    raise LaunchStopped(signum, document, line)


async def _observe(mission, options, mesh, keys, run, groups, logs, flying, on_progress, on_sample, recorder, stop):
    """Start the agents, follow the round (and the flights) on the mesh, stop them on failure."""
    members = mission.fleet.ids
    connect = options.connect or tuple(await mesh.locators())
    inbox = mesh.inbox()
    alive = Membership.of(members)
    done = Membership.of(members)
    mesh.watch_liveliness(keys.alive_all, inbox)
    mesh.watch_liveliness(keys.done_all(run), inbox)
    mesh.subscribe(keys.down(run, max(members)), inbox)
    mesh.subscribe(f"{keys.root}/drone/*/event", inbox)
    agent_faults = [i for i in options.inject if i.kind in AGENT_FAULTS]
    if on_sample is not None or agent_faults or recorder is not None:
        mesh.subscribe(f"{keys.root}/drone/*/telemetry", inbox)
    if on_sample is not None or recorder is not None:
        mesh.subscribe(f"{keys.root}/drone/*/frame", inbox)
    if recorder is not None:
        mesh.subscribe(f"{keys.root}/drone/*/plan", inbox)
        mesh.subscribe(f"{keys.root}/drone/*/records", inbox)
        mesh.subscribe(keys.control, inbox)
    injected: set[int] = set()  # pids of the processes hit by an agent fault
    injection_log = RecordWriter(logs / "injections.jsonl") if options.inject else None
    telemetry_suffix = "/telemetry"
    progress = Progress(endpoint=connect[0] if connect else "")
    done_prefix = keys.done_all(run)[:-1]
    alive_prefix = keys.alive_all[:-1]
    down_key = keys.down(run, max(members))
    processes: list[tuple[list[int], asyncio.subprocess.Process, Path]] = []
    for drones in groups:
        err = logs / f"agents-{drones[0]}.log"
        with err.open("wb") as sink:
            proc = await asyncio.create_subprocess_exec(
                *agent_command(options, drones, connect),
                stdin=asyncio.subprocess.DEVNULL,
                stdout=sink,
                stderr=sink,
                **child_options(),
            )
        processes.append((drones, proc, err))
    r = options.round
    deadline = time.monotonic() + r.join_timeout + r.step_timeout * 3 + r.finish_timeout + 60.0
    if flying:
        deadline += mission.execution.wait_timeout_s / options.speed + 120.0
    first_failure: float | None = None
    forwarded_at: float | None = None
    """When the operator's stop was passed on to the agents."""
    all_done_at: float | None = None
    try:
        while any(p.returncode is None and p.pid not in injected for _, p, _ in processes):
            now = time.monotonic()
            if stop.signum is not None:
                if forwarded_at is None:
                    forwarded_at = now
                    for _, proc, _ in processes:  # each lands its drones where they are, then ends
                        if proc.returncode is None:
                            with contextlib.suppress(ProcessLookupError):
                                proc.terminate()
                if now - forwarded_at > STOP_GRACE_S + STOP_LANDING_S / options.speed:
                    break  # (the finally kills what is left)
            elif first_failure is None and any(
                p.returncode not in (None, 0, 4) and p.pid not in injected for _, p, _ in processes
            ):
                first_failure = now
            if stop.signum is None and (
                (first_failure is not None and now - first_failure > options.grace_s) or now > deadline
            ):
                break
            if recorder is not None:
                recorder.tick()
            try:
                key, value = await inbox.get(0.1)
            except TimeoutError:
                continue
            if recorder is not None and (key.startswith(alive_prefix) or "/drone/" in key or key == keys.control):
                recorder.add(key, value)
            if key.endswith(("/plan", "/control")):
                continue  # (only recorded)
            if on_sample is not None and (isinstance(value, bool) or "/drone/" in key):
                on_sample(key, value)
            if agent_faults and not isinstance(value, bool) and key.endswith(telemetry_suffix):
                _inject(agent_faults, key, value, processes, injected, injection_log)
            if isinstance(value, bool):
                if key.startswith(done_prefix):
                    done.update(key, value)
                    if done.all_seen and all_done_at is None:
                        all_done_at = time.monotonic()
                else:
                    alive.update(key, value)
            elif not key.endswith(telemetry_suffix):
                with contextlib.suppress(EnvelopeError):
                    envelope = decode(value)
                    if envelope.run == run and envelope.mission == keys.mission:
                        if key == down_key:
                            progress.iteration = max(progress.iteration, envelope.iteration)
                        elif envelope.body.get("kind") in ("landed", "failure"):
                            progress.landed.add(envelope.sender)
            progress.joined = len(alive.present)
            progress.done = len(done.seen)
            if on_progress is not None:
                on_progress(progress)
    finally:
        await _stop(proc for _, proc, _ in processes)
        if injection_log is not None:
            injection_log.close()
    epos_seconds = (all_done_at - alive.complete_at) if (all_done_at and alive.complete_at) else float("nan")
    return processes, epos_seconds, injected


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
