"""Large fleets on one machine: how launch lays out its processes, and the missions that grow with the fleet."""

from __future__ import annotations

import math

import pytest
import tomllib
from conftest import EXAMPLES

from swarmsense.mission.cli import main
from swarmsense.mission.model.mission_file import PAD_SPACING, load_mission, parse_mission
from swarmsense.mission.model.plans import generate_plans
from swarmsense.mission.model.scaled import grid_for, scaled_mission
from swarmsense.mission.swarm.launcher import PROCESSES_PER_CORE, auto_agents_per_process, process_groups


@pytest.mark.parametrize(
    ("drones", "cores", "per_process"),
    [(10, 2, 1), (11, 2, 2), (30, 2, 3), (60, 2, 6), (100, 2, 10), (300, 2, 30), (10, 1, 2), (60, 16, 1), (1, 1, 1)],
)
def test_launch_runs_one_process_per_drone_up_to_a_few_per_core_then_groups(drones, cores, per_process):
    assert auto_agents_per_process(drones, cores) == per_process
    groups = process_groups(list(range(1, drones + 1)), per_process)
    assert len(groups) <= PROCESSES_PER_CORE * cores
    assert [d for g in groups for d in g] == list(range(1, drones + 1))  # consecutive ids, each once


def test_a_scaled_mission_has_its_fleet_its_map_and_a_supply_that_brackets_the_demand(tmp_path):
    path = tmp_path / "big.toml"
    path.write_text(scaled_mission(100, max_airborne=10), encoding="utf-8")
    mission = load_mission(path)
    assert (mission.map.rows, mission.map.cols) == (10, 10) == grid_for(100)
    assert (mission.map.width_cm / 10, mission.map.height_cm / 10) == (42, 29.5)  # the paper's cells
    assert mission.fleet.ids == list(range(1, 101))
    assert all(d.host is None for d in mission.fleet.drones)  # emulated: each gets one when its fleet starts
    demand = sum(mission.requirements())
    per_visit = mission.plans.hover_seconds
    assert 100 * mission.plans.min_cells * per_visit <= demand <= 100 * mission.plans.max_cells * per_visit
    assert mission.execution.wait_timeout_s >= 600 * 10  # ten waves of ten ahead of the last trip
    plans = generate_plans(mission, 100, seed=1)
    assert len(plans) == 16 and all(4 <= len(p.route) <= 6 for p in plans)


def test_a_hundred_default_pads_fill_rings_around_the_map_inside_the_fence(tmp_path):
    path = tmp_path / "big.toml"
    path.write_text(scaled_mission(100, max_airborne=10), encoding="utf-8")
    mission = load_mission(path)
    pads = [d.pad_cm for d in mission.fleet.drones]
    assert len(mission.pads_laid_out) == 100
    spacing = PAD_SPACING * mission.execution.separation_cm
    assert min(math.dist(a, b) for i, a in enumerate(pads) for b in pads[i + 1 :]) >= spacing - 1e-6
    margin = mission.execution.geofence_margin_cm
    w, h = mission.map.width_cm, mission.map.height_cm
    assert all(-margin <= x <= w + margin and -margin <= y <= h + margin for x, y in pads)
    assert all(not (0 < x < w and 0 < y < h) for x, y in pads)  # outside the map, none under a cell


def test_too_many_pads_for_the_fence_is_one_line_naming_the_fix(tmp_path):
    path = tmp_path / "big.toml"
    text = scaled_mission(100, max_airborne=10)
    path.write_text(text.replace("geofence_margin_cm = ", "geofence_margin_cm = 30 #"), encoding="utf-8")
    with pytest.raises(ValueError, match=r"no room for 100 default pads .* give each drone its pad_cm"):
        load_mission(path)


def test_a_scaled_fleet_leaves_its_hosts_out_and_600_drones_get_distinct_addresses():
    from swarmsense.mission.swarm.emulated_fleet import place_fleet

    mission = parse_mission(tomllib.loads(scaled_mission(600)))
    assert all(entry.host is None for entry in mission.fleet.drones)
    placed, held = place_fleet(mission)
    assert held is not None and len(held.blocks) == 3  # 254 addresses a block
    hosts = [entry.host for entry in placed.fleet.drones]
    held.release()
    assert len(set(hosts)) == 600 and all(h is not None and h.startswith("127.") for h in hosts)


def test_init_writes_a_scaled_mission_and_refuses_bad_sizes(tmp_path, capsys):
    target = tmp_path / "my fleet.toml"
    assert main(["init", str(target), "--drones", "30", "--max-airborne", "5"]) == 0
    mission = load_mission(target)
    assert len(mission.fleet.ids) == 30 and mission.execution.max_airborne == 5
    assert mission.mission.id == "my-fleet"
    assert "30 emulated drones on a 5 x 6 map" in " ".join(capsys.readouterr().out.split())
    assert main(["init", str(tmp_path / "x.toml"), "--drones", "0"]) == 2
    assert "--drones: 0 is outside 1..4000" in capsys.readouterr().err
    assert main(["init", str(tmp_path / "y.toml"), "--drones", "9", "--grid", "3by3"]) == 2
    assert "--grid '3by3': expected ROWSxCOLS" in capsys.readouterr().err
    assert not (tmp_path / "x.toml").exists() and not (tmp_path / "y.toml").exists()


@pytest.mark.parametrize("drones", [10, 30, 100, 300])
def test_the_fleet_can_just_meet_the_demand_of_its_scaled_map(tmp_path, drones):
    path = tmp_path / "m.toml"
    path.write_text(scaled_mission(drones), encoding="utf-8")
    mission = load_mission(path)
    demand = sum(mission.requirements())
    visit = mission.plans.hover_seconds
    assert drones * mission.plans.min_cells * visit <= demand * 1.2
    assert drones * mission.plans.max_cells * visit >= demand


def test_a_replanning_round_on_a_large_map_sends_drones_where_the_shape_cost_keeps_all_home():
    """Each drone may stay on the ground in a re-planning round. Under the paper's shape cost (RSS
    over unit-length responses) nobody flying scores 1 and any single plan of a few cells of a
    large map more, so every agent stays; the re-planning cost (squared seconds) sends them."""
    import numpy as np

    from swarmsense.agents.run import run_epos
    from swarmsense.mission.model.plans import epos_params
    from swarmsense.mission.swarm.agent_process import round_params

    rng = np.random.default_rng(2)
    cells, drones = 100, 110  # supply 110 x 60 s, demand 100 x 60 s
    target = np.full(cells, 60.0)
    plans, scores = [], []
    for _ in range(drones):
        options = np.zeros((9, cells))  # option 0: stay on the ground
        for k in range(1, 9):
            options[k, rng.choice(cells, size=5, replace=False)] = 12.0
        plans.append(options)
        scores.append(np.r_[0.0, rng.uniform(4000, 6000, 8)])
    params = epos_params(load_mission(EXAMPLES / "paper.toml"))  # RSS over unit-length responses
    shape = run_epos(plans, scores, round_params(params, replanning=False), target)
    amount = run_epos(plans, scores, round_params(params, replanning=True), target)
    assert (shape.selections[-1] == 0).all() and shape.global_response[-1].sum() == 0
    flying = int((amount.selections[-1] != 0).sum())
    assert flying >= 80 and abs(amount.global_response[-1].sum() - target.sum()) < 0.1 * target.sum()
