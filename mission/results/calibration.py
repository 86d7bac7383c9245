"""``swarmsense calibrate``: each drone's energy figures fitted to its own flown trips.

The paper compares model and battery after the flights (its Fig. 5) and adds a calibration
time; here the model itself is fitted, per drone, to what its battery said. Every battery
reading of a trip (at each cell's arrival and departure, and on the ground after landing) is
an observation of the energy used since takeoff::

    (battery at takeoff - battery now) x capacity / 100  =  P_h x H + P_m x M + c

where H is the time spent at cells (hovering, sensing) and waiting in the air for the
airspace, M the rest of the time since takeoff (legs, takeoff, climb and descent, landing),
and c a trip's constant (what the takeoff costs beyond its seconds, and the offset of the
first reading). Least squares over all observations of all trips of the drone gives P_h,
P_m and c; each reading is a whole percent (the Tello's battery quantum), so its error is
taken as uniform over one percent, sigma = quantum / sqrt(12), twice over for the difference
of two readings, and the uncertainty of each figure is ``sigma * sqrt(diag((A^T A)^-1))``.

Plans count legs only; the seconds of takeoff, climb/descent and landing (``unplanned_s``)
and c are folded into ``takeoff_landing_j = c + P_m x (mean unplanned seconds per trip)``,
which every plan of the calibrated mission adds once. A cell's time beyond its hover (the
localisation and its correction, the readings) is in H; ``cell_j = P_h x (its mean per cell)``
is what every cell of a calibrated plan adds. A drone with fewer than ``MIN_POINTS``
readings gets the fit of the whole fleet's readings.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from swarmsense.mission.model.mission_file import DronePower, Mission
from swarmsense.mission.results.accounting import unplanned_s
from swarmsense.mission.results.assemble import read_agent_records

MIN_POINTS = 6
"""Readings a drone needs for a fit of its own (three figures, and some to spare)."""


class CalibrationError(ValueError):
    """Nothing to fit (no flown trip in the runs given); ``str()`` says what was looked at."""


@dataclass
class Fit:
    """One drone's fitted figures, their standard uncertainties, and how well they explain the readings."""

    drone: int
    hover_w: float
    maneuver_w: float
    takeoff_landing_j: float
    hover_sigma_w: float
    maneuver_sigma_w: float
    takeoff_landing_sigma_j: float
    points: int
    trips: int
    residual_rms_j: float
    unplanned_s: float = 0.0
    """Mean seconds per trip its plans have no leg for (takeoff, climb/descent, landing)."""
    cell_overhead_s: float = 0.0
    """Mean seconds a cell took beyond its hover (the localisation, the readings)."""
    pooled: bool = False
    """True: too few readings of its own; these are the fleet's figures."""

    def power(self) -> DronePower:
        return DronePower(
            hover_w=round(self.hover_w, 4),
            maneuver_w=round(self.maneuver_w, 4),
            takeoff_landing_j=round(max(0.0, self.takeoff_landing_j), 2),
            cell_j=round(max(0.0, self.hover_w * self.cell_overhead_s), 2),
        )

    def to_json(self) -> dict[str, Any]:
        return dict(self.__dict__)


@dataclass
class _Trip:
    rows: list[tuple[float, float]]
    """(H, M) seconds at each reading."""
    energy_j: list[float]
    unplanned_s: float
    cell_overhead_s: list[float]
    """Each visit's seconds beyond its sensing."""


def _trip(mission: Mission, drone: int, flight: dict[str, Any], waits: list[tuple[float, float]]) -> _Trip | None:
    """A flight record's readings; None for a trip with no usable readings (failed, skipped)."""
    start = flight.get("battery_start")
    visits = flight.get("visits") or []
    if flight.get("status") not in ("landed", "stopped", "holding") or start is None or start < 0 or not visits:
        return None
    if flight.get("takeoff_to_first_cell_s") is None:
        return None  # it continued from a hold: its times do not count from a takeoff (left out)
    quantum = mission.drone.battery_energy_j / 100.0

    def waited_before(t: float) -> float:
        return sum(max(0.0, min(b, t) - a) for a, b in waits if a < t)

    rows: list[tuple[float, float]] = []
    energy: list[float] = []
    at_cells = 0.0

    def observe(t: float, battery: int | None) -> None:
        if battery is None:
            return
        hover = at_cells + waited_before(t)
        rows.append((hover, max(0.0, t - hover)))
        energy.append((start - battery) * quantum)

    for visit in visits:
        observe(visit["arrive_s"], visit.get("battery_at_arrival"))
        at_cells += max(0.0, visit["leave_s"] - visit["arrive_s"])
        observe(visit["leave_s"], visit.get("battery_at_leave"))
    if flight.get("status") == "landed" and flight.get("battery_end") is not None:
        observe(flight["time_s"], flight["battery_end"])
    cells = [v["cell"] for v in visits]
    to_first, from_last = flight.get("takeoff_to_first_cell_s"), flight.get("last_cell_to_landed_s")
    extra = unplanned_s(mission, drone, cells, to_first, from_last)
    overheads = [max(0.0, v["leave_s"] - v["arrive_s"] - v.get("sensed_s", 0.0)) for v in visits]
    return _Trip(rows, energy, extra, overheads)


def _waits(records: list[dict[str, Any]], run: int) -> list[tuple[float, float]]:
    """(begin, end) mission seconds of each wait for the airspace of round ``run`` (hovering, in no plan)."""
    spans, began = [], None
    for rec in records:
        if rec.get("event") != "flight-event" or rec.get("run") != run:
            continue
        if rec.get("kind") == "waiting-airspace":
            began = rec["time_s"]
        elif rec.get("kind") == "airspace-clear" and began is not None:
            spans.append((began, rec["time_s"]))
            began = None
    return spans


def _solve(drone: int, trips: list[_Trip], sigma: float, pooled: bool = False) -> Fit:
    a = np.array([[h, m, 1.0] for t in trips for h, m in t.rows])
    y = np.array([e for t in trips for e in t.energy_j])
    solution, *_ = np.linalg.lstsq(a, y, rcond=None)
    covariance = sigma**2 * np.linalg.pinv(a.T @ a)
    hover, maneuver, constant = (float(v) for v in solution)
    sig_h, sig_m = (float(math.sqrt(max(0.0, v))) for v in np.diag(covariance)[:2])
    mean_unplanned = float(np.mean([t.unplanned_s for t in trips]))
    mean_overhead = float(np.mean([s for t in trips for s in t.cell_overhead_s] or [0.0]))
    # takeoff_landing_j = c + P_m x u: its variance from the covariance of (P_m, c).
    tl_var = covariance[2, 2] + mean_unplanned**2 * covariance[1, 1] + 2 * mean_unplanned * covariance[1, 2]
    residual = y - a @ solution
    return Fit(
        drone, hover, maneuver, constant + maneuver * mean_unplanned, sig_h, sig_m, float(math.sqrt(max(0.0, tl_var))),
        len(y), len(trips), float(math.sqrt(np.mean(residual**2))), mean_unplanned, mean_overhead, pooled,
    )  # fmt: skip


def calibrate(run_dirs: list[Path], mission: Mission) -> tuple[dict[int, Fit], Fit]:
    """Every drone's fit from the flown trips of ``run_dirs`` (their agents' records), and the
    fit of all the fleet's readings together (``drone`` -1)."""
    per_drone: dict[int, list[_Trip]] = {d: [] for d in mission.fleet.ids}
    for run_dir in run_dirs:
        records = read_agent_records(run_dir / "agents", mission.fleet.ids)
        for drone, recs in records.items():
            for flight in (r for r in recs if r["event"] == "flight"):
                trip = _trip(mission, drone, flight, _waits(recs, flight.get("run", 1)))
                if trip is not None and trip.rows:
                    per_drone[drone].append(trip)
    everyone = [t for trips in per_drone.values() for t in trips]
    if not everyone:
        raise CalibrationError(f"no flown trip in {', '.join(map(str, run_dirs))} (their agents' records)")
    sigma = math.sqrt(2.0 / 12.0) * mission.drone.battery_energy_j / 100.0
    fleet = _solve(-1, everyone, sigma, pooled=True)
    fits: dict[int, Fit] = {}
    for drone, trips in per_drone.items():
        if sum(len(t.rows) for t in trips) >= MIN_POINTS:
            fits[drone] = _solve(drone, trips, sigma)
        else:
            fits[drone] = Fit(**{**fleet.__dict__, "drone": drone, "points": 0, "trips": len(trips)})
    return fits, fleet


def calibrated_mission(mission: Mission, fits: dict[int, Fit], sources: list[Path]) -> str:
    """The mission's TOML with each drone's ``power`` set to its fit (a header says from what)."""
    changed = mission.model_copy(deep=True)
    for entry in changed.fleet.drones:
        if entry.id in fits:
            entry.power = fits[entry.id].power()
    header = [
        "# Calibrated by `swarmsense calibrate` from the flown runs:",
        *(f"#   {s}" for s in sources),
        "# fleet.drones[].power: each drone's hover and manoeuvre power, its takeoff/landing energy and",
        "# each cell's energy beyond its hover,",
        "# fitted to its battery readings (plans and expected energy use them).",
        "",
    ]
    return "\n".join(header) + changed.effective_toml()
