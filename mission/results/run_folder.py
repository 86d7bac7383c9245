"""The run folder, the unit of record: ``mission.toml`` (effective config), ``map.png`` (the
sensing map seen from above, cell 0's corner at its bottom-left), ``plans/`` (an
EPOS dataset: ``agent_<k>.plans`` and the requirements as ``.target``), ``epos/`` (the Java
output CSVs), ``epos.properties`` (to re-run the same dataset with ``swarmsense epos``) and
``results.json``.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

from swarmsense.agents.formats import write_plans, write_target
from swarmsense.agents.outputs import write_outputs
from swarmsense.mission.model.collective_plan import PlanningResult
from swarmsense.mission.model.metrics import inefficiency, rss
from swarmsense.mission.model.plans import epos_inputs
from swarmsense.mission.model.power import power_model


def results_document(result: PlanningResult) -> dict[str, Any]:
    power = power_model(result.mission.drone)
    selection = result.selection
    drones: list[dict[str, Any]] = [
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
        "choice": {"method": result.method, **result.method_info},
        "rss": rss(result.planned, result.required),
        "inefficiency": inefficiency(result.planned, result.required),
        "energy_planned_j": float(sum(d["energy_planned_j"] for d in drones)),
        "required_s": result.required.tolist(),
        "planned_s": result.planned.tolist(),
        "power": {"hover_w": power.hover_w, "maneuver_w": power.maneuver_w},
        "drones": drones,
        "epos": {
            "iterations": len(run.global_cost),  # (a central method's choice is one row)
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
    from swarmsense.mission.model.sensing_image import write_map_png  # PIL: only when a folder is written

    write_map_png(result.mission, out / "map.png")  # the map seen from above; cell 0 at the bottom-left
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
