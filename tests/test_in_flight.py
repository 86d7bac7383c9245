"""Re-planning in the air: a drone airborne when the swarm re-plans hovers where it is, plans
from there (paths from its cell to the base, within the battery it has), and continues with
its new plan without landing."""

from __future__ import annotations

import itertools
import json

import pytest
import worlds
from meshkit import write_mission
from test_flight import Mission

from swarmsense.mission.model.generators import replan_plans
from swarmsense.mission.model.grid import Grid
from swarmsense.mission.model.mission_file import load_mission
from swarmsense.mission.model.plans import Leftover, home_plan
from swarmsense.mission.model.power import power_model
from swarmsense.mission.model.tour import shortest_tour
from swarmsense.mission.results.records import read_records
from swarmsense.transport.envelope import pack
from swarmsense.transport.keys import KeySpace

HOST = worlds.host(1)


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


@pytest.mark.slow
async def test_every_drone_in_the_air_switches_to_its_new_plan_without_landing(tmp_path):
    # An exact world keeps all three in the air together (see test_land_all_... in test_safety.py).
    run = Mission(tmp_path, drones=3, max_airborne=3, replan=True, profile="exact")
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
