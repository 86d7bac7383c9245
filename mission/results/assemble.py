"""``results.json`` of a flown or distributed run, assembled from what the agents recorded.

The agents' ``records.jsonl`` are the source of truth (written line by line as things
happen): the EPOS iterations of every round, each trip's outcome, every sensed second. The
launcher calls ``assemble`` when its processes have exited; ``swarmsense report`` calls
``refresh_from_records`` to re-derive the flight figures from a run folder alone.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from swarmsense.agents.choice import mesh_params, mesh_protocol
from swarmsense.agents.costs import make_global_cost
from swarmsense.agents.run import series
from swarmsense.mission.model.collective_plan import PlanningResult
from swarmsense.mission.model.metrics import inefficiency
from swarmsense.mission.model.mission_file import Mission
from swarmsense.mission.model.plans import epos_params
from swarmsense.mission.results.accounting import account_energy
from swarmsense.mission.results.detection import add_true_counts, detection
from swarmsense.mission.results.opendata import write_open_data
from swarmsense.mission.results.records import agent_dir, read_plans_json, read_records
from swarmsense.mission.results.round_holes import IncompleteRun, fill_holes, read_round
from swarmsense.mission.results.run_folder import write_run_folder
from swarmsense.mission.results.slot_results import add_slot_flights, sensed_index
from swarmsense.mission.results.timeline import timeline
from swarmsense.mission.results.truth import error_summary, position_errors


def read_agent_records(agents_out: Path, drones: list[int]) -> dict[int, list[dict[str, Any]]]:
    """Every drone's agent records that exist under ``agents_out`` (``agent-<id>/records.jsonl``)."""
    return {
        m: read_records(agent_dir(agents_out, m) / "records.jsonl")
        for m in drones
        if (agent_dir(agents_out, m) / "records.jsonl").is_file()
    }


@dataclass(frozen=True)
class Overrides:
    """What the command line changed from the mission file (None: the file's value)."""

    beta: float | None = None
    seed: int | None = None
    method: str | None = None
    """The choice method the agents ran (``results.json: choice``; None: as their records say)."""


def assemble(
    mission: Mission,
    out: Path,
    epos_seconds: float,
    mesh: dict[str, Any],
    overrides: Overrides = Overrides(),
    flying: bool = False,
) -> dict[str, Any]:
    """Build the ``plan`` run folder in ``out`` from the agents' own records (plans, iterations, flights).

    ``mesh`` describes how the processes were laid out (``processes``, ``agents_per_process``,
    ``mode``); it goes into ``results.json: epos.mesh`` with the traffic the agents counted.
    """
    beta, seed = overrides.beta, overrides.seed
    agents_out = out / "agents"
    records = read_agent_records(agents_out, mission.fleet.ids)
    name = overrides.method or _recorded_method(records, mission)
    params = mesh_params(epos_params(mission, beta), name)
    required = np.asarray(mission.requirements(), dtype=np.float64)
    rounds = _rounds(records)
    completed = [r for r in rounds if r["completed"]]
    if not completed:
        raise IncompleteRun("no EPOS round completed (see the agents' records)")
    final = completed[-1]
    run, members = final["run"], final["members"]
    plans = {m: read_plans_json(agent_dir(agents_out, m) / "plans.json") for m in members}
    iterations = params.num_iterations if mesh_protocol(name) == "epos" else 1  # (COHDA's choice: one row)
    seed = mission.plans.seed if seed is None else seed
    recorded = read_round(records, members, run, iterations, required.size, seed)
    recorded.local_cost = params.local_cost
    fill_holes(recorded, plans, {m: agent_dir(agents_out, m) for m in members}, run)
    selections, local, responses, seed = recorded.selections, recorded.local, recorded.responses, recorded.seed
    cost = make_global_cost(params.global_cost, required, params.scaling, params.java_compat)
    result_run = series(selections, local, responses, cost, params)
    if math.isnan(epos_seconds):  # a re-planning round: the launcher timed round 1 only; take the agents' clocks
        epos_seconds = max(
            (r.get("epos_seconds") or 0.0)
            for m in members
            for r in records[m]
            if r["event"] == "done" and r.get("run") == run
        )
    result_run.seconds = epos_seconds
    result_run.messages = _process_total(records)
    info = {"kind": "decentralised"}  # (the agents over the mesh run the EPOS family or COHDA: mesh_protocol)
    result = PlanningResult(mission, seed, params, members, plans, result_run, required, name, info)
    mesh = {
        "run": run,
        **mesh,
        "messages": result_run.messages,
        "bytes": _process_total(records, "sent_bytes"),
        "messages_per_iteration": result_run.messages / iterations,
        "bytes_per_iteration": _process_total(records, "sent_bytes") / iterations,
        "dropped": _process_drops(records),
    }
    filled = {"members": recorded.filled, "global_responses_summed": recorded.summed}  # (what the records lacked)
    document = write_run_folder(result, out, epos_extra={"mesh": mesh, "filled_in": filled})
    document["rounds"] = rounds
    document["lost_agents"] = sorted(set(mission.fleet.ids) - set(members))
    if flying:
        add_flights(document, records, required)
        account_energy(document, mission)
        document["final_inefficiency"] = inefficiency(np.asarray(document["sensed_s"]), required)
        _how_it_went(document, mission, out, records)
        write_open_data(out, records, run)
        (out / "results.json").write_text(json.dumps(document, indent=2) + "\n", encoding="utf-8")
    return document


def _how_it_went(document: dict[str, Any], mission: Mission, out: Path, records: dict[int, list[dict[str, Any]]]):
    """Beside the flights: where each emulated drone truly was at its sensed cells (the track,
    beside the belief), the time factor achieved, and the faults that did not re-plan."""
    document["position_error"] = error_summary(position_errors(mission, out))
    _detection(document, records, out)
    document["time_factor"] = time_factor_summary(out, records)
    said = [r for recs in records.values() for r in recs if r["event"] == "cascade"]
    cascades = {(r["run"], r["kind"], r["reason"]) for r in said}
    document["cascades"] = [{"run": r, "kind": k, "reason": why} for r, k, why in sorted(cascades)]


def _detection(document: dict[str, Any], records: dict[int, list[dict[str, Any]]], out: Path) -> None:
    """The visits' vehicle counts beside the emulator's (a map with traffic: ``results.detection``)."""
    add_true_counts(records, out)
    found = detection(records)
    if found is not None:
        document["detection"] = found


def time_factor_summary(out: Path, records: dict[int, list[dict[str, Any]]]) -> dict[str, Any]:
    """The factor asked and the one achieved (``time_factor.json`` beside ``emulator.json``: an
    emulated fleet's clock measures it each second); without a fleet clock, the factor asked alone."""
    asked = next((r.get("time_factor") for recs in records.values() for r in recs if r["event"] == "mesh-open"), 1.0)
    summary: dict[str, Any] = {"requested": asked, "achieved_median": None, "achieved_min": None, "held_s": None}
    try:
        clock = json.loads((out / "time_factor.json").read_text(encoding="utf-8"))
    except (OSError, ValueError):
        clock = None
    if isinstance(clock, dict):
        summary.update({k: clock.get(k) for k in ("requested", "achieved_median", "achieved_min", "held_s")})
    return summary


def _recorded_method(records: dict[int, list[dict[str, Any]]], mission: Mission) -> str:
    """The method the agents' ``planned`` records name (a folder rebuilt from a recording), else the mission's."""
    said = (r.get("method") for recs in records.values() for r in recs if r["event"] == "planned")
    return next((m for m in said if isinstance(m, str)), mission.choice.method)


def _rounds(records: dict[int, list[dict[str, Any]]]) -> list[dict[str, Any]]:
    """Every EPOS round the agents recorded: run, why it started, members, completed, final global cost."""
    rounds: dict[int, dict[str, Any]] = {}
    for recs in records.values():
        for rec in recs:
            run = rec.get("run")
            if rec["event"] == "round" and isinstance(run, int) and run not in rounds:
                rounds[run] = {"run": run, "reason": rec["reason"], "members": rec["members"], "completed": False,
                               "global_cost": None}  # fmt: skip
    for recs in records.values():
        for rec in recs:
            entry = rounds.get(rec.get("run", -1))
            if entry is None:
                continue
            if rec["event"] == "done":
                entry["completed"] = True
            elif rec["event"] == "iteration" and "global_cost" in rec:
                entry["global_cost"] = rec["global_cost"]
    return [rounds[r] for r in sorted(rounds)]


def add_flights(document: dict[str, Any], records: dict[int, list[dict[str, Any]]], required: np.ndarray) -> None:
    """Measured figures per drone from its ``flight`` records (one per round it flew in), and the
    seconds sensed per cell from every drone's ``sensed`` events (a lost agent's included)."""
    sensed = np.zeros(required.size)
    cells = len(document["slots"][0]["required_s"]) if document.get("slots") else required.size
    for drone in sorted(records):
        for rec in records[drone]:
            if rec["event"] == "flight-event" and rec.get("kind") == "sensed":
                sensed[sensed_index(rec, cells)] += rec["seconds"]
    failed: list[int] = []
    stopped: list[int] = []
    measured_total = 0.0
    for drone in document["drones"]:
        trips = [r for r in records.get(drone["id"], []) if r["event"] == "flight"]
        flown = [t for t in trips if t["status"] != "skipped"]
        if not trips:
            drone["flight"] = "missing"
            failed.append(drone["id"])
            continue
        last = flown[-1] if flown else trips[-1]
        drone["flight"] = "failed" if any(t["status"] == "failed" for t in trips) else last["status"]
        drone["trips"] = len(flown)
        drone["battery_start"] = (flown[0] if flown else trips[0])["battery_start"]
        drone["battery_end"] = last["battery_end"] if last.get("battery_end") is not None else last["battery_start"]
        drone["time_s"] = sum(t["time_s"] for t in flown)
        drone["energy_measured_j"] = sum(t["energy_measured_j"] or 0.0 for t in flown)
        drone["energy_unplanned_j"] = sum(t.get("energy_unplanned_j", 0.0) for t in flown)
        drone["takeoff_to_first_cell_s"] = flown[0]["takeoff_to_first_cell_s"] if flown else None
        drone["last_cell_to_landed_s"] = last.get("last_cell_to_landed_s")
        drone["visits"] = [{**v, "run": t.get("run"), **_slot_of(t)} for t in flown for v in t["visits"]]
        drone["lost_replies"] = [r for t in flown for r in t["lost_replies"]]
        drone["started_at"] = flown[0].get("started_at") if flown else None
        drone["waiting_airspace_s"] = sum(t.get("waiting_airspace_s", 0.0) for t in flown)
        drone["takeoff_wait_s"] = sum(t.get("takeoff_wait_s", 0.0) for t in flown)
        if drone["flight"] == "failed":
            drone["error"] = next(t["error"] for t in trips if t["status"] == "failed")
            failed.append(drone["id"])
        else:
            if drone["flight"] == "stopped":
                drone["error"] = last["error"]  # why it was stopped: land-all, battery reserve
                stopped.append(drone["id"])
            measured_total += drone["energy_measured_j"]
    document["energy_measured_j"] = measured_total
    document["sensed_s"] = sensed.tolist()
    for drone_id in sorted(records):  # drones that failed in an earlier round and were re-planned around
        if drone_id not in failed and any(
            r["event"] == "flight" and r["status"] == "failed" for r in records[drone_id]
        ):
            failed.append(drone_id)
    document["failed_drones"] = sorted(failed)
    document["stopped_drones"] = stopped
    document["frames"] = frame_summary(document)
    when = timeline(records)
    document["mission_s"] = when["mission_s"]
    document["waiting_airspace_s"] = sum(d.get("waiting_airspace_s", 0.0) for d in document["drones"])
    document["timeline"] = when
    if document.get("slots"):
        add_slot_flights(document, records)


def _slot_of(trip: dict[str, Any]) -> dict[str, Any]:
    """A flight record's slot (a mission over slots), for its visits: nothing for a one-slot mission."""
    return {"slot": trip["slot"]} if "slot" in trip else {}


def frame_summary(document: dict[str, Any]) -> dict[str, Any]:
    """How many sensed visits have a picture, and which do not (drone, run, cell, why)."""
    saved = missing = 0
    gaps = []
    for drone in document["drones"]:
        for visit in drone.get("visits") or []:
            if visit.get("frame"):
                saved += 1
            elif visit.get("frame_missing"):
                missing += 1
                gaps.append({"drone": drone["id"], "run": visit.get("run"), "cell": visit["cell"],
                             "reason": visit["frame_missing"]})  # fmt: skip
    return {"saved": saved, "missing": missing, "without_picture": gaps}


def _done_records(records: dict[int, list[dict[str, Any]]]) -> dict[str, dict[str, Any]]:
    """One ``done`` record per process (agents of one process log the same bus report)."""
    by_process: dict[str, dict[str, Any]] = {}
    for recs in records.values():
        # The last run's session: a folder reused by another launch holds the records of both.
        zid = next((r["zid"] for r in reversed(recs) if r["event"] == "mesh-open"), None)
        done = next((r for r in reversed(recs) if r["event"] == "done"), None)
        if zid is not None and done is not None:
            by_process[zid] = done
    return by_process


def _process_total(records: dict[int, list[dict[str, Any]]], name: str = "sent") -> int:
    return sum(int(d[name]) for d in _done_records(records).values())


def _process_drops(records: dict[int, list[dict[str, Any]]]) -> dict[str, int]:
    drops: dict[str, int] = {}
    for done in _done_records(records).values():
        for reason, count in done["dropped"].items():
            drops[reason] = drops.get(reason, 0) + int(count)
    return drops


def refresh_from_records(run_dir: Path, mission: Mission, document: dict[str, Any]) -> dict[str, Any]:
    """Re-derive the flight figures of ``results.json`` from ``agents/*/records.jsonl`` (if flown)."""
    records = read_agent_records(run_dir / "agents", mission.fleet.ids)
    if not records or not any(r["event"] == "flight" for recs in records.values() for r in recs):
        return document
    run = document.get("epos", {}).get("mesh", {}).get("run", 1)
    for drone in mission.fleet.ids:
        records.setdefault(drone, [])
    add_flights(document, records, np.asarray(document["required_s"]))
    account_energy(document, mission)
    document["position_error"] = error_summary(position_errors(mission, run_dir))
    _detection(document, records, run_dir)
    write_open_data(run_dir, records, run)
    (run_dir / "results.json").write_text(json.dumps(document, indent=2) + "\n", encoding="utf-8")
    return document
