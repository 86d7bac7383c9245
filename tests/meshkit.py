"""Helpers for tests on real Zenoh sessions over loopback: a hub, rounds of in-process buses.

Every session listens on an ephemeral loopback port (``worlds.LOOPBACK_ANY``) with multicast
scouting off; peers find each other through the hub by gossip.
"""

from __future__ import annotations

import asyncio
import contextlib
import textwrap
from collections.abc import AsyncIterator, Sequence
from pathlib import Path

import numpy as np
import worlds
from PIL import Image
from worlds import LOOPBACK_ANY

from swarmsense.agents.mesh_bus import BusReport, MeshBus, RoundConfig
from swarmsense.agents.params import EposParams
from swarmsense.agents.run import build_hosted_agents, collect
from swarmsense.drivers.emulator import EmulatedFleet, EmulatedTello, EmulatorConfig, Faults, PowerFigures
from swarmsense.drivers.mission_pads import MissionPad
from swarmsense.drivers.tello import TelloDrone, TelloLink, TelloTiming
from swarmsense.drivers.tello_body import EXACT, Profile
from swarmsense.mission.model.grid import pad_cm
from swarmsense.mission.model.mission_file import Mission
from swarmsense.mission.model.power import power_model
from swarmsense.mission.model.sensing_image import camera_scene, cell_crop
from swarmsense.transport.bridge import Mesh
from swarmsense.transport.config import MeshConfig


async def open_hub() -> tuple[Mesh, tuple[str, ...]]:
    hub = await Mesh.open(MeshConfig(listen=(LOOPBACK_ANY,), admin_space=True))
    return hub, tuple(await hub.locators())


async def open_peer(connect: Sequence[str]) -> Mesh:
    return await Mesh.open(MeshConfig(listen=(LOOPBACK_ANY,), connect=tuple(connect)))


def random_problem(n: int, plans: int = 8, dim: int = 12, seed: int = 0, ties: bool = False):
    """Plans, scores and a target for ``n`` agents; ``ties`` makes many identical plans."""
    rng = np.random.default_rng(seed)
    if ties:
        sets = [rng.integers(0, 3, size=(plans, dim)).astype(float) for _ in range(n)]
    else:
        sets = [rng.random((plans, dim)) for _ in range(n)]
    scores = [rng.random(plans) for _ in range(n)]
    target = rng.random(dim) * n * 0.5
    return sets, scores, target


def make_buses(
    meshes: Sequence[Mesh],
    groups: Sequence[Sequence[int]],
    members: Sequence[int],
    problem,
    params: EposParams,
    keys,
    config: RoundConfig,
    bus: type[MeshBus] = MeshBus,
) -> tuple[list[MeshBus], object]:
    sets, scores, target = problem
    index = {m: k for k, m in enumerate(sorted(members))}
    buses = []
    cost = None
    for mesh, group in zip(meshes, groups, strict=True):
        hosted = {m: (sets[index[m]], scores[index[m]]) for m in group}
        agents, cost = build_hosted_agents(members, hosted, params, target)
        buses.append(bus(mesh, keys, agents, members, config))
    return buses, cost


def mesh_result(buses: Sequence[MeshBus], cost, params: EposParams):
    agents = sorted((a for b in buses for a in b.agents.values()), key=lambda a: a.agent)
    return collect(agents, cost, params)


async def close_all(meshes: Sequence[Mesh]) -> None:
    await asyncio.gather(*(m.close() for m in meshes))


def total_drops(reports: Sequence[BusReport]) -> dict[str, int]:
    drops: dict[str, int] = {}
    for report in reports:
        for reason, count in report.dropped.items():
            drops[reason] = drops.get(reason, 0) + count
    return drops


def write_mission(
    folder: Path,
    drones: int,
    iterations: int = 40,
    mission_id: str = "meshtest",
    driver: str = "none",
    max_airborne: int = 1,
    hosts: Sequence[str] | None = None,
    replan: bool = False,
    execution: str = "",
    profile: str | None = None,
) -> Path:
    """A small mission (4 x 4 map, 8 plans per drone) with ``drones`` drones; ``hosts``: theirs (a
    test's ``world``; each on any free port), else left out (a launched fleet claims addresses of its
    own); ``execution``: more lines of its ``[execution]`` table; ``profile``: the emulated drones'
    (the mission's default, ``"tello"``, when None)."""
    entries = []
    for k in range(1, drones + 1):
        host = "" if hosts is None else f', host = "{hosts[k - 1]}", sdk_port = 0'
        entries.append(f"  {{ id = {k}{host} }}")
    fleet = ",\n".join(entries)
    text = textwrap.dedent(
        f"""\
        [mission]
        id = "{mission_id}"

        [map]
        width_cm = 168
        height_cm = 118
        rows = 4
        cols = 4
        requirements = [60, 0, 0, 0, 60, 0, 60, 60, 60, 60, 60, 60, 60, 60, 60, 60]

        [plans]
        count = 8
        seed = 3

        [epos]
        iterations = {iterations}

        [execution]
        max_airborne = {max_airborne}
        replan = {"true" if replan else "false"}
        {execution}

        [fleet]
        driver = "{driver}"
        drones = [
        """
    )
    path = folder / "mission.toml"
    emulator = "" if profile is None else f'\n[fleet.emulator]\nprofile = "{profile}"\n'
    path.write_text(text + fleet + "\n]\n" + emulator, encoding="utf-8")
    return path


@contextlib.asynccontextmanager
async def emulated_drone(
    mission: Mission,
    host: str,
    speed: float,
    battery_start: int = 100,
    faults: Faults | None = None,
    autoland_from: str = "finished",
    profile: Profile = EXACT,
    seed: int = 0,
    video_port: int = 0,
) -> AsyncIterator[tuple[TelloDrone, EmulatedTello]]:
    """One emulated Tello at ``host`` on the first drone's pad, with the mission's power figures (5 %
    deviation) and its camera over the mission's map, and the real driver connected to it over UDP (its video on a
    free loopback port): for tests that drive a ``Flight`` in-process."""
    power = power_model(mission.drone)
    config = EmulatorConfig(
        host, port=0, power=PowerFigures(power.hover_w, power.maneuver_w, mission.drone.battery_energy_j, 0.05),
        battery_start=battery_start, time_factor=speed, faults=faults or Faults(), autoland_from=autoland_from,
        scene=camera_scene(mission), pad_cm=pad_cm(mission, mission.fleet.ids[0]), profile=profile, seed=seed,
        pads=tuple(MissionPad(p.id, p.x_cm, p.y_cm) for p in mission.map.pads),
        video=mission.fleet.drones[0].network == "ap",
    )  # fmt: skip
    async with EmulatedFleet([config]) as fleet:
        emulated = fleet.drones[host]
        link = TelloLink(0, 0, bind_host=worlds.LOOPBACK)
        drone = TelloDrone("d1", emulated.address, link, video_port=video_port, timing=TelloTiming(speed))
        try:
            await drone.connect()
            yield drone, emulated
        finally:
            await drone.close()
            link.close()


def best_cells(run_dir, mission, visits) -> list[tuple[int, int, float]]:
    """(cell, the cell its frame matches best, the margin over the runner-up) for each visit with a frame."""
    with Image.open(run_dir / "map.png") as picture:
        truth = np.asarray(picture.convert("L"))
    crops = [
        np.asarray(Image.fromarray(cell_crop(truth, mission, c)).resize((320, 240)), float).ravel()
        for c in range(mission.map.cells)
    ]
    out = []
    for visit in visits:
        with Image.open(run_dir / visit["frame"]) as frame:
            image = np.asarray(frame.convert("L"), float)
        assert image.shape == (240, 320) and image.std() > 10, visit["frame"]  # decodes, not blank
        scores = [float(np.corrcoef(image.ravel(), crop)[0, 1]) for crop in crops]
        best = int(np.argmax(scores))
        runner_up = max(s for c, s in enumerate(scores) if c != visit["cell"])
        out.append((visit["cell"], best, scores[visit["cell"]] - runner_up))
    return out
