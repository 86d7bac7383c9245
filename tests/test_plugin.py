"""``examples/plugin``: a package of its own that adds a choice method through the
``swarmsense.methods`` entry point, installed (into a folder of this test's, on ``PYTHONPATH``:
the project's environment stays as it was), listed, and used by ``plan`` and ``launch``, flown too."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys

import pytest
from conftest import EXAMPLES, ROOT

from swarmsense.mission.model.collective_plan import plan_mission
from swarmsense.mission.model.metrics import inefficiency
from swarmsense.mission.model.mission_file import load_mission

CLI = [sys.executable, "-m", "swarmsense"]


@pytest.mark.slow
@pytest.mark.heavy
def test_the_example_plugin_installed_from_its_folder_is_listed_and_planned_and_launched_with(tmp_path):
    source = tmp_path / "plugin"
    shutil.copytree(ROOT / "examples" / "plugin", source)  # (its build leaves files beside its sources)
    site = tmp_path / "site"
    install = [sys.executable, "-m", "pip", "install", "--quiet", "--no-deps", "--no-build-isolation",
               "--target", str(site), str(source)]  # fmt: skip
    done = subprocess.run(install, capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    env = {**os.environ, "PYTHONPATH": str(site)}

    def swarmsense(*words: str) -> subprocess.CompletedProcess:
        return subprocess.run([*CLI, *words], capture_output=True, text=True, timeout=300, env=env)

    listed = swarmsense("methods")
    assert listed.returncode == 0 and any(line.startswith("fair ") for line in listed.stdout.splitlines())
    without = subprocess.run([*CLI, "methods"], capture_output=True, text=True, timeout=60)
    assert "fair" not in without.stdout  # (the project's environment has no such method)
    paper = EXAMPLES / "paper.toml"
    planned, launched = tmp_path / "planned", tmp_path / "launched"
    assert swarmsense("plan", str(paper), "--method", "fair", "--out", str(planned)).returncode == 0
    done = swarmsense("launch", str(paper), "--plan-only", "--method", "fair", "--out", str(launched))
    assert done.returncode == 0, done.stderr
    a, b = (json.loads((folder / "results.json").read_text()) for folder in (planned, launched))
    assert a["choice"]["method"] == b["choice"]["method"] == "fair" and a["alpha"] == b["alpha"] == 0.2
    for csv in sorted((planned / "epos").iterdir()):  # the agents over the mesh ran it bit for bit
        assert (launched / "epos" / csv.name).read_bytes() == csv.read_bytes(), csv.name
    reference = plan_mission(load_mission(paper))
    assert inefficiency(reference.planned, reference.required) != a["inefficiency"]  # (alpha changed the choice)
    assert any(line.startswith("short-tours ") and "(plan generator)" in line for line in listed.stdout.splitlines())
    short = tmp_path / "short.toml"  # the plug-in's generator, chosen by the mission file
    short.write_text(paper.read_text(encoding="utf-8").replace("[plans]", '[plans]\ngenerator = "short-tours"', 1))
    planned, launched = tmp_path / "short-planned", tmp_path / "short-launched"
    assert swarmsense("plan", str(short), "--out", str(planned)).returncode == 0
    done = swarmsense("launch", str(short), "--plan-only", "--out", str(launched))
    assert done.returncode == 0, done.stderr
    for drone in range(1, 11):  # every agent drew its plans with it
        plans = json.loads((launched / "agents" / f"agent-{drone}" / "plans.json").read_text())
        assert {len(p["route"]) for p in plans} == {5}, drone
    chosen = "epos/selected-plans.csv"
    assert (planned / chosen).read_bytes() == (launched / chosen).read_bytes()
    assert {len(d["cells"]) for d in json.loads((planned / "results.json").read_text())["drones"]} == {5}
    # Flown with it: two emulated drones at x50, the plug-in's method choosing over the mesh.
    small, flown = tmp_path / "small.toml", tmp_path / "flown"
    assert swarmsense("init", str(small), "--drones", "2").returncode == 0
    done = swarmsense("launch", str(small), "--method", "fair", "--speed", "50", "--out", str(flown))
    assert done.returncode == 0, done.stderr[-2000:]
    document = json.loads((flown / "results.json").read_text())
    assert document["choice"]["method"] == "fair" and [d["flight"] for d in document["drones"]] == ["landed"] * 2
