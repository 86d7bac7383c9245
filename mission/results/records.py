"""What an agent process leaves in the run folder, written as it goes.

``agent-<id>/`` holds ``plans.json`` (the agent's candidate plans, written before it joins
the mesh), ``records.jsonl`` (one JSON object per event, flushed line by line, so a killed
process leaves everything up to its last step) and ``selection.json`` (the chosen plan,
written when the round completed). Floats are written with ``repr`` precision, so a reader
gets the very bits the agent had.
"""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from dataclasses import asdict
from pathlib import Path
from typing import IO, Any

import numpy as np

from swarmsense.mission.model.plans import Plan
from swarmsense.mission.model.sorties import Sortie, SortiePlan


def agent_dir(out: Path, agent: int) -> Path:
    return out / f"agent-{agent}"


def run_folder_of(out: Path) -> Path:
    """The run folder of agents writing into ``out``: its parent when ``out`` is a run folder's
    ``agents/`` (``launch``, the deployment demo), else ``out`` itself (a standalone ``agent``)."""
    out = out.resolve()
    return out.parent if out.name == "agents" else out


class RecordWriter:
    """An append-only JSONL log; every line carries the wall and monotonic time of the event.

    ``tee`` gets every line too, as written (the agent's records feed puts them on the mesh,
    so that a recorder on another machine holds them as well).
    """

    def __init__(self, path: Path, tee: Callable[[str], None] | None = None) -> None:
        path.parent.mkdir(parents=True, exist_ok=True)
        self.path = path
        self.tee = tee
        self._file: IO[str] = path.open("a", encoding="utf-8", buffering=1)

    def write(self, event: str, **fields: Any) -> None:
        line = {"event": event, "time": time.time(), "monotonic": time.monotonic(), **fields}
        text = json.dumps(line, default=_plain) + "\n"
        self._file.write(text)
        if self.tee is not None:
            self.tee(text)

    def close(self) -> None:
        self._file.close()


def _plain(value: Any) -> Any:
    if isinstance(value, np.ndarray):
        return value.tolist()
    if isinstance(value, np.generic):
        return value.item()
    raise TypeError(f"not JSON serialisable: {type(value).__name__}")


def plan_to_json(plan: Plan) -> dict[str, Any]:
    """A plan as JSON; a plan over slots keeps its sorties (a one-slot plan's JSON is as it was)."""
    document: dict[str, Any] = {
        "route": list(plan.route),
        "hover": plan.hover.tolist(),
        "distance_m": plan.distance_m,
        "travel_s": plan.travel_s,
        "hover_s": plan.hover_s,
        "energy_j": plan.energy_j,
    }
    if isinstance(plan, SortiePlan):
        document["sorties"] = [{**asdict(s), "cells": list(s.cells)} for s in plan.sorties]
        if plan.start is not None:
            document["start"] = plan.start
    return document


def plan_from_json(data: dict[str, Any]) -> Plan:
    fields = (
        tuple(int(c) for c in data["route"]),
        np.array(data["hover"], dtype=np.float64),
        float(data["distance_m"]),
        float(data["travel_s"]),
        float(data["hover_s"]),
        float(data["energy_j"]),
    )
    if "sorties" in data:
        sorties = tuple(Sortie(**{**s, "cells": tuple(s["cells"])}) for s in data["sorties"])
        return SortiePlan(*fields, sorties, data.get("start"))
    return Plan(*fields)


def write_plans_json(path: Path, plans: list[Plan]) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps([plan_to_json(p) for p in plans]) + "\n", encoding="utf-8")


def read_plans_json(path: Path) -> list[Plan]:
    return [plan_from_json(d) for d in json.loads(path.read_text(encoding="utf-8"))]


def read_records(path: Path) -> list[dict[str, Any]]:
    """Every complete line of a records file (a line cut by a kill is skipped)."""
    records = []
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            records.append(json.loads(line))
        except json.JSONDecodeError:
            continue
    return records
