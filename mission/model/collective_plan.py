"""The swarm's choice computed in one process: every drone's plans, then EPOS on the in-memory
bus (``swarmsense plan``; the distributed run must reproduce it bit for bit).

Pure computation, like the rest of ``model``: what is written where is ``results.run_folder``'s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from swarmsense.agents.params import EposParams
from swarmsense.agents.run import EposRun, run_epos
from swarmsense.mission.model.mission_file import Mission
from swarmsense.mission.model.plans import Plan, epos_inputs, epos_params, generate_plans


@dataclass
class PlanningResult:
    mission: Mission
    seed: int
    params: EposParams
    members: list[int]
    plans: dict[int, list[Plan]]
    run: EposRun
    required: np.ndarray

    @property
    def selection(self) -> dict[int, Plan]:
        return {m: self.plans[m][k] for m, k in zip(self.members, self.run.final_selection, strict=True)}

    @property
    def planned(self) -> np.ndarray:
        return self.run.global_response[-1]


def plan_mission(mission: Mission, beta: float | None = None, seed: int | None = None) -> PlanningResult:
    """Generate every drone's plans (each from its own seed) and run EPOS over them in-process."""
    seed = mission.plans.seed if seed is None else seed
    members = mission.fleet.ids
    plans = {m: generate_plans(mission, m, seed) for m in members}
    params = epos_params(mission, beta)
    required = np.asarray(mission.requirements(), dtype=np.float64)
    inputs = [epos_inputs(plans[m]) for m in members]
    run = run_epos(
        [hover for hover, _ in inputs],
        [energy for _, energy in inputs],
        params,
        target=required,
        members=members,
    )
    return PlanningResult(mission, seed, params, members, plans, run, required)
