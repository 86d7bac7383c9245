"""What the swarm saw: each visit's vehicle count beside the emulator's true count (``detection``).

A flight over a map with traffic counts the vehicles in each sensed cell's frame
(``flight.counting``) and keeps the drone instant the frame arrived (``frame_drone_s``, on the
fleet's clock). The emulated camera logs how many vehicles it had in view from which drone instant
on (``emulator.json``: each drone's ``vehicles_seen``); the true count of a visit is the one
logged last before its frame arrived: the picture the drone counted.

The figures: per visit (counted, true), per cell (their sums), and over the run: **accuracy**
1 - sum |counted - true| / sum true (the share of the true vehicles counted right, where a miss
and a false count both cost one), the share of visits counted exactly, **misses** (vehicles not
counted: sum of max(0, true - counted)) and **false counts** (sum of max(0, counted - true)). A
visit without a count says why (``missing``).
"""

from __future__ import annotations

import bisect
import json
from collections import Counter
from pathlib import Path
from typing import Any

METHOD = "background subtraction against the empty map, aligned by registration (flight.counting)"


def seen_logs(out: Path) -> dict[int, list[tuple[float, int]]]:
    """Each emulated drone's ``vehicles_seen`` (empty without ``emulator.json`` or traffic)."""
    path = out / "emulator.json"
    try:
        fleet = json.loads(path.read_text(encoding="utf-8"))
    except (OSError, ValueError):
        return {}
    logs = {}
    for entry in fleet.values():
        if isinstance(entry, dict) and entry.get("drone") is not None and entry.get("vehicles_seen") is not None:
            logs[int(entry["drone"])] = [(float(t), int(n)) for t, n in entry["vehicles_seen"]]
    return logs


def seen_at(log: list[tuple[float, int]], drone_s: float) -> int | None:
    """The count logged last at or before ``drone_s`` (None: before the first)."""
    i = bisect.bisect_right(log, drone_s, key=lambda entry: entry[0])
    return log[i - 1][1] if i > 0 else None


def add_true_counts(records: dict[int, list[dict[str, Any]]], out: Path) -> None:
    """Give every counted visit its ``vehicles_true`` (None where the emulator logged none)."""
    logs = seen_logs(out)
    for drone, recs in records.items():
        for flight in (r for r in recs if r["event"] == "flight"):
            for visit in flight["visits"]:
                at, log = visit.get("frame_drone_s"), logs.get(drone)
                visit["vehicles_true"] = None if at is None or log is None else seen_at(log, float(at))


def detection(records: dict[int, list[dict[str, Any]]]) -> dict[str, Any] | None:
    """The run's ``detection`` document (None: no visit of a map with traffic)."""
    visits = []
    for drone in sorted(records):
        for flight in (r for r in records[drone] if r["event"] == "flight"):
            for visit in flight["visits"]:
                if visit.get("vehicles") is None and visit.get("vehicles_missing") is None:
                    continue
                row = {"drone": drone, "run": flight.get("run"), "cell": visit["cell"],
                       "counted": visit.get("vehicles"), "true": visit.get("vehicles_true"),
                       "missing": visit.get("vehicles_missing")}  # fmt: skip
                if "slot" in flight:
                    row["slot"] = flight["slot"]
                visits.append(row)
    if not visits:
        return None
    return {"method": METHOD, **totals(visits), "cells": per_cell(visits), "per_visit": visits}


def totals(visits: list[dict[str, Any]]) -> dict[str, Any]:
    """Accuracy, exact share, misses and false counts over the visits that have both counts."""
    both = [v for v in visits if v["counted"] is not None and v["true"] is not None]
    true = sum(v["true"] for v in both)
    wrong = sum(abs(v["counted"] - v["true"]) for v in both)
    return {
        "visits": len(visits),
        "counted_visits": sum(1 for v in visits if v["counted"] is not None),
        "compared_visits": len(both),
        "without_count": dict(Counter(v["missing"] or "no count" for v in visits if v["counted"] is None)),
        "vehicles_counted": sum(v["counted"] for v in visits if v["counted"] is not None),
        "vehicles_true": true,
        "accuracy": None if not both or true == 0 else round(1 - wrong / true, 4),
        "exact_share": round(sum(1 for v in both if v["counted"] == v["true"]) / len(both), 4) if both else None,
        "misses": sum(max(0, v["true"] - v["counted"]) for v in both),
        "false_counts": sum(max(0, v["counted"] - v["true"]) for v in both),
    }


def per_cell(visits: list[dict[str, Any]]) -> list[dict[str, Any]]:
    cells: dict[int, list[dict[str, Any]]] = {}
    for visit in visits:
        cells.setdefault(visit["cell"], []).append(visit)
    rows = []
    for cell in sorted(cells):
        figures = totals(cells[cell])
        rows.append({"cell": cell, **{k: figures[k] for k in ("visits", "vehicles_counted", "vehicles_true",
                                                              "accuracy", "misses", "false_counts")}})  # fmt: skip
    return rows
