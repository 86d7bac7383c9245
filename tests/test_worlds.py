"""Worlds apart: every emulated world on addresses of its own (issue "Worlds apart").

The loopback claim (two claimants never win one block, a process's end frees it), the addresses
file and its mistakes, a mission's hosts and ports left out, the driver that routes by address
and port, and the suite's own rule: no test writes a loopback address or a port base by hand.
"""

from __future__ import annotations

import ast
import asyncio
import json
import random
import re
import subprocess
import sys
from pathlib import Path

import pytest
import worlds
from conftest import EXAMPLES, ROOT, parsed
from meshkit import write_mission
from worlds import LOOPBACK

from swarmsense.drivers.emulator import EmulatedFleet, EmulatorConfig, PowerFigures
from swarmsense.drivers.loopback import HOSTS_PER_BLOCK, LoopbackError, claim
from swarmsense.drivers.tello import TelloDrone, TelloLink
from swarmsense.mission.model.addresses import (
    DroneAddress,
    read_addresses,
    unplaced,
    with_addresses,
    write_addresses,
)
from swarmsense.mission.model.mission_file import MissionError, load_mission
from swarmsense.mission.swarm.emulated_fleet import addresses_of, emulator_configs, place_fleet

POWER = PowerFigures(30.0, 32.0, 20000.0)
ADDRESS = re.compile(r"\b127\.\d{1,3}\.\d{1,3}\.")


# ---------------------------------------------------------------- the suite's own rule
def _strings(tree: ast.AST):
    for node in ast.walk(tree):
        if isinstance(node, ast.Constant) and isinstance(node.value, str):
            yield node.lineno, node.value


def test_no_test_writes_a_loopback_address_or_a_port_base():
    """Every address a test's world uses comes from its fixture (``tests/worlds.py``): a literal one
    would be shared by two tests running at once, or by a test and a user's mission."""
    found = []
    for path in sorted((ROOT / "tests").glob("*.py")):
        if path.name == "worlds.py":
            continue
        tree = parsed(path)
        found += [f"{path.name}:{line}: {text!r}" for line, text in _strings(tree) if ADDRESS.search(text)]
        for node in ast.walk(tree):
            if isinstance(node, ast.keyword) and node.arg in ("port_base", "host_prefix"):
                found.append(f"{path.name}:{node.lineno}: {node.arg}=")
    assert not found, "\n".join(found)


def test_the_examples_and_init_leave_emulated_hosts_out():
    for name in ("paper", "traffic", "charging"):
        mission = load_mission(EXAMPLES / f"{name}.toml")
        assert mission.fleet.driver == "emulator"
        assert unplaced(mission) == mission.fleet.ids, name


# ---------------------------------------------------------------- the claim
class _Only(random.Random):
    """A random stream that offers one block only (``claim`` draws x, then y)."""

    def __init__(self, block: tuple[int, ...]) -> None:
        super().__init__()
        self.block, self.drawn = block, 0

    def randint(self, a: int, b: int) -> int:
        self.drawn += 1
        return self.block[(self.drawn - 1) % 2]


def test_two_claims_never_share_a_block_and_a_released_one_is_free_again():
    first = claim(1)
    second = claim(HOSTS_PER_BLOCK + 1)  # two blocks
    assert len(second.blocks) == 2 and not set(first.blocks) & set(second.blocks)
    assert len(set(second.hosts(HOSTS_PER_BLOCK + 1))) == HOSTS_PER_BLOCK + 1
    block = first.blocks[0]
    pinned = _Only(block)
    with pytest.raises(LoopbackError, match="no free loopback block"):
        claim(1, pinned)  # the only block it may try is held
    first.release()
    pinned = _Only(block)
    again = claim(1, pinned)
    assert again.blocks == [block]
    again.release()
    second.release()


@pytest.mark.slow
def test_a_block_held_by_another_process_is_not_won_and_its_end_frees_it():
    code = (
        "import sys; from swarmsense.drivers.loopback import claim\n"
        "c = claim(1); print(c.blocks[0][0], c.blocks[0][1], flush=True); sys.stdin.read()\n"
    )
    holder = subprocess.Popen([sys.executable, "-c", code], stdin=subprocess.PIPE, stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout is not None
        block = tuple(int(v) for v in holder.stdout.readline().split())
        pinned = _Only(block)
        with pytest.raises(LoopbackError, match="no free loopback block"):
            claim(1, pinned)
    finally:
        holder.communicate("", timeout=10)
    pinned = _Only(block)
    claim(1, pinned).release()  # the holder ended: free


# ---------------------------------------------------------------- the mission file and the addresses file
FLEET = '[fleet]\ndriver = "{driver}"\ndrones = [{drones}]\n'


def _mission(tmp_path: Path, drones: str, driver: str = "emulator"):
    text = write_mission(tmp_path, drones=1).read_text(encoding="utf-8")
    head = text[: text.index("[fleet]")]
    path = tmp_path / "m.toml"
    path.write_text(head + FLEET.format(driver=driver, drones=drones), encoding="utf-8")
    return load_mission(path)


def test_hosts_and_ports_left_out_or_zero_and_what_is_refused(tmp_path: Path, world):
    mission = _mission(tmp_path, "{ id = 1 }, { id = 2, command_port = 0, state_port = 0, video_port = 0 }")
    assert mission.fleet.ports(1) == (0, 0, 0) and mission.fleet.ports(2) == (0, 0, 0)
    with pytest.raises(ValueError, match="drone 1 has no host"):
        mission.fleet.address(1)
    with pytest.raises(MissionError, match="drone 1 has no host: a real Tello needs its address"):
        _mission(tmp_path, "{ id = 1 }", driver="tello")
    with pytest.raises(MissionError, match="port 80: give 0"):
        _mission(tmp_path, "{ id = 1, video_port = 80 }")
    pinned = _mission(tmp_path, f'{{ id = 1, host = "{world.host(1)}" }}', driver="tello")
    assert pinned.fleet.address(1) == (world.host(1), 8889)
    assert pinned.fleet.ports(1) == (9000, 9001, 9002)  # a real Tello's: fixed (it answers the first it heard)
    with pytest.raises(MissionError, match="share host"):
        _mission(tmp_path, f'{{ id = 1, host = "{world.host(1)}" }}, {{ id = 2, host = "{world.host(1)}" }}')


def test_the_addresses_file_round_trips_and_names_its_mistakes(tmp_path: Path, world):
    mission = _mission(tmp_path, "{ id = 1 }, { id = 2 }")
    rows = [DroneAddress(id=1, host=world.host(1), command_port=40001, state_port=8890, video_port=11111)]
    path = tmp_path / "addresses.json"
    write_addresses(path, rows)
    assert read_addresses(path) == rows
    placed = with_addresses(mission, read_addresses(path))
    assert placed.fleet.address(1) == (world.host(1), 40001) and unplaced(placed) == [2]
    for text, message in (
        ("{", "not JSON"),
        ('{"id": 1}', "expected a list"),
        ('[{"id": 1, "host": "h", "command_port": 0, "state_port": 1, "video_port": 1}]', r"drone \[0\].command_port"),
        ('[{"id": 1, "host": "h", "state_port": 1, "video_port": 1}]', r"drone \[0\].command_port: Field required"),
        ('[{"id": 1, "host": "h", "command_port": 1, "state_port": 1, "video_port": 1, "x": 2}]', r"\[0\].x"),
    ):
        path.write_text(text, encoding="utf-8")
        with pytest.raises(MissionError, match=message):
            read_addresses(path)
    stranger = [DroneAddress(id=7, host=world.host(1), command_port=1, state_port=1, video_port=1)]
    with pytest.raises(MissionError, match="drone 7 is not in mission"):
        with_addresses(mission, stranger)
    with pytest.raises(MissionError, match="cannot read"):
        read_addresses(tmp_path / "none.json")


def test_an_agent_without_addresses_for_an_emulated_drone_is_refused_in_one_line(tmp_path: Path, capsys):
    from swarmsense.mission.cli import main

    path = write_mission(tmp_path, drones=2, driver="emulator")
    assert main(["agent", str(path), "--drone", "1", "--out", str(tmp_path / "a")]) == 2
    error = capsys.readouterr().err.strip()
    assert "drone 1 has no host" in error and "--addresses FILE" in error and "\n" not in error


# ---------------------------------------------------------------- the fleet and the driver
async def test_a_placed_fleet_binds_free_ports_on_its_own_block_and_says_where(tmp_path: Path):
    mission = load_mission(write_mission(tmp_path, drones=3, driver="emulator"))
    placed, held = place_fleet(mission)
    assert held is not None
    try:
        hosts = [placed.fleet.entry(d).host for d in placed.fleet.ids]
        assert hosts == held.hosts(3)
        async with EmulatedFleet(emulator_configs(placed, 50.0)) as fleet:
            rows = addresses_of(fleet)
            assert [r.id for r in rows] == [1, 2, 3] and [r.host for r in rows] == hosts
            assert all(r.command_port not in (0, 8889) for r in rows)  # bound first, the kernel's pick
            assert all((r.host, r.command_port) == fleet.drones[r.host].address for r in rows)
    finally:
        held.release()
    again, none = place_fleet(placed)
    assert none is None and again is placed  # every host named: nothing claimed


async def test_the_driver_routes_replies_and_state_by_address_and_port(world):
    """Two emulated drones on one host, ports of their own: one link, each driver its own replies."""
    configs = [EmulatorConfig(world.host(1), POWER, port=0, battery_start=b, drone_id=d) for d, b in ((1, 81), (2, 37))]
    fleet = EmulatedFleet([configs[0]])
    other = EmulatedFleet([configs[1]])  # (a fleet keys its drones by host: the second its own)
    async with fleet, other:
        link = TelloLink(0, 0, bind_host=LOOPBACK)
        drones = [TelloDrone(f"d{k}", f.drones[world.host(1)].address, link, video_port=0)
                  for k, f in enumerate((fleet, other))]  # fmt: skip
        try:
            await asyncio.gather(*(d.connect() for d in drones))
            assert [await d.query("battery?") for d in drones] == ["81", "37"]
            await asyncio.sleep(0.3)
            assert [d.latest().battery for d in drones] == [81, 37]  # type: ignore[union-attr]
            assert drones[0].video_port != drones[1].video_port and 0 not in (d.video_port for d in drones)
            told = [
                e.command for f in (fleet, other) for e in f.drones[world.host(1)].log if e.command.startswith("port")
            ]
            assert told == [f"port {link.state_port} {d.video_port}" for d in drones]  # bound, then told
        finally:
            for drone in drones:
                await drone.close()
            link.close()


def test_worlds_span_and_free_port(world):
    assert world.span(1, 3) == f"{world.prefix}1-{world.prefix}3"
    assert 0 < worlds.free_port() < 65536
    assert json.dumps(world.hosts(2)).count(world.prefix) == 2
