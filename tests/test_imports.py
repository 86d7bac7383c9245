"""Each process imports what its work needs: an agent process runs on every drone's edge device,
so a plotting library or a web server it never uses is paid once per drone.

A fresh interpreter each (the test process has imported everything already).
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

pytestmark = pytest.mark.slow  # a fresh interpreter per module

HEAVY = ("matplotlib", "aiohttp", "mcap", "cryptography", "hypothesis", "av", "PIL", "djitellopy")


def _heavy_after(module: str, more: tuple[str, ...] = ()) -> list[str]:
    """The heavy modules a fresh interpreter holds after importing ``module``."""
    heavy = HEAVY + more
    code = f"import json, sys; import {module}; print(json.dumps([m for m in {heavy!r} if m in sys.modules]))"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    return json.loads(done.stdout)


def test_the_command_line_imports_only_argparse_until_a_command_runs():
    # `swarmsense --help` and a mistyped command pay for no numerics, validation, mesh or rich either.
    assert _heavy_after("swarmsense.mission.cli", ("numpy", "pydantic", "zenoh", "rich")) == []


@pytest.mark.parametrize("module", ["swarmsense.mission.model.mission_file", "swarmsense.agents.run"])
def test_the_pure_model_and_epos_import_nothing_heavy(module):
    assert _heavy_after(module) == []


def test_an_agent_process_imports_no_plotting_web_recording_or_drivers_until_it_flies():
    # djitellopy (and PyAV, which it imports for its video reader) come with the first drone
    # connected: planning, and a plan-only agent, go without.
    assert _heavy_after("swarmsense.mission.swarm.agent_process") == []


def test_an_agent_process_joins_the_mesh_without_the_flights_modules_or_rich():
    # The flight's modules are a sixth of an agent's imports, rich a tenth: it joins the mesh
    # without them (the flight's come once the mesh is open; it prints plain lines), and without
    # COHDA's unless it runs COHDA.
    flight = ("swarmsense.mission.flight.executor", "swarmsense.mission.swarm.flying_phase",
              "swarmsense.mission.swarm.monitor", "rich", "swarmsense.agents.cohda_bus")  # fmt: skip
    assert _heavy_after("swarmsense.mission.cli, swarmsense.mission.swarm.agent_process", flight) == []


def test_a_drone_that_localises_pays_for_no_opencv(tmp_path):
    # OpenCV was 71 MB of a flying agent for three functions (now numpy: ``flight.image_match``);
    # djitellopy (its driver, here) must not bring it back either.
    from meshkit import write_mission

    mission = write_mission(tmp_path, drones=1, driver="emulator")
    code = f"""
import json, sys
import swarmsense.drivers.tello
from swarmsense.drivers.downward import render_downward
from swarmsense.mission.flight.localise import register
from swarmsense.mission.model.mission_file import load_mission
from swarmsense.mission.model.sensing_image import camera_scene
scene = camera_scene(load_mission({str(mission)!r}))
fix = register(render_downward(scene, 90.0, 60.0, 40.0, 0.0), scene, (84.0, 63.0), 0.0, 40.0)
print(json.dumps([fix.registered, round(fix.x_cm, 1), round(fix.y_cm, 1), "cv2" in sys.modules]))
"""
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    assert json.loads(done.stdout) == [True, 90.0, 60.0, False]
