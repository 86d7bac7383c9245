"""``swarmsense fleet``: scan, write, check and station against emulated Tellos on loopback only."""

from __future__ import annotations

import asyncio
import dataclasses
import json
import re
from pathlib import Path

import pytest
import worlds
from worlds import LOOPBACK

from swarmsense.drivers.emulator import EmulatedFleet, Faults
from swarmsense.drivers.probe import ScanError, parse_targets, station
from swarmsense.mission.cli import main
from swarmsense.mission.model.mission_file import load_mission
from swarmsense.mission.swarm.emulated_fleet import emulator_configs
from swarmsense.mission.swarm.fleet_check import check_fleet

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "paper.toml"
pytestmark = pytest.mark.xdist_group("machine")
"""The scan and the check reach drones on a Tello's own port, 8889, as in a lab: never beside a stock
djitellopy program, which binds 8889 on every address."""


def _paper_at(world, tmp_path: Path, replace: tuple[str, str] | None = None, driver: str = "emulator") -> Path:
    """The paper's mission with its drones at the world's addresses (``{ id = k, host = ... }``), on 8889."""
    text = EXAMPLE.read_text()
    for k in range(1, 11):
        text = text.replace(f"  {{ id = {k} }},", f'  {{ id = {k}, host = "{world.host(k)}" }},')
    if replace is not None:
        text = text.replace(*replace)
    path = tmp_path / "paper-here.toml"
    path.write_text(text.replace('driver = "emulator"', f'driver = "{driver}"'))
    return path


def test_targets_are_hosts_ranges_and_small_networks_and_a_wide_one_is_refused():
    assert parse_targets(["192.0.2.1-192.0.2.3", "192.0.2.9-10", "tello.lab"]) == [
        "192.0.2.1", "192.0.2.2", "192.0.2.3", "192.0.2.9", "192.0.2.10", "tello.lab",
    ]  # fmt: skip
    assert len(parse_targets(["192.168.1.0/24"])) == 254 and parse_targets(["10.0.0.4/31"]) == ["10.0.0.4", "10.0.0.5"]
    assert parse_targets(["192.0.2.1", "192.0.2.1/32"]) == ["192.0.2.1"]  # each address once
    for bad, why in (("10.0.0.0/23", "512 addresses"), ("10.0.0.1-10.0.2.1", "more than 256"),
                     ("10.0.0.9-3", "ends before"), ("300.1.1.1/30", "not a network")):  # fmt: skip
        with pytest.raises(ScanError, match=why):
            parse_targets([bad])
    assert main(["fleet", "scan", "10.0.0.0/16"]) == 2  # a one-line error, nothing sent


async def test_a_scan_finds_all_ten_emulated_drones_with_distinct_serials(capsys, world, tmp_path):
    mission = load_mission(_paper_at(world, tmp_path))
    async with EmulatedFleet(emulator_configs(mission, 1.0)):
        from swarmsense.drivers.probe import SdkProbe

        async with SdkProbe(bind_host=LOOPBACK) as probe:
            found = await probe.scan(parse_targets([world.span(1, 12)]))
    drones = [f for f in found if f.reply_ms is not None]
    assert [d.host for d in drones] == world.hosts(10)
    assert len({d.serial for d in drones}) == 10 and all(d.serial.startswith("0TQZEMU") for d in drones)
    assert all(d.sdk == "30" and d.battery == 100 and d.wifi_snr == 90 and d.temperature_c for d in drones)
    assert all(not d.problems for d in drones)
    assert [f.serial for f in found[10:]] == [None, None]  # nobody at .11 and .12


async def test_scan_writes_the_fleet_into_the_mission_keeping_known_ids_and_comments(tmp_path, capsys, world):
    mission = load_mission(_paper_at(world, tmp_path))
    text = EXAMPLE.read_text()
    start = text.index("[fleet]")
    # Two drones known: one by its serial (id 7, its own pad), one by its host only (id 3).
    path = tmp_path / "lab.toml"
    path.write_text(
        text[:start]
        + '# our lab\n[fleet]\ndriver = "emulator"\n\n[[fleet.drones]]\nid = 7\nhost = "10.0.0.99"\n'
        + f'serial = "0TQZEMU00004"\n\n[[fleet.drones]]  # by the door\nid = 3\nhost = "{world.host(9)}"\n'
    )
    async with EmulatedFleet(emulator_configs(mission, 1.0)):
        command = ["fleet", "scan", world.span(1, 10), "--json", "--write", str(path)]
        code = await asyncio.to_thread(main, command)
    assert code == 0
    scanned = json.loads(capsys.readouterr().out.splitlines()[0])
    assert scanned["scanned"] == 10 and len(scanned["drones"]) == 10
    written = load_mission(path)
    by_serial = {e.serial: e for e in written.fleet.drones}
    assert len(by_serial) == 10
    assert by_serial["0TQZEMU00004"].id == 7 and by_serial["0TQZEMU00004"].host == world.host(4)  # known: same id
    assert by_serial["0TQZEMU00009"].id == 3  # known by its host: it keeps its id and gets its serial
    assert [e.id for e in sorted(written.fleet.drones, key=lambda e: e.serial)] == [1, 2, 4, 7, 5, 6, 8, 9, 3, 10]
    assert "# our lab" in path.read_text() and "written by `swarmsense fleet scan --write`" in path.read_text()


def test_write_replaces_an_inline_fleet_and_keeps_every_other_line_byte_for_byte(tmp_path):
    """The paper's file lists its drones inline (``drones = [...]``): the edit (tomlkit) turns them
    into tables and leaves the rest of the file as it was, comments and spacing included."""
    from swarmsense.mission.model.fleet_toml import write_fleet

    path = tmp_path / "paper.toml"
    path.write_text(EXAMPLE.read_text())
    found = [(f"192.0.2.{k}", f"SER{k:02d}") for k in range(10, 0, -1)]
    entries = write_fleet(path, found)
    text = path.read_text()
    assert [e.serial for e in entries] == [f"SER{k:02d}" for k in range(1, 11)]
    assert text.count("\n[[fleet.drones]]\n") == 10 and "drones = [" not in text
    before = EXAMPLE.read_text()
    head = before[: before.index("drones = [")]
    assert text.startswith(head)  # everything before the drones, comments included, unchanged
    comments = [line for line in before[before.index("drones = [") :].splitlines() if line.startswith("#")]
    assert comments and all(line in text.splitlines() for line in comments)  # the comments after it too
    written = load_mission(path)
    assert {e.host: e.serial for e in written.fleet.drones} == dict(found)
    assert [e.id for e in written.fleet.drones] == list(range(1, 11))  # known hosts keep their ids


@pytest.mark.slow
async def test_fleet_check_passes_and_names_the_drone_with_a_low_battery_or_that_stopped_answering(
    capsys, world, tmp_path
):
    path = _paper_at(world, tmp_path)
    mission = load_mission(path)
    configs = emulator_configs(mission, 1.0)
    async with EmulatedFleet(configs):
        reports = await check_fleet(mission, timeout_s=0.5, bind_host=LOOPBACK)
    assert [r.failures for r in reports] == [[]] * 10
    assert all(r.frame_s is not None and r.serial == f"0TQZEMU{r.drone:05d}" for r in reports)

    configs[2] = dataclasses.replace(configs[2], battery_start=30)  # drone 3: not enough for its plans
    configs[5] = dataclasses.replace(configs[5], faults=Faults(silent_after_s=0.0))  # drone 6: answers nothing
    async with EmulatedFleet(configs):
        code = await asyncio.to_thread(main, ["fleet", "check", str(path), "--timeout", "0.5"])
    out = capsys.readouterr().out
    assert code == 1 and "NO-GO: 2 failed" in out
    failed = [line for line in out.splitlines() if line.startswith("drone ")]
    assert len(failed) == 2
    assert failed[0].startswith("drone 3: battery: 30 % < 39.5 %")
    assert failed[1].startswith("drone 6: reachable:")


@pytest.mark.slow
async def test_fleet_check_names_a_drone_whose_serial_is_not_the_missions(tmp_path, world):
    two = f'host = "{world.host(2)}"'
    mission = load_mission(_paper_at(world, tmp_path, (two, f'{two}, serial = "X1"')))
    async with EmulatedFleet(emulator_configs(mission, 1.0)):
        reports = await check_fleet(mission, skip={"video"}, timeout_s=0.5, bind_host=LOOPBACK)
    lines = [f.line() for r in reports for f in r.failures]
    assert lines == [f"drone 2: serial: the drone at {world.host(2)} is 0TQZEMU00002, the mission says X1"]


def test_a_drone_found_on_a_router_is_in_station_mode_and_one_at_its_own_access_point_is_not(tmp_path):
    """``fleet scan --write``: a Tello found on the lab's network was put there by ``fleet station``
    (no video then); the one at 192.168.10.1 is on its own Wi-Fi; an emulator on loopback keeps its mode."""
    from swarmsense.mission.model.fleet_toml import write_fleet

    path = tmp_path / "lab.toml"
    path.write_text(EXAMPLE.read_text())
    found = [("192.168.1.23", "SER01"), ("192.168.10.1", "SER02"), (worlds.host(3), "SER03")]
    write_fleet(path, found)
    written = {e.serial: e for e in load_mission(path).fleet.drones}
    assert written["SER01"].network == "station" and written["SER02"].network == "ap"
    assert written["SER03"].network == "ap"
    assert 'network = "station"' in path.read_text()


@pytest.mark.slow
async def test_fleet_check_asks_video_in_ap_mode_only_and_refuses_a_stream_that_does_not_start(tmp_path, world):
    """In station mode a Tello sends no video: the check does not ask it. In access-point mode a drone
    whose stream does not start (here: one that answers ``streamon`` and sends nothing) fails it."""
    two = f'host = "{world.host(2)}"'
    mission = load_mission(_paper_at(world, tmp_path, (two, f'{two}, network = "station"')))
    configs = emulator_configs(mission, 1.0)
    assert not configs[1].video and configs[0].video  # the emulated drone 2 sends no video, as a Tello would not
    configs[2] = dataclasses.replace(configs[2], video=False)  # drone 3: said to be "ap", yet no stream
    async with EmulatedFleet(configs):
        reports = await check_fleet(mission, timeout_s=0.5, bind_host=LOOPBACK)
    lines = [f.line() for r in reports for f in r.failures]
    assert len(lines) == 1 and re.fullmatch(r"drone 3: video: no frame on port \d+ within 3 s", lines[0]), lines
    two = next(r for r in reports if r.drone == 2)
    assert two.network == "station" and two.frame_s is None and not two.failures


async def test_station_mode_is_asked_of_an_access_point_only_unless_told(capsys, world, tmp_path):
    mission = load_mission(_paper_at(world, tmp_path))
    assert main(["fleet", "station", "lab-wifi", "secret", "--host", world.host(1)]) == 2  # not 192.168.10.1
    assert "192.168.10.1" in capsys.readouterr().err
    assert main(["fleet", "station", "lab wifi", "secret", "--host", world.host(1), "--yes"]) == 2  # a space
    async with EmulatedFleet(emulator_configs(mission, 1.0)) as fleet:
        assert await station(world.host(1), "lab-wifi", "secret") == "ok"
        assert fleet.drones[world.host(1)].station == ("lab-wifi", "secret")


@pytest.mark.slow
async def test_launch_of_real_tellos_runs_the_check_first_and_refuses_a_failed_one(tmp_path, capsys, world):
    """The Tello driver against emulated drones: drone 4 has too little battery; nothing is started."""
    path = _paper_at(world, tmp_path, driver="tello")
    mission = load_mission(path)
    assert mission.fleet.driver == "tello"
    configs = emulator_configs(mission, 1.0)
    configs[3] = dataclasses.replace(configs[3], battery_start=20)
    out = tmp_path / "run"
    async with EmulatedFleet(configs):
        code = await asyncio.to_thread(main, ["launch", str(path), "--out", str(out), "--skip-check", "video"])
    err = capsys.readouterr().err
    assert code == 2 and "fleet check failed, not launching" in err
    assert "drone 4: battery: 20 %" in err and err.count("drone ") == 1
    assert not (out / "agents").exists()
    assert main(["launch", str(path), "--out", str(out), "--skip-check", "props"]) == 2
