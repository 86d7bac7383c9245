"""Open data: every flown run folder gets ``data/visits.csv`` and ``data/telemetry.csv``.

Plain CSV with a header, one row per cell visit and one per telemetry sample, so that others
can use a run without this software (like the paper's open dataset).
"""

from __future__ import annotations

import csv
from pathlib import Path
from typing import Any

VISIT_COLUMNS = (
    "drone", "run", "cell", "arrive_s", "leave_s", "battery_at_arrival", "battery_at_leave", "sensed_s", "frame",
)  # fmt: skip
"""``frame``: the cell's picture, relative to the run folder (empty where it is missing). A mission
over slots has a ``slot`` column after ``run``; one over a map with traffic has ``TRAFFIC_COLUMNS`` last."""
TRAFFIC_COLUMNS = ("vehicles", "vehicles_true", "vehicles_missing")
"""The vehicles counted in the cell's frame, those the emulated camera had in view then (empty on
real drones), and why a visit has no count."""
TELEMETRY_COLUMNS = (
    "drone", "run", "time", "mission_s", "state", "battery", "height_cm", "cell",
    "energy_planned_j", "energy_measured_j", "frame_age_s",
)  # fmt: skip


def write_open_data(out: Path, records: dict[int, list[dict[str, Any]]], run: int) -> tuple[Path, Path]:
    """Write both CSVs from the agents' records; returns their paths.

    Visits are every trip's, of every round (a re-planned mission's first legs included);
    telemetry is round ``run``'s.
    """
    folder = out / "data"
    folder.mkdir(parents=True, exist_ok=True)
    visits_path, telemetry_path = folder / "visits.csv", folder / "telemetry.csv"
    flights = {d: [r for r in records[d] if r["event"] == "flight"] for d in sorted(records)}
    slotted = any("slot" in f for trips in flights.values() for f in trips)  # (a mission over slots: a column more)
    counted = any(v.get("vehicles") is not None or v.get("vehicles_missing") for t in flights.values()
                  for f in t for v in f["visits"])  # fmt: skip
    columns = (*VISIT_COLUMNS[2:], *(TRAFFIC_COLUMNS if counted else ()))
    with visits_path.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow((*VISIT_COLUMNS[:2], *(["slot"] if slotted else []), *columns))
        for drone, trips in flights.items():
            for flight in trips:
                slot = [flight.get("slot", "")] if slotted else []
                for visit in flight["visits"]:
                    row = [visit.get(c) for c in columns]
                    writer.writerow([drone, flight.get("run", run), *slot, *("" if v is None else v for v in row)])
    with telemetry_path.open("w", newline="", encoding="utf-8") as handle:
        writer = csv.writer(handle)
        writer.writerow(TELEMETRY_COLUMNS)
        for drone in sorted(records):
            for rec in records[drone]:
                if rec["event"] != "telemetry" or rec.get("run") != run:
                    continue
                writer.writerow(
                    [drone, run, rec["time"], rec.get("time_s"), rec.get("state"), rec.get("battery"),
                     rec.get("height_cm"), rec.get("cell"), rec.get("energy_planned_j"), rec.get("energy_measured_j"),
                     rec.get("frame_age_s")]
                )  # fmt: skip
    return visits_path, telemetry_path
