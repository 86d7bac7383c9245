"""The package installs like a real one: a wheel built from this tree, installed into a fresh
virtual environment, runs the main job from an empty folder, and puts ``swarmsense`` and
nothing else at the top of site-packages."""

from __future__ import annotations

import json
import shutil
import subprocess
import sys
import venv
import zipfile
from pathlib import Path

import pytest
from conftest import ROOT, cpu_share

pytestmark = [pytest.mark.xdist_group("install"), pytest.mark.slow]

SKIP = shutil.ignore_patterns(
    ".venv", ".git", "build", "dist", "*.egg-info", "__pycache__", ".*_cache", ".hypothesis", "runs"
)


def _run(command: list[str], cwd: Path, timeout: float = 600) -> subprocess.CompletedProcess:
    done = subprocess.run(command, cwd=cwd, capture_output=True, text=True, timeout=timeout)
    assert done.returncode == 0, f"{command}: {done.stdout[-2000:]}\n{done.stderr[-3000:]}"
    return done


@pytest.fixture(scope="session")  # (once a worker: its tests are grouped on one)
def installed(tmp_path_factory) -> tuple[Path, Path]:
    """(the wheel, the fresh environment's python) for this tree."""
    work = tmp_path_factory.mktemp("install")
    with cpu_share():  # (pip builds and installs: a module's fixture runs before a test's slot is taken)
        return _build_and_install(work)


def _build_and_install(work: Path) -> tuple[Path, Path]:
    source = work / "source"
    shutil.copytree(ROOT, source, ignore=SKIP)  # build from a copy: nothing written into the checkout
    wheels = work / "wheels"
    _run([sys.executable, "-m", "pip", "wheel", "--quiet", "--no-deps", "-w", str(wheels), str(source)], work)
    (wheel,) = wheels.glob("swarmsense-*.whl")
    env = work / "env"
    venv.EnvBuilder(with_pip=True).create(env)
    python = env / "bin" / "python"
    _run([str(python), "-m", "pip", "install", "--quiet", str(wheel)], work)
    return wheel, python


def test_the_wheel_holds_swarmsense_and_nothing_else_at_the_top(installed):
    wheel, python = installed
    names = zipfile.ZipFile(wheel).namelist()
    tops = {name.split("/", 1)[0] for name in names}
    assert {t for t in tops if not t.endswith(".dist-info")} == {"swarmsense"}, tops
    assert "swarmsense/examples/paper.toml" in names and "swarmsense/agents/agent.py" in names
    assert "swarmsense/mission/live/web_page.html" in names  # the web view's page ships with it
    # In the environment: the distribution's files are all under swarmsense/ (and its metadata).
    listing = "import importlib.metadata as m, json; print(json.dumps([str(f) for f in m.files('swarmsense')]))"
    files = subprocess.run(
        [str(python), "-c", listing], capture_output=True, text=True, check=True, cwd=wheel.parent
    ).stdout
    installed_tops = {f.split("/", 1)[0] for f in json.loads(files) if not f.startswith("..")}
    assert {t for t in installed_tops if not t.endswith(".dist-info")} == {"swarmsense"}, installed_tops


def test_from_the_wheel_the_demo_plans_in_an_empty_folder(installed, tmp_path):
    _, python = installed
    swarmsense = python.parent / "swarmsense"
    _run([str(swarmsense), "demo", "--plan-only", "--out", "D"], tmp_path)
    document = json.loads((tmp_path / "D" / "coordinated" / "results.json").read_text())
    assert len(document["drones"]) == 10 and document["rss"] < 0.05
    assert _run([str(python), "-m", "swarmsense", "--help"], tmp_path).stdout.startswith("usage: swarmsense")


def test_from_the_wheel_init_writes_a_mission_that_plan_accepts(installed, tmp_path):
    _, python = installed
    swarmsense = str(python.parent / "swarmsense")
    _run([swarmsense, "init", "m.toml"], tmp_path)
    text = (tmp_path / "m.toml").read_text()
    assert "# [execution]" in text and "# [fleet.emulator]" in text  # every table documented, the optional ones too
    refused = subprocess.run([swarmsense, "init", "m.toml"], cwd=tmp_path, capture_output=True, text=True)
    assert refused.returncode == 2 and "--force" in refused.stderr
    _run([swarmsense, "init", "m.toml", "--force"], tmp_path)
    done = _run([swarmsense, "plan", "m.toml", "--json"], tmp_path)
    figures, _ = json.JSONDecoder().raw_decode(done.stdout)  # the JSON, then the "wrote ..." line
    assert figures["rss"] < 0.05 and (tmp_path / "runs" / "paper-plan-seed1" / "results.json").is_file()
