"""Energy accounting as in the paper: planned, measured, calibrated, and the error per drone.

* planned: the power model's energy of the plan (travel at the manoeuvre power, hover at the
  hover power);
* measured: battery drop x capacity x nominal voltage. A Tello reports whole percent, so every
  measured figure carries +-1 % of the pack (150 J for 1100 mAh x 3.8 V);
* calibration: what a trip does that its plan does not: taking off, reaching the sensing
  height and landing. It is the time from the takeoff command to the first cell and from the
  last cell to touchdown, minus the planned travel of those two legs, at the manoeuvre power
  (the paper calibrated its Fig. 5 the same way);
* calibrated = planned + calibration; error = measured - calibrated.
"""

from __future__ import annotations

from typing import Any

from swarmsense.mission.model.grid import Grid, own_pad
from swarmsense.mission.model.mission_file import Mission
from swarmsense.mission.model.power import power_model


def unplanned_s(
    mission: Mission, drone: int, cells: list[int], to_first_cell_s: float | None, from_last_cell_s: float | None
) -> float:
    """A trip's seconds that its plan has no leg for: takeoff, climb or descent, landing (the time
    from takeoff to the first cell and from the last cell to the ground, less those two legs)."""
    if not cells or to_first_cell_s is None or from_last_cell_s is None:
        return 0.0
    speed = mission.drone.ground_speed_mps
    # The legs from and to the drone's pad (or the base cell), as its plans measured them.
    base, distance = Grid.of(mission.map).tour_ends(mission.map.base_cell, own_pad(mission, drone))
    first_leg = distance(base, cells[0]) / speed
    last_leg = distance(cells[-1], base) / speed
    return max(0.0, to_first_cell_s - first_leg) + max(0.0, from_last_cell_s - last_leg)


def account_energy(document: dict[str, Any], mission: Mission) -> None:
    """Add the calibration and error fields to a flown run's ``results.json`` document, in place."""
    power = power_model(mission.drone)
    quantum = mission.drone.battery_energy_j / 100.0
    calibrated_total = 0.0
    for drone in document["drones"]:
        own = mission.power_of(drone["id"])
        drone["power"] = {"hover_w": own.hover_w, "maneuver_w": own.maneuver_w,
                          "takeoff_landing_j": own.takeoff_landing_j, "cell_j": own.cell_j}  # fmt: skip
        if "distance_m" in drone and "flight_s" in drone:
            # What the uncalibrated model says the plan costs (the same as planned, unless calibrated).
            travel_s = drone["distance_m"] / power.ground_speed_mps
            drone["energy_model_j"] = power.maneuver_w * travel_s + power.hover_w * (drone["flight_s"] - travel_s)
        if drone.get("flight") != "landed" or drone.get("trips", 1) != 1 or not drone.get("cells"):
            continue  # a stopped, failed or re-planned trip has no single complete plan to compare with
        calibration_s = unplanned_s(mission, drone["id"], drone["cells"], drone["takeoff_to_first_cell_s"],
                                    drone["last_cell_to_landed_s"])  # fmt: skip
        fitted = drone["id"] in mission.fleet.ids and mission.fleet.entry(drone["id"]).power is not None
        # (A drone with its own fitted figures has its takeoff and landing in its plans already.)
        calibration_j = 0.0 if fitted else calibration_s * power.maneuver_w
        drone["calibration_s"] = calibration_s
        drone["calibration_j"] = calibration_j
        drone["energy_calibrated_j"] = drone["energy_planned_j"] + calibration_j
        drone["error_j"] = drone["energy_measured_j"] - drone["energy_calibrated_j"]
        drone["error_uncalibrated_j"] = drone["energy_measured_j"] - drone["energy_planned_j"]
        drone["measurement_quantum_j"] = quantum
        calibrated_total += drone["energy_calibrated_j"]
    document["energy_calibrated_j"] = calibrated_total
    document["energy_note"] = (
        "energy_measured_j = battery % drop x capacity x nominal voltage (whole percent: +-"
        f"{quantum:.0f} J per drone); energy_calibrated_j = planned + (takeoff, climb/descent and landing time "
        "not in the plan) x manoeuvre power"
    )
