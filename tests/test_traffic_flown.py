"""A living map flown: the traffic example at x50 over the mesh, coordinated against greedy by
what each saw; and a SUMO trajectory file flown in real time (``--speed 1``), counted."""

from __future__ import annotations

import csv
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import EXAMPLES, cpu_share

from swarmsense.mission.cli import main
from swarmsense.mission.results.opendata import TRAFFIC_COLUMNS

pytestmark = [pytest.mark.xdist_group("traffic-flown"), pytest.mark.slow]


@pytest.fixture(scope="session")  # (once a worker: its tests are grouped on one)
def traffic_demo(tmp_path_factory):
    out = tmp_path_factory.mktemp("traffic-demo")
    with cpu_share():  # (a module's fixture runs before a test's slot is taken)
        command = [sys.executable, "-m", "swarmsense", "demo", "--mission", str(EXAMPLES / "traffic.toml")]
        done = subprocess.run(
            [*command, "--out", str(out)],
            capture_output=True, text=True, timeout=900, env={**os.environ, "COLUMNS": "200"},  # (a line per row)
        )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    return out, " ".join(done.stdout.split())


def _detection(run: Path) -> dict:
    return json.loads((run / "results.json").read_text())["detection"]


def test_the_traffic_example_flown_coordinated_counts_at_least_90_percent_right_and_every_visit_says(traffic_demo):
    out, _ = traffic_demo
    found = _detection(out / "coordinated")
    assert found["accuracy"] >= 0.9, {k: found[k] for k in ("accuracy", "misses", "false_counts", "without_count")}
    for visit in found["per_visit"]:  # a count, or why there is none
        assert visit["counted"] is not None or visit["missing"], visit
    assert found["compared_visits"] == found["counted_visits"] >= 0.9 * found["visits"]
    with (out / "coordinated" / "data" / "visits.csv").open() as handle:
        rows = list(csv.DictReader(handle))
    assert set(TRAFFIC_COLUMNS) <= set(rows[0]) and len(rows) == found["visits"]
    assert sum(int(r["vehicles"]) for r in rows if r["vehicles"]) == found["vehicles_counted"]
    assert (out / "coordinated" / "traffic.png").stat().st_size > 10_000  # (the map with its vehicles)


def test_coordinated_and_greedy_are_compared_by_what_they_saw(traffic_demo):
    out, stdout = traffic_demo
    coordinated, greedy = _detection(out / "coordinated"), _detection(out / "greedy")
    assert greedy["accuracy"] >= 0.8 and greedy["vehicles_counted"] > 0
    assert (
        "counting accuracy" in stdout
        and f"{coordinated['vehicles_counted']} ({coordinated['vehicles_true']})" in stdout
    )
    page = (out / "report" / "index.html").read_text()
    assert "counting accuracy" in page and "traffic: coordinated vs greedy" in page
    cells = (out / "coordinated" / "report" / "index.html").read_text()
    assert "vehicles counted per cell" in cells


def _fcd(path: Path) -> None:
    """A SUMO FCD export: vehicles driving east at 4 m/s along four streets of a 168 x 118 m network
    (one every 8 s on each), 1 s steps; two parked at its corners make its extent the map's."""
    lines = ['<?xml version="1.0" encoding="UTF-8"?>', "<fcd-export>"]
    for t in range(0, 400):
        lines.append(f'    <timestep time="{t:.2f}">')
        for k in range(24):
            lane, start = k % 4, (k // 4) * 8
            x = (t - start) * 4.0
            if 0 <= x <= 168:
                lines.append(
                    f'        <vehicle id="v{k}" x="{x:.2f}" y="{8 + 29.5 * lane:.2f}" angle="90.00" speed="2"/>'
                )
        lines.append("    </timestep>")
    lines += ["    <timestep time='400.00'>", '        <vehicle id="edge" x="0.00" y="0.00"/>', "    </timestep>",
              "    <timestep time='401.00'>", '        <vehicle id="edge" x="168.00" y="118.00"/>', "    </timestep>",
              "</fcd-export>"]  # fmt: skip
    path.write_text("\n".join(lines) + "\n")


def _handmade(path: Path) -> None:
    """A trajectory file in the documented format, two rows a car: cars on the paper map's street at
    x = 70.4 cm (it crosses cells 1 and 5), up its right lane and down the other, 4 cm/s, one every
    8 s each way for 400 s (on the map's own street: a car over a building of its own grey is one
    no background subtraction sees)."""
    rows = ["vehicle,t_s,x_cm,y_cm"]
    for k, t in enumerate(range(0, 400, 8)):
        rows += [f"up{k},{t},71.3,-10", f"up{k},{t + 20},71.3,70"]
        rows += [f"down{k},{t + 4},69.5,70", f"down{k},{t + 24},69.5,-10"]
    path.write_text("\n".join(rows) + "\n")


MISSION = """\
[mission]
id = "trajectories"
[map]
width_cm = 168
height_cm = 118
rows = 4
cols = 4
traffic = "vehicles.csv"
requirements = [0, 4, 0, 0, 0, 4, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0]
[plans]
count = 2
min_cells = 2
max_cells = 2
hover_seconds = 4
[fleet]
driver = "emulator"
drones = [{ id = 1 }]
"""


@pytest.mark.parametrize(("source", "speed"), [("sumo", 1.0), ("handmade", 50.0)])
def test_a_trajectory_file_flies_and_its_counts_meet_the_truth(tmp_path, source, speed):
    """A SUMO FCD file converted by ``traffic fcd``, flown in real time (acceleration hides timing
    bugs: the truth is looked up by the drone instant of each frame), and a file written by hand."""
    mission = tmp_path / "m.toml"
    mission.write_text(MISSION)
    if source == "sumo":
        _fcd(tmp_path / "fcd.xml")
        assert main(["traffic", "fcd", str(tmp_path / "fcd.xml"), "--mission", str(mission), "--out",
                     str(tmp_path / "vehicles.csv")]) == 0  # fmt: skip
    else:
        _handmade(tmp_path / "vehicles.csv")
    out = tmp_path / "run"
    done = subprocess.run(
        [sys.executable, "-m", "swarmsense", "launch", str(mission), "--speed", f"{speed:g}", "--out", str(out),
         "--no-record"], capture_output=True, text=True, timeout=300,
    )  # fmt: skip
    assert done.returncode == 0, done.stderr[-2000:]
    found = _detection(out)
    assert found["visits"] >= 2 and found["counted_visits"] == found["visits"], found
    assert found["vehicles_true"] >= 2 and found["accuracy"] >= 0.75, found
    assert (out / "traffic.csv").read_bytes() == (tmp_path / "vehicles.csv").read_bytes()
