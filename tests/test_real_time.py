"""Real time: a Tello lands by itself 15 s after its last command, and the accelerated world is
exactly as strict (15 s of the drone's own time). The driver keeps a flying drone alive on the
drone's clock wherever it waits in the air, under either reading of the 15 s rule, and the same
trip flown at x1 and at x50 is the same trip."""

from __future__ import annotations

import asyncio
import math

import numpy as np
import pytest
import worlds
from meshkit import emulated_drone, write_mission
from PIL import Image

from swarmsense.drivers.base import AUTOLAND_S
from swarmsense.mission.flight.executor import Flight, FlightIO
from swarmsense.mission.flight.trip_rules import split_move
from swarmsense.mission.model.mission_file import MissionError, load_mission, parse_mission
from swarmsense.mission.model.plans import make_plan
from swarmsense.mission.model.power import power_model
from swarmsense.mission.model.sensing_image import cell_crop, sensing_image

HOST = worlds.host(1)


def _autolands(emulator) -> list[float]:
    return [e.virtual_s for e in emulator.log if "auto-land" in e.command]


def test_a_keepalive_interval_too_close_to_the_auto_land_is_a_mission_error(tmp_path):
    mission = load_mission(write_mission(tmp_path, drones=1))
    data = mission.model_dump(mode="json", exclude_none=True)
    data["execution"]["keepalive_s"] = 12
    with pytest.raises(MissionError, match=r"execution\.keepalive_s: 12 s leaves 3 s below the Tello's 15 s"):
        parse_mission(data)
    data["execution"]["keepalive_s"] = 10
    assert parse_mission(data).execution.keepalive_s == 10


def test_legs_longer_than_ten_drone_seconds_are_split_without_changing_the_route():
    for dx, dy in ((154.0, 88.0), (-126.0, 0.0), (30.0, -42.0), (700.0, 10.0)):
        parts = split_move(dx, dy, 10.0)
        assert sum(x for x, _ in parts) == round(dx) and sum(y for _, y in parts) == round(dy)
        assert all((x * x + y * y) ** 0.5 / 10.0 <= 10.0 + 0.1 for x, y in parts)
        assert all(max(abs(x), abs(y)) <= 500 for x, y in parts)
    assert len(split_move(88.0, -42.0, 10.0)) == 1  # the paper's 9.7 s leg stays one ``go``
    # 99.9 cm, but (58, -82) in whole cm is 100.4: 10.04 s, which the driver refuses (a re-plan's leg).
    assert all(math.hypot(x, y) <= 100.0 for x, y in split_move(57.6, -81.6, 10.0))
    assert sum(x for x, _ in split_move(57.6, -81.6, 10.0)) == 58


async def _fly(
    tmp_path,
    speed: float,
    cells: list[int],
    hold_s: float = 0.0,
    keepalive: bool = True,
    host: str = HOST,
    capture: bool = False,
    execution: str = "",
    hover_s: float = 13.0,
    **emulator,
):
    """Fly ``cells`` (``hover_s`` each) on one emulated drone; with ``hold_s``, hold that long (drone s)
    at the first cell; with ``capture``, the downward camera's frame of each cell goes to ``tmp_path``."""
    written = write_mission(tmp_path, drones=1, driver="emulator", execution=execution)
    mission = load_mission(written)
    power = power_model(mission.drone)
    plan = make_plan(cells, mission, power, hover_s)
    events: list[tuple[str, dict]] = []

    def on_event(kind: str, fields: dict) -> None:
        events.append((kind, fields))
        if hold_s and kind == "cell-reached" and sum(k == "cell-reached" for k, _ in events) == 1:
            flight.request_hold()

    async with emulated_drone(mission, host, speed, **emulator) as (drone, emulator_drone):
        if not keepalive:
            drone.keepalive_s = None
        flight = Flight(1, drone, mission, plan, speed, FlightIO(on_event, capture, save_frame_in(tmp_path)))
        results = [await flight.fly()]
        if hold_s:
            await asyncio.sleep(hold_s / speed)  # the swarm "re-plans" for that long
            results.append(await flight.resume(make_plan(cells[1:], mission, power, hover_s, start=flight.cell)))
        return results, events, emulator_drone, drone, plan


@pytest.mark.slow
@pytest.mark.parametrize("speed, reading", [(50.0, "finished"), (50.0, "received"), (1.0, "finished")])
async def test_a_drone_holding_far_past_15_drone_seconds_is_kept_up_by_its_keepalives(tmp_path, speed, reading):
    # In real time too past the 15 s, with short hovers: the hold is what is tested, not the sensing.
    hold_s, hover_s = (40.0, 13.0) if speed > 1 else (24.0, 3.0)
    results, _, emulator, drone, _ = await _fly(
        tmp_path, speed, [15, 12], hold_s=hold_s, autoland_from=reading, hover_s=hover_s
    )
    held, resumed = results
    assert held.status == "holding" and resumed.status == "landed", (held.error, resumed.error)
    assert not _autolands(emulator)
    assert [v.cell for v in resumed.visits] == [12]
    assert len(emulator.executed("takeoff")) == 1 and len(emulator.executed("land")) == 1
    assert drone.keepalives >= hold_s / 5 - 1 and drone.longest_silence_s < 11.0


@pytest.mark.slow
async def test_the_same_hold_without_keepalives_ends_in_an_auto_land(tmp_path):
    results, _, emulator, _, _ = await _fly(tmp_path, 50.0, [15, 12], hold_s=40.0, keepalive=False)
    held, resumed = results
    landed = _autolands(emulator)
    assert held.status == "holding" and landed  # the test above can fail: this is what it would see
    takeoff = emulator.executed("takeoff")[0].virtual_s
    assert landed[0] - takeoff > AUTOLAND_S
    assert resumed.status == "failed" and "Motor stop" in (resumed.error or "")


def save_frame_in(folder):
    """A flight's frame sink: the cell's PNG in ``folder`` (the path returned is absolute here)."""

    def save(cell: int, frame, extra):
        path = folder / f"cell{cell}.png"

        async def write() -> None:
            await asyncio.to_thread(path.write_bytes, frame.png())

        return str(path), write()

    return save


def assert_frames_show_their_cells(trip, mission) -> None:
    """Every visit has a picture that arrived after the drone settled and shows that cell best."""
    picture = sensing_image(mission)
    crops = [np.asarray(Image.fromarray(cell_crop(picture, mission, c)).resize((320, 240)), float) for c in range(16)]
    for visit in trip.visits:
        assert visit.frame is not None and visit.frame_missing is None, visit
        assert visit.frame_delay_s > 0
        frame = np.asarray(Image.open(visit.frame), dtype=float)
        assert frame.std() > 10  # not blank
        scores = [float(np.corrcoef(frame.ravel(), crop.ravel())[0, 1]) for crop in crops]
        assert int(np.argmax(scores)) == visit.cell, (visit.cell, np.round(scores, 2))


async def _trip(tmp_path, speed: float):
    host = worlds.host(2 if speed == 1.0 else 3)  # (two drones of the block)
    # Without the localisation: its registrations' CPU (~30 ms a cell) is 1.5 drone s of hover at x50
    # and 0.03 s at x1, a difference no clock that follows the host yet removes (issue "A time
    # factor the machine can keep"); its own real-time case is in test_localise_flight.py.
    results, _, emulator, drone, plan = await _fly(tmp_path / f"x{speed:g}", speed, [15, 12], host=host, capture=True,
                                                   execution="localise = false")  # fmt: skip
    (trip,) = results
    return trip, emulator, drone, plan


@pytest.mark.slow
async def test_a_trip_flown_at_x1_and_at_x50_is_the_same_trip(tmp_path):
    (tmp_path / "x1").mkdir()
    (tmp_path / "x50").mkdir()
    slow, slow_emulator, slow_drone, plan = await _trip(tmp_path, 1.0)
    fast, fast_emulator, fast_drone, _ = await _trip(tmp_path, 50.0)
    assert slow.status == fast.status == "landed", (slow.error, fast.error)
    assert [v.cell for v in slow.visits] == [v.cell for v in fast.visits] == list(plan.route)
    # The same seconds sensed (2 % of the trip's 26 s is 10 ms of real time at x50: a wake-up's lateness).
    assert sum(v.sensed_s for v in fast.visits) == pytest.approx(sum(v.sensed_s for v in slow.visits), rel=0.02)
    for a, b in zip(slow.visits, fast.visits, strict=True):
        assert b.sensed_s == pytest.approx(a.sensed_s, rel=0.05)
    quantum = 15048.0 / 100  # one percent of the pack: the battery reading's step
    assert abs(fast.energy_measured_j - slow.energy_measured_j) <= quantum + 0.02 * slow.energy_measured_j
    # The emulator's own (unquantised) energy and the trip's time: the same within 4 %. (At x50 one
    # real millisecond is 0.05 drone seconds, and here the camera's encoder and the grabber share
    # this process with the driver: measured +0.7-2.0 % of trip time and energy at x50 with capture
    # on, +0.7 % off; once +3.2 % of energy in a clean-clone CI run, a 20 ms stall being 1 drone s
    # of hover. A lost keepalive or a doubled hover costs far more than the 4 %.)
    assert fast_emulator.energy_used_j == pytest.approx(slow_emulator.energy_used_j, rel=0.04)
    assert fast.time_s == pytest.approx(slow.time_s, rel=0.04)
    assert not _autolands(slow_emulator) and not _autolands(fast_emulator)
    gos = [e.command for e in slow_emulator.executed("go")]
    # 0 -> 12 is one go; 12 -> 15 (126 cm) and 15 -> 0 (154 cm) are more than 10 s each: two apiece.
    assert gos == [e.command for e in fast_emulator.executed("go")] and len(gos) == 5
    for drone in (slow_drone, fast_drone):
        assert drone.longest_silence_s < 11.0
    # The pictures: each cell's, at either speed (the camera and its stream run in real time).
    mission = load_mission(tmp_path / "x1" / "mission.toml")
    assert_frames_show_their_cells(slow, mission)
    assert_frames_show_their_cells(fast, mission)
    assert [e.command for e in slow_emulator.log if e.command.startswith("stream")] == ["streamon", "streamoff"]
    print(
        f"x1: {slow.time_s:.1f} s, {slow_emulator.energy_used_j:.0f} J, {slow_drone.keepalives} keepalives, "
        f"longest silence {slow_drone.longest_silence_s:.2f} s; x50: {fast.time_s:.1f} s, "
        f"{fast_emulator.energy_used_j:.0f} J, {fast_drone.keepalives} keepalives, "
        f"longest silence {fast_drone.longest_silence_s:.2f} s"
    )
