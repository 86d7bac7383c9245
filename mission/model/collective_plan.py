"""The swarm's choice computed in one process: every drone's plans, then the mission's choice
method over them (``agents.choice``; EPOS on the in-memory bus by default: ``swarmsense plan``, which
the distributed run must reproduce bit for bit).

Pure computation, like the rest of ``model``: what is written where is ``results.run_folder``'s.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from swarmsense.agents.choice import ChoiceProblem, method
from swarmsense.agents.params import EposParams
from swarmsense.agents.run import EposRun
from swarmsense.mission.model.generators import draw_plans
from swarmsense.mission.model.mission_file import Mission
from swarmsense.mission.model.plans import Plan, epos_inputs, epos_params


@dataclass
class PlanningResult:
    mission: Mission
    seed: int
    params: EposParams
    members: list[int]
    plans: dict[int, list[Plan]]
    run: EposRun
    required: np.ndarray
    method: str = "epos"
    method_info: dict[str, Any] = field(default_factory=dict)
    """What the method said of its run (``results.json: choice``): the optimum's status and gap, say."""

    @property
    def selection(self) -> dict[int, Plan]:
        return {m: self.plans[m][k] for m, k in zip(self.members, self.run.final_selection, strict=True)}

    @property
    def planned(self) -> np.ndarray:
        return self.run.global_response[-1]


def plan_mission(
    mission: Mission, beta: float | None = None, seed: int | None = None, choice: str | None = None
) -> PlanningResult:
    """Generate every drone's plans (each from its own seed) and choose among them in-process with
    ``choice`` (a method's name; the mission's ``[choice] method`` by default)."""
    seed = mission.plans.seed if seed is None else seed
    members = mission.fleet.ids
    plans = {m: draw_plans(mission, m, seed) for m in members}
    params = epos_params(mission, beta)
    required = np.asarray(mission.requirements(), dtype=np.float64)
    inputs = [epos_inputs(plans[m]) for m in members]
    name = choice or mission.choice.method
    options = mission.choice.options if name == mission.choice.method else {}  # (another method's are not its)
    problem = ChoiceProblem(
        members, [hover for hover, _ in inputs], [energy for _, energy in inputs], required, params, seed, options
    )
    chooser = method(name)
    chosen = chooser.choose(problem)
    info = {"kind": chooser.kind, **chosen.info}
    return PlanningResult(mission, seed, chosen.run.params, members, plans, chosen.run, required, name, info)
