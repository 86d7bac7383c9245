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

HEAVY = ("matplotlib", "aiohttp", "mcap", "cryptography", "hypothesis", "av", "PIL")


def _heavy_after(module: str) -> list[str]:
    code = f"import json, sys; import {module}; print(json.dumps([m for m in {HEAVY!r} if m in sys.modules]))"
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60, check=True)
    return json.loads(done.stdout)


@pytest.mark.parametrize(
    "module",
    ["swarmsense.mission.cli", "swarmsense.mission.model.mission_file", "swarmsense.agents.run"],
)
def test_the_command_line_and_the_pure_model_import_nothing_heavy(module):
    assert _heavy_after(module) == []


def test_an_agent_process_imports_no_plotting_web_recording_or_certificates():
    # djitellopy imports PyAV itself (its video reader), so a process that drives a Tello has it.
    assert set(_heavy_after("swarmsense.mission.swarm.agent_process")) <= {"av", "PIL"}
