"""Re-planning in the air: a drone airborne when the swarm re-plans hovers where it is, plans
from there (paths from its cell to the base, within the battery it has), and continues with
its new plan without landing."""

from __future__ import annotations

import asyncio
import itertools
import json

import pytest
from meshkit import emulated_drone, write_mission
from test_flight import Mission

from swarmsense.mission.flight.executor import Flight, FlightIO
from swarmsense.mission.model.grid import Grid
from swarmsense.mission.model.mission_file import load_mission
from swarmsense.mission.model.plans import Leftover, generate_plans, home_plan, make_plan, replan_plans
from swarmsense.mission.model.power import power_model
from swarmsense.mission.model.tour import shortest_tour
from swarmsense.mission.results.records import read_records
from swarmsense.transport.envelope import pack
from swarmsense.transport.keys import KeySpace

HOST = "127.0.80.1"


def test_the_open_path_from_a_cell_to_the_base_is_the_shortest_of_all_orders(tmp_path):
    mission = load_mission(write_mission(tmp_path, drones=1))
    grid = Grid.of(mission.map)
    for start, cells in ((10, [3, 5, 12, 15]), (6, [6, 1, 14, 9, 11]), (15, [0, 2])):
        order, length = shortest_tour(0, cells, grid.distance_m, start)
        assert sorted(order) == sorted(set(cells))
        if start in cells:
            assert order[0] == start  # sensed on the spot, first

        def path_length(seq, start=start):
            stops = [start, *seq, 0]
            return sum(grid.distance_m(a, b) for a, b in itertools.pairwise(stops))

        best = min(path_length(p) for p in itertools.permutations([c for c in set(cells) if c != start]))
        assert length == pytest.approx(best) == pytest.approx(path_length(order))


def test_a_held_drone_plans_paths_from_its_cell_and_falls_back_to_flying_home(tmp_path):
    mission = load_mission(write_mission(tmp_path, drones=1))
    grid, power = Grid.of(mission.map), power_model(mission.drone)
    remaining = [0.0] * 16
    for cell in (4, 7, 13, 14):
        remaining[cell] = 30.0
    plans = replan_plans(mission, 1, 9, 13.0, Leftover(remaining, 5000.0, start=15))
    home = plans[0]
    assert home.route == () and home.distance_m == pytest.approx(grid.distance_m(15, 0))
    assert home.energy_j == pytest.approx(power.energy_j(grid.distance_m(15, 0), 0.0)) and home.energy_j > 0
    assert home_plan(mission, 15).energy_j == home.energy_j
    for plan in plans[1:]:
        assert set(plan.route) <= {4, 7, 13, 14} and plan.energy_j <= 5000.0
        _, expected = shortest_tour(0, list(plan.route), grid.distance_m, 15)
        assert plan.distance_m == pytest.approx(expected)
    only = replan_plans(mission, 1, 9, 13.0, Leftover(remaining, 0.0, start=15))  # no battery left: home only
    assert len(only) == 1 and only[0].route == () and only[0].energy_j == home.energy_j


async def _held_flight(tmp_path, then):
    """Fly drone 1's first plan on an emulated Tello, ask it to hold at its second cell, then ``then(flight)``."""
    speed = 50.0
    mission = load_mission(write_mission(tmp_path, drones=1, driver="emulator", host_prefix="127.0.80."))
    events: list[tuple[str, dict]] = []

    def on_event(kind: str, fields: dict) -> None:
        events.append((kind, fields))
        if kind == "cell-reached" and sum(k == "cell-reached" for k, _ in events) == 2:
            flight.request_hold()  # mid-hover at the second cell: the hover is cut short

    async with emulated_drone(mission, HOST, speed) as (drone, emulator):
        plan = generate_plans(mission, 1)[0]
        flight = Flight(1, drone, mission, plan, speed, FlightIO(on_event))
        held = await flight.fly()
        await asyncio.sleep(1.0)  # 50 virtual seconds of holding: keepalives keep it up
        airborne_while_held = emulator.flying
        second = await then(flight, mission, plan, emulator)
        return held, second, events, emulator, plan, airborne_while_held


@pytest.mark.slow
async def test_a_held_flight_hovers_in_place_then_flies_its_new_plan_without_landing(tmp_path):
    async def resume(flight, mission, plan, emulator):
        power = power_model(mission.drone)
        return await flight.resume(make_plan([15, 12], mission, power, 13.0, start=flight.cell))

    held, second, events, emulator, plan, airborne = await _held_flight(tmp_path, resume)
    kinds = [k for k, _ in events]
    assert held.status == "holding" and airborne
    assert [v.cell for v in held.visits] == list(plan.route[:2])
    assert held.visits[1].sensed_s < plan.hover[plan.route[1]]  # the hover was cut short for the re-plan
    hold = next(f for k, f in events if k == "holding")
    assert hold["cell"] == plan.route[1] and held.battery_end == hold["battery"]
    assert kinds.index("holding") < kinds.index("continued") and kinds.count("takeoff") == 1
    assert second.status == "landed" and sorted(v.cell for v in second.visits) == [12, 15]
    # The hovering while it waited counts in the continued leg's measured energy.
    assert second.battery_start == held.battery_end > second.battery_end
    assert "energy-drift" not in kinds  # the hovering in place is expected energy, not a drift
    assert len(emulator.executed("takeoff")) == 1 and len(emulator.executed("land")) == 1
    assert not emulator.flying and emulator.position_cm[:2] == pytest.approx([0, 0], abs=1)


@pytest.mark.slow
async def test_a_land_all_while_holding_lands_the_drone_where_it_hovers(tmp_path):
    async def land_all(flight, mission, plan, emulator):
        flight.land_now("land-all")
        return await flight.go_home()

    held, second, events, emulator, _, _ = await _held_flight(tmp_path, land_all)
    assert held.status == "holding"
    assert second.status == "stopped" and second.error == "land-all"
    assert events[-1][0] == "landed" and not emulator.flying
    assert emulator.position_cm[:2] != pytest.approx([0, 0], abs=1)  # where it hovered, not at the base


@pytest.mark.slow
async def test_a_battery_at_the_reserve_while_holding_flies_home_without_waiting_for_a_plan(tmp_path):
    async def sag_then_resume(flight, mission, plan, emulator):
        emulator.energy_left_j = emulator.config.power.battery_j * 0.14  # the pack sags to 14 %
        for _ in range(100):  # bounded: the failsafe lands it within seconds
            if not emulator.flying:
                break
            await asyncio.sleep(0.05)
        landed_before_resume = not emulator.flying
        power = power_model(mission.drone)
        result = await flight.resume(make_plan([15, 12], mission, power, 13.0, start=flight.cell))
        return result, landed_before_resume

    held, (second, landed_before_resume), events, emulator, _, _ = await _held_flight(tmp_path, sag_then_resume)
    kinds = [k for k, _ in events]
    assert held.status == "holding" and landed_before_resume
    assert second.status == "stopped" and second.error == "battery reserve" and not second.visits
    assert "battery-reserve" in kinds[kinds.index("holding") :]
    assert events[-1] == ("landed", events[-1][1]) and events[-1][1]["reason"] == "battery reserve"
    assert emulator.position_cm[:2] == pytest.approx([0, 0], abs=1)  # it flew home first
    assert len(emulator.executed("takeoff")) == 1


@pytest.mark.slow
async def test_every_drone_in_the_air_switches_to_its_new_plan_without_landing(tmp_path):
    run = Mission(tmp_path, drones=3, max_airborne=3, replan=True)
    keys = KeySpace(run.mission.mission.id)
    new = [60, 60, 60, 60, 60, 0, 60, 60, 0, 0, 0, 0, 60, 60, 60, 60]  # cells 1-3 now, 8-11 no more
    sent: list[bool] = []

    async def when_all_sensing(mission: Mission, endpoints) -> None:
        sensing = {d for _, d, kind, _ in mission.events if kind == "cell-reached"}
        if len(sensing) == 3 and not sent:
            sent.append(True)
            mission.hub.put(keys.control, pack(keys.mission, 0, 0, 0, {"command": "replan", "requirements": new}))

    ended = await run.run(on_event=when_all_sensing)
    assert sent, "the drones were never all in the air"
    assert all(code == 0 for code, _ in ended.values()), ended
    second_round: set[int] = set()
    for drone in (1, 2, 3):
        records = read_records(run.out / f"agent-{drone}" / "records.jsonl")
        events = [(r["run"], r["kind"], r) for r in records if r["event"] == "flight-event"]
        kinds = [(r, k) for r, k, _ in events]
        assert (1, "holding") in kinds and (2, "continued") in kinds and (2, "takeoff") not in kinds
        held_at = next(e for r, k, e in events if k == "holding")["cell"]
        assert next(e for r, k, e in events if k == "continued")["cell"] == held_at
        trips = [r for r in records if r["event"] == "flight"]
        assert [(t["run"], t["status"]) for t in trips] == [(1, "holding"), (2, "landed")]
        commands = [c["command"] for c in run.emulator_log(drone)["commands"]]
        assert commands.count("takeoff") == 1 and commands.count("land") == 1  # never down in between
        second_round |= {e["cell"] for r, k, e in events if r == 2 and k == "sensed"}
        plans = json.loads((run.out / f"agent-{drone}" / "plans-run2.json").read_text())
        assert plans[0]["route"] == []  # the fallback of a drone in the air: fly home
    assert second_round and not second_round & {8, 9, 10, 11} and second_round & {1, 2, 3}
