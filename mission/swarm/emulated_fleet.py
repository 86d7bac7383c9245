"""``swarmsense emulate``: the mission's fleet as Tello SDK emulators on their hosts (127.0.0.x).

This is the glue that gives the emulator the mission's power figures (the emulator itself
does not know the mission or its power model) and parses the fault-injection flags.
"""

from __future__ import annotations

import asyncio
import json
import signal
from collections.abc import Callable
from pathlib import Path

from swarmsense.drivers.emulator import EmulatedFleet, EmulatorConfig, Faults, PowerFigures
from swarmsense.mission.model.mission_file import Mission
from swarmsense.mission.model.power import power_model


class FaultSpecError(ValueError):
    """A fault flag that does not parse; ``str()`` names it."""


def parse_faults(
    drop: list[str], silent: list[str], sag: list[str], silent_trip: list[str] = (), drain: list[str] = ()
) -> dict[int, Faults]:
    """``--drop-reply D:N``, ``--silent D:T`` (virtual s after the first command), ``--sag D:T:P`` (virtual s, percent),
    ``--silent-trip D:T`` (virtual s after takeoff), ``--drain D:F`` (drain factor) -> faults per drone."""
    drops: dict[int, set[int]] = {}
    silence: dict[int, float] = {}
    sags: dict[int, tuple[float, int]] = {}
    trips: dict[int, float] = {}
    drains: dict[int, float] = {}
    try:
        for spec in silent_trip:
            drone, at = spec.split(":")
            trips[int(drone)] = float(at)
        for spec in drain:
            drone, factor = spec.split(":")
            drains[int(drone)] = float(factor)
        for spec in drop:
            drone, index = spec.split(":")
            drops.setdefault(int(drone), set()).add(int(index))
        for spec in silent:
            drone, at = spec.split(":")
            silence[int(drone)] = float(at)
        for spec in sag:
            drone, at, percent = spec.split(":")
            sags[int(drone)] = (float(at), int(percent))
    except ValueError:
        raise FaultSpecError(
            "fault flags are --drop-reply DRONE:N, --silent DRONE:SECONDS, --sag DRONE:SECONDS:PERCENT, "
            "--silent-trip DRONE:SECONDS, --drain DRONE:FACTOR"
        ) from None
    drones = set(drops) | set(silence) | set(sags) | set(trips) | set(drains)
    return {
        d: Faults(frozenset(drops.get(d, set())), silence.get(d), sags.get(d), trips.get(d), drains.get(d, 1.0))
        for d in drones
    }


def emulator_configs(
    mission: Mission, speed: float, faults: dict[int, Faults] | None = None, drones: list[int] | None = None
) -> list[EmulatorConfig]:
    """The emulators of the fleet, or of ``drones`` only (the drones of one site of a deployment)."""
    power = power_model(mission.drone)
    spec = mission.fleet.emulator
    figures = PowerFigures(power.hover_w, power.maneuver_w, mission.drone.battery_energy_j, spec.power_deviation)
    faults = faults or {}
    unknown = sorted(set(faults) - set(mission.fleet.ids))
    if unknown:
        raise FaultSpecError(f"fault for drone {unknown[0]}, which is not in the fleet")
    strangers = sorted(set(drones or []) - set(mission.fleet.ids))
    if strangers:
        raise FaultSpecError(f"--drone {strangers[0]}: not in the mission's fleet {mission.fleet.ids}")
    return [
        EmulatorConfig(
            host=entry.host,
            power=figures,
            battery_start=spec.battery_start,
            time_factor=speed,
            takeoff_height_cm=spec.takeoff_height_cm,
            serial=f"0TQZEMU{entry.id:05d}",
            faults=faults.get(entry.id, Faults()),
        )
        for entry in sorted(mission.fleet.drones, key=lambda e: e.id)
        if drones is None or entry.id in drones
    ]


async def serve(configs: list[EmulatorConfig], ready: Callable[[EmulatedFleet], None], log: Path | None) -> None:
    """Run the emulators until SIGINT/SIGTERM; then write every drone's command log to ``log``."""
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)
    async with EmulatedFleet(configs) as fleet:
        ready(fleet)
        await stop.wait()
        if log is not None:
            log.parent.mkdir(parents=True, exist_ok=True)
            log.write_text(json.dumps(fleet_log(fleet), indent=1) + "\n", encoding="utf-8")


def fleet_log(fleet: EmulatedFleet) -> dict[str, dict]:
    return {
        host: {
            "energy_used_j": drone.energy_used_j,
            "battery": drone.battery,
            "virtual_s": drone.virtual_s,
            "commands": [
                {"real_s": e.real_s, "virtual_s": e.virtual_s, "command": e.command, "reply": e.reply}
                for e in drone.log
            ],
        }
        for host, drone in fleet.drones.items()
    }
