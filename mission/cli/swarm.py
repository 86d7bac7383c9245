"""Commands that run (part of) a swarm: ``agent`` (one device's process), ``launch`` (a whole
mission on this machine), ``demo``, ``emulate`` (emulated Tellos) and ``router`` (a Zenoh router)."""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING

from swarmsense.mission.cli.common import (
    UsageError,
    example_mission,
    exit_now,
    lazy_console,
    mesh_config_from,
    mesh_method,
    placed_mission,
    rich_console,
    round_config,
    round_flags,
    time_factor,
    web_flags,
    zenoh_flags,
    zenoh_mode,
)

if TYPE_CHECKING:  # (each command imports what it runs: `--help` and the agent pay for nothing else)
    from rich.console import Console
    from rich.table import Table

    from swarmsense.mission.swarm.launcher import LaunchOptions

RECORDING = "recording.mcap"
"""What ``launch`` and ``demo`` record into, in the run folder (unless ``--record``/``--no-record``)."""


def cmd_demo(args: argparse.Namespace, console: Console) -> int:
    from swarmsense.mission.model.mission_file import load_mission
    from swarmsense.mission.swarm.launcher import LaunchOptions, auto_agents_per_process
    from swarmsense.mission.swarm.stopping import Stop

    path = Path(args.mission) if args.mission else example_mission("paper.toml")
    mission = load_mission(path)
    speed = time_factor(args, mission)
    first = mesh_method(args, mission) if args.method else "beta 0"
    out = _claimed(Path(args.out), args.out == DEMO_OUT)
    drones, whose = len(mission.fleet.ids), "The paper's" if args.mission is None else "The"
    console.print(
        f"[bold]{whose} mission[/bold] ({path.name}): {drones} agents plan over Zenoh, then fly {drones} emulated "
        f"Tello EDUs, time x{speed:g}; coordinated ({first}), then greedy (beta 1)"
    )
    documents = {}
    per_process = auto_agents_per_process(len(mission.fleet.ids))
    stop = Stop()
    cases: list[tuple[str, str, float | None]] = [
        ("coordinated", args.method, None) if args.method else ("coordinated", "epos", 0.0),  # (--method: its run)
        ("greedy", "greedy", None),
    ]
    for name, method, beta in cases:
        options = LaunchOptions(
            mission_path=path, out=out / name, plan_only=args.plan_only, speed=speed, beta=beta, method=method,
            record=out / name / RECORDING, agents_per_process=per_process,
        )  # fmt: skip
        code, document = run_launch(mission, options, console, name, stop)
        if document is None or code > 128 or stop.signum is not None:  # failed, or stopped by the operator
            if document is not None:
                from swarmsense.mission.results.report import write_report

                console.print(f"wrote {out / name}/ (report: {write_report(out / name)})")
            return late_stop(stop, code, "demo") if document is not None else code
        documents[name] = document
    coordinated, greedy = documents["coordinated"], documents["greedy"]

    console.print(_comparison_table(documents, paper=args.mission is None))
    if "energy_measured_j" in coordinated:
        console.print(
            "measured energy = battery % drop x capacity x nominal voltage (1 % = "
            f"{mission.drone.battery_energy_j / 100:.0f} J); it includes takeoff and landing, which the plans do not"
        )
    saving = 1 - greedy["energy_planned_j"] / coordinated["energy_planned_j"]
    ratio = greedy["rss"] / max(coordinated["rss"], 1e-12)
    console.print(f"greedy plans {saving * 100:.1f} % less energy and misses the requirements {ratio:.0f}x more (RSS)")
    from swarmsense.mission.results.report import write_comparison, write_report

    for name in documents:
        write_report(out / name)
    index = write_comparison(out, list(documents))
    console.print(f"wrote {out}/coordinated and {out}/greedy; the report: {index}")
    exit_now(late_stop(stop, 0, "demo"))


PAPER = {"coordinated": ("0.0057", "2.22 %", "35.53"), "greedy": ("0.265", "26.11 %", "27.61")}
"""The paper's single run (RSS, inefficiency, planned kJ): in brackets beside the demo's own."""


def _comparison_table(documents: dict[str, dict], paper: bool) -> Table:
    """The demo's cases side by side; with traffic, what each saw (vehicles counted, true, accuracy)."""
    from rich.table import Table

    seen = all(d.get("detection") for d in documents.values())
    table = Table(title="coordinated vs greedy" + (" (the paper's single run in brackets)" if paper else ""))
    columns = ["", "RSS", "inefficiency", "planned energy (kJ)", "measured energy (kJ)"]
    for column in columns + (["vehicles counted (true)", "counting accuracy"] if seen else []):
        table.add_column(column, justify="right")
    for name, document in documents.items():
        said = [f" ({figure})" for figure in PAPER[name]] if paper else ["", "", ""]
        measured = document.get("energy_measured_j")
        row = [
            name,
            f"{document['rss']:.4f}{said[0]}",
            f"{document['inefficiency'] * 100:.2f} %{said[1]}",
            f"{document['energy_planned_j'] / 1000:.2f}{said[2]}",
            "-" if measured is None else f"{measured / 1000:.2f}",
        ]
        if seen:
            found = document["detection"]
            accuracy = "-" if found["accuracy"] is None else f"{found['accuracy'] * 100:.1f} %"
            row += [f"{found['vehicles_counted']} ({found['vehicles_true']})", accuracy]
        table.add_row(*row)
    return table


def _attach_clock(spec: str):
    from swarmsense.drivers.clock import ClockError, SharedClock

    path, _, slot = spec.rpartition(":")
    if not path or not slot.isdigit():
        raise UsageError(f"--clock {spec!r}: give FILE:K (K: this process's slot, from 0)")
    try:
        return SharedClock.attach(Path(path), int(slot))
    except ClockError as exc:
        raise UsageError(f"--clock: {exc}") from None


def cmd_agent(args: argparse.Namespace, console: Console) -> int:
    from swarmsense.mission.model.mission_file import load_mission
    from swarmsense.mission.swarm.agent_process import AgentOptions, run_agents_blocking
    from swarmsense.mission.swarm.children import die_with_parent

    die_with_parent()
    mission = placed_mission(load_mission(args.mission), args.addresses, args.drone, not args.plan_only)
    mesh_config = mesh_config_from(args)
    out = Path(args.out) if args.out else Path("runs") / f"{mission.mission.id}-agents"
    speed = time_factor(args, mission)
    clock = _attach_clock(args.clock) if args.clock else None
    method = mesh_method(args, mission)
    options = AgentOptions(
        round_config(args), args.seed, fly=not args.plan_only, time_factor=speed, beta=args.beta, clock=clock,
        method=method,
    )  # fmt: skip
    outcome = run_agents_blocking(mission, args.drone, mesh_config, out, options)
    # Plain lines (a log's, on an edge device): the agent process never imports rich.
    if outcome.report is not None and outcome.code in (0, 4):
        report = outcome.report
        chosen = ", ".join(f"drone {d}: plan {k}" for d, k in outcome.selections.items())
        dropped = sum(report.dropped.values())
        print(f"run {report.run}: {chosen}; EPOS {report.epos_seconds:.3f} s, {report.sent} messages sent, "
              f"{dropped} dropped; wrote {out}/")  # fmt: skip
        for drone, flights in outcome.flights.items():
            flight = flights[-1]
            print(f"drone {drone}: {flight.status}, {len(flight.visits)} cells, {flight.time_s:.1f} s, "
                  f"battery {flight.battery_start} -> {flight.battery_end} %")  # fmt: skip
    for drone, receipt in outcome.receipts.items():
        if receipt in ("incomplete", "no receipt"):
            print(f"drone {drone}: the recorder's copy of its folder: {receipt}", file=sys.stderr)
    if outcome.code != 0:
        print(f"swarmsense agent {args.drone}: {outcome.message}", file=sys.stderr)
    if not outcome.clean_close:
        print("swarmsense agent: the Zenoh session did not close in time; exiting hard", file=sys.stderr)
    exit_now(outcome.code if outcome.clean_close else (outcome.code or 1))


def _launch_options(args: argparse.Namespace, mission, out: Path, **overrides) -> LaunchOptions:
    from swarmsense.mission.swarm.launcher import LaunchOptions

    if zenoh_mode(args) == "client" and not args.connect and not args.config:
        raise UsageError("--mode client needs --connect (a router's endpoint)")
    if args.agents_per_process is not None and args.agents_per_process < 1:
        raise UsageError("--agents-per-process must be at least 1")
    from swarmsense.mission.swarm.launcher import auto_agents_per_process, parse_injections

    try:
        inject = parse_injections(getattr(args, "inject", []) or [], mission.fleet.ids)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    method = mesh_method(args, mission)
    settings = dict(
        inject=inject,
        mission_path=Path(args.mission),
        out=out,
        agents_per_process=args.agents_per_process or auto_agents_per_process(len(mission.fleet.ids)),
        mode=zenoh_mode(args),
        connect=tuple(args.connect),
        listen=tuple(args.listen),
        round=round_config(args),
        seed=args.seed,
        config_file=Path(args.config) if args.config else None,
        mesh=mesh_config_from(args),
        plan_only=args.plan_only,
        speed=time_factor(args, mission),
        beta=args.beta,
        method=method,
        shared_clock=not getattr(args, "fixed_clock", False),
    )
    if not getattr(args, "no_record", False):
        settings["record"] = Path(args.record) if getattr(args, "record", None) else out / RECORDING
    if getattr(args, "web", None):
        from swarmsense.mission.live.web import WebError, web_address

        try:
            settings["web"] = web_address(args.web, args.web_cert, args.web_key)
        except WebError as exc:
            raise UsageError(str(exc)) from None
    settings.update(overrides)
    return LaunchOptions(**settings)


def run_launch(mission, options, console: Console, title: str, stop=None) -> tuple[int, dict | None]:
    """Launch with progress bars and print the tables; (exit code, results document).

    ``stop`` (a ``swarmsense.mission.swarm.stopping.Stop``) records a SIGINT or SIGTERM that comes
    after the mission, while the caller writes its report (``late_stop``)."""
    from swarmsense.mission.live.web import WebError
    from swarmsense.mission.swarm.launcher import LaunchFailed, LaunchStopped, flies
    from swarmsense.transport.bridge import MeshError

    flying = flies(mission, options)
    _print_layout(mission, options, console, title)
    screen = _LaunchScreen(mission, options, console, title, flying)
    errors = lazy_console(stderr=True)
    try:
        with screen.live if screen.live is not None else contextlib.nullcontext():
            document = asyncio.run(_observed(mission, options, screen, stop))
    except WebError as exc:
        errors.print(f"swarmsense launch: {exc}", markup=False, highlight=False, soft_wrap=True)
        return 2, None
    except (LaunchFailed, MeshError) as exc:
        errors.print(f"swarmsense launch: {exc}", markup=False, highlight=False, soft_wrap=True)
        return 3, None
    except LaunchStopped as exc:
        if exc.document is not None and flying:
            console.print(_flight_table(f"{title}: flights (stopped)", exc.document))
        folder = f"the run folder {options.out}/ has the records" + (
            " and the report" if exc.document is not None else " (the planning had not completed: no report)"
        )
        errors.print(f"swarmsense launch: {exc}; {folder}", markup=False, highlight=False, soft_wrap=True)
        return 128 + exc.signum, exc.document
    return _print_results(mission, document, console, title, flying), document


def _print_layout(mission, options, console: Console, title: str) -> None:
    """How many processes (and why), and where the pads were laid out."""
    from swarmsense.mission.swarm.launcher import PROCESSES_PER_CORE, auto_agents_per_process, usable_cores

    members = len(mission.fleet.ids)
    per = options.agents_per_process
    layout = f"{title}: {members} agents in {-(-members // per)} processes"
    if per > 1:
        layout += f" of up to {per} (consecutive ids)"
    if per == auto_agents_per_process(members):
        layout += (
            f"; chosen for this machine's {usable_cores()} cores (at most {PROCESSES_PER_CORE} per core; "
            "--agents-per-process M to choose)"
        )
    console.print(layout, soft_wrap=True, markup=False, highlight=False)
    _warn_pace(mission, options, title)
    if mission.pads_laid_out:
        from swarmsense.mission.model.grid import pad_cm

        where = {d: pad_cm(mission, d) for d in mission.pads_laid_out}
        pads = ", ".join(f"{d}: ({x:g}, {y:g})" for d, (x, y) in where.items())
        console.print(
            f"{title}: {mission.execution.max_airborne} drones may fly at once, so each takes off from a pad of its "
            f"own, laid out around the map (cm, map frame): {pads}",
            soft_wrap=True, markup=False, highlight=False,
        )  # fmt: skip


def _warn_pace(mission, options, title: str) -> None:
    """Before an emulated fleet flies: too many drones for this machine at the factor asked? (measured)"""
    if options.plan_only or mission.fleet.driver != "emulator" or not options.shared_clock:
        return
    from swarmsense.mission.swarm import pace
    from swarmsense.mission.swarm.launcher import usable_cores

    measured = pace.load()
    line = None if measured is None else measured.warning(len(mission.fleet.ids), options.speed, usable_cores())
    if line is not None:
        lazy_console(stderr=True).print(f"{title}: warning: {line}", soft_wrap=True, markup=False, highlight=False)


class _LaunchScreen:
    """The progress bars and, on a terminal (or with --web), the live view of `swarmsense watch`."""

    def __init__(self, mission, options, console: Console, title: str, flying: bool) -> None:
        from rich.live import Live
        from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

        from swarmsense.mission.live.dashboard import Dashboard

        console = rich_console(console)
        self.mission, self.console, self.title, self.speed = mission, console, title, options.speed
        self.members, self.iterations = len(mission.fleet.ids), mission.epos.iterations
        self.progress = Progress(
            TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(),
            console=console,
        )  # fmt: skip
        self.joined = self.progress.add_task(f"{title}: agents joined", total=self.members)
        self.epos = self.progress.add_task(f"{title}: EPOS iterations", total=self.iterations)
        self.trips = self.progress.add_task(f"{title}: trips done", total=self.members, visible=flying)
        self.dashboard = Dashboard(mission.mission.id) if console.is_terminal or options.web else None
        self.live = Live(console=console, refresh_per_second=4, transient=True) if console.is_terminal else None
        self.last_draw = 0.0
        self.announced = False

    def update(self, p) -> None:
        if p.endpoint and not self.announced:
            self.announced = True
            self.console.print(
                f"{self.title}: to follow it from another terminal: "
                f"swarmsense watch {self.mission.mission.id} --connect {p.endpoint}",
                soft_wrap=True,
                markup=False,
                highlight=False,
            )
            self.console.file.flush()
        progress = self.progress
        progress.update(self.joined, completed=p.joined)
        done = self.iterations if p.done == self.members else max(0, p.iteration + 1)
        progress.update(self.epos, completed=done)
        progress.update(self.trips, completed=len(p.landed))
        if p.time_factor is not None:  # (an emulated fleet's clock: the factor asked is a target)
            asked = f"{self.speed:g}"
            progress.update(self.trips, description=f"{self.title}: trips done (x{p.time_factor:.0f} of x{asked})")
        if self.live is not None and self.dashboard is not None and time.monotonic() - self.last_draw > 0.25:
            from rich.console import Group

            self.live.update(Group(progress, self.dashboard.render()))
            self.last_draw = time.monotonic()


async def _observed(mission, options, screen: _LaunchScreen, stop=None) -> dict:
    """The launch, with the live view in a browser (--web) and a recording (--record) around it."""
    from swarmsense.mission.live.watch import open_recorder
    from swarmsense.mission.live.web import WebView
    from swarmsense.mission.swarm.launcher import launch

    dashboard = screen.dashboard
    site = WebView.at(dashboard, options.web) if options.web and dashboard is not None else None
    recorder = open_recorder(options.record, mission.mission.id) if options.record is not None else None

    def feed(key: str, value) -> None:
        if dashboard is not None:
            dashboard.feed(key, value)
        if site is not None:
            site.notify(key, value)

    try:
        if site is not None:
            await site.start()
            screen.console.print(f"{screen.title}: live view in a browser: {site.url}", markup=False, highlight=False)
        return await launch(mission, options, screen.update, feed if dashboard is not None else None, recorder, stop)
    finally:
        if recorder is not None:
            recorder.close()
        if site is not None:
            await site.stop()


def _print_results(mission, document: dict, console: Console, title: str, flying: bool) -> int:
    """The tables and totals of a completed launch; its exit code (4 if a flight failed)."""
    from swarmsense.mission.cli.planning import summary_table, totals_line

    members = len(mission.fleet.ids)
    console.print(summary_table(f"{title}: {members} agents over Zenoh", document))
    if flying:
        console.print(_flight_table(f"{title}: flights", document))
        if document.get("slots"):
            console.print(_sortie_table(f"{title}: sorties", document))
    console.print(f"{title}: {totals_line(document)}")
    mesh, seconds, rows = document["epos"]["mesh"], document["epos"]["seconds"], document["epos"]["iterations"]
    phase = "EPOS" if document["choice"]["method"] == "epos" else document["choice"]["method"]
    each = " per iteration" if rows > 1 else ""  # (COHDA's choice is one row: its figures are the round's)
    console.print(
        f"{title}: {phase} phase {seconds:.3f} s{f' ({seconds / rows * 1000:.2f} ms per iteration)' if each else ''} "
        f"in {mesh['processes']} processes; {mesh['messages_per_iteration']:.0f} messages and "
        f"{mesh['bytes_per_iteration'] / 1000:.1f} kB{each}; dropped {sum(mesh['dropped'].values())}"
    )
    if not flying:
        return 0
    console.print(
        f"{title}: measured energy {document['energy_measured_j'] / 1000:.2f} kJ "
        "(battery % x capacity x nominal voltage: 1 % = "
        f"{mission.drone.battery_energy_j / 100:.0f} J per drone)"
    )
    factor = document.get("time_factor") or {}
    if factor.get("achieved_median") is not None:
        console.print(
            f"{title}: time factor x{factor['requested']:g} asked, x{factor['achieved_median']:g} achieved "
            f"(median of each second; lowest x{factor['achieved_min']:g}; drone time stood still "
            f"{factor['held_s']:g} s while a process could not keep up)"
        )
    failed = document.get("failed_drones", [])
    errors = lazy_console(stderr=True)
    for drone in document["drones"]:
        if drone["id"] in failed:
            errors.print(f"drone {drone['id']}: flight {drone.get('flight')}: {drone.get('error')}", markup=False)
    return 4 if failed else 0


def _flight_table(title: str, document: dict) -> Table:
    """The paper's Table 2: battery, visited cells, time, measured and planned power per drone."""
    from rich.table import Table

    table = Table(title=title)
    columns = ("drone", "battery %", "cells", "time s", "measured W", "hover W", "manoeuvre W", "")
    for column in columns:
        table.add_column(column, justify="right")
    power = document["power"]
    for drone in document["drones"]:
        if drone.get("battery_end") is None:
            table.add_row(str(drone["id"]), *["-"] * 6, str(drone.get("flight")))
            continue
        measured = drone["energy_measured_j"] / drone["time_s"] if drone["time_s"] else 0.0
        start, end = drone["battery_start"], drone["battery_end"]
        table.add_row(
            str(drone["id"]),
            f"{start}->{end} ({start - end})",
            ",".join(str(v["cell"]) for v in drone["visits"]),
            f"{drone['time_s']:.1f}",
            f"{measured:.2f}",
            f"{power['hover_w']:.2f}",
            f"{power['maneuver_w']:.2f}",
            str(drone["flight"]),
        )
    return table


def _sortie_table(title: str, document: dict) -> Table:
    """A flown mission over slots: per slot, its unsensed share (planned, flown) and each sortie
    (drone: battery at takeoff -> landing, and the station it landed on)."""
    from rich.table import Table

    table = Table(title=title)
    for column in ("slot", "unsensed planned", "unsensed flown", "measured kJ", "sorties"):
        table.add_column(column, justify="right")
    for slot in document["slots"]:
        flown = [(d["id"], s) for d in document["drones"] for s in d["sorties"] if s["slot"] == slot["slot"]]
        sorties = "; ".join(
            f"{d}: {s['battery_takeoff']}->{s['battery_landing']}"
            + (f" on station {s['station']}" if s["station"] is not None else "")
            + ("" if s["status"] == "landed" else f" ({s['status']})")
            for d, s in flown
        )
        planned, unsensed = slot["inefficiency_planned"], slot["inefficiency"]
        energy = slot["energy_measured_j"] / 1000
        table.add_row(str(slot["slot"]), f"{100 * planned:.1f} %", f"{100 * unsensed:.1f} %", f"{energy:.2f}", sorties)
    return table


def cmd_launch(args: argparse.Namespace, console: Console) -> int:
    from swarmsense.mission.cli.fleet import skipped_checks
    from swarmsense.mission.model.mission_file import load_mission

    mission = load_mission(args.mission)
    out = Path(args.out) if args.out else Path("runs") / f"{mission.mission.id}-launch"
    options = _launch_options(args, mission, out)
    skip = skipped_checks(args.skip_check)  # (a misspelt name is an error whatever the fleet)
    claimed = _claimed(out, not args.out)  # (once the command line is known good)
    if claimed != out:
        options.record = claimed / RECORDING if options.record == out / RECORDING else options.record
        options.out = out = claimed
    if mission.fleet.driver == "tello" and not options.plan_only:
        _check_fleet_first(mission, skip, console)
    from swarmsense.mission.swarm.stopping import Stop

    stop = Stop()
    code, document = run_launch(mission, options, console, mission.mission.id, stop)
    if code in (0, 4) or document is not None:
        from swarmsense.mission.results.report import write_report

        index = write_report(out)
        console.print(f"wrote {out}/ (report: {index})")
    exit_now(late_stop(stop, code, "launch") if document is not None else code)


def _claimed(folder: Path, numbered: bool) -> Path:
    """The run folder, held for this process alone (``swarm.folder_claim``): the default one, when
    another launch writes it now, becomes ``FOLDER-2``, ...; one the user named is refused then."""
    from swarmsense.mission.swarm.folder_claim import FolderInUse, claim_folder

    try:
        claim = claim_folder(folder, numbered)
    except FolderInUse as exc:
        raise UsageError(str(exc)) from None
    _HELD.append(claim)  # (held until this process ends)
    if claim.folder != folder:
        print(f"{folder} is being written by another launch: this one writes {claim.folder}", file=sys.stderr)
    return claim.folder


_HELD: list = []
DEMO_OUT = "runs/demo"


def late_stop(stop, code: int, command: str) -> int:
    """``code``, or ``128 + signum`` for a stop that came after the mission (its files are written)."""
    if stop.signum is None or code > 128:
        return code
    import signal

    name = signal.Signals(stop.signum).name
    print(f"swarmsense {command}: {name} after the mission: its run folder and report are written", file=sys.stderr)
    return 128 + stop.signum


def _check_fleet_first(mission, skip: set[str], console: Console) -> None:
    """Real Tellos: ``fleet check``'s go/no-go before any agent starts; a failed check refuses the launch.

    (Emulated fleets are started by ``launch`` itself and skip it: their faults, injected by reply
    count for the tests, would count the check's replies too.)
    """
    from swarmsense.mission.swarm.fleet_check import check_fleet

    reports = asyncio.run(check_fleet(mission, skip=skip))
    failures = [f.line() for r in reports for f in r.failures]
    if failures:
        lines = "\n  ".join(failures)
        raise UsageError(f"fleet check failed, not launching (--skip-check NAME to fly anyway):\n  {lines}")
    console.print(f"fleet check: all {len(reports)} drones go", highlight=False)


def cmd_emulate(args: argparse.Namespace, console: Console) -> int:
    from swarmsense.mission.swarm.children import die_with_parent

    die_with_parent()
    from swarmsense.mission.model.mission_file import load_mission
    from swarmsense.mission.swarm.emulated_fleet import (
        FaultSpecError,
        airspace_limits,
        emulator_configs,
        parse_faults,
        serve,
    )

    mission = load_mission(args.mission)
    from swarmsense.mission.model.addresses import unplaced

    if args.netns and (unnamed := unplaced(mission)):
        raise UsageError(
            f"--netns: drone {unnamed[0]} has no host: the namespace's drones need the addresses it routes"
        )
    from swarmsense.drivers.loopback import LoopbackError
    from swarmsense.mission.swarm.emulated_fleet import addresses_of, place_fleet

    try:
        mission, _claim = place_fleet(mission, args.drone or None)  # (held until this process ends)
        faults = parse_faults(args.drop_reply, args.silent, args.sag, args.silent_trip, args.drain, args.video_loss)
        configs = emulator_configs(mission, time_factor(args, mission), faults, args.drone or None)
    except (FaultSpecError, LoopbackError) as exc:
        raise UsageError(str(exc)) from None
    if args.netns:
        from swarmsense.mission.swarm.netns import NetnsError, emulate_in_namespace

        try:
            return emulate_in_namespace(args.netns, [c.host for c in configs], args.argv)
        except NetnsError as exc:
            raise UsageError(f"--netns: {exc}") from None

    def ready(fleet) -> None:
        addresses = addresses_of(fleet)
        if args.addresses:
            from swarmsense.mission.model.addresses import write_addresses

            write_addresses(Path(args.addresses), addresses)
        where = " ".join(f"{a.id}={a.host}:{a.command_port}" for a in addresses)
        print(f"emulating {len(configs)} Tello drones at speed {configs[0].time_factor:g}: {where}", flush=True)

    clock = None
    if args.clock:
        from swarmsense.drivers.clock import SharedClock

        path, _, slots = args.clock.rpartition(":")
        if not path or not slots.isdigit():
            raise UsageError(f"--clock {args.clock!r}: give FILE:N (N: the agent processes that follow it)")
        clock = SharedClock.create(Path(path), configs[0].time_factor if configs else 1.0, int(slots))
    try:
        log = Path(args.log) if args.log else None
        asyncio.run(serve(configs, ready, log, airspace_limits(mission), clock))
    except OSError as exc:
        raise UsageError(f"cannot bind an emulated drone: {exc}") from None
    return 0


def cmd_router(args: argparse.Namespace, console: Console) -> int:
    from swarmsense.transport.router import DEFAULT_LISTEN, serve

    if not args.listen and not args.config:
        args.listen = [DEFAULT_LISTEN]
    config = mesh_config_from(args, mode="router", admin=True)

    def ready(zid: str, locators: list[str]) -> None:
        print(f"router {zid} listening on {' '.join(locators)}", flush=True)

    asyncio.run(serve(config, ready))
    exit_now(0)


def register(sub: argparse._SubParsersAction) -> None:
    """Add this group's commands to the ``swarmsense`` parser."""
    _register_demo(sub)
    _register_agent(sub)
    _register_launch(sub)
    _register_emulate(sub)
    _register_router(sub)


def _register_demo(sub: argparse._SubParsersAction) -> None:
    demo = sub.add_parser("demo", help="the paper's mission end to end on 10 emulated drones, coordinated and greedy")
    demo.add_argument(
        "--out", default=DEMO_OUT, help="output folder (default runs/demo; runs/demo-2, ... while another runs)"
    )
    demo.add_argument("--speed", type=float, default=50.0, help="time factor of the emulated flights (50)")
    demo.add_argument("--plan-only", action="store_true", help="plan over the mesh but do not fly")
    demo.add_argument("--method", help="the coordinated case's choice method (EPOS family; default epos at beta 0)")
    demo.add_argument(
        "--mission", help="another mission than the paper's (e.g. examples/traffic.toml: what each case saw, too)"
    )
    demo.set_defaults(handler=cmd_demo)


def _register_agent(sub: argparse._SubParsersAction) -> None:
    agent = sub.add_parser("agent", help="the per-device agent process: plan, coordinate over Zenoh, record")
    agent.add_argument("mission", help="mission file (TOML)")
    agent.add_argument(
        "--drone", type=int, action="append", required=True, metavar="K", help="drone id (repeat to host several)"
    )
    agent.add_argument(
        "--out",
        help="folder for agent-<K>/ and frames/ (default runs/<mission>-agents; for a folder named agents/, "
        "its parent gets frames/)",
    )
    agent.add_argument("--plan-only", action="store_true", help="stop after planning (do not fly)")
    agent.add_argument(
        "--addresses", metavar="FILE", help="where the drones are (`swarmsense emulate --addresses FILE`): their "
        "hosts and ports over the mission's (needed for emulated drones whose host the mission leaves out)",
    )  # fmt: skip
    agent.add_argument("--speed", type=float, default=1.0, help="time factor of an emulated fleet (1)")
    agent.add_argument("--beta", type=float, help="override epos.beta (1 = the greedy baseline)")
    agent.add_argument("--method", help="an EPOS-family method over the mission's [choice] method")
    agent.add_argument(
        "--clock",
        metavar="FILE:K",
        help="follow an emulated fleet's shared clock (``emulate --clock``), holding it as participant K",
    )
    zenoh_flags(agent)
    round_flags(agent)
    agent.set_defaults(handler=cmd_agent)


def _register_launch(sub: argparse._SubParsersAction) -> None:
    launch = sub.add_parser("launch", help="start every agent process on this machine and collect the run")
    launch.add_argument("mission", help="mission file (TOML)")
    launch.add_argument("--plan-only", action="store_true", help="stop after planning (do not fly)")
    launch.add_argument("--speed", type=float, default=1.0, help="time factor of an emulated fleet (1)")
    launch.add_argument(
        "--fixed-clock",
        action="store_true",
        help="each process keeps real time x the factor, as if the host always kept it (for comparison: a "
        "stalled process then expires drone-time bounds; default: one fleet clock that a stall holds)",
    )
    launch.add_argument("--beta", type=float, help="override epos.beta (1 = the greedy baseline)")
    launch.add_argument("--method", help="an EPOS-family method over the mission's [choice] (swarmsense methods)")
    launch.add_argument(
        "--inject",
        action="append",
        default=[],
        metavar="FAULT",
        help="kill-agent:K:planning|flying, freeze-agent:K:planning|flying, drone-silent:K:SECONDS, "
        "battery-sag:K:FACTOR, lose-reply:K:N, video-loss:K:SECONDS (repeatable)",
    )
    launch.add_argument(
        "--agents-per-process",
        type=int,
        metavar="M",
        help="drones per agent process (default: one per drone up to 5 processes per CPU core, then groups of "
        "consecutive ids)",
    )
    launch.add_argument(
        "--out", help="run folder (default runs/<mission>-launch, or -2, -3, ... while another launch writes it)"
    )
    launch.add_argument(
        "--record", metavar="FILE", help="record the mission's messages here (default: the run folder's recording.mcap)"
    )
    launch.add_argument("--no-record", action="store_true", help="no recording")
    launch.add_argument(
        "--skip-check", action="append", default=[], metavar="NAME",
        help="real Tellos: fly although this check of `fleet check` fails (reachable, state, sdk, serial, battery, "
        "temperature, wifi, video, pad)",
    )  # fmt: skip
    web_flags(launch, "serve the live view to browsers meanwhile")
    zenoh_flags(launch)
    round_flags(launch)
    launch.set_defaults(handler=cmd_launch)


def _register_emulate(sub: argparse._SubParsersAction) -> None:
    emulate = sub.add_parser(
        "emulate",
        help="Tello SDK emulators for the mission's fleet (UDP; hosts left out: loopback addresses of its own)",
    )
    emulate.add_argument("mission", help="mission file (TOML)")
    emulate.add_argument(
        "--addresses",
        metavar="FILE",
        help="once every drone listens, write where each is (JSON: id, model, host, command_port, state_port, "
        "video_port), for `agent --addresses` and for Tello programs",
    )
    emulate.add_argument("--speed", type=float, default=1.0, help="time factor: motions take 1/X of real time (1)")
    emulate.add_argument("--log", help="write every drone's command log (JSON) here on exit")
    emulate.add_argument(
        "--clock",
        metavar="FILE:N",
        help="own the fleet's shared clock in FILE, held by N agent processes (``agent --clock FILE:K``): "
        "a stalled process slows drone time instead of expiring its bounds",
    )
    emulate.add_argument(
        "--drone", type=int, action="append", default=[], metavar="K", help="emulate only drone K (repeatable)"
    )
    emulate.add_argument(
        "--drop-reply", action="append", default=[], metavar="DRONE:N",
        help="never send reply N (or DRONE:WORD: the first reply to a command WORD, e.g. 1:go)",
    )  # fmt: skip
    emulate.add_argument(
        "--silent",
        action="append",
        default=[],
        metavar="DRONE:S",
        help="stop answering S virtual s after the first command",
    )
    emulate.add_argument("--sag", action="append", default=[], metavar="DRONE:S:P", help="battery drops P %% at S s")
    emulate.add_argument(
        "--silent-trip", action="append", default=[], metavar="DRONE:S", help="silent S virtual s into the trip"
    )
    emulate.add_argument("--drain", action="append", default=[], metavar="DRONE:F", help="battery drains F x faster")
    emulate.add_argument(
        "--video-loss", action="append", default=[], metavar="DRONE:S", help="video stops S virtual s into the flight"
    )
    emulate.add_argument(
        "--netns",
        metavar="NAME",
        help="(root) run the drones in network namespace NAME joined to this host by a veth pair, the fleet's "
        "hosts as its addresses: any Tello program (stock djitellopy binds 0.0.0.0:8889) can fly them",
    )
    emulate.set_defaults(handler=cmd_emulate)


def _register_router(sub: argparse._SubParsersAction) -> None:
    router = sub.add_parser("router", help="a Zenoh router for multi-machine deployments")
    zenoh_flags(router, modes=False)
    router.set_defaults(handler=cmd_router)
