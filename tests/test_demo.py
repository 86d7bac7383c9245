"""``swarmsense demo``: the paper's mission end to end on 10 emulated Tellos, coordinated and greedy."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest


@pytest.fixture(scope="module")
def demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    done = subprocess.run(
        [sys.executable, "-m", "mission.cli", "demo", "--out", str(out)], capture_output=True, text=True, timeout=600
    )
    assert done.returncode == 0, done.stderr[-2000:]
    return out, done.stdout


def _results(out, case: str) -> dict:
    return json.loads((out / case / "results.json").read_text())


def test_coordinated_meets_the_requirements_and_greedy_saves_energy_but_misses_them(demo):
    out, stdout = demo
    coordinated, greedy = _results(out, "coordinated"), _results(out, "greedy")
    assert coordinated["rss"] <= 0.02 and coordinated["inefficiency"] <= 0.06
    assert greedy["rss"] >= 0.15
    assert greedy["energy_planned_j"] < coordinated["energy_planned_j"]
    assert "coordinated vs greedy" in stdout and "battery %" in stdout


@pytest.mark.parametrize("case", ["coordinated", "greedy"])
def test_every_drone_flew_its_plan_and_measured_energy_is_within_20_percent(demo, case):
    out, _ = demo
    document = _results(out, case)
    assert document["failed_drones"] == []
    for drone in document["drones"]:
        assert drone["flight"] == "landed"
        assert drone["battery_start"] > drone["battery_end"]
        assert abs(drone["energy_measured_j"] / drone["energy_planned_j"] - 1) <= 0.20, drone["id"]
        assert [v["cell"] for v in drone["visits"]] == drone["cells"]
    assert document["energy_measured_j"] == pytest.approx(sum(d["energy_measured_j"] for d in document["drones"]))
    # The seconds sensed per cell, summed over the drones' records, are what the plans said.
    assert np.allclose(document["sensed_s"], document["planned_s"], rtol=0.05, atol=0.5)
