"""A time factor the machine can keep: an emulated fleet's drone time is one clock that a stalled
process holds (``drivers/clock.py``), so a host that cannot keep the pace slows the mission down
instead of expiring its drones' bounds; the factor achieved is measured and said."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

CLI = [sys.executable, "-m", "swarmsense"]
EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "paper.toml"


def _took_off(agents: Path) -> bool:
    for records in agents.glob("agent-*/records.jsonl"):
        if '"kind": "takeoff"' in records.read_text(encoding="utf-8", errors="replace"):
            return True
    return False


def _emulator_pid(out: Path) -> int | None:
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit():
            try:
                words = (entry / "cmdline").read_bytes().split(b"\0")
            except OSError:
                continue
            if b"emulate" in words and any(str(out).encode() in w for w in words):
                return int(entry.name)
    return None


@pytest.mark.slow
@pytest.mark.heavy
def test_an_emulator_stopped_for_two_seconds_mid_flight_at_x50_fails_no_drone(tmp_path):
    """The emulator gets no CPU for 2 real seconds (SIGSTOP) while drones fly at x50: 100 drone
    seconds on a fixed clock, past every reply wait and the state's 1.5 s. No drone fails; the
    stall shows as time held and a drop of the factor achieved."""
    out = tmp_path / "run"
    mission = tmp_path / "paper10.toml"  # the paper's ten drones, as many in the air as the airspace allows
    mission.write_text(EXAMPLE.read_text() + "\n[execution]\nmax_airborne = 10\n")
    launch = subprocess.Popen(
        [*CLI, "launch", str(mission), "--speed", "50", "--out", str(out), "--no-record"],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and not _took_off(out / "agents"):
            assert launch.poll() is None, launch.stderr.read() if launch.stderr else ""
            time.sleep(0.05)
        time.sleep(1.0)  # airborne, a few cells in
        pid = _emulator_pid(out.resolve())
        assert pid is not None
        stopped = time.monotonic()
        try:
            assert launch.poll() is None, "the mission ended before the stall"
            os.kill(pid, signal.SIGSTOP)
            time.sleep(2.0)
        finally:
            os.kill(pid, signal.SIGCONT)
        stopped = time.monotonic() - stopped
        code = launch.wait(300)
        stderr = launch.stderr.read() if launch.stderr else ""
    finally:
        if launch.poll() is None:
            launch.kill()
        launch.wait(10)
    assert code == 0, stderr
    document = json.loads((out / "results.json").read_text())
    assert document["failed_drones"] == [] and document["final_inefficiency"] <= 0.05
    factor = document["time_factor"]
    assert factor["requested"] == 50.0
    assert factor["held_s"] >= 0.9 * stopped - 0.2  # the stall (less the grace) held time
    # The stall is a drop; the rest kept about the pace (x44.7 median beside a CPU hog in CI).
    assert factor["achieved_min"] < 50.0 * 0.6 and factor["achieved_median"] >= 50.0 * 0.8
