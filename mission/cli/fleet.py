"""``swarmsense fleet station|scan|check``: bring real Tellos up, find them, check them on the ground."""

from __future__ import annotations

import argparse
import asyncio
import json
import time
from pathlib import Path
from typing import TYPE_CHECKING

from swarmsense.drivers.base import ACCESS_POINT
from swarmsense.mission.cli.common import UsageError

if TYPE_CHECKING:
    from rich.console import Console


def cmd_station(args: argparse.Namespace, console: Console) -> int:
    from swarmsense.drivers.probe import station

    if args.host != ACCESS_POINT and not args.yes:
        raise UsageError(
            f"--host {args.host} is not a Tello in access-point mode ({ACCESS_POINT}): a drone already on a "
            "network would leave it for this one; give --yes if that is what you want"
        )
    for name, value in (("SSID", args.ssid), ("PASSWORD", args.password)):
        if not value or any(c.isspace() for c in value) or not value.isascii():
            raise UsageError(f"{name}: the Tello's `ap` command takes one word of ASCII text (no spaces)")
    reply = asyncio.run(station(args.host, args.ssid, args.password))
    if reply is None:
        raise UsageError(f"no reply from {args.host}: is this computer on the drone's own Wi-Fi (TELLO-xxxxxx)?")
    if reply.lower() != "ok":
        raise UsageError(f"{args.host} answered {reply!r} to `ap` (a plain Tello has no station mode)")
    console.print(
        f"{args.host} accepted the network {args.ssid!r}. It now restarts and joins it (its LED blinks while it "
        "looks; ~10-30 s). Join that network yourself, then find the drone there: swarmsense fleet scan "
        "<the network's range, e.g. 192.168.1.0/24>. To undo: hold its power button ~5 s (back to access-point mode).",
        markup=False,
        highlight=False,
    )
    return 0


def cmd_scan(args: argparse.Namespace, console: Console) -> int:
    from swarmsense.drivers.probe import ScanError, SdkProbe, parse_targets
    from swarmsense.mission.model.fleet_toml import write_fleet
    from swarmsense.mission.model.mission_file import MissionError

    try:
        hosts = parse_targets(args.target)
    except ScanError as exc:
        raise UsageError(str(exc)) from None
    if args.timeout <= 0 or args.timeout > 5 or args.rate <= 0 or args.rate > 500:
        raise UsageError("--timeout must be within (0, 5] s and --rate within (0, 500] hosts a second")

    async def run():
        async with SdkProbe(timeout_s=args.timeout) as probe:
            return await probe.scan(hosts, rate=args.rate)

    began = time.monotonic()
    results = asyncio.run(run())
    took = time.monotonic() - began
    drones = [r for r in results if r.reply_ms is not None]
    if args.json:
        print(json.dumps({"scanned": len(hosts), "seconds": round(took, 2), "drones": [d.to_json() for d in drones]}))
    else:
        from rich.table import Table

        table = Table(title=f"{len(drones)} Tello(s) among {len(hosts)} addresses ({took:.1f} s)")
        for column in ("host", "serial", "SDK", "battery %", "temperature C", "Wi-Fi SNR", "reply ms", "problems"):
            table.add_column(column)
        for d in drones:
            temp = "" if d.temperature_c is None else f"{d.temperature_c[0]}-{d.temperature_c[1]}"
            table.add_row(d.host, d.serial or "?", d.sdk or "?", str(d.battery or "?"), temp,
                          str(d.wifi_snr or "?"), f"{d.reply_ms:.1f}", "; ".join(d.problems))  # fmt: skip
        console.print(table)
    if args.write:
        found = [(d.host, d.serial) for d in drones if d.serial is not None]
        try:
            entries = write_fleet(Path(args.write), found)
        except MissionError as exc:
            raise UsageError(str(exc)) from None
        known = {d.serial for d in drones}
        absent = [e.id for e in entries if e.serial not in known]
        note = f"; not found now: drones {', '.join(map(str, absent))}" if absent else ""
        console.print(f"wrote {len(entries)} drones into {args.write}'s [[fleet.drones]]{note}", highlight=False)
    return 0 if drones else 1


def skipped_checks(names: list[str]) -> set[str]:
    """``--skip-check NAME...`` as a set; a name that is no check is a usage error (``fleet check``, ``launch``)."""
    from swarmsense.mission.swarm.fleet_check import CHECKS

    skip = set(names)
    unknown = skip - set(CHECKS)
    if unknown:
        raise UsageError(f"--skip-check: {', '.join(sorted(unknown))} is not one of {', '.join(CHECKS)}")
    return skip


def cmd_check(args: argparse.Namespace, console: Console) -> int:
    from swarmsense.mission.cli.common import placed_mission
    from swarmsense.mission.model.mission_file import load_mission
    from swarmsense.mission.swarm.fleet_check import check_fleet

    mission = placed_mission(load_mission(args.mission), args.addresses, None, True)
    skip = skipped_checks(args.skip_check)
    reports = asyncio.run(check_fleet(mission, skip=skip, timeout_s=args.timeout))
    failures = [f for r in reports for f in r.failures]
    if args.json:
        print(json.dumps({"ok": not failures, "drones": [r.to_json() for r in reports]}))
    else:
        for report in reports:
            mark = "ok  " if not report.failures else "FAIL"
            temp = "?" if report.temperature_c is None else f"{report.temperature_c[1]} C"
            frame = "?" if report.frame_s is None else f"{report.frame_s:.2f} s"
            video = "no video (station mode)" if report.network == "station" else f"first frame {frame}"
            console.print(
                f"{mark} drone {report.drone} at {report.host}: {report.serial or '?'}, SDK {report.sdk or '?'}, "
                f"battery {report.battery if report.battery is not None else '?'} % (needs {report.needed_percent} %),"
                f" {temp}, Wi-Fi SNR {report.wifi_snr if report.wifi_snr is not None else '?'}, {video}",
                markup=False,
                highlight=False,
            )
        for failure in failures:
            console.print(failure.line(), markup=False, highlight=False)
        console.print("GO: every check passed" if not failures else f"NO-GO: {len(failures)} failed", highlight=False)
    return 0 if not failures else 1


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``fleet`` and its subcommands to the ``swarmsense`` parser."""
    fleet = sub.add_parser("fleet", help="real Tellos: station mode, find them on a network, check them on the ground")
    group = fleet.add_subparsers(dest="fleet_command", required=True)

    station = group.add_parser("station", help="put a Tello EDU in access-point mode onto a Wi-Fi network (`ap`)")
    station.add_argument("ssid")
    station.add_argument("password")
    station.add_argument("--host", default=ACCESS_POINT, help=f"the drone (default {ACCESS_POINT}, its own network)")
    station.add_argument("--yes", action="store_true", help="send it to a host that is not an access-point Tello")
    station.set_defaults(handler=cmd_station)

    scan = group.add_parser("scan", help="find Tellos: serial, SDK, battery, temperature, Wi-Fi of each address")
    scan.add_argument("target", nargs="+", help="a host, a range A-B (or A-N) or a CIDR of at most 256 addresses")
    scan.add_argument("--json", action="store_true", help="print JSON instead of a table")
    scan.add_argument("--write", metavar="MISSION", help="put the drones found into this mission's [[fleet.drones]]")
    scan.add_argument("--timeout", type=float, default=0.5, help="seconds to wait for each reply (default 0.5)")
    scan.add_argument("--rate", type=float, default=50.0, help="addresses begun per second at most (default 50)")
    scan.set_defaults(handler=cmd_scan)

    check = group.add_parser("check", help="go/no-go of every drone of a mission, on the ground (no motor starts)")
    check.add_argument("mission", help="mission file (TOML)")
    check.add_argument("--json", action="store_true", help="print JSON instead of lines")
    check.add_argument("--addresses", metavar="FILE", help="emulated drones: where they are (`emulate --addresses`)")
    check.add_argument("--skip-check", action="append", default=[], metavar="NAME", help="leave out a check")
    check.add_argument("--timeout", type=float, default=1.0, help="seconds to wait for each reply (default 1)")
    check.set_defaults(handler=cmd_check)
