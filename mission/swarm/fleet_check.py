"""The fleet's go/no-go on the ground (``swarmsense fleet check``): every drone, every check, no motor.

Before a swarm flight a lab wants to know, for each drone of the mission, that the drone at
its address answers, is the drone the mission says (its serial), speaks SDK 3.0, has battery
for its largest plan plus the reserve, is not too hot, hears the Wi-Fi well, and sends video
to its port; and that its pad is apart from the others (inside the geofence: the mission does not
load otherwise). Each drone is
asked through the same driver the agents fly with (``drivers.tello``: ``command``, ``port``,
state packets, read queries, ``downvision``/``streamon`` and a frame, ``streamoff``), all
drones at once, each bounded in time. Nothing here starts a motor.

A failed check is one line naming the drone and the check (``Failure``); the command exits 0
only when there is none.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Collection
from dataclasses import dataclass, field
from typing import Any

from swarmsense.drivers.base import DroneError
from swarmsense.drivers.probe import read_reply
from swarmsense.drivers.tello import TelloDrone, TelloLink, TelloTiming
from swarmsense.mission.model.generators import draw_plans
from swarmsense.mission.model.grid import pad_cm
from swarmsense.mission.model.mission_file import Mission, MissionError

CHECKS = ("reachable", "state", "sdk", "serial", "battery", "temperature", "wifi", "video", "pad")
QUERIES = {"sdk?": "sdk", "sn?": "serial", "temp?": "temperature", "wifi?": "wifi"}
"""The read queries asked of each drone, and the check each one answers."""
MAX_TEMP_C = 100
"""The hotter of ``temp?``'s two readings at most this. Source: healthy Tellos on the ground read
``templ`` 88-93 C and ``temph`` 90-96 C (state strings in several public repositories); the limit
above them is assumed (no published shutdown temperature; an idle Tello shuts itself down after
~4 min, dji-sdk/Tello-Python #30)."""
MIN_WIFI_SNR = 25
"""Chosen: ``wifi?`` (the link's SNR) at least this; a drone a few metres from its access
point reads 80-90, one in another room 20-40."""
VIDEO_WAIT_S = 3.0
"""Seconds to wait for a first frame after ``streamon`` (a real Tello's first keyframe: ~1 s)."""


@dataclass
class Failure:
    drone: int
    check: str
    detail: str

    def line(self) -> str:
        return f"drone {self.drone}: {self.check}: {self.detail}"


@dataclass
class DroneReport:
    drone: int
    host: str
    serial: str | None = None
    sdk: str | None = None
    battery: int | None = None
    needed_percent: float | None = None
    temperature_c: tuple[int, int] | None = None
    wifi_snr: int | None = None
    frame_s: float | None = None
    """Seconds from ``streamon`` to the first frame."""
    network: str = "ap"
    """The drone's network mode (the mission's): in station mode there is no video to check."""
    failures: list[Failure] = field(default_factory=list)

    def fail(self, check: str, detail: str) -> None:
        self.failures.append(Failure(self.drone, check, detail))

    def to_json(self) -> dict[str, Any]:
        return {
            "drone": self.drone, "host": self.host, "serial": self.serial, "sdk": self.sdk, "battery": self.battery,
            "needed_percent": self.needed_percent, "temperature_c": self.temperature_c, "wifi_snr": self.wifi_snr,
            "frame_s": self.frame_s, "network": self.network, "failures": [f.line() for f in self.failures],
        }  # fmt: skip


def largest_plan_percent(mission: Mission, drone: int) -> float:
    """The battery (percent) the drone's costliest plan needs, plus the reserve (as the preflight asks)."""
    try:
        plans = draw_plans(mission, drone, mission.plans.seed, mission.plans.hover_seconds)
    except MissionError:
        return math.inf  # no plan fits the battery at all (the check says so)
    largest = max(p.energy_j for p in plans)
    return largest / mission.drone.battery_energy_j * 100 + mission.execution.battery_reserve_percent


def _pad_checks(mission: Mission) -> dict[int, list[tuple[str, str]]]:
    """The check that needs no drone: where several drones fly at once, each pad apart from the
    others of its airspace by the clearance deconfliction keeps (one at a time, they may share the
    base cell). Loading the mission already refused pads outside the geofence or closer than the
    separation; this asks the clearance (separation + margin) on top."""
    found: dict[int, list[tuple[str, str]]] = {d: [] for d in mission.fleet.ids}
    if mission.execution.max_airborne <= 1:
        return found
    pads = {d: pad_cm(mission, d) for d in mission.fleet.ids}
    room = {e.id: e.airspace for e in mission.fleet.drones}
    clearance = mission.execution.clearance_cm
    for a in pads:
        for b in pads:
            gap = math.dist(pads[a], pads[b])
            if a != b and room[a] == room[b] and gap < clearance:
                found[a].append(("pad", f"{gap:.0f} cm from drone {b}'s pad (< {clearance:g} cm)"))
    return found


async def _check_drone(
    mission: Mission, drone: int, link: TelloLink, skip: Collection[str], timeout_s: float
) -> DroneReport:
    entry = mission.fleet.entry(drone)
    address = mission.fleet.address(drone)
    report = DroneReport(drone, address[0], network=entry.network)
    timing = TelloTiming(response_timeout=timeout_s)
    driver = TelloDrone(f"drone {drone}", address, link, video_port=mission.fleet.ports(drone)[2], timing=timing)
    try:
        try:
            await driver.connect()
        except DroneError as exc:
            text = str(exc)
            check = "state" if "state packet" in text else "reachable"
            report.fail(check, text.removeprefix(f"drone {drone}: "))
            return report  # nothing else can be asked of a drone that does not answer
        state = driver.latest()
        report.battery = state.battery if state is not None else None
        for query, check in QUERIES.items():
            try:
                answer = await driver.query(query)
            except DroneError as exc:
                report.fail(check, str(exc))
                continue
            try:
                read_reply(report, query, answer)
            except ValueError:
                report.fail(check, f"{query} answered {answer!r}")
        if "video" not in skip and entry.network == "ap":  # (in station mode a Tello has none to check)
            await _check_video(driver, report)
    finally:
        await driver.close()
    return report


async def _check_video(driver: TelloDrone, report: DroneReport) -> None:
    """A first frame from the downward camera within ``VIDEO_WAIT_S`` of ``streamon``."""
    began = time.monotonic()
    try:
        await driver.start_video(downward=True)
        frame = await driver.frame_after(began, VIDEO_WAIT_S)
        if frame is None:
            report.fail("video", f"no frame on port {driver.video_port} within {VIDEO_WAIT_S:g} s")
        else:
            report.frame_s = round(frame.arrived - began, 3)
    except DroneError as exc:
        report.fail("video", str(exc))
    finally:
        with contextlib.suppress(DroneError):
            await driver.stop_video()


def _judge(mission: Mission, report: DroneReport, needed: float) -> None:
    """The checks on what the drone answered."""
    report.needed_percent = round(needed, 1) if math.isfinite(needed) else None
    if report.sdk is not None and (not report.sdk.isdigit() or int(report.sdk) < 30):
        report.fail("sdk", f"SDK {report.sdk!r}: 3.0 (30) or later is needed (per-drone ports)")
    recorded = mission.fleet.entry(report.drone).serial
    if report.serial is not None and recorded is not None and report.serial != recorded:
        report.fail("serial", f"the drone at {report.host} is {report.serial}, the mission says {recorded}")
    if math.isinf(needed):
        report.fail("battery", "no plan of this drone fits even a full battery (see plans and drone in the mission)")
    elif report.battery is not None and report.battery < needed:
        report.fail("battery", f"{report.battery} % < {needed:.1f} % (its largest plan plus the reserve)")
    if report.temperature_c is not None and report.temperature_c[1] > MAX_TEMP_C:
        report.fail("temperature", f"{report.temperature_c[1]} C > {MAX_TEMP_C} C")
    if report.wifi_snr is not None and report.wifi_snr < MIN_WIFI_SNR:
        report.fail("wifi", f"SNR {report.wifi_snr} < {MIN_WIFI_SNR}")


async def check_fleet(
    mission: Mission,
    skip: Collection[str] = frozenset(),
    timeout_s: float = 1.0,
    bind_host: str = "",
) -> list[DroneReport]:
    """Every drone's report, failures included (checks named in ``skip`` are not made)."""
    drones = mission.fleet.ids
    needed = {d: largest_plan_percent(mission, d) for d in drones}
    ground = _pad_checks(mission)
    link = TelloLink(0, 0, bind_host=bind_host)
    try:
        reports = list(await asyncio.gather(*(_check_drone(mission, d, link, skip, timeout_s) for d in drones)))
    finally:
        link.close()
    serials: dict[str, int] = {}
    for report in reports:
        _judge(mission, report, needed[report.drone])
        for check, detail in ground[report.drone]:
            report.fail(check, detail)
        if report.serial is not None:
            if report.serial in serials:
                report.fail("serial", f"{report.serial} is drone {serials[report.serial]}'s serial too")
            serials.setdefault(report.serial, report.drone)
    for report in reports:
        report.failures = [f for f in report.failures if f.check not in skip]
    return reports
