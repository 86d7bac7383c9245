"""Flying: agent processes fly their selected plans on emulated Tellos (real djitellopy over UDP),
one trip at a time or several at once, with live telemetry on the mesh and faults injected."""

from __future__ import annotations

import itertools
import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
from meshkit import open_hub, write_mission
from worlds import LOOPBACK_ANY, emulated

from swarmsense.mission.flight.trip_rules import split_move
from swarmsense.mission.model.grid import Grid
from swarmsense.mission.model.mission_file import load_mission
from swarmsense.transport.envelope import decode
from swarmsense.transport.keys import KeySpace

pytestmark = pytest.mark.slow  # agent and emulator processes

CLI = [sys.executable, "-m", "swarmsense"]
SPEED = "50"


class Mission:
    """An emulator process, a hub in the test, agent processes; what the mesh carried, time-stamped."""

    def __init__(
        self,
        tmp_path: Path,
        drones: int,
        max_airborne: int = 1,
        emulator_flags: tuple[str, ...] = (),
        replan: bool = False,
        profile: str | None = None,
    ):
        # An exact world needs no room for a drone's errors between fixes: the clearances stay as in it.
        exact = "move_error_percent = 0\nhover_drift_cm_s = 0" if profile == "exact" else ""
        self.path = write_mission(
            tmp_path, drones=drones, iterations=10, driver="emulator", max_airborne=max_airborne,
            replan=replan, profile=profile, execution=exact,
        )  # fmt: skip
        self.mission = load_mission(self.path)
        self.out = tmp_path / "agents"
        self.log = tmp_path / "emulator.json"
        self.addresses = tmp_path / "addresses.json"
        self.drones = drones
        self.emulator_flags = emulator_flags
        self.telemetry: dict[int, list[tuple[float, dict]]] = {d: [] for d in range(1, drones + 1)}
        self.events: list[tuple[float, int, str, dict]] = []
        self.controls: list[tuple[float, dict]] = []  # operator commands as the hub heard them

    async def run(self, timeout: float = 120.0, on_event=None) -> dict[int, tuple[int, str]]:
        emulator = subprocess.Popen(
            [
                *CLI,
                "emulate",
                str(self.path),
                "--speed",
                SPEED,
                "--log",
                str(self.log),
                "--addresses",
                str(self.addresses),
                *self.emulator_flags,
            ],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        hub, endpoints = await open_hub()
        self.hub = hub  # an ``on_event`` hook may publish on it (an operator's command)
        keys = KeySpace(self.mission.mission.id)
        inbox = hub.inbox()
        hub.subscribe(f"{keys.root}/drone/*/telemetry", inbox)
        hub.subscribe(f"{keys.root}/drone/*/event", inbox)
        hub.subscribe(keys.control, inbox)
        agents = {}
        try:
            assert emulator.stdout.readline().startswith("emulating"), emulator.stderr.read()
            for drone in range(1, self.drones + 1):
                command = [*CLI, "agent", str(self.path), "--drone", str(drone), "--out", str(self.out),
                           "--addresses", str(self.addresses)]  # fmt: skip
                command += ["--speed", SPEED, "--listen", LOOPBACK_ANY, "--connect", endpoints[0]]
                agents[drone] = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            deadline = time.monotonic() + timeout
            while any(p.poll() is None for p in agents.values()):
                assert time.monotonic() < deadline, "the agents did not finish"
                try:
                    key, payload = await inbox.get(0.1)
                except TimeoutError:
                    continue
                envelope = decode(payload)
                if key == keys.control:
                    self.controls.append((time.monotonic(), envelope.body))
                elif key.endswith("/telemetry"):
                    self.telemetry[envelope.sender].append((time.monotonic(), envelope.body))
                else:
                    self.events.append((time.monotonic(), envelope.sender, envelope.body["kind"], envelope.body))
                    if on_event is not None:
                        await on_event(self, endpoints)
            return {d: (p.returncode, p.stderr.read()) for d, p in agents.items()}
        finally:
            for proc in agents.values():
                if proc.poll() is None:
                    proc.kill()
                proc.wait(10)
            emulator.terminate()
            emulator.wait(10)
            await hub.close()

    def event_time(self, drone: int, kind: str) -> float:
        return next(t for t, d, k, _ in self.events if d == drone and k == kind)

    def flight(self, drone: int) -> dict:
        return json.loads((self.out / f"agent-{drone}" / "flight.json").read_text())

    def selection(self, drone: int) -> dict:
        return json.loads((self.out / f"agent-{drone}" / "selection.json").read_text())

    def emulator_log(self, drone: int) -> dict:
        return emulated(json.loads(self.log.read_text()), drone)


async def test_two_agent_processes_fly_their_own_drones_one_trip_at_a_time_with_live_telemetry(tmp_path):
    run = Mission(tmp_path, drones=2)
    ended = await run.run()
    assert all(code == 0 for code, _ in ended.values()), ended
    # One trip at a time, in agent order.
    assert run.event_time(1, "takeoff") < run.event_time(1, "landed") < run.event_time(2, "takeoff")
    assert run.event_time(2, "takeoff") < run.event_time(2, "landed")
    for drone in (1, 2):
        flight, plan = run.flight(drone), run.selection(drone)["plan"]
        assert flight["status"] == "landed"
        # Every planned cell was sensed for its planned time (measured on the agent's clock).
        assert [v["cell"] for v in flight["visits"]] == plan["route"]
        for visit in flight["visits"]:
            assert visit["sensed_s"] == pytest.approx(plan["hover"][visit["cell"]], rel=0.05)
        # Measured against what the flight expected: the plan's, and its localisations' (no plan's).
        assert 0 < flight["energy_unplanned_j"] < 0.5 * plan["energy_j"]
        assert abs(flight["energy_measured_j"] / (plan["energy_j"] + flight["energy_unplanned_j"]) - 1) <= 0.20
        # Live telemetry reached this (other) process at >= 2 Hz during the flight.
        start, end = run.event_time(drone, "takeoff"), run.event_time(drone, "landed")
        samples = [b for t, b in run.telemetry[drone] if start <= t <= end]
        assert len(samples) >= 2 * (end - start)
        assert {"flying", "sensing"} <= {b["state"] for b in samples}
        assert samples[-1]["energy_planned_j"] > 0 and samples[-1]["battery"] < 100
        # Each move was sent once: one `go` per piece of each leg (none for a leg that stays put;
        # legs of more than 10 s of flight in pieces of at most 10 s, so the drone hears from us).
        commands = [c["command"] for c in run.emulator_log(drone)["commands"]]
        assert commands.count("takeoff") == 1 and commands.count("land") == 1
        stops = [0, *plan["route"], 0]
        grid = Grid.of(run.mission.map)
        pieces = 0
        for a, b in itertools.pairwise(stops):
            (ax, ay), (bx, by) = grid.centre_cm(a), grid.centre_cm(b)
            pieces += len(split_move(bx - ax, by - ay, 10)) if a != b else 0
        # ... and a go for each correction the localisation flew (on arrival, or re-fixing in a hover).
        fixes = [b for _, d, kind, b in run.events if d == drone and kind == "localised"]
        corrections = sum(1 for b in fixes if b["correction_cm"])
        assert sum(c.startswith("go ") for c in commands) == pieces + corrections
        records = [json.loads(line) for line in (run.out / f"agent-{drone}" / "records.jsonl").read_text().splitlines()]
        assert sum(r["event"] == "telemetry" for r in records) >= 2 * (end - start)


async def test_with_max_airborne_two_the_trips_overlap(tmp_path):
    run = Mission(tmp_path, drones=2, max_airborne=2)
    ended = await run.run()
    assert all(code == 0 for code, _ in ended.values()), ended
    assert run.event_time(2, "takeoff") < run.event_time(1, "landed")


async def test_a_lost_reply_and_a_silent_drone_are_handled_without_a_hang(tmp_path):
    # Drone 1 loses the reply to its descent after the takeoff (`down 40`, its one `down`: named by
    # its word, as a keepalive before the takeoff shifts every reply's index); drone 2 stops
    # answering 2.4 s into the mission (120 s of its own time at x50), in the air: its takeoff
    # waits ~70 s for drone 1's first legs (their clearances overlap). An exact world: the one
    # reply lost is the one dropped (a Tello-like one loses 0.3 % more).
    run = Mission(tmp_path, drones=2, max_airborne=2, emulator_flags=("--drop-reply", "1:down", "--silent", "2:120"),
                  profile="exact")  # fmt: skip
    started = time.monotonic()
    ended = await run.run()
    assert ended[1][0] == 0, ended[1]
    assert ended[2][0] == 4 and "drone 2" in ended[2][1], ended[2]
    assert time.monotonic() - started < 60
    one = run.flight(1)
    assert one["status"] == "landed" and len(one["lost_replies"]) == 1
    lost = one["lost_replies"][0]
    log = run.emulator_log(1)["commands"]
    assert [c["command"] for c in log].count(lost) == 1  # sent once, even though its `ok` never came
    assert next(c for c in log if c["command"] == lost)["reply"] == "(dropped)"
    two = run.flight(2)
    # Noticed by its state going stale, or (sooner when accelerated) by a reply that did not come in drone time.
    assert two["status"] == "failed" and ("no state" in two["error"] or "no reply" in two["error"]), two["error"]
    assert run.event_time(2, "failure") - run.event_time(2, "takeoff") < 10
