"""``swarmsense plan`` on the paper's mission: the paper's figures, and the run folder."""

from __future__ import annotations

import json
import statistics
from pathlib import Path

from conftest import EXAMPLES
from PIL import Image

from swarmsense.mission.cli import main
from swarmsense.mission.model.collective_plan import plan_mission
from swarmsense.mission.model.mission_file import load_mission
from swarmsense.mission.results.run_folder import results_document

PAPER = EXAMPLES / "paper.toml"


def test_coordinated_planning_meets_the_papers_quality_over_ten_seeds() -> None:
    mission = load_mission(PAPER)
    docs = [results_document(plan_mission(mission, seed=seed)) for seed in range(1, 11)]
    rss = [d["rss"] for d in docs]
    waste = [d["inefficiency"] for d in docs]
    energy = [d["energy_planned_j"] for d in docs]
    assert statistics.median(rss) <= 0.012
    assert statistics.median(waste) <= 0.05
    assert max(rss) <= 0.02
    assert 33_000 <= statistics.median(energy) <= 38_000  # the paper: 35.53 kJ


def test_greedy_baseline_saves_energy_and_loses_the_match() -> None:
    mission = load_mission(PAPER)
    for seed in (1, 2, 3):
        coordinated = results_document(plan_mission(mission, seed=seed))
        greedy = results_document(plan_mission(mission, beta=1.0, seed=seed))
        assert greedy["energy_planned_j"] < coordinated["energy_planned_j"]
        assert greedy["rss"] >= 0.15


def test_plan_writes_a_complete_run_folder_that_epos_reproduces(tmp_path: Path) -> None:
    out = tmp_path / "run"
    assert main(["plan", str(PAPER), "--out", str(out), "--seed", "4"]) == 0
    document = json.loads((out / "results.json").read_text())
    for key in ("rss", "inefficiency", "energy_planned_j", "drones", "epos"):
        assert key in document
    assert len(document["drones"]) == 10 and document["seed"] == 4
    assert {"id", "plan_index", "cells", "energy_planned_j"} <= set(document["drones"][0])
    assert len(document["epos"]["global_cost"]) == 40 and document["epos"]["seconds"] > 0
    assert sorted(p.name for p in (out / "plans").iterdir()) == sorted(
        [f"agent_{k}.plans" for k in range(10)] + ["requirements.target"]
    )
    assert load_mission(out / "mission.toml").requirements() == load_mission(PAPER).requirements()
    with Image.open(out / "map.png") as picture:  # the sensing map seen from above: 168 x 118 cm at 5 px/cm
        assert picture.size == (840, 590) and picture.mode == "L"
    # The plans folder is an EPOS dataset: the Java-compatible command selects exactly the same.
    again = tmp_path / "again"
    (tmp_path / "datasets").mkdir()
    (out / "plans").rename(tmp_path / "datasets" / "plans")
    assert main(["epos", str(out / "epos.properties"), "--datasets", str(tmp_path), "--out", str(again)]) == 0
    for name in ("selected-plans.csv", "global-cost.csv", "global-response.csv"):
        assert (again / name).read_text() == (out / "epos" / name).read_text(), name
    selected = [int(v) for v in (again / "selected-plans.csv").read_text().splitlines()[-1].split(",")[2:]]
    assert selected == [d["plan_index"] for d in document["drones"]]


def test_beta_override_changes_the_objective(tmp_path: Path) -> None:
    out = tmp_path / "greedy"
    assert main(["plan", str(PAPER), "--out", str(out), "--beta", "1"]) == 0
    document = json.loads((out / "results.json").read_text())
    assert document["beta"] == 1.0 and document["rss"] >= 0.15


def test_epos_reports_unsupported_properties_clearly(datasets_root: Path, tmp_path: Path, capsys) -> None:
    from conftest import write_conf

    conf = write_conf(datasets_root, numSimulations=3)
    assert main(["epos", str(conf), "--datasets", str(datasets_root), "--out", str(tmp_path / "o")]) == 2
    assert "numSimulations: 3 is not supported" in capsys.readouterr().err
    conf = write_conf(datasets_root, globalCostFunction="RSS")
    assert main(["epos", str(conf), "--datasets", str(datasets_root), "--out", str(tmp_path / "o")]) == 2
    assert "needs exactly one .target file" in capsys.readouterr().err
    conf = write_conf(datasets_root, globalCostFunction="ENTROPY")
    assert main(["epos", str(conf), "--datasets", str(datasets_root), "--out", str(tmp_path / "o")]) == 2
    assert "unknown global cost function 'ENTROPY'" in capsys.readouterr().err


def test_a_re_planned_drone_budgets_what_its_last_flight_measured_over_its_plan() -> None:
    """A flight in the Tello-like world measures ~1.3x its plan (takeoff, landing, localising, waits):
    the next round's plans of that drone must fit in its battery left divided by that."""
    from swarmsense.mission.model.generators import replan_plans
    from swarmsense.mission.model.plans import Leftover
    from swarmsense.mission.swarm.agent_process import _budget

    mission = load_mission(PAPER)
    plain = _budget(mission, 60, 0.0)
    assert plain == (60 - 15) / 100 * mission.drone.battery_energy_j
    assert _budget(mission, 60, 0.0, 1.3) == plain / 1.3
    assert _budget(mission, 60, 0.0, 0.8) == plain  # a flight under its plan does not loosen it
    target = [float(r) for r in mission.requirements()]
    plans = replan_plans(mission, 3, 1, 13.0, Leftover(target, _budget(mission, 60, 0.0, 1.3)))
    assert len(plans) > 1 and all(p.energy_j <= plain / 1.3 for p in plans)
