"""The run folder, the unit of record: ``mission.toml`` (effective config), ``map.png`` (the
sensing map seen from above, cell 0's corner at its bottom-left), ``plans/`` (an
EPOS dataset: ``agent_<k>.plans`` and the requirements as ``.target``), ``epos/`` (the Java
output CSVs), ``epos.properties`` (to re-run the same dataset with ``swarmsense epos``) and
``results.json``.
"""

from __future__ import annotations

import json
import shutil
from pathlib import Path
from typing import Any

from swarmsense.agents.formats import write_plans, write_target
from swarmsense.agents.outputs import write_outputs
from swarmsense.mission.model.collective_plan import PlanningResult
from swarmsense.mission.model.metrics import inefficiency, rss
from swarmsense.mission.model.mission_file import Mission
from swarmsense.mission.model.plans import Plan, epos_inputs
from swarmsense.mission.model.power import power_model
from swarmsense.mission.model.sorties import Sortie, SortiePlan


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
    document = {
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
    if result.mission.mission.slot_count > 1:
        document.update(slot_document(result))
        slot_s = float(result.mission.mission.slot_s or 0.0)
        for entry in drones:
            entry["sorties"] = sorties_document(selection[entry["id"]], slot_s)
            entry["on_station_s"] = sum(s["on_station_s"] for s in entry["sorties"])
        document["on_station_s"] = sum(d["on_station_s"] for d in drones)
    return document


def slot_document(result: PlanningResult) -> dict[str, Any]:
    """A mission over slots: per slot its requirement, what is planned, its inefficiency and energy;
    the stations and who lands on them after which slot (planned: ``launch`` does not fly slots yet)."""
    mission, cells = result.mission, result.mission.map.cells
    slots = []
    for slot in range(mission.mission.slot_count):
        part = slice(slot * cells, (slot + 1) * cells)
        energy = sum(s.energy_j for plan in result.selection.values() for s in _sorties(plan) if s.slot == slot)
        slots.append({
            "slot": slot, "required_s": result.required[part].tolist(), "planned_s": result.planned[part].tolist(),
            "inefficiency": inefficiency(result.planned[part], result.required[part]), "energy_planned_j": energy,
        })  # fmt: skip
    stations = [
        {"station": k, "pad_cm": list(st.pad_cm), "capacity": st.capacity,
         "charge_w": st.charge_w, "swap_s": st.swap_s,
         "landings": [{"slot": s.slot, "drone": d} for d, plan in result.selection.items()
                      for s in _sorties(plan) if s.station == k]}
        for k, st in enumerate(mission.stations)
    ]  # fmt: skip
    return {"slots": slots, "stations": stations}


def sorties_document(plan: Plan, slot_s: float) -> list[dict[str, Any]]:
    """A plan's sorties; ``on_station_s``: from its landing on a station to the next slot's start."""
    return [
        {"slot": s.slot, "cells": list(s.cells), "takeoff_s": s.takeoff_s, "landing_s": s.landing_s,
         "energy_planned_j": s.energy_j, "battery_takeoff": s.battery_takeoff, "battery_landing": s.battery_landing,
         "station": s.station, "charged_to": s.charged_to,
         "on_station_s": (s.slot + 1) * slot_s - s.landing_s if s.station is not None else 0.0}
        for s in _sorties(plan)
    ]  # fmt: skip


def _sorties(plan: Plan) -> tuple[Sortie, ...]:
    return plan.sorties if isinstance(plan, SortiePlan) else ()


def _traffic_files(mission: Mission, out: Path) -> None:
    """A map with traffic: its strip (``traffic.png``), and a trajectory file's copy (``traffic.csv``)."""
    if mission.map.traffic is None:
        return
    from swarmsense.mission.model.sensing_image import write_traffic_png

    write_traffic_png(mission, out / "traffic.png")
    if mission.map.traffic != "builtin":
        shutil.copyfile(Path(mission.source_dir) / mission.map.traffic, out / "traffic.csv")


def write_run_folder(result: PlanningResult, out: Path, epos_extra: dict[str, Any] | None = None) -> dict[str, Any]:
    """Write the whole run folder; returns the ``results.json`` document.

    ``epos_extra`` adds keys to ``results.json: epos`` (``launch`` records how the mesh did).
    """
    out.mkdir(parents=True, exist_ok=True)
    (out / "mission.toml").write_text(result.mission.effective_toml(), encoding="utf-8")
    from swarmsense.mission.model.sensing_image import write_map_png  # PIL: only when a folder is written

    write_map_png(result.mission, out / "map.png")  # the map seen from above; cell 0 at the bottom-left
    _traffic_files(result.mission, out)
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
