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
    # without them (the flight's come once the mesh is open; it prints plain lines).
    flight = ("swarmsense.mission.flight.executor", "swarmsense.mission.swarm.flying_phase",
              "swarmsense.mission.swarm.monitor", "rich")  # fmt: skip
    assert _heavy_after("swarmsense.mission.cli, swarmsense.mission.swarm.agent_process", flight) == []
