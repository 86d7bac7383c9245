"""``swarmsense calibrate``: the energy model fitted to the battery readings of flown trips."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from conftest import EXAMPLES

from swarmsense.mission.cli import main
from swarmsense.mission.model.mission_file import load_mission
from swarmsense.mission.model.plans import generate_plans
from swarmsense.mission.model.power import power_model
from swarmsense.mission.results.calibration import CalibrationError, calibrate
from swarmsense.mission.results.records import RecordWriter, agent_dir

HOVER_W, MANEUVER_W, TAKEOFF_J = 34.0, 37.0, 120.0
"""The figures the synthetic drones really have (not the model's 31.80 / 31.92 W)."""


def _fly(mission, run_dir: Path, drone: int, trips: int, rng: np.random.Generator) -> None:
    """``trips`` trips of 5 cells each, their battery read in whole percent as a Tello reports it."""
    capacity = mission.drone.battery_energy_j
    writer = RecordWriter(agent_dir(run_dir / "agents", drone) / "records.jsonl")
    for trip in range(trips):
        start = 100
        used = TAKEOFF_J / 2
        t = 0.0
        visits = []
        for cell in rng.choice(16, size=5, replace=False):
            leg = float(rng.uniform(3, 12))
            t += leg
            used += MANEUVER_W * leg
            arrive, at_arrival = t, round(start - used / capacity * 100)
            hover = float(rng.uniform(10, 16))
            t += hover
            used += HOVER_W * hover
            visits.append({"cell": int(cell), "arrive_s": arrive, "leave_s": t, "battery_at_arrival": at_arrival,
                           "battery_at_leave": round(start - used / capacity * 100), "sensed_s": hover})  # fmt: skip
        home = float(rng.uniform(3, 12))
        t += home
        used += MANEUVER_W * home + TAKEOFF_J / 2
        writer.write(
            "flight", run=trip + 1, drone=drone, status="landed", battery_start=start,
            battery_end=round(start - used / capacity * 100), time_s=t, takeoff_to_first_cell_s=visits[0]["arrive_s"],
            last_cell_to_landed_s=home, visits=visits,
        )  # fmt: skip
    writer.close()


def test_the_fit_finds_each_drones_figures_within_its_uncertainty_and_pools_a_drone_with_few_readings(tmp_path):
    mission = load_mission(EXAMPLES / "paper.toml")
    rng = np.random.default_rng(3)
    for drone in mission.fleet.ids:
        _fly(mission, tmp_path / "run", drone, trips=1 if drone == 10 else 4, rng=rng)
    # Drone 10's single trip: still enough readings (11) of its own; drone 9 gets none at all.
    (agent_dir(tmp_path / "run" / "agents", 9) / "records.jsonl").write_text("")
    fits, fleet = calibrate([tmp_path / "run"], mission)
    assert fits[9].pooled and fits[9].points == 0 and fits[9].hover_w == fleet.hover_w
    for drone in range(1, 9):
        fit = fits[drone]
        assert not fit.pooled and fit.points == 4 * 11 and fit.trips == 4
        assert abs(fit.hover_w - HOVER_W) < 4 * fit.hover_sigma_w, fit
        assert abs(fit.maneuver_w - MANEUVER_W) < 4 * fit.maneuver_sigma_w, fit
        assert fit.hover_sigma_w < 1.5 and fit.residual_rms_j < 100
    assert abs(fleet.hover_w - HOVER_W) < 0.5 and abs(fleet.maneuver_w - MANEUVER_W) < 1.0
    # The takeoff and landing: a constant (half of it is in every reading after takeoff, all of it
    # in the last) plus the trip's seconds its plan has no leg for, at the fitted manoeuvre power.
    constant = fleet.takeoff_landing_j - fleet.maneuver_w * fleet.unplanned_s
    assert TAKEOFF_J / 2 - 4 * fleet.takeoff_landing_sigma_j < constant < TAKEOFF_J + 4 * fleet.takeoff_landing_sigma_j


def test_calibrate_writes_a_mission_whose_plans_use_each_drones_fit(tmp_path, capsys):
    mission = load_mission(EXAMPLES / "paper.toml")
    rng = np.random.default_rng(5)
    for drone in mission.fleet.ids:
        _fly(mission, tmp_path / "run", drone, trips=3, rng=rng)
    out = tmp_path / "calibrated.toml"
    paper = str(EXAMPLES / "paper.toml")
    assert main(["calibrate", str(tmp_path / "run"), "--mission", paper, "--out", str(out), "--json"]) == 0
    printed = json.loads(capsys.readouterr().out)
    assert printed["fleet"]["points"] == 10 * 3 * 11 and set(printed["drones"]) == {str(d) for d in range(1, 11)}
    copy = tmp_path / "mine.toml"
    copy.write_text((EXAMPLES / "paper.toml").read_text())
    assert main(["calibrate", str(tmp_path / "run"), "--mission", str(copy), "--out", str(copy)]) == 2
    assert copy.read_text() == (EXAMPLES / "paper.toml").read_text()  # never written over its input
    calibrated = load_mission(out)
    own = calibrated.power_of(4)
    assert calibrated.fleet.entry(4).power is not None and own.hover_w != power_model(mission.drone).hover_w
    assert abs(own.hover_w - HOVER_W) < 3 and own.takeoff_landing_j > 0
    before = generate_plans(mission, 4)[0]
    after = generate_plans(calibrated, 4)[0]
    assert after.route == before.route  # the same draw: only the cost changed
    travel_s = before.distance_m / own.ground_speed_mps
    expected = own.maneuver_w * travel_s + own.hover_w * (before.flight_s - travel_s) + own.takeoff_landing_j
    assert after.energy_j == pytest.approx(expected)
    # The emulator's physics stay the model's (calibrating changes the plans, not the world).
    from swarmsense.mission.swarm.emulated_fleet import emulator_configs, place_fleet

    (calibrated, _a), (mission, _b) = place_fleet(calibrated), place_fleet(mission)
    assert emulator_configs(calibrated, 1.0)[3].power == emulator_configs(mission, 1.0)[3].power


def test_nothing_to_fit_and_bad_arguments_are_one_line_errors(tmp_path):
    mission = load_mission(EXAMPLES / "paper.toml")
    (tmp_path / "run" / "agents").mkdir(parents=True)
    with pytest.raises(CalibrationError, match="no flown trip"):
        calibrate([tmp_path / "run"], mission)
    paper = str(EXAMPLES / "paper.toml")
    assert main(["calibrate", str(tmp_path / "run"), "--mission", paper, "--out", str(tmp_path / "c.toml")]) == 2
    assert main(["calibrate", str(tmp_path), "--mission", paper, "--out", str(tmp_path / "c.toml")]) == 2
    assert main(["calibrate", str(tmp_path / "run"), "--mission", paper, "--out", str(tmp_path / "c.txt")]) == 2
