"""The operator's commands on a running mission: ``watch`` and ``replay`` (views), ``replan`` and
``land-all`` (control), and ``deploy secure`` (a deployment profile)."""

from __future__ import annotations

import argparse
import asyncio
from pathlib import Path
from typing import TYPE_CHECKING, NoReturn

from swarmsense.mission.cli.common import (
    UsageError,
    default_connect,
    exit_now,
    lazy_console,
    mesh_config_from,
    rich_console,
    web_flags,
    zenoh_flags,
)

if TYPE_CHECKING:
    from rich.console import Console


def cmd_watch(args: argparse.Namespace, console: Console) -> int:
    from swarmsense.mission.live.watch import WatchOptions, watch
    from swarmsense.mission.live.web import WebError, web_address
    from swarmsense.mission.model.mission_file import load_mission
    from swarmsense.transport.keys import KeySpace

    if args.mission_id.endswith(".toml") and Path(args.mission_id).is_file():
        args.mission_id = load_mission(args.mission_id).mission.id  # (a mission file names its id)
    try:
        KeySpace(args.mission_id)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    default_connect(args)
    config = mesh_config_from(args)
    if args.snapshot:
        console = lazy_console(width=args.width, force_terminal=False, color_system=None)
    try:
        web = web_address(args.web, args.web_cert, args.web_key) if args.web else None
        record = Path(args.record) if args.record else None
        options = WatchOptions(duration=args.duration, live=not args.snapshot, record=record, web=web)
        follow = watch(args.mission_id, config, rich_console(console), options)
        dashboard = asyncio.run(follow)
    except KeyboardInterrupt:
        return 130
    except WebError as exc:
        raise UsageError(str(exc)) from None
    if args.snapshot:
        console.print(dashboard.render())
    exit_now(0)


def cmd_replay(args: argparse.Namespace, console: Console) -> int:
    from swarmsense.mission.live.watch import replay, replay_recording
    from swarmsense.mission.results.report import ReportError, load_run
    from swarmsense.transport.bridge import Mesh

    source = Path(args.run_dir)
    if source.is_file():  # a recording of ``watch --record`` (MCAP or JSON lines)
        default_connect(args)

        async def again() -> int:
            async with await Mesh.open(mesh_config_from(args)) as mesh:
                await asyncio.sleep(args.wait)
                return await replay_recording(source, mesh, args.speed)

        try:
            count = asyncio.run(again())
        except (OSError, ValueError, KeyError) as exc:
            raise UsageError(f"{source}: not a recording ({exc})") from None
        console.print(f"replayed {count} messages of the recording {source}")
        exit_now(0)
    try:
        mission, _ = load_run(source)
    except ReportError as exc:
        raise UsageError(str(exc)) from None

    default_connect(args)

    async def main() -> int:
        async with await Mesh.open(mesh_config_from(args)) as mesh:
            await asyncio.sleep(args.wait)  # let watchers connect and subscribe
            return await replay(source, mesh, mission.mission.id, args.speed)

    count = asyncio.run(main())
    console.print(f"replayed {count} samples of {args.run_dir} as mission {mission.mission.id}")
    exit_now(0)


def _send_control(args: argparse.Namespace, body: dict) -> bool:
    """Publish one operator command on ``swarmsense/<mission>/control``; whether an agent listened."""
    from swarmsense.transport.bridge import Mesh
    from swarmsense.transport.envelope import pack
    from swarmsense.transport.keys import KeySpace

    try:
        keys = KeySpace(args.mission_id)
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    default_connect(args)

    async def main() -> bool:
        async with await Mesh.open(mesh_config_from(args)) as mesh:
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
        lazy_console(stderr=True).print(
            f"swarmsense {command}: sent {what}, but no agent of {args.mission_id} was listening"
        )
        exit_now(1)
    console.print(f"sent {what} to mission {args.mission_id}")
    exit_now(0)


def cmd_land_all(args: argparse.Namespace, console: Console) -> int:
    if args.emergency and not args.yes:
        raise UsageError("--emergency cuts the motors of every drone (they fall): add --yes to confirm")
    heard = _send_control(args, {"command": "land-all", "emergency": bool(args.emergency)})
    what = "emergency (motors off)" if args.emergency else "land-all"
    _report_control(args, console, "land-all", what, heard)


def cmd_deploy_secure(args: argparse.Namespace, console: Console) -> int:
    from swarmsense.mission.model.mission_file import load_mission
    from swarmsense.transport.keys import KeySpace
    from swarmsense.transport.security import Reach, write_profile

    mission = load_mission(args.mission)
    for endpoint in [*args.connect, *args.listen]:
        if not endpoint.startswith("tls/"):
            raise UsageError(f"{endpoint}: the secured profile serves TLS only (tls/HOST:PORT)")
    profile = write_profile(
        Path(args.out),
        KeySpace(mission.mission.id),
        mission.fleet.ids,
        Reach(
            args.router_host or ["127.0.0.1", "localhost"],
            args.connect or ["tls/127.0.0.1:7447"],
            args.listen or ["tls/[::]:7447"],
        ),
        Path(args.install_dir) if args.install_dir else None,
    )
    from rich.table import Table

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


def register(sub: argparse._SubParsersAction) -> None:
    """Add this group's commands to the ``swarmsense`` parser."""
    watch = sub.add_parser("watch", help="a live dashboard of a mission on the mesh (read-only)")
    watch.add_argument("mission_id", help="the mission's id (its key-space swarmsense/<id>), or its mission file")
    watch.add_argument("--duration", type=float, help="stop after this many seconds (default: until Ctrl-C)")
    watch.add_argument("--snapshot", action="store_true", help="no live view: print the final frame as text")
    watch.add_argument("--width", type=int, default=120, help="width of the --snapshot frame (120)")
    watch.add_argument(
        "--record", metavar="FILE",
        help="record every message received: MCAP for FILE.mcap (Foxglove, Lichtblick), else JSON lines",
    )  # fmt: skip
    web_flags(watch, "also serve the live view to browsers")
    # A client: a read-only observer reaches everything through the router or peer it connects to
    # (a peer without listen endpoints would get nothing routed through a router).
    zenoh_flags(watch, default_mode="client")
    watch.set_defaults(handler=cmd_watch)

    replay = sub.add_parser("replay", help="publish a recorded run's telemetry and events on the mesh again")
    replay.add_argument("run_dir", help="a run folder of launch or demo, or a recording (FILE.mcap, JSON lines)")
    replay.add_argument("--speed", type=float, default=1.0, help="replay this many times faster (1)")
    replay.add_argument("--wait", type=float, default=1.0, help="seconds to wait for watchers before starting (1)")
    zenoh_flags(replay, default_mode="client")
    replay.set_defaults(handler=cmd_replay)

    land = sub.add_parser("land-all", help="land every drone of a mission now (or cut the motors: --emergency)")
    land.add_argument("mission_id", help="the mission's id")
    land.add_argument("--emergency", action="store_true", help="cut the motors instead of landing (drones fall)")
    land.add_argument("--yes", action="store_true", help="confirm --emergency")
    land.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for a listening agent (3)")
    zenoh_flags(land, default_mode="client")
    land.set_defaults(handler=cmd_land_all)

    replan = sub.add_parser("replan", help="ask a running mission to re-plan (optionally with new requirements)")
    replan.add_argument("mission_id", help="the mission's id")
    replan.add_argument("--requirements", help="new seconds per cell, comma-separated (cell id = row * cols + col)")
    replan.add_argument("--timeout", type=float, default=3.0, help="seconds to wait for a listening agent (3)")
    zenoh_flags(replan, default_mode="client")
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
