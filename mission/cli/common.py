"""What the command groups share: exit paths, progress bars, the Zenoh and round flags."""

from __future__ import annotations

import argparse
import importlib.resources
import json
import os
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any, NoReturn, cast

from swarmsense.transport.config import DEFAULT_LEASE_MS, MeshConfig, Mode

if TYPE_CHECKING:  # (rich is imported by the commands that print with it: not by `--help` or an agent)
    from rich.console import Console
    from rich.progress import Progress


class LazyConsole:
    """rich's ``Console``, made (and rich imported) when a command first prints with it.

    ``main`` hands one to every command; the agent process prints plain lines and never pays
    for rich (a tenth of its start-up)."""

    def __init__(self, **options: Any) -> None:
        self._options = options
        self._console: Console | None = None

    def real(self) -> Console:
        if self._console is None:
            from rich.console import Console

            self._console = Console(**self._options)
        return self._console

    def __getattr__(self, name: str) -> Any:
        return getattr(self.real(), name)


def lazy_console(**options: Any) -> Console:
    """A ``LazyConsole`` where a ``Console`` is expected."""
    return cast("Console", LazyConsole(**options))


def rich_console(console: Console) -> Console:
    """The ``Console`` itself behind a lazy one: rich's ``Live`` and ``Progress`` hold it and use it
    as a context manager, which a proxy's ``__getattr__`` cannot stand in for."""
    return console.real() if isinstance(console, LazyConsole) else console


def exit_now(code: int) -> NoReturn:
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


def progress_bars(console: Console) -> Progress:
    from rich.progress import BarColumn, MofNCompleteColumn, Progress, TextColumn, TimeElapsedColumn

    return Progress(
        TextColumn("[bold]{task.description}"),
        BarColumn(),
        MofNCompleteColumn(),
        TimeElapsedColumn(),
        console=rich_console(console),
        transient=True,
        disable=not console.is_terminal,
    )


def default_connect(args: argparse.Namespace) -> None:
    """Operator commands without ``--connect`` reach a router on this machine (``swarmsense router``'s default)."""
    from swarmsense.transport.router import LOCAL_ROUTER

    if not args.connect:
        args.connect = [LOCAL_ROUTER]


def zenoh_mode(args: argparse.Namespace) -> Mode:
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


def mesh_config_from(args: argparse.Namespace, mode: Mode | None = None, admin: bool = False) -> MeshConfig:
    config_file = Path(args.config) if args.config else None
    if config_file is not None and not config_file.is_file():
        raise UsageError(f"--config: {config_file} is not a file")
    if args.lease < 100:
        raise UsageError("--lease must be at least 100 ms")
    return MeshConfig(
        mode=mode or zenoh_mode(args),
        listen=tuple(args.listen),
        connect=tuple(args.connect),
        multicast_scouting=args.multicast,
        lease_ms=args.lease,
        admin_space=admin,
        config_file=config_file,
    )


def round_config(args: argparse.Namespace):
    from swarmsense.agents.mesh_bus import RoundConfig

    for name in ("join_timeout", "step_timeout", "finish_timeout"):
        if getattr(args, name) <= 0:
            raise UsageError(f"--{name.replace('_', '-')} must be positive")
    if args.run < 0:
        raise UsageError("--run must be >= 0")
    return RoundConfig(
        run=args.run, join_timeout=args.join_timeout, step_timeout=args.step_timeout, finish_timeout=args.finish_timeout
    )


def time_factor(args: argparse.Namespace, mission) -> float:
    speed = float(getattr(args, "speed", 1.0) or 1.0)
    if not 0.1 <= speed <= 1000:
        raise UsageError("--speed must be within 0.1..1000")
    if speed != 1.0 and mission.fleet.driver == "tello" and not getattr(args, "plan_only", False):
        raise UsageError("--speed: real Tellos fly in real time (only emulated drones can be accelerated)")
    return speed


def placed_mission(mission, addresses: str | None, drones: list[int] | None, flying: bool):
    """The mission with its drones' addresses from ``--addresses FILE`` (``swarmsense emulate
    --addresses``); a flight refused up front when a drone it drives has no host still."""
    from swarmsense.mission.model.addresses import read_addresses, unplaced, with_addresses

    if addresses:
        mission = with_addresses(mission, read_addresses(Path(addresses)))
    if flying and mission.fleet.driver != "none" and (missing := unplaced(mission, drones)):
        raise UsageError(
            f"drone {missing[0]} has no host: an emulated drone gets its address when its fleet starts; give "
            "--addresses FILE, as written by `swarmsense emulate MISSION --addresses FILE`"
        )
    return mission


def mesh_method(args: argparse.Namespace, mission) -> str:
    """The choice method an agent process runs (``--method``, else the mission's): one of the EPOS
    family (``agents.choice.mesh_params``) or cohda (a round its messages can carry), and a
    ``--beta`` it does not overrule."""
    from swarmsense.agents.choice import mesh_params, mesh_protocol
    from swarmsense.mission.model.plans import epos_params

    name = getattr(args, "method", None) or mission.choice.method
    beta = getattr(args, "beta", None)  # (the demo has none)
    try:  # (a MethodError is a ValueError too)
        tuned = mesh_params(epos_params(mission, beta), name)
        if mesh_protocol(name) == "cohda":
            from swarmsense.agents.cohda_wire import check_fits

            check_fits(len(mission.fleet.ids), len(mission.requirements()))
    except ValueError as exc:
        raise UsageError(str(exc)) from None
    if beta is not None and tuned.beta != beta:
        raise UsageError(f"--beta {beta:g} contradicts choice method {name!r} (beta {tuned.beta:g})")
    return name


def zenoh_flags(parser: argparse.ArgumentParser, modes: bool = True, default_mode: str = "peer") -> None:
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
        "--lease",
        type=int,
        default=DEFAULT_LEASE_MS,
        metavar="MS",
        help=f"link lease: a silent peer's links close after MS ms ({DEFAULT_LEASE_MS}); it counts as gone "
        "if its token is not back 1 s later",
    )


def round_flags(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--run", type=int, default=1, help="round number (grows with every re-planning; default 1)")
    parser.add_argument("--seed", type=int, help="override plans.seed")
    parser.add_argument("--join-timeout", type=float, default=60.0, help="seconds to wait for every member (60)")
    parser.add_argument("--step-timeout", type=float, default=5.0, help="longest silence mid-round, seconds (5)")
    parser.add_argument(
        "--finish-timeout", type=float, default=30.0, help="seconds to wait for the others after finishing (30)"
    )


def example_mission(name: str = "paper.toml") -> Path:
    """An example mission shipped inside the package (``swarmsense.examples``): the same file from a
    checkout (``examples/``) and from an installed wheel, whatever the working directory."""
    path = Path(str(importlib.resources.files("swarmsense.examples") / name))
    if not path.is_file():
        raise UsageError(f"{name}: not among the installed example missions ({path.parent})")
    return path


def web_flags(parser: argparse.ArgumentParser, what: str) -> None:
    """``--web`` and, for HTTPS, ``--web-cert``/``--web-key`` (``mission.live.web.web_address``)."""
    parser.add_argument("--web", metavar="[HOST:]PORT", help=f"{what} (read-only; host 127.0.0.1)")
    parser.add_argument(
        "--web-cert", metavar="PEM",
        help="serve --web over HTTPS with this certificate, e.g. a deploy profile's router.pem",
    )  # fmt: skip
    parser.add_argument("--web-key", metavar="PEM", help="its private key (default: NAME-key.pem beside NAME.pem)")
