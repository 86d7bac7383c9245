"""The ``swarmsense`` command line.

Every user mistake (a bad mission file, an unsupported ``epos.properties`` value) ends as
one line on stderr and exit code 2, never a traceback.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import json
import os
import sys
import time
from collections.abc import Sequence
from pathlib import Path
from typing import NoReturn

from rich.console import Console
from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn
from rich.table import Table

from agents.agent import NoPlanSelectable
from agents.outputs import write_outputs
from agents.properties import PropertiesError, load_experiment
from agents.run import run_epos
from mission.config import MissionError, load_mission
from mission.launch import LaunchOptions
from transport.config import MeshConfig, MeshConfigError

EXAMPLES = Path(__file__).resolve().parent.parent / "examples"


def _exit_now(code: int) -> NoReturn:
    """End a process that used Zenoh, once everything is written, without interpreter finalisation.

    Zenoh's native threads that call into a finalising interpreter (a late sample) abort the
    process with "FATAL: exception not rethrown" (seen once in 20 agent exits). Records are
    flushed line by line and sessions are closed by now, so nothing is lost by skipping it.
    """
    sys.stdout.flush()
    sys.stderr.flush()
    os._exit(code)


class UsageError(Exception):
    """A user error to report in one line with exit code 2."""


def _progress(console: Console) -> Progress:
    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=console,
        transient=True,
        disable=not console.is_terminal,
    )


def cmd_epos(args: argparse.Namespace, console: Console) -> int:
    conf = Path(args.conf)
    workdir = Path(args.datasets).resolve() if args.datasets else (conf.parent if args.relative else Path.cwd())
    experiment = load_experiment(conf, workdir, java_compat=args.java_compat)
    p = experiment.params
    with _progress(console) as progress:
        task = progress.add_task("EPOS", total=p.num_iterations)
        run = run_epos(
            experiment.plans,
            experiment.scores,
            p,
            experiment.target,
            on_iteration=lambda t: progress.update(task, completed=t + 1),
        )
    out = Path(args.out) if args.out else Path("output") / experiment.dataset.name
    write_outputs(out, [run])
    console.print(
        f"{len(experiment.plans)} agents x {experiment.plans[0].shape[0]} plans x {experiment.plans[0].shape[1]} dims, "
        f"{p.num_iterations} iterations, {p.global_cost}"
        + (f" ({p.scaling}{', java-compat' if p.java_compat else ''})" if p.global_cost == "RSS" else "")
        + f": global cost {run.global_cost[0]:.6g} -> {run.global_cost[-1]:.6g} in {run.seconds:.2f} s"
    )
    console.print(f"wrote {out}/")
    return 0


def _summary_table(title: str, document: dict) -> Table:
    table = Table(title=title)
    for column in ("drone", "plan", "visited cells", "distance (m)", "flight (s)", "planned energy (J)"):
        table.add_column(column, justify="right")
    for drone in document["drones"]:
        table.add_row(
            str(drone["id"]),
            str(drone["plan_index"]),
            " ".join(map(str, drone["cells"])),
            f"{drone['distance_m']:.2f}",
            f"{drone['flight_s']:.1f}",
            f"{drone['energy_planned_j']:.0f}",
        )
    return table


def _totals(document: dict) -> str:
    return (
        f"RSS {document['rss']:.4f}, inefficiency {document['inefficiency'] * 100:.2f} %, "
        f"planned energy {document['energy_planned_j'] / 1000:.2f} kJ "
        f"(hover {document['power']['hover_w']:.2f} W, manoeuvre {document['power']['maneuver_w']:.2f} W)"
    )


def cmd_plan(args: argparse.Namespace, console: Console) -> int:
    from mission.planning import plan_mission, write_run_folder

    mission = load_mission(args.mission)
    result = plan_mission(mission, beta=args.beta, seed=args.seed)
    out = Path(args.out) if args.out else Path("runs") / f"{mission.mission.id}-plan-seed{result.seed}"
    document = write_run_folder(result, out)
    if args.json:
        console.print_json(json.dumps({k: document[k] for k in ("rss", "inefficiency", "energy_planned_j")}))
    else:
        console.print(
            _summary_table(f"{mission.mission.id}: beta {result.params.beta:g}, seed {result.seed}", document)
        )
        console.print(_totals(document))
    console.print(f"wrote {out}/")
    return 0


def cmd_demo(args: argparse.Namespace, console: Console) -> int:
    from mission.launch import LaunchOptions

    path = EXAMPLES / "paper.toml"
    if not path.is_file():
        raise UsageError(f"demo: {path} is missing (run from a checkout of the repository)")
    mission = load_mission(path)
    out = Path(args.out)
    speed = _speed(args, mission)
    console.print(
        f"[bold]The paper's mission[/bold] ({path.name}): 10 agent processes plan over Zenoh, then fly "
        f"10 emulated Tello EDUs one trip at a time, time x{speed:g}; coordinated (beta 0), then greedy (beta 1)"
    )
    documents = {}
    for name, beta in (("coordinated", 0.0), ("greedy", 1.0)):
        options = LaunchOptions(mission_path=path, out=out / name, plan_only=args.plan_only, speed=speed, beta=beta)
        code, document = run_launch(mission, options, console, name)
        if document is None:
            return code
        documents[name] = document
    coordinated, greedy = documents["coordinated"], documents["greedy"]
    table = Table(title="coordinated vs greedy (the paper's single run in brackets)")
    for column in ("", "RSS", "inefficiency", "planned energy (kJ)", "measured energy (kJ)"):
        table.add_column(column, justify="right")
    paper = {"coordinated": ("0.0057", "2.22 %", "35.53"), "greedy": ("0.265", "26.11 %", "27.61")}
    for name, document in documents.items():
        measured = document.get("energy_measured_j")
        table.add_row(
            name,
            f"{document['rss']:.4f} ({paper[name][0]})",
            f"{document['inefficiency'] * 100:.2f} % ({paper[name][1]})",
            f"{document['energy_planned_j'] / 1000:.2f} ({paper[name][2]})",
            "-" if measured is None else f"{measured / 1000:.2f}",
        )
    console.print(table)
    if "energy_measured_j" in coordinated:
        console.print(
            "measured energy = battery % drop x capacity x nominal voltage (1 % = "
            f"{mission.drone.battery_energy_j / 100:.0f} J); it includes takeoff and landing, which the plans do not"
        )
    saving = 1 - greedy["energy_planned_j"] / coordinated["energy_planned_j"]
    ratio = greedy["rss"] / max(coordinated["rss"], 1e-12)
    console.print(f"greedy plans {saving * 100:.1f} % less energy and misses the requirements {ratio:.0f}x more (RSS)")
    from mission.report import write_comparison, write_report

    for name in documents:
        write_report(out / name)
    index = write_comparison(out, list(documents))
    console.print(f"wrote {out}/coordinated and {out}/greedy; the report: {index}")
    _exit_now(0)


def _default_connect(args: argparse.Namespace) -> None:
    """Operator commands without ``--connect`` reach a router on this machine (``swarmsense router``'s default)."""
    from transport.router import LOCAL_ROUTER

    if not args.connect:
        args.connect = [LOCAL_ROUTER]


def _mode(args: argparse.Namespace) -> str:
    """``--mode``, else the ``--config`` file's ``mode``, else the command's default."""
    if getattr(args, "mode", None):
        return args.mode
    if args.config:
        import zenoh

        try:
            mode = json.loads(zenoh.Config.from_file(args.config).get_json("mode"))
        except Exception as exc:  # an unreadable or invalid file
            raise UsageError(f"--config: {args.config}: {exc}") from None
        if mode in ("peer", "client"):
            return mode
    return args.default_mode


def _mesh_config(args: argparse.Namespace, mode: str | None = None, admin: bool = False) -> MeshConfig:
    config_file = Path(args.config) if args.config else None
    if config_file is not None and not config_file.is_file():
        raise UsageError(f"--config: {config_file} is not a file")
    if args.lease < 100:
        raise UsageError("--lease must be at least 100 ms")
    return MeshConfig(
        mode=mode or _mode(args),
        listen=tuple(args.listen),
        connect=tuple(args.connect),
        multicast_scouting=args.multicast,
        lease_ms=args.lease,
        admin_space=admin,
        config_file=config_file,
    )


def _round_config(args: argparse.Namespace):
    from agents.mesh_bus import RoundConfig

    for name in ("join_timeout", "step_timeout", "finish_timeout"):
        if getattr(args, name) <= 0:
            raise UsageError(f"--{name.replace('_', '-')} must be positive")
    if args.run < 0:
        raise UsageError("--run must be >= 0")
    return RoundConfig(
        run=args.run, join_timeout=args.join_timeout, step_timeout=args.step_timeout, finish_timeout=args.finish_timeout
    )


def cmd_agent(args: argparse.Namespace, console: Console) -> int:
    from mission.agent_process import run_agents_blocking

    mission = load_mission(args.mission)
    mesh_config = _mesh_config(args)
    out = Path(args.out) if args.out else Path("runs") / f"{mission.mission.id}-agents"
    speed = _speed(args, mission)
    outcome = run_agents_blocking(
        mission,
        args.drone,
        mesh_config,
        out,
        _round_config(args),
        args.seed,
        fly=not args.plan_only,
        time_factor=speed,
        beta=args.beta,
    )
    errors = Console(stderr=True)
    if outcome.report is not None and outcome.code in (0, 4):
        report = outcome.report
        chosen = ", ".join(f"drone {d}: plan {k}" for d, k in outcome.selections.items())
        dropped = sum(report.dropped.values())
        console.print(
            f"run {report.run}: {chosen}; EPOS {report.epos_seconds:.3f} s, {report.sent} messages sent, "
            f"{dropped} dropped; wrote {out}/",
            markup=False,
            highlight=False,
        )
        for drone, flights in outcome.flights.items():
            flight = flights[-1]
            console.print(
                f"drone {drone}: {flight.status}, {len(flight.visits)} cells, {flight.time_s:.1f} s, "
                f"battery {flight.battery_start} -> {flight.battery_end} %",
                markup=False,
                highlight=False,
            )
    if outcome.code != 0:
        errors.print(f"swarmsense agent {args.drone}: {outcome.message}", markup=False, highlight=False, soft_wrap=True)
    if not outcome.clean_close:
        errors.print("swarmsense agent: the Zenoh session did not close in time; exiting hard", markup=False)
    _exit_now(outcome.code if outcome.clean_close else (outcome.code or 1))


def _speed(args: argparse.Namespace, mission) -> float:
    speed = float(getattr(args, "speed", 1.0) or 1.0)
    if not 0.1 <= speed <= 1000:
        raise UsageError("--speed must be within 0.1..1000")
    if speed != 1.0 and mission.fleet.driver == "tello" and not getattr(args, "plan_only", False):
        raise UsageError("--speed: real Tellos fly in real time (only emulated drones can be accelerated)")
    return speed


def _launch_options(args: argparse.Namespace, mission, out: Path, **overrides) -> LaunchOptions:
    from mission.launch import LaunchOptions

    if _mode(args) == "client" and not args.connect and not args.config:
        raise UsageError("--mode client needs --connect (a router's endpoint)")
    if args.agents_per_process < 1:
        raise UsageError("--agents-per-process must be at least 1")
    from mission.launch import parse_injections

    try:
        inject = parse_injections(getattr(args, "inject", []) or [], mission.fleet.ids)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    settings = dict(
        inject=inject,
        mission_path=Path(args.mission),
        out=out,
        agents_per_process=args.agents_per_process,
        mode=_mode(args),
        connect=tuple(args.connect),
        listen=tuple(args.listen),
        round=_round_config(args),
        seed=args.seed,
        config_file=Path(args.config) if args.config else None,
        mesh=_mesh_config(args),
        plan_only=args.plan_only,
        speed=_speed(args, mission),
        beta=args.beta,
    )
    settings.update(overrides)
    return LaunchOptions(**settings)


def run_launch(mission, options, console: Console, title: str) -> tuple[int, dict | None]:
    """Launch with progress bars and print the tables; (exit code, results document)."""
    from mission.launch import LaunchFailed, launch
    from transport.bridge import MeshError

    iterations = mission.epos.iterations
    members = len(mission.fleet.ids)
    flying = not options.plan_only and mission.fleet.driver != "none"
    from rich.console import Group
    from rich.live import Live

    from mission.dashboard import Dashboard

    progress = Progress(
        TextColumn("[bold]{task.description}"), BarColumn(), MofNCompleteColumn(), TimeElapsedColumn(), console=console
    )
    joined = progress.add_task(f"{title}: agents joined", total=members)
    epos = progress.add_task(f"{title}: EPOS iterations", total=iterations)
    trips = progress.add_task(f"{title}: trips done", total=members, visible=flying)
    # On a terminal, the same live view as `swarmsense watch`, under the progress bars.
    dashboard = Dashboard(mission.mission.id) if console.is_terminal else None
    live = Live(console=console, refresh_per_second=4, transient=True) if console.is_terminal else None
    last_draw = [0.0]
    announced: list[str] = []

    def update(p) -> None:
        if p.endpoint and not announced:
            announced.append(p.endpoint)
            console.print(
                f"{title}: to follow it from another terminal: "
                f"swarmsense watch {mission.mission.id} --connect {p.endpoint}",
                soft_wrap=True,
                markup=False,
                highlight=False,
            )
            console.file.flush()
        progress.update(joined, completed=p.joined)
        progress.update(epos, completed=iterations if p.done == members else max(0, p.iteration + 1))
        progress.update(trips, completed=len(p.landed))
        if live is not None and dashboard is not None and time.monotonic() - last_draw[0] > 0.25:
            live.update(Group(progress, dashboard.render()))
            last_draw[0] = time.monotonic()

    try:
        with live if live is not None else contextlib.nullcontext():
            document = asyncio.run(launch(mission, options, update, dashboard))
    except (LaunchFailed, MeshError) as exc:
        Console(stderr=True).print(f"swarmsense launch: {exc}", markup=False, highlight=False, soft_wrap=True)
        return 3, None
    except asyncio.CancelledError:
        Console(stderr=True).print("swarmsense launch: terminated; the agents and the emulator were stopped")
        return 143, None
    console.print(_summary_table(f"{title}: {members} agents over Zenoh", document))
    if flying:
        console.print(_flight_table(f"{title}: flights", document))
    console.print(f"{title}: {_totals(document)}")
    mesh = document["epos"]["mesh"]
    console.print(
        f"{title}: EPOS phase {document['epos']['seconds']:.3f} s "
        f"({document['epos']['seconds'] / iterations * 1000:.2f} ms per iteration) in {mesh['processes']} processes; "
        f"{mesh['messages_per_iteration']:.0f} messages and {mesh['bytes_per_iteration'] / 1000:.1f} kB per iteration; "
        f"dropped {sum(mesh['dropped'].values())}"
    )
    if flying:
        console.print(
            f"{title}: measured energy {document['energy_measured_j'] / 1000:.2f} kJ "
            "(battery % x capacity x nominal voltage: 1 % = "
            f"{mission.drone.battery_energy_j / 100:.0f} J per drone)"
        )
        failed = document.get("failed_drones", [])
        if failed:
            errors = Console(stderr=True)
            for drone in document["drones"]:
                if drone["id"] in failed:
                    errors.print(
                        f"drone {drone['id']}: flight {drone.get('flight')}: {drone.get('error')}", markup=False
                    )
            return 4, document
    return 0, document


def _flight_table(title: str, document: dict) -> Table:
    """The paper's Table 2: battery, visited cells, time, measured and planned power per drone."""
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


def cmd_launch(args: argparse.Namespace, console: Console) -> int:
    mission = load_mission(args.mission)
    out = Path(args.out) if args.out else Path("runs") / f"{mission.mission.id}-launch"
    options = _launch_options(args, mission, out)
    code, _ = run_launch(mission, options, console, mission.mission.id)
    if code in (0, 4):
        from mission.report import write_report

        index = write_report(out)
        console.print(f"wrote {out}/ (report: {index})")
    _exit_now(code)


def cmd_emulate(args: argparse.Namespace, console: Console) -> int:
    from mission.emulation import FaultSpecError, emulator_configs, parse_faults, serve

    mission = load_mission(args.mission)
    try:
        faults = parse_faults(args.drop_reply, args.silent, args.sag, args.silent_trip, args.drain)
        configs = emulator_configs(mission, _speed(args, mission), faults, args.drone or None)
    except FaultSpecError as exc:
        raise UsageError(str(exc)) from None

    def ready(fleet) -> None:
        hosts = " ".join(c.host for c in configs)
        print(f"emulating {len(configs)} Tello drones at speed {configs[0].time_factor:g}: {hosts}", flush=True)

    try:
        asyncio.run(serve(configs, ready, Path(args.log) if args.log else None))
    except OSError as exc:
        raise UsageError(f"cannot bind an emulated drone: {exc}") from None
    return 0


def cmd_report(args: argparse.Namespace, console: Console) -> int:
    from mission.report import ReportError, write_comparison, write_report

    run_dir = Path(args.run_dir)
    cases = [c for c in ("coordinated", "greedy") if (run_dir / c / "results.json").is_file()]
    try:
        if not (run_dir / "results.json").is_file() and cases:
            for case in cases:
                console.print(f"wrote {write_report(run_dir / case)}")
            index = write_comparison(run_dir, cases)
        else:
            index = write_report(run_dir)
    except (ReportError, KeyError) as exc:
        raise UsageError(str(exc)) from None
    console.print(f"wrote {index}")
    return 0


def cmd_watch(args: argparse.Namespace, console: Console) -> int:
    from mission.watch import watch
    from transport.keys import KeySpace

    try:
        KeySpace(args.mission_id)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    _default_connect(args)
    config = _mesh_config(args)
    if args.snapshot:
        console = Console(width=args.width, force_terminal=False, color_system=None)
    try:
        record = Path(args.record) if args.record else None
        dashboard = asyncio.run(
            watch(args.mission_id, config, console, duration=args.duration, live=not args.snapshot, record=record)
        )
    except KeyboardInterrupt:
        return 130
    if args.snapshot:
        console.print(dashboard.render())
    _exit_now(0)


def cmd_replay(args: argparse.Namespace, console: Console) -> int:
    from mission.report import ReportError, load_run
    from mission.watch import replay
    from transport.bridge import Mesh

    try:
        mission, _ = load_run(Path(args.run_dir))
    except ReportError as exc:
        raise UsageError(str(exc)) from None

    _default_connect(args)

    async def main() -> int:
        async with await Mesh.open(_mesh_config(args)) as mesh:
            await asyncio.sleep(args.wait)  # let watchers connect and subscribe
            return await replay(Path(args.run_dir), mesh, mission.mission.id, args.speed)

    count = asyncio.run(main())
    console.print(f"replayed {count} samples of {args.run_dir} as mission {mission.mission.id}")
    _exit_now(0)


def _send_control(args: argparse.Namespace, body: dict) -> bool:
    """Publish one operator command on ``swarmsense/<mission>/control``; whether an agent listened."""
    from transport.bridge import Mesh
    from transport.envelope import pack
    from transport.keys import KeySpace

    try:
        keys = KeySpace(args.mission_id)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    _default_connect(args)

    async def main() -> bool:
        async with await Mesh.open(_mesh_config(args)) as mesh:
            publisher = mesh.publisher(keys.control, express=True)
            unmatched = await mesh.wait_matching([publisher], args.timeout)
            publisher.put(pack(keys.mission, 0, 0, 0, body))
            await asyncio.sleep(0.2)  # let the message leave before the session closes
            return not unmatched

    return asyncio.run(main())


def cmd_replan(args: argparse.Namespace, console: Console) -> int:
    body: dict = {"command": "replan"}
    if args.requirements:
        try:
            body["requirements"] = [float(v) for v in args.requirements.split(",")]
        except ValueError:
            raise UsageError("--requirements: comma-separated seconds per cell, e.g. 60,0,60,...") from None
    _report_control(args, console, "replan", "a re-plan", _send_control(args, body))


def _report_control(args: argparse.Namespace, console: Console, command: str, what: str, heard: bool) -> NoReturn:
    if not heard:
        Console(stderr=True).print(
            f"swarmsense {command}: sent {what}, but no agent of {args.mission_id} was listening"
        )
        _exit_now(1)
    console.print(f"sent {what} to mission {args.mission_id}")
    _exit_now(0)


def cmd_land_all(args: argparse.Namespace, console: Console) -> int:
    if args.emergency and not args.yes:
        raise UsageError("--emergency cuts the motors of every drone (they fall): add --yes to confirm")
    heard = _send_control(args, {"command": "land-all", "emergency": bool(args.emergency)})
    what = "emergency (motors off)" if args.emergency else "land-all"
    _report_control(args, console, "land-all", what, heard)


def cmd_deploy_secure(args: argparse.Namespace, console: Console) -> int:
    from transport.keys import KeySpace
    from transport.security import write_profile

    mission = load_mission(args.mission)
    for endpoint in [*args.connect, *args.listen]:
        if not endpoint.startswith("tls/"):
            raise UsageError(f"{endpoint}: the secured profile serves TLS only (tls/HOST:PORT)")
    profile = write_profile(
        Path(args.out),
        KeySpace(mission.mission.id),
        mission.fleet.ids,
        args.router_host or ["127.0.0.1", "localhost"],
        args.connect or ["tls/127.0.0.1:7447"],
        args.listen or ["tls/[::]:7447"],
        Path(args.install_dir) if args.install_dir else None,
    )
    table = Table(title=f"security profile of mission {mission.mission.id} in {profile.folder}")
    table.add_column("file")
    table.add_column("for")
    table.add_row("ca.pem", "everyone: the CA that signed every certificate (its key is not kept)")
    table.add_row("router.json5, router.pem, router-key.pem", "every router (site and cloud): mTLS, users, ACL")
    table.add_row("users.txt", "the routers' user/password dictionary")
    table.add_row("operator.json5, operator.pem, operator-key.pem", "watch, land-all, replan (the only control)")
    for agent in mission.fleet.ids:
        table.add_row(f"agent-{agent}.json5, agent-{agent}.pem, agent-{agent}-key.pem", f"agent {agent} only")
    console.print(table)
    console.print(
        "Use: swarmsense router --config router.json5 [--connect tls/<cloud>:7447]; "
        "swarmsense agent MISSION --drone K --config agent-K.json5; swarmsense watch ID --config operator.json5"
    )
    return 0


def cmd_router(args: argparse.Namespace, console: Console) -> int:
    from transport.router import DEFAULT_LISTEN, serve

    if not args.listen and not args.config:
        args.listen = [DEFAULT_LISTEN]
    config = _mesh_config(args, mode="router", admin=True)

    def ready(zid: str, locators: list[str]) -> None:
        print(f"router {zid} listening on {' '.join(locators)}", flush=True)

    asyncio.run(serve(config, ready))
    _exit_now(0)


def _zenoh_flags(parser: argparse.ArgumentParser, modes: bool = True, default_mode: str = "peer") -> None:
    parser.set_defaults(default_mode=default_mode)
    if modes:
        parser.add_argument(
            "--mode",
            choices=["peer", "client"],
            help=f"Zenoh mode (default: the --config file's, else {default_mode})",
        )
    parser.add_argument("--connect", action="append", default=[], metavar="EP", help="Zenoh endpoint to connect to")
    parser.add_argument("--listen", action="append", default=[], metavar="EP", help="Zenoh endpoint to listen on")
    parser.add_argument("--config", metavar="FILE", help="Zenoh JSON5 configuration file (zenohd's keys)")
    parser.add_argument(
        "--multicast", action="store_true", help="enable Zenoh multicast scouting (off: explicit endpoints only)"
    )
    parser.add_argument(
        "--lease", type=int, default=1000, metavar="MS", help="link lease: a silent peer is gone after MS ms (1000)"
    )


def _round_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--run", type=int, default=1, help="round number (grows with every re-planning; default 1)")
    parser.add_argument("--seed", type=int, help="override plans.seed")
    parser.add_argument("--join-timeout", type=float, default=60.0, help="seconds to wait for every member (60)")
    parser.add_argument("--step-timeout", type=float, default=5.0, help="longest silence mid-round, seconds (5)")
    parser.add_argument(
        "--finish-timeout", type=float, default=30.0, help="seconds to wait for the others after finishing (30)"
    )


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="swarmsense", description="UAV swarm intelligence for distributed sensing.")
    sub = parser.add_subparsers(dest="command", required=True)

    epos = sub.add_parser("epos", help="run a Java EPOS epos.properties on an EPOS dataset")
    epos.add_argument("conf", help="epos.properties")
    epos.add_argument("--out", help="output folder (default output/<dataset>)")
    epos.add_argument("--datasets", help="folder holding datasets/<dataset> (default: the working directory)")
    epos.add_argument(
        "--relative", action="store_true", help="resolve datasets/ next to CONF instead of the working directory"
    )
    epos.add_argument(
        "--java-compat", action="store_true", help="reproduce the Java RSS defect (target always z-scored)"
    )
    epos.set_defaults(handler=cmd_epos)

    plan = sub.add_parser("plan", help="generate every drone's plans and choose among them with EPOS, in-process")
    plan.add_argument("mission", help="mission file (TOML)")
    plan.add_argument("--out", help="run folder (default runs/<mission>-plan-seed<seed>)")
    plan.add_argument("--beta", type=float, help="override epos.beta (1 = the paper's greedy baseline)")
    plan.add_argument("--seed", type=int, help="override plans.seed")
    plan.add_argument("--json", action="store_true", help="print the headline figures as JSON")
    plan.set_defaults(handler=cmd_plan)

    demo = sub.add_parser("demo", help="the paper's mission end to end on 10 emulated drones, coordinated and greedy")
    demo.add_argument("--out", default="runs/demo", help="output folder (default runs/demo)")
    demo.add_argument("--speed", type=float, default=50.0, help="time factor of the emulated flights (50)")
    demo.add_argument("--plan-only", action="store_true", help="plan over the mesh but do not fly")
    demo.set_defaults(handler=cmd_demo)

    agent = sub.add_parser("agent", help="the per-device agent process: plan, coordinate over Zenoh, record")
    agent.add_argument("mission", help="mission file (TOML)")
    agent.add_argument(
        "--drone", type=int, action="append", required=True, metavar="K", help="drone id (repeat to host several)"
    )
    agent.add_argument("--out", help="run folder for agent-<K>/ (default runs/<mission>-agents)")
    agent.add_argument("--plan-only", action="store_true", help="stop after planning (do not fly)")
    agent.add_argument("--speed", type=float, default=1.0, help="time factor of an emulated fleet (1)")
    agent.add_argument("--beta", type=float, help="override epos.beta (1 = the greedy baseline)")
    _zenoh_flags(agent)
    _round_flags(agent)
    agent.set_defaults(handler=cmd_agent)

    launch = sub.add_parser("launch", help="start every agent process on this machine and collect the run")
    launch.add_argument("mission", help="mission file (TOML)")
    launch.add_argument("--plan-only", action="store_true", help="stop after planning (do not fly)")
    launch.add_argument("--speed", type=float, default=1.0, help="time factor of an emulated fleet (1)")
    launch.add_argument("--beta", type=float, help="override epos.beta (1 = the greedy baseline)")
    launch.add_argument(
        "--inject",
        action="append",
        default=[],
        metavar="FAULT",
        help="kill-agent:K:planning|flying, freeze-agent:K:planning|flying, drone-silent:K:SECONDS, "
        "battery-sag:K:FACTOR, lose-reply:K:N (repeatable)",
    )
    launch.add_argument("--agents-per-process", type=int, default=1, metavar="M", help="drones per process (1)")
    launch.add_argument("--out", help="run folder (default runs/<mission>-launch)")
    _zenoh_flags(launch)
    _round_flags(launch)
    launch.set_defaults(handler=cmd_launch)

    emulate = sub.add_parser("emulate", help="Tello SDK emulators for the mission's fleet (UDP, 127.0.0.x:8889)")
    emulate.add_argument("mission", help="mission file (TOML)")
    emulate.add_argument("--speed", type=float, default=1.0, help="time factor: motions take 1/X of real time (1)")
    emulate.add_argument("--log", help="write every drone's command log (JSON) here on exit")
    emulate.add_argument(
        "--drone", type=int, action="append", default=[], metavar="K", help="emulate only drone K (repeatable)"
    )
    emulate.add_argument("--drop-reply", action="append", default=[], metavar="DRONE:N", help="never send reply N")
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
    emulate.set_defaults(handler=cmd_emulate)

    report = sub.add_parser("report", help="regenerate a run folder's report/ from its records (no mesh, no drones)")
    report.add_argument("run_dir", help="a run folder of plan, launch or demo (a demo folder: both cases)")
    report.set_defaults(handler=cmd_report)

    watch = sub.add_parser("watch", help="a live dashboard of a mission on the mesh (read-only)")
    watch.add_argument("mission_id", help="the mission's id (its key-space swarmsense/<id>)")
    watch.add_argument("--duration", type=float, help="stop after this many seconds (default: until Ctrl-C)")
    watch.add_argument("--snapshot", action="store_true", help="no live view: print the final frame as text")
    watch.add_argument("--width", type=int, default=120, help="width of the --snapshot frame (120)")
    watch.add_argument(
        "--record", metavar="FILE", help="append every sample, event and membership change received (JSON lines)"
    )
    # A client: a read-only observer reaches everything through the router or peer it connects to
    # (a peer without listen endpoints would get nothing routed through a router).
    _zenoh_flags(watch, default_mode="client")
    watch.set_defaults(handler=cmd_watch)

    replay = sub.add_parser("replay", help="publish a recorded run's telemetry and events on the mesh again")
    replay.add_argument("run_dir", help="a run folder of launch or demo")
    replay.add_argument("--speed", type=float, default=1.0, help="replay this many times faster (1)")
    replay.add_argument("--wait", type=float, default=1.0, help="seconds to wait for watchers before starting (1)")
    _zenoh_flags(replay, default_mode="client")
    replay.set_defaults(handler=cmd_replay)

    land = sub.add_parser("land-all", help="land every drone of a mission now (or cut the motors: --emergency)")
    land.add_argument("mission_id", help="the mission's id")
    land.add_argument("--emergency", action="store_true", help="cut the motors instead of landing (drones fall)")
    land.add_argument("--yes", action="store_true", help="confirm --emergency")
    land.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for a listening agent (3)")
    _zenoh_flags(land, default_mode="client")
    land.set_defaults(handler=cmd_land_all)

    replan = sub.add_parser("replan", help="ask a running mission to re-plan (optionally with new requirements)")
    replan.add_argument("mission_id", help="the mission's id")
    replan.add_argument("--requirements", help="new seconds per cell, comma-separated (cell id = row * cols + col)")
    replan.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for a listening agent (3)")
    _zenoh_flags(replan, default_mode="client")
    replan.set_defaults(handler=cmd_replan)

    deploy = sub.add_parser("deploy", help="deployment across machines")
    deploy_sub = deploy.add_subparsers(dest="deploy_command", required=True)
    secure = deploy_sub.add_parser(
        "secure", help="a CA, certificates, users and an access-control policy for a mission's fleet"
    )
    secure.add_argument("mission", help="mission file (TOML): its id and fleet")
    secure.add_argument("--out", required=True, help="folder to write the profile into")
    secure.add_argument(
        "--router-host", action="append", default=[], metavar="HOST",
        help="a name or IP address the routers are reached at (repeatable; default 127.0.0.1, localhost)",
    )  # fmt: skip
    secure.add_argument(
        "--connect", action="append", default=[], metavar="EP",
        help="the router endpoint agents and the operator connect to (default tls/127.0.0.1:7447)",
    )  # fmt: skip
    secure.add_argument(
        "--listen", action="append", default=[], metavar="EP", help="where routers listen (default tls/[::]:7447)"
    )
    secure.add_argument(
        "--install-dir", metavar="DIR", help="where the files will be installed (paths in the configs; default --out)"
    )
    secure.set_defaults(handler=cmd_deploy_secure)

    router = sub.add_parser("router", help="a Zenoh router for multi-machine deployments")
    _zenoh_flags(router, modes=False)
    router.set_defaults(handler=cmd_router)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    console = Console()
    errors = Console(stderr=True)
    try:
        return int(args.handler(args, console))
    except (MissionError, PropertiesError, UsageError, MeshConfigError) as exc:
        errors.print(f"swarmsense {args.command}: {exc}", markup=False, highlight=False, soft_wrap=True)
        return 2
    except NoPlanSelectable as exc:
        errors.print(f"swarmsense {args.command}: {exc}", markup=False, highlight=False, soft_wrap=True)
        return 1
    except KeyboardInterrupt:
        errors.print("interrupted")
        return 130


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
