"""``swarmsense emulate``: the mission's fleet as Tello SDK emulators, each on an address of its own.

This is the glue that gives the emulator what it must not compute itself (it knows no mission):
the power figures of the mission's model, each drone's pad and id, the sensing-map picture its
downward camera sees, the airspace's separations, and the fault-injection flags; and, for drones
whose host the mission leaves out, a loopback block of this fleet's own (``place_fleet``), whose
bound addresses it announces once every drone listens (``addresses_of``: the addresses file).
"""

from __future__ import annotations

import asyncio
import json
import os
import signal
import sys
from collections.abc import Callable, Sequence
from pathlib import Path

from swarmsense.drivers.airspace import AirspaceLimits
from swarmsense.drivers.base import AUTOLAND_S, STATE_PORT, VIDEO_PORT
from swarmsense.drivers.clock import Clock, SharedClock
from swarmsense.drivers.emulator import EmulatedFleet, EmulatorConfig, Faults, PowerFigures
from swarmsense.drivers.loopback import Claim, claim
from swarmsense.drivers.mission_pads import MissionPad
from swarmsense.drivers.stations import ChargeSpot
from swarmsense.drivers.tello_body import PROFILES
from swarmsense.drivers.vehicles import TrafficClock
from swarmsense.mission.model.addresses import DroneAddress, placed_at, unplaced
from swarmsense.mission.model.grid import pad_cm
from swarmsense.mission.model.mission_file import Mission
from swarmsense.mission.model.power import power_model
from swarmsense.mission.model.sensing_image import camera_scene

TIME_FACTOR_LOG = "time_factor.json"
"""Beside the emulator's log: what the fleet's clock achieved (``ClockSamples``: summary, samples)."""


class FaultSpecError(ValueError):
    """A fault flag that does not parse; ``str()`` names it."""


def parse_faults(
    drop: Sequence[str],
    silent: Sequence[str],
    sag: Sequence[str],
    silent_trip: Sequence[str] = (),
    drain: Sequence[str] = (),
    video_loss: Sequence[str] = (),
) -> dict[int, Faults]:
    """``--drop-reply D:N`` (or ``D:WORD``: the first reply to that command), ``--silent D:T``
    (virtual s after the first command), ``--sag D:T:P`` (virtual s, percent), ``--silent-trip D:T``
    (virtual s after takeoff), ``--drain D:F`` (drain factor), ``--video-loss D:T`` (virtual s of
    flight) -> faults per drone."""
    drops: dict[int, set[int]] = {}
    words: dict[int, set[str]] = {}
    silence: dict[int, float] = {}
    sags: dict[int, tuple[float, int]] = {}
    trips: dict[int, float] = {}
    drains: dict[int, float] = {}
    losses: dict[int, float] = {}
    try:
        for spec in silent_trip:
            drone, at = spec.split(":")
            trips[int(drone)] = float(at)
        for spec in drain:
            drone, factor = spec.split(":")
            drains[int(drone)] = float(factor)
        for spec in drop:
            drone, index = spec.split(":")
            if index.isalpha():  # a command word: its first reply
                words.setdefault(int(drone), set()).add(index)
            else:
                drops.setdefault(int(drone), set()).add(int(index))
        for spec in silent:
            drone, at = spec.split(":")
            silence[int(drone)] = float(at)
        for spec in sag:
            drone, at, percent = spec.split(":")
            sags[int(drone)] = (float(at), int(percent))
        for spec in video_loss:
            drone, at = spec.split(":")
            losses[int(drone)] = float(at)
    except ValueError:
        raise FaultSpecError(
            "fault flags are --drop-reply DRONE:N|WORD, --silent DRONE:SECONDS, --sag DRONE:SECONDS:PERCENT, "
            "--silent-trip DRONE:SECONDS, --drain DRONE:FACTOR, --video-loss DRONE:SECONDS"
        ) from None
    drones = set(drops) | set(words) | set(silence) | set(sags) | set(trips) | set(drains) | set(losses)
    return {
        d: Faults(
            frozenset(drops.get(d, set())),
            silence.get(d),
            sags.get(d),
            trips.get(d),
            drains.get(d, 1.0),
            losses.get(d),
            drop_first_reply_to=frozenset(words.get(d, set())),
        )
        for d in drones
    }


def airspace_limits(mission: Mission) -> AirspaceLimits:
    return AirspaceLimits(mission.execution.separation_cm, mission.execution.separation_vertical_cm)


def place_fleet(mission: Mission, drones: list[int] | None = None) -> tuple[Mission, Claim | None]:
    """The mission with an address for each of its emulated drones (of ``drones``, default all) whose
    host it leaves out: a loopback block claimed for this fleet alone (held until the claim is
    released or this process ends), any free port unless the mission names one. None: all were named."""
    missing = unplaced(mission, drones)
    if not missing:
        return mission, None
    held = claim(len(missing))
    ports = [mission.fleet.entry(d).sdk_port or 0 for d in missing]
    places = dict(zip(missing, zip(held.hosts(len(missing)), ports, strict=True), strict=True))
    return placed_at(mission, places), held


def addresses_of(fleet: EmulatedFleet) -> list[DroneAddress]:
    """Where each drone of a started fleet is (the addresses file's rows), by drone id."""
    rows: list[DroneAddress] = []
    for drone in fleet.drones.values():
        host, port = drone.address
        identity = drone.config.drone_id if drone.config.drone_id is not None else len(rows)
        rows.append(DroneAddress(id=identity, host=host, command_port=port, state_port=STATE_PORT,
                                 video_port=VIDEO_PORT))  # fmt: skip
    return sorted(rows, key=lambda row: row.id)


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
    scene = camera_scene(mission)
    vehicles = mission.vehicles()
    traffic = None if vehicles is None else TrafficClock(vehicles)  # (one for the fleet: one street)
    stations = charge_spots(mission)
    chosen = [e for e in sorted(mission.fleet.drones, key=lambda e: e.id) if drones is None or e.id in drones]
    places = {entry.id: mission.fleet.address(entry.id) for entry in chosen}  # (a drone not placed: an error)
    return [
        EmulatorConfig(
            host=places[entry.id][0],
            port=places[entry.id][1],
            power=figures,
            battery_start=spec.battery_start,
            time_factor=speed,
            takeoff_height_cm=spec.takeoff_height_cm,
            serial=f"0TQZEMU{entry.id:05d}",
            faults=faults.get(entry.id, Faults()),
            drone_id=entry.id,
            pad_cm=pad_cm(mission, entry.id),
            scene=scene,
            traffic=traffic,
            video=entry.network == "ap",
            pads=floor_pads(mission),
            profile=PROFILES[spec.profile],
            seed=spec.seed,
            stations=stations,
        )
        for entry in chosen
    ]


def floor_pads(mission: Mission) -> tuple[MissionPad, ...]:
    """The mission pads on the floor: the map's, and those lying on stations (``mission_pad``)."""
    on_stations = [MissionPad(st.mission_pad, *st.pad_cm) for st in mission.stations if st.mission_pad is not None]
    return (*(MissionPad(p.id, p.x_cm, p.y_cm) for p in mission.map.pads), *on_stations)


def charge_spots(mission: Mission) -> tuple[ChargeSpot, ...]:
    """The mission's ``[[stations]]`` as the emulated floor has them (a charging power resolved)."""
    from swarmsense.mission.model.sorties import charge_w

    return tuple(
        ChargeSpot(*st.pad_cm, st.capacity, None if st.swap_s is not None else charge_w(st, mission), st.swap_s)
        for st in mission.stations
    )


def say(text: str) -> None:
    """A line for whoever reads the emulator's output. A reader that is gone (the launcher was
    killed) must not end the emulator before it writes its log, the run's truth: the output goes
    to /dev/null from then on (a broken pipe raised out of ``serve`` once lost the log)."""
    try:
        print(text, flush=True)
    except BrokenPipeError:
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        os.close(devnull)


async def serve(
    configs: list[EmulatorConfig],
    ready: Callable[[EmulatedFleet], None],
    log: Path | None,
    limits: AirspaceLimits | None = None,
    clock: Clock | None = None,
) -> None:
    """Run the emulators until SIGINT/SIGTERM; then write every drone's command log and the
    airspace's to ``log``. Conflicts and auto-landings are printed as they happen. ``clock``: the
    fleet's (a ``SharedClock`` it owns; the log then says what factor it achieved).

    A drone still in the air when the signal comes is given the time to come down first (its
    agent lands it, or, silent, it lands by itself after the Tello's 15 s): the emulator does not
    end under a flying drone, as the air does not vanish under a real one. Bounded.
    """
    stop = asyncio.Event()
    loop = asyncio.get_running_loop()
    for sig in (signal.SIGINT, signal.SIGTERM):
        loop.add_signal_handler(sig, stop.set)

    def said(kind: str, text: str) -> None:
        say(text)

    async with EmulatedFleet(configs, limits, said, clock) as fleet:
        ready(fleet)
        await stop.wait()
        factor = configs[0].time_factor if configs else 1.0
        deadline = loop.time() + 2.0 + (AUTOLAND_S + 10.0) / factor
        flying = [d.config.drone_id for d in fleet.drones.values() if d.flying]
        if flying:
            say(f"stopping: waiting for drones {flying} to come down")
        while any(d.flying for d in fleet.drones.values()) and loop.time() < deadline:
            await asyncio.sleep(0.05)
        if log is not None:
            log.parent.mkdir(parents=True, exist_ok=True)
            log.write_text(json.dumps(fleet_log(fleet), indent=1) + "\n", encoding="utf-8")
            if isinstance(fleet.clock, SharedClock):  # beside it (the log is the drones' and the airspace's)
                achieved = {**fleet.clock.samples.summary(), "samples": fleet.clock.samples.samples}
                (log.parent / TIME_FACTOR_LOG).write_text(json.dumps(achieved) + "\n", encoding="utf-8")


def fleet_log(fleet: EmulatedFleet) -> dict:
    """Every drone's commands and energy by host, and the shared airspace (``"airspace"``)."""
    document: dict = {
        host: {
            "drone": drone.config.drone_id,
            "energy_used_j": drone.energy_used_j,
            "battery": drone.battery,
            "virtual_s": drone.virtual_s,
            "pose_cm": [round(drone.pose.x, 2), round(drone.pose.y, 2), round(drone.pose.z, 2)],
            "flying": drone.flying,
            "profile": drone.config.profile.name,
            "seed": drone.config.seed,
            "replies_lost": drone.replies_lost,
            # the truth beside the agents' belief: where the drone really was while airborne
            "track": drone.body.track(drone.virtual_s),
            "bad_datagrams": drone.bad_datagrams,
            **_traffic_figures(drone),
            "video": None
            if drone.stream is None and drone.streams_started == 0
            else {"streams": drone.streams_started, **_stream_figures(drone)},
            "commands": [
                {"real_s": e.real_s, "virtual_s": e.virtual_s, "command": e.command, "reply": e.reply}
                for e in drone.log
            ],
        }
        for host, drone in fleet.drones.items()
    }
    document["airspace"] = fleet.airspace.to_json()
    return document


def _traffic_figures(drone) -> dict:
    """What the camera saw of the traffic (``vehicles_seen``) and when it started; empty without traffic."""
    traffic = drone.config.traffic
    if traffic is None:
        return {}
    return {"vehicles_seen": drone.vehicles_seen(), "traffic_epoch_s": traffic.epoch_s}


def _stream_figures(drone) -> dict:
    """The running stream's counters (frames, bytes, ms per frame); empty once it stopped."""
    if drone.stream is None:
        return {}
    stats = drone.stream.stats
    return {"frames": stats.frames, "bytes": stats.bytes, "ms_per_frame": round(stats.ms_per_frame, 3)}
