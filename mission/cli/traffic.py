"""``swarmsense traffic``: a living map's vehicles from elsewhere, and a look at them.

``traffic fcd`` converts SUMO's floating car data (``sumo --fcd-output``) into the trajectory
format a mission's ``[map] traffic`` reads (``mission.model.traffic_files``); ``traffic show``
draws a mission's vehicles over its map at a few instants (the strip a run folder gets).
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import TYPE_CHECKING

from swarmsense.mission.cli.common import UsageError

if TYPE_CHECKING:
    from rich.console import Console


def map_size(path: str) -> tuple[float, float]:
    """A mission file's ``map.width_cm`` and ``height_cm``, read without the rest: the file may name
    the trajectory file this command is about to write as its ``traffic``."""
    from swarmsense.mission.model.mission_file import tomllib

    try:
        spec = tomllib.loads(Path(path).read_text(encoding="utf-8"))["map"]
        size = float(spec["width_cm"]), float(spec["height_cm"])
    except OSError as exc:
        raise UsageError(f"--mission: {path}: cannot read it ({exc.strerror or exc})") from None
    except (ValueError, KeyError, TypeError) as exc:
        said = f"--mission: {path}: no map.width_cm and map.height_cm to put the vehicles on ({exc})"
        raise UsageError(said) from None
    if not all(v > 0 for v in size):
        raise UsageError(f"--mission: {path}: map.width_cm and map.height_cm must be positive")
    return size


def cmd_fcd(args: argparse.Namespace, console: Console) -> int:
    from swarmsense.mission.model.traffic_files import TrajectoryError, fcd_rows, read_trajectories, write_trajectories

    width, height = map_size(args.mission)
    if args.cm_per_m is not None and not args.cm_per_m > 0:
        raise UsageError(f"--cm-per-m: must be positive, got {args.cm_per_m:g}")
    if not args.time_scale > 0:
        raise UsageError(f"--time-scale: must be positive, got {args.time_scale:g}")
    try:
        rows = fcd_rows(Path(args.fcd), (width, height), args.cm_per_m, args.time_scale)
    except TrajectoryError as exc:
        raise UsageError(str(exc)) from None
    out = Path(args.out)
    count = write_trajectories(out, rows)
    vehicles = len(read_trajectories(out))  # (read back: what the mission will read)
    console.print(f'wrote {out}: {count} rows of {vehicles} vehicles; in the mission: traffic = "{out.name}"')
    return 0


def cmd_show(args: argparse.Namespace, console: Console) -> int:
    from swarmsense.mission.model.mission_file import load_mission
    from swarmsense.mission.model.sensing_image import write_traffic_png

    mission = load_mission(args.mission)
    written = write_traffic_png(mission, Path(args.out))
    if written is None:
        raise UsageError(f"{args.mission}: the map has no traffic (set [map] traffic)")
    console.print(f"wrote {written}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    traffic = sub.add_parser("traffic", help="a living map's vehicles: convert SUMO output, draw them")
    which = traffic.add_subparsers(dest="traffic_command", required=True)
    fcd = which.add_parser("fcd", help="SUMO FCD XML (sumo --fcd-output) as a trajectory CSV for [map] traffic")
    fcd.add_argument("fcd", help="the FCD XML file")
    fcd.add_argument("--mission", required=True, help="the mission whose map the vehicles are put on")
    fcd.add_argument("--out", required=True, help="the CSV to write (vehicle,t_s,x_cm,y_cm)")
    fcd.add_argument(
        "--cm-per-m", type=float, help="map cm per network metre (default: the network's extent fitted to the map)"
    )
    fcd.add_argument("--time-scale", type=float, default=1.0, help="drone seconds per simulated second (1)")
    fcd.set_defaults(handler=cmd_fcd)
    show = which.add_parser("show", help="the mission's vehicles over its map at six instants (a PNG)")
    show.add_argument("mission", help="mission file (TOML) with [map] traffic")
    show.add_argument("--out", default="traffic.png", help="the PNG to write (default traffic.png)")
    show.set_defaults(handler=cmd_show)
