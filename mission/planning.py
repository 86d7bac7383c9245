"""``swarmsense plan``: every agent generates its plans, EPOS runs in-process, results are written.

The run folder is the unit of record: ``mission.toml`` (effective config), ``plans/`` (an
EPOS dataset: ``agent_<k>.plans`` and the requirements as ``.target``), ``epos/`` (the Java
output CSVs), ``epos.properties`` (to re-run the same dataset with ``swarmsense epos``) and
``results.json``.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from agents.formats import write_plans, write_target
from agents.outputs import write_outputs
from agents.params import EposParams
from agents.run import EposRun, run_epos
from mission.config import Mission
from mission.energy import power_model
from mission.metrics import inefficiency, rss
from mission.plans import Plan, epos_inputs, generate_plans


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


def epos_params(mission: Mission, beta: float | None = None) -> EposParams:
    spec = mission.epos
    return EposParams(
        num_iterations=spec.iterations,
        num_children=spec.children,
        global_cost=spec.global_cost,
        scaling=spec.scaling,
        local_cost=spec.local_cost,
        alpha=spec.alpha,
        beta=spec.beta if beta is None else beta,
        java_compat=spec.java_compat,
    )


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


def results_document(result: PlanningResult) -> dict[str, Any]:
    power = power_model(result.mission.drone)
    selection = result.selection
    drones = [
        {
            "id": m,
            "epos_index": index,
            "plan_index": int(result.run.final_selection[index]),
            "cells": list(selection[m].route),
            "distance_m": selection[m].distance_m,
            "flight_s": selection[m].flight_s,
            "energy_planned_j": selection[m].energy_j,
        }
        for index, m in enumerate(result.members)
    ]
    run = result.run
    return {
        "mission": result.mission.mission.id,
        "seed": result.seed,
        "alpha": result.params.alpha,
        "beta": result.params.beta,
        "rss": rss(result.planned, result.required),
        "inefficiency": inefficiency(result.planned, result.required),
        "energy_planned_j": float(sum(d["energy_planned_j"] for d in drones)),
        "required_s": result.required.tolist(),
        "planned_s": result.planned.tolist(),
        "power": {"hover_w": power.hover_w, "maneuver_w": power.maneuver_w},
        "drones": drones,
        "epos": {
            "iterations": result.params.num_iterations,
            "global_cost_function": result.params.global_cost,
            "scaling": result.params.scaling,
            "java_compat": result.params.java_compat,
            "global_cost": run.global_cost.tolist(),
            "terminal_iteration": run.terminal_iteration,
            "messages": run.messages,
            "seconds": run.seconds,
        },
    }


def write_run_folder(result: PlanningResult, out: Path, epos_extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Write the whole run folder; returns the ``results.json`` document.

    ``epos_extra`` adds keys to ``results.json: epos`` (``launch`` records how the mesh did).
    """
    out.mkdir(parents=True, exist_ok=True)
    (out / "mission.toml").write_text(result.mission.effective_toml(), encoding="utf-8")
    plans_dir = out / "plans"
    plans_dir.mkdir(exist_ok=True)
    for index, member in enumerate(result.members):
        plans = result.plans[member]
        hover, energy = epos_inputs(plans)
        write_plans(plans_dir / f"agent_{index}.plans", energy.tolist(), hover)
    write_target(plans_dir / "requirements.target", result.required.tolist())
    p = result.params
    (out / "epos.properties").write_text(
        "# Re-run with: swarmsense epos epos.properties --datasets .   (from this folder)\n"
        f"dataset=plans\nnumSimulations=1\nnumIterations={p.num_iterations}\nnumAgents={len(result.members)}\n"
        f"numPlans={result.mission.plans.count}\nnumChildren={p.num_children}\nplanDim={result.required.size}\n"
        f'weightsString="{p.alpha},{p.beta}"\nglobalCostFunction={p.global_cost}\nscaling={p.scaling}\n'
        f"localCostFunction={p.local_cost}\nshuffle=0\n",
        encoding="utf-8",
    )
    write_outputs(out / "epos", [result.run])
    document = results_document(result)
    document["epos"].update(epos_extra or {})
    (out / "results.json").write_text(json.dumps(document, indent=2) + "\n", encoding="utf-8")
    return document
