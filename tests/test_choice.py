"""Choice methods as plug-ins (``agents.choice``): the built-ins, the exact optimum against brute
force, and the mission's ``[choice]`` table and ``plan --method`` over them."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest
from conftest import EXAMPLES

from swarmsense.agents.choice import ChoiceProblem, MethodError, installed, method
from swarmsense.agents.optimum import solve_optimum
from swarmsense.agents.params import EposParams
from swarmsense.mission.cli import main
from swarmsense.mission.model.collective_plan import plan_mission
from swarmsense.mission.model.mission_file import MissionError, load_mission

PAPER = EXAMPLES / "paper.toml"


def _brute_force(plans: list[np.ndarray], costs: list[np.ndarray], required: np.ndarray) -> tuple[float, float]:
    """The least shortfall, then the least energy, over every combination of one plan per agent."""
    best = (np.inf, np.inf)
    for combo in itertools.product(*(range(len(p)) for p in plans)):
        sensed = sum(p[k] for p, k in zip(plans, combo, strict=True))
        shortfall = float(np.maximum(0.0, required - sensed).sum())
        energy = float(sum(c[k] for c, k in zip(costs, combo, strict=True)))
        best = min(best, (round(shortfall, 9), energy))
    return best


def _small_problem(
    seed: int, agents: int, options: int, cells: int
) -> tuple[list[np.ndarray], list[np.ndarray], np.ndarray]:
    """Seeded plans (13 s on ~40 % of the cells), their energies and a requirement of 0-26 s per cell."""
    rng = np.random.default_rng(seed)
    plans = [np.where(rng.random((options, cells)) < 0.4, 13.0, 0.0) for _ in range(agents)]
    costs = [rng.uniform(2000, 4000, options) for _ in range(agents)]
    return plans, costs, rng.choice([0.0, 13.0, 26.0], cells)


@pytest.mark.parametrize("seed", range(6))
def test_the_optimum_equals_brute_force_on_small_missions(seed):
    plans, costs, required = _small_problem(seed, agents=5, options=4, cells=6)
    found = solve_optimum(plans, costs, required, time_limit_s=10)
    shortfall, energy = _brute_force(plans, costs, required)
    assert found.shortfall_s == pytest.approx(shortfall, abs=1e-6)
    assert found.energy == pytest.approx(energy, rel=1e-9)
    assert found.info["shortfall_status"] == found.info["energy_status"] == "Optimal"


def test_every_built_in_method_is_installed_and_listed_with_its_name_first(capsys):
    assert {"epos", "greedy", "random", "optimum"} <= set(installed())
    assert main(["methods"]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert {line.split()[0] for line in lines} >= {"epos", "greedy", "random", "optimum"}
    assert any(line.startswith("optimum") and "(central)" in line for line in lines)


def test_the_optimum_of_the_paper_mission_senses_everything_epos_leaves_short(tmp_path):
    epos = plan_mission(load_mission(PAPER))
    assert float(np.maximum(0, epos.required - epos.planned).sum()) > 0  # (EPOS: 3.3 %)
    assert main(["plan", str(PAPER), "--method", "optimum", "--out", str(tmp_path / "run")]) == 0
    document = json.loads((tmp_path / "run" / "results.json").read_text())
    assert document["choice"]["method"] == "optimum" and document["choice"]["kind"] == "central"
    assert document["inefficiency"] == 0.0 and document["epos"]["iterations"] == 1
    assert document["choice"]["shortfall_status"] == document["choice"]["energy_status"] == "Optimal"


def test_the_shortfall_cost_counts_only_the_seconds_the_requirement_lacks():
    from swarmsense.agents.costs import make_global_cost

    cost = make_global_cost("SHORTFALL", np.array([10.0, 0.0, 5.0]))
    assert cost.single(np.array([4.0, 9.0, 5.0])) == 6.0  # (9 s too many on cell 1 buy nothing back)
    assert list(cost.batch(np.array([[10.0, 0.0], [0.0, 0.0], [5.0, 6.0]]))) == [0.0, 10.0]
    mission = load_mission(PAPER)
    shortfall, epos = plan_mission(mission, choice="epos-shortfall"), plan_mission(mission)
    assert shortfall.params.global_cost == "SHORTFALL" and epos.params.global_cost == "RSS"
    lacking = [float(np.maximum(0, r.required - r.planned).sum()) for r in (shortfall, epos)]
    assert lacking[0] < lacking[1]  # (the paper's mission, its default seed: 8 s short against 24 s)


@pytest.mark.parametrize("seed", range(4))
def test_cohda_agrees_on_one_selection_no_worse_than_any_agents_own_view(seed):
    from swarmsense.agents.cohda import run_cohda

    agents = 7
    plans, costs, required = _small_problem(seed, agents, options=5, cells=8)
    done = run_cohda(plans, costs, required, list(range(1, agents + 1)), seed)
    assert done.agreed and done.messages > 0
    assert done.selection == run_cohda(plans, costs, required, list(range(1, agents + 1)), seed).selection
    lacking = float(np.maximum(0, required - sum(p[k] for p, k in zip(plans, done.selection, strict=True))).sum())
    nobody = float(np.maximum(0, required).sum())
    assert lacking <= nobody and lacking <= min(  # (the least one agent's best plan alone leaves)
        float(np.maximum(0, required - p).sum(axis=1).min()) for p in plans
    )
    best = solve_optimum(plans, costs, required, 10)
    assert lacking >= best.shortfall_s - 1e-9  # (a heuristic: never better than the optimum)


def test_greedy_is_epos_at_beta_1_and_random_is_seeded():
    mission = load_mission(PAPER)
    greedy, beta1 = plan_mission(mission, choice="greedy"), plan_mission(mission, beta=1.0)
    assert greedy.run.final_selection == beta1.run.final_selection and greedy.params.beta == 1.0
    assert np.array_equal(greedy.run.global_cost, beta1.run.global_cost)
    first, again, other = (plan_mission(mission, seed=s, choice="random") for s in (1, 1, 2))
    assert first.run.final_selection == again.run.final_selection
    assert other.run.final_selection != first.run.final_selection  # (another seed, other draws)


def test_a_method_not_installed_or_an_option_it_does_not_take_is_one_line_naming_it(tmp_path, capsys):
    text = PAPER.read_text(encoding="utf-8")
    unknown = tmp_path / "unknown.toml"
    unknown.write_text(text + '\n[choice]\nmethod = "cohda2"\n', encoding="utf-8")
    with pytest.raises(MissionError, match=r"choice\.method: 'cohda2' is not an installed choice method"):
        load_mission(unknown)
    generator = tmp_path / "generator.toml"
    generator.write_text(text.replace("[plans]", '[plans]\ngenerator = "spirals"', 1), encoding="utf-8")
    with pytest.raises(MissionError, match=r"plans\.generator: 'spirals' is not an installed plan generator \(tours"):
        load_mission(generator)
    typo = tmp_path / "typo.toml"
    typo.write_text(text + '\n[choice]\nmethod = "optimum"\n[choice.options]\ntime_limit = 5\n', encoding="utf-8")
    assert main(["plan", str(typo), "--out", str(tmp_path / "run")]) == 2
    assert "choice.options.time_limit: not an option of this method" in capsys.readouterr().err
    problem = ChoiceProblem([1], [np.ones((2, 3))], [np.ones(2)], np.ones(3), EposParams(), 1, {"time_limit_s": -1})
    with pytest.raises(MethodError, match=r"choice\.options\.time_limit_s: -1 is not a number from 1 to 86400"):
        method("optimum").choose(problem)


def test_a_central_method_is_refused_by_launch_and_agent_in_one_line(tmp_path, capsys):
    """The agent processes run EPOS (and greedy) over the mesh; the optimum runs in ``plan``."""
    launch = ["launch", str(PAPER), "--plan-only", "--out", str(tmp_path / "run")]
    agent = ["agent", str(PAPER), "--drone", "1", "--plan-only", "--out", str(tmp_path / "agent")]
    for command in (launch, agent):
        assert main([*command, "--method", "optimum"]) == 2
        err = capsys.readouterr().err
        assert "choice method 'optimum' runs in `swarmsense plan` and `experiment` only" in err
        assert "Traceback" not in err
    assert main(["launch", str(PAPER), "--plan-only", "--method", "greedy", "--beta", "0.5"]) == 2
    assert "--beta 0.5 contradicts choice method 'greedy' (beta 1)" in capsys.readouterr().err
    assert not (tmp_path / "run").exists() and not (tmp_path / "agent").exists()
