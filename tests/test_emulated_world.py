"""The emulated world: a Tello that answers as the SDK guides say, a camera that sees the sensing
map, and one airspace in which two drones flying into each other are seen to conflict.

Everything goes over real UDP on loopback (and, for the stock-djitellopy test, into a network
namespace the test makes), against the emulator in this process or in ``swarmsense emulate``."""

from __future__ import annotations

import asyncio
import contextlib
import json
import os
import re
import shutil
import socket
import subprocess
import sys
import time

import av
import numpy as np
import pytest
import worlds
from conftest import ROOT
from meshkit import write_mission
from PIL import Image
from worlds import LOOPBACK, emulated

from swarmsense.drivers.airspace import AirspaceLimits
from swarmsense.drivers.camera import DATAGRAM, datagrams
from swarmsense.drivers.emulator import EmulatedFleet, EmulatorConfig, Faults, PowerFigures
from swarmsense.drivers.state import parse_state
from swarmsense.drivers.tello_sdk import arc_through
from swarmsense.mission.model.addresses import read_addresses
from swarmsense.mission.model.mission_file import load_mission
from swarmsense.mission.model.sensing_image import cell_crop, sensing_image
from swarmsense.mission.swarm.emulated_fleet import emulator_configs

POWER = PowerFigures(hover_w=31.8, maneuver_w=31.92, battery_j=15048.0, deviation=0.05)


class Client:
    """A bare SDK client on loopback: commands from one socket, state and video on two more."""

    def __init__(self, address: tuple[str, int]) -> None:
        self.address = address
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.sock.bind((LOOPBACK, 0))
        self.state = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.state.bind((LOOPBACK, 0))
        self.video = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        self.video.bind((LOOPBACK, 0))
        self.video.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 1 << 22)

    def send(self, text: str) -> None:
        self.sock.sendto(text.encode(), self.address)

    async def ask(self, text: str, timeout: float = 15.0) -> str | None:
        """Send and wait for the reply (None: no reply within ``timeout``)."""
        self.sock.settimeout(timeout)
        self.send(text)
        try:
            data = await asyncio.to_thread(self.sock.recv, 1024)
        except TimeoutError:
            return None
        return data.decode()

    async def start(self) -> None:
        assert await self.ask("command") == "ok"
        assert await self.ask(f"port {self.state.getsockname()[1]} {self.video.getsockname()[1]}") == "ok"

    async def latest_state(self) -> dict:
        """The next state packet after any already waiting (the buffer holds older ones)."""
        _drain(self.state)
        self.state.settimeout(2)
        packet = await asyncio.to_thread(self.state.recv, 2048)
        return parse_state(packet).values

    def drain_video(self) -> None:
        _drain(self.video)

    def close(self) -> None:
        for s in (self.sock, self.state, self.video):
            s.close()


def _drain(sock: socket.socket) -> None:
    """Throw away every datagram already waiting on ``sock``."""
    sock.setblocking(False)
    with contextlib.suppress(BlockingIOError):
        while True:
            sock.recv(2048)


@contextlib.asynccontextmanager
async def _one_drone(config: EmulatorConfig):
    """One emulated drone and a bare client of it in SDK mode: yields (drone, client)."""
    async with EmulatedFleet([config]) as fleet:
        client = Client(fleet.drones[config.host].address)
        try:
            await client.start()
            yield fleet.drones[config.host], client
        finally:
            client.close()


def _config(host: str, **overrides) -> EmulatorConfig:
    settings = {"host": host, "port": 0, "power": POWER, "time_factor": 10.0}
    settings.update(overrides)
    return EmulatorConfig(**settings)


async def _frames(client: Client, seconds: float, size: tuple[int, int] | None = None) -> list[np.ndarray]:
    """Decode what arrives on the client's video port for ``seconds`` (grey frames)."""
    codec = av.CodecContext.create("h264", "r")
    client.video.settimeout(0.2)
    out: list[np.ndarray] = []
    deadline = time.monotonic() + seconds
    while time.monotonic() < deadline:
        try:
            data = await asyncio.to_thread(client.video.recv, 2048)
        except TimeoutError:
            continue
        assert len(data) <= DATAGRAM
        try:
            packets = codec.parse(data)
        except av.error.InvalidDataError:
            continue  # before the first keyframe
        for packet in packets:
            try:
                for frame in codec.decode(packet):
                    out.append(frame.to_ndarray(format="gray"))
            except av.error.InvalidDataError:
                continue
    return out


# ---------------------------------------------------------------------------------------- pure


def test_a_frame_is_cut_into_1460_byte_datagrams_and_a_short_one_always_ends_it():
    for size in (100, 1460, 2920, 5000):
        parts = datagrams(b"\x01" * size)
        assert all(len(p) == DATAGRAM for p in parts[:-1]) and len(parts[-1]) < DATAGRAM
        assert b"".join(parts).rstrip(b"\x00") == b"\x01" * size


def test_a_curve_through_three_points_is_the_circle_through_them():
    radius, angle, point_at = arc_through([100, 100, 0], [200, 0, 0])
    assert radius == pytest.approx(100) and angle == pytest.approx(np.pi)
    assert point_at(0.5) == pytest.approx((100, 100, 0)) and point_at(1.0) == pytest.approx((200, 0, 0), abs=1e-9)
    assert arc_through([50, 0, 0], [100, 0, 0]) is None  # on a line: no circle


def test_every_cell_of_the_generated_map_looks_different(tmp_path):
    mission = load_mission(write_mission(tmp_path, drones=1, driver="emulator"))
    picture = sensing_image(mission)
    assert picture.shape == (590, 840) and np.array_equal(picture, sensing_image(mission))  # deterministic
    crops = [np.asarray(Image.fromarray(cell_crop(picture, mission, c)).resize((64, 48)), float) for c in range(16)]
    for a in range(16):
        for b in range(a + 1, 16):
            assert _ncc(crops[a], crops[b]) < 0.8, (a, b)


def _ncc(a: np.ndarray, b: np.ndarray) -> float:
    a, b = a - a.mean(), b - b.mean()
    return float((a * b).sum() / np.sqrt((a * a).sum() * (b * b).sum()))


# ---------------------------------------------------------------------------------------- the protocol


@pytest.mark.slow
async def test_rc_and_emergency_are_not_answered_and_leave_no_stale_reply():
    async with _one_drone(_config(worlds.host(1))) as (drone, client):
        assert await client.ask("takeoff") == "ok"
        assert await client.ask("rc 0 50 0 0", timeout=0.3) is None  # never answered
        before = drone.pose.y
        await asyncio.sleep(0.2)  # 2 virtual seconds at 50 cm/s forward (+y)
        assert drone.pose.y - before == pytest.approx(100, abs=25)
        state = await client.latest_state()
        assert state["vgx"] != 0  # live velocity in the state
        assert await client.ask("rc 0 0 0 0", timeout=0.3) is None
        assert await client.ask("forward 30") == "ok"  # its own reply, not a stale one
        assert await client.ask("emergency", timeout=0.5) is None
        assert not drone.flying and drone.height_cm == 0
        began = time.monotonic()
        assert await client.ask("takeoff") == "ok"
        assert time.monotonic() - began >= 0.25  # 3 virtual seconds of takeoff, not a stale `ok`


@pytest.mark.slow
async def test_flip_curve_and_the_read_and_set_commands_answer_as_the_guides_say():
    async with _one_drone(_config(worlds.host(2))) as (drone, client):
        assert await client.ask("flip f") == "error Motor stop"  # on the ground
        assert await client.ask("takeoff") == "ok"
        assert await client.ask("flip f") == "ok" and await client.ask("flip x") == "error"
        assert await client.ask("curve 50 50 0 100 0 0 30") == "ok"  # a half circle of radius 50
        assert drone.position_cm[:2] == pytest.approx([100, 0], abs=1)
        assert await client.ask("curve 50 50 0 100 0 0 70") == "out of range"  # speed 10-60
        assert await client.ask("curve 30 0 0 60 0 0 30") == "error"  # no circle
        assert await client.ask("curve 500 1 0 -500 0 0 30") == "error"  # radius above 10 m
        assert await client.ask("cw 270") == "ok"
        assert (await client.latest_state())["yaw"] == -90  # signed
        assert re.fullmatch(r"\d+~\d+C", await client.ask("temp?"))
        assert await client.ask("wifi?") == "90"
        assert re.fullmatch(r"pitch:-?\d+;roll:-?\d+;yaw:-90;", await client.ask("attitude?"))
        assert float(await client.ask("baro?")) > 50  # absolute, metres above sea level
        assert (await client.ask("acceleration?")).startswith("agx:")
        for query, pattern in (("hardware?", "TELLO"), ("ssid?", r"TELLO-\w{6}"), ("active?", "ok")):
            assert re.fullmatch(pattern, await client.ask(query))
        assert await client.ask("speed?") == "100.0"
        for good in ("setfps middle", "setbitrate 3", "setresolution low", "mon", "mdirection 2", "moff"):
            assert await client.ask(good) == "ok", good
        assert await client.ask("setfps fast") == "error" and await client.ask("setbitrate 9") == "error"
        assert await client.ask("go 50 0 0 50 m1") == "error No valid marker"  # no mission pad in sight
        state = await client.latest_state()
        assert (state["mid"], state["x"]) == (-2, -200)  # pads off
        assert await client.ask("mon") == "ok"
        await asyncio.sleep(0.25)
        state = await client.latest_state()
        assert (state["mid"], state["x"]) == (-1, -100)  # pads on, none in sight
        assert await client.ask("land") == "ok"
        assert drone.body.temperatures[0] > 55  # warmer after a flight


@pytest.mark.slow
async def test_takeoff_is_refused_on_a_battery_too_low_to_fly_and_bad_input_gets_the_tellos_reply():
    async with EmulatedFleet([_config(worlds.host(3), battery_start=9), _config(worlds.host(4))]) as fleet:
        low, other = Client(fleet.drones[worlds.host(3)].address), Client(fleet.drones[worlds.host(4)].address)
        try:
            assert await low.ask("streamon") == "error"  # no `command` first
            await low.start()
            assert await low.ask("takeoff") == "error"
            low.sock.sendto(b"\xff\xfe\x00", fleet.drones[worlds.host(3)].address)  # a malformed datagram
            assert (await asyncio.to_thread(low.sock.recv, 64)) == b"error"
            second = Client(
                fleet.drones[worlds.host(3)].address
            )  # a second client of the same drone gets its own replies
            assert await second.ask("command") == "ok" and await second.ask("battery?") == "9"
            second.close()
            await other.start()
            assert await other.ask("go 600 0 0 50") == "error Motor stop"
            assert await other.ask("takeoff") == "ok" and await other.ask("go 600 0 0 50") == "out of range"
            assert fleet.drones[worlds.host(3)].bad_datagrams == 1
        finally:
            low.close()
            other.close()


# ---------------------------------------------------------------------------------------- the camera


@pytest.mark.slow
async def test_the_stream_is_h264_in_1460_byte_datagrams_that_a_late_receiver_decodes_at_the_set_rate():
    async with _one_drone(_config(worlds.host(5))) as (drone, client):
        assert await client.ask("streamon") == "ok"
        await asyncio.sleep(0.7)  # joins late: decodes from the next keyframe (SPS/PPS repeated)
        frames = await _frames(client, 1.5)
        assert len(frames) >= 20 and frames[-1].shape == (720, 960)  # the forward camera
        assert await client.ask("downvision 1") == "ok" and await client.ask("setfps low") == "ok"
        await asyncio.sleep(0.3)
        frames = await _frames(client, 2.2)
        assert frames and frames[-1].shape == (240, 320)
        assert 7 <= len(frames) <= 14  # 5 fps
        stats = drone.stream.stats
        assert stats.keyframes >= 2 and stats.ms_per_frame < 20
        client.video.close()  # the client vanishes mid-stream: the drone streams on and keeps answering
        await asyncio.sleep(0.5)
        assert drone.stream.running and await client.ask("battery?") == "100"
        assert await client.ask("streamoff") == "ok" and drone.stream is None


@pytest.mark.slow
async def test_the_downward_camera_at_the_sensing_height_shows_the_drones_cell_of_the_map(tmp_path):
    # The camera's geometry, exactly: an exact drone (a Tello's takeoff ends anywhere in 70-100 cm).
    mission = load_mission(write_mission(tmp_path, drones=1, driver="emulator", hosts=[worlds.host(11)],
                                         profile="exact"))  # fmt: skip
    (config,) = emulator_configs(mission, 10.0)
    picture = sensing_image(mission)
    crops = [np.asarray(Image.fromarray(cell_crop(picture, mission, c)).resize((320, 240)), float) for c in range(16)]
    async with _one_drone(config) as (_, client):
        assert await client.ask("takeoff") == "ok" and await client.ask("down 40") == "ok"  # 80 -> 40 cm
        assert await client.ask("streamon") == "ok" and await client.ask("downvision 1") == "ok"
        # From the base cell's centre (21, 14.75) to the centres of cells 6 and 9, one at a time.
        for cell, go in ((0, None), (6, "go 30 -84 0 50"), (9, "go 30 42 0 50")):
            if go is not None:
                assert await client.ask(go) == "ok"
            await asyncio.sleep(0.3)
            frame = (await _frames(client, 0.6))[-1].astype(float)
            scores = [_ncc(frame, crop) for crop in crops]
            assert int(np.argmax(scores)) == cell, (cell, np.round(scores, 2))
            runner_up = max(score for c, score in enumerate(scores) if c != cell)
            assert scores[cell] > 0.5 and scores[cell] - runner_up > 0.2, np.round(scores, 2)


@pytest.mark.slow
async def test_a_lost_video_stream_sends_nothing_after_its_seconds_of_flight():
    config = _config(worlds.host(6), faults=Faults(video_loss_after_s=5.0))
    async with _one_drone(config) as (_, client):
        assert await client.ask("streamon") == "ok"
        assert await _frames(client, 0.6)  # on the ground: streaming
        assert await client.ask("takeoff") == "ok"
        await asyncio.sleep(0.6)  # 6 virtual seconds into the flight
        client.drain_video()  # what was sent before the loss
        assert not await _frames(client, 0.8)


# ---------------------------------------------------------------------------------------- the airspace


@pytest.mark.slow
async def test_two_drones_flown_into_each_other_are_logged_as_a_conflict_after_the_move_began():
    configs = [
        _config(worlds.host(7), drone_id=1, pad_cm=(20.0, 20.0)),
        _config(worlds.host(8), drone_id=2, pad_cm=(120.0, 20.0)),
    ]
    events: list[str] = []
    async with EmulatedFleet(configs, AirspaceLimits(25, 60), lambda kind, text: events.append(text)) as fleet:
        one, two = Client(fleet.drones[worlds.host(7)].address), Client(fleet.drones[worlds.host(8)].address)
        try:
            await one.start()
            await two.start()
            assert await one.ask("takeoff") == "ok" and await two.ask("takeoff") == "ok"
            assert not fleet.airspace.conflicts and fleet.airspace.min_separation_cm == pytest.approx(100, abs=1)
            assert await one.ask("cw 90") == "ok"  # now facing +x, towards drone 2
            assert await one.ask("forward 150") == "ok"  # through drone 2's place
            began = next(e for e in fleet.drones[worlds.host(7)].log if e.command == "forward 150").virtual_s
            await asyncio.sleep(0.1)  # a last look of the airspace, with drone 1 past drone 2
        finally:
            one.close()
            two.close()
    (conflict,) = fleet.airspace.conflicts
    assert conflict.drones == ("1", "2") and conflict.t_s > began
    assert conflict.distance_cm < 5 and conflict.ended_s is not None
    assert any("conflict" in text for text in events)
    document = fleet.airspace.to_json()
    assert document["conflicts"][0]["drones"] == [1, 2] and document["min_separation_cm"] < 5


@pytest.mark.slow
async def test_drones_far_apart_log_no_conflict():
    configs = [_config(worlds.host(9), pad_cm=(20.0, 20.0)), _config(worlds.host(10), pad_cm=(20.0, 100.0))]
    async with EmulatedFleet(configs) as fleet:
        one, two = Client(fleet.drones[worlds.host(9)].address), Client(fleet.drones[worlds.host(10)].address)
        try:
            await one.start()
            await two.start()
            assert await one.ask("takeoff") == "ok" and await two.ask("takeoff") == "ok"
            assert await one.ask("right 50") == "ok" and await two.ask("right 50") == "ok"
        finally:
            one.close()
            two.close()
    assert fleet.airspace.conflicts == [] and fleet.airspace.min_separation_cm == pytest.approx(80, abs=1)


# ---------------------------------------------------------------------------------------- stock clients
def _stock_program(script: str, *args: str) -> dict:
    """A stock djitellopy program of ``tests/`` run in a process of its own: the JSON it printed last."""
    done = subprocess.run([sys.executable, str(ROOT / "tests" / script), *args],
                          capture_output=True, text=True, timeout=240)  # fmt: skip
    assert done.returncode == 0, done.stderr[-3000:]
    return json.loads(done.stdout.strip().splitlines()[-1])


@pytest.mark.slow
@pytest.mark.skipif(os.geteuid() != 0 or shutil.which("ip") is None, reason="network namespaces need root and iproute2")
@pytest.mark.xdist_group("machine")
def test_stock_djitellopy_flies_drones_emulated_in_their_own_namespace(tmp_path):
    text = write_mission(tmp_path, drones=2, driver="emulator").read_text()
    text = text.replace("{ id = 1 }", '{ id = 1, host = "10.231.7.1" }').replace(
        "{ id = 2 }", '{ id = 2, host = "10.231.7.2" }'
    )
    mission = tmp_path / "stock.toml"
    mission.write_text(text)
    name = f"sst{os.getpid() % 10000}"
    command = [sys.executable, "-m", "swarmsense", "emulate", str(mission), "--netns", name]
    emulate = subprocess.Popen(
        [*command, "--log", str(tmp_path / "e.json")], stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True
    )
    try:
        lines = []
        deadline = time.monotonic() + 30
        while not any(line.startswith("emulating") for line in lines):
            assert time.monotonic() < deadline and emulate.poll() is None, lines
            lines.append(emulate.stdout.readline())
        assert any(f"namespace {name}: drones at 10.231.7.1 10.231.7.2" in line for line in lines), lines
        results = _stock_program("stock_client.py", "10.231.7.1", "10.231.7.2")
    finally:
        emulate.terminate()
        emulate.wait(30)
    ok = {name for name, r in results.items() if r["ok"]}
    expected = {
        "connect", "get_battery", "query_battery", "query_attitude", "query_distance_tof",
        "query_wifi_signal_noise_ratio", "query_sdk_version", "query_serial_number", "takeoff", "move_up",
        "move_forward", "move_back", "move_left", "move_right", "move_down", "rotate_clockwise",
        "rotate_counter_clockwise", "go_xyz_speed", "curve_xyz_speed", "flip_forward", "flip_back",
        "send_rc_control", "send_rc_control_stop", "move_after_rc", "get_yaw", "get_temperature", "emergency",
        "takeoff_after_emergency", "streamon", "set_video_direction", "get_frame_read", "streamoff", "land",
        "swarm_connect", "swarm_takeoff", "swarm_move_up", "swarm_parallel", "swarm_land", "swarm_battery",
    }  # fmt: skip
    assert expected <= ok, {k: results[k] for k in expected - ok}
    # djitellopy parses these documented replies ("100.0", "8dm", "12s", "85~88C", "105.3") with int():
    # on a Tello they fail the same way.
    for query in ("query_speed", "query_height", "query_flight_time", "query_temperature", "query_barometer"):
        assert not results[query]["ok"] and "ValueError" in results[query]["error"], results[query]
    assert results["takeoff_after_emergency"]["s"] >= 2.5  # a real takeoff, not a stale `ok` of the emergency
    assert results["get_frame_read"]["value"] == [240, 320, 3]  # the downward camera, decoded
    assert results["query_sdk_version"]["value"] == "30"
    log = json.loads((tmp_path / "e.json").read_text())
    assert [c["command"] for c in log["10.231.7.1"]["commands"]].count("emergency") == 1
    assert name not in subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout  # removed


@pytest.mark.slow
async def test_an_emulator_whose_reader_is_gone_still_writes_its_log_once_its_drone_is_down(tmp_path):
    # A killed launcher leaves its emulator writing into a closed pipe; its "stopping: waiting for
    # drones ... to come down" once raised out of the shutdown and the run lost its truth.
    mission = write_mission(tmp_path, drones=1, driver="emulator")
    log, addresses = tmp_path / "emulator.json", tmp_path / "addresses.json"
    command = [sys.executable, "-m", "swarmsense", "emulate", str(mission), "--speed", "50", "--log", str(log),
               "--addresses", str(addresses)]  # fmt: skip
    emulator = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    client = None
    try:
        assert emulator.stdout.readline().startswith("emulating"), emulator.stderr.read()
        where = read_addresses(addresses)[0]
        client = Client((where.host, where.command_port))
        await client.start()
        assert await client.ask("takeoff") == "ok"
        emulator.stdout.close()  # the reader is gone
        emulator.terminate()
        assert emulator.wait(30) == 0, emulator.stderr.read()
    finally:
        if client is not None:
            client.close()
        if emulator.poll() is None:
            emulator.kill()
            emulator.wait(10)
    drone = emulated(json.loads(log.read_text()), 1)
    commands = [c["command"] for c in drone["commands"]]
    assert commands[-2:] == ["takeoff", "(auto-land: no command for 15 s)"] and not drone["flying"]  # down by itself


@pytest.mark.slow
@pytest.mark.xdist_group(
    "machine"
)  # (a stock djitellopy program binds the Tello's ports 8889 and 8890 on every address)
def test_a_stock_djitellopy_program_reaches_drone_3_through_the_addresses_file(tmp_path):
    """``emulate --addresses``: where each drone listens (none on 8889), read by a stock program."""
    mission = write_mission(tmp_path, drones=4, driver="emulator")
    addresses, log = tmp_path / "addresses.json", tmp_path / "emulator.json"
    command = [sys.executable, "-m", "swarmsense", "emulate", str(mission), "--speed", "10",
               "--addresses", str(addresses), "--log", str(log)]  # fmt: skip
    emulate = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        assert emulate.stdout.readline().startswith("emulating"), emulate.stderr.read()
        rows = json.loads(addresses.read_text())
        assert [r["id"] for r in rows] == [1, 2, 3, 4] and {r["model"] for r in rows} == {"tello-edu"}
        assert len({r["host"] for r in rows}) == 4 and all(r["command_port"] != 8889 for r in rows)
        results = _stock_program("stock_reach.py", str(addresses), "3")
    finally:
        emulate.terminate()
        emulate.wait(30)
    three = next(r for r in rows if r["id"] == 3)
    assert results["address"] == [three["host"], three["command_port"]]
    assert (results["battery"], results["sdk"], results["serial"]) == (100, "30", "0TQZEMU00003")
    assert results["height"] > 0  # (its state packets reached the program: airborne)
    flown = json.loads(log.read_text())
    assert {d: bool(emulated(flown, d)["commands"]) for d in (1, 2, 3, 4)} == {1: False, 2: False, 3: True, 4: False}
    commands = [c["command"] for c in emulated(flown, 3)["commands"]]
    assert [c for c in commands if c in ("takeoff", "up 30", "land")] == ["takeoff", "up 30", "land"]
    assert not emulated(flown, 3)["flying"]
