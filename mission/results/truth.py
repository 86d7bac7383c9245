"""Truth beside belief: where an emulated drone really was when its agent believed it sensed a cell.

The agent believes its drone is where its commands took it (dead reckoning: a cell's centre at
each visit); the emulator knows where it truly is (``emulator.json``: each drone's ``track``,
``[t_s, x_cm, y_cm, z_cm, yaw_deg]`` on its clock while airborne). A visit's times count from
its flight's takeoff command, so the k-th takeoff of a drone in the emulator's command log
anchors its k-th flight on the emulator's clock.
"""

from __future__ import annotations

import bisect
import json
import math
import statistics
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

from swarmsense.mission.model.grid import Grid
from swarmsense.mission.model.mission_file import Mission
from swarmsense.mission.results.records import agent_dir, read_records


@dataclass(frozen=True)
class PositionError:
    """One sensed cell: where the agent believed the drone was (the cell's centre), where it truly
    was when its picture was due (``frame_settle_s`` into the hover, which begins after the
    localisation and its correction), and the distance between."""

    drone: int
    run: int
    cell: int
    believed_cm: tuple[float, float]
    true_cm: tuple[float, float]
    error_cm: float


def _track_at(track: list[list[float]], t_s: float) -> tuple[float, float] | None:
    """The true (x, y) at drone time ``t_s``, linear between the track's samples (None outside it)."""
    i = bisect.bisect_left(track, t_s, key=lambda row: row[0])
    if i == len(track) or (i == 0 and track[0][0] > t_s):
        return None
    if track[i][0] == t_s or i == 0:
        return track[i][1], track[i][2]
    a, b = track[i - 1], track[i]
    share = (t_s - a[0]) / (b[0] - a[0])
    return a[1] + (b[1] - a[1]) * share, a[2] + (b[2] - a[2]) * share


def position_errors(mission: Mission, out: Path) -> list[PositionError]:
    """Every sensed cell's position error in the run folder ``out`` (empty without ``emulator.json``)."""
    path = out / "emulator.json"
    if not path.exists():
        return []
    try:
        fleet = json.loads(path.read_text(encoding="utf-8"))
        errors: list[PositionError] = []
        for entry in fleet.values():
            if isinstance(entry, dict) and entry.get("drone") is not None and entry.get("track"):
                errors += _drone_errors(mission, out, entry)
    except (ValueError, KeyError, TypeError, IndexError, OSError):
        return []  # an emulator log cut short (its process killed while writing): no truth, the rest stands
    return errors


def _drone_errors(mission: Mission, out: Path, entry: dict[str, Any]) -> list[PositionError]:
    grid, settle = Grid.of(mission.map), mission.execution.frame_settle_s
    drone = int(entry["drone"])
    takeoffs = [c["virtual_s"] for c in entry["commands"] if c["command"] == "takeoff"]
    records = read_records(agent_dir(out / "agents", drone) / "records.jsonl")
    flights = [r["monotonic"] for r in records if r["event"] == "flight-event" and r["kind"] == "takeoff"]
    errors = []
    for trip in (r for r in records if r["event"] == "flight"):
        k = sum(1 for began in flights if began <= trip["monotonic"]) - 1  # (a continued leg: the last takeoff's)
        if not 0 <= k < len(takeoffs):
            continue
        for visit in trip["visits"]:
            sensing_from = visit.get("sensing_from_s") or visit["arrive_s"]  # (after a localisation, if any)
            true = _track_at(entry["track"], takeoffs[k] + sensing_from + settle)
            if true is not None:
                believed = grid.centre_cm(visit["cell"])
                error = math.dist(believed, true)
                errors.append(PositionError(drone, trip["run"], visit["cell"], believed, true, error))
    return errors


def error_summary(errors: list[PositionError]) -> dict[str, Any]:
    """The figures of a run's position errors (cm): how many, median, 95th percentile, largest."""
    if not errors:
        return {"cells": 0}
    values = sorted(e.error_cm for e in errors)
    p95 = values[min(len(values) - 1, math.ceil(0.95 * len(values)) - 1)]
    return {"cells": len(values), "median_cm": round(statistics.median(values), 2), "p95_cm": round(p95, 2),
            "max_cm": round(values[-1], 2), "per_cell": [asdict(e) for e in errors]}  # fmt: skip
