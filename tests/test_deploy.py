"""The edge-to-cloud deployment across three hosts (network namespaces), secured: the shipped
``deploy/netns-demo.sh`` end to end, with the link between one site and the cloud cut and
restored mid-mission. Its own checks (``deploy/netns_check.py``) decide; here we also read
what it measured."""

from __future__ import annotations

import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import ROOT

pytestmark = [
    pytest.mark.slow,  # network namespaces and processes
    pytest.mark.xdist_group("machine"),  # (the demo's namespaces and subnets are fixed)
    pytest.mark.heavy,  # (seven drones, three routers)
    pytest.mark.skipif(
        os.geteuid() != 0 or shutil.which("ip") is None, reason="network namespaces need root and iproute2"
    ),
]


def _demo_processes(work) -> set[int]:
    """PIDs of processes that belong to a netns demo (its mission file or its work folder in their command)."""
    found = set()
    for proc in Path("/proc").iterdir():
        if proc.name.isdigit():
            try:
                command = (proc / "cmdline").read_bytes().replace(b"\0", b" ").decode(errors="replace")
            except OSError:
                continue
            if "netns-mission.toml" in command or str(work) in command:
                found.add(int(proc.name))
    return found


def test_the_netns_demo_flies_across_three_secured_hosts_through_a_cut_and_a_restore(tmp_path):
    work = tmp_path / "netns"
    before = _demo_processes(work)
    done = subprocess.run(
        ["bash", str(ROOT / "deploy" / "netns-demo.sh"), str(work)],
        capture_output=True, text=True, timeout=420, env={**os.environ, "PYTHON": sys.executable},
    )  # fmt: skip
    assert done.returncode == 0, done.stdout[-4000:] + done.stderr[-2000:]
    assert "PASS" in done.stdout and "FAIL" not in done.stdout
    figures = json.loads((work / "netns-results.json").read_text())
    assert figures["epos_seconds_three_hosts"] > 0 and figures["epos_seconds_one_host"] > 0
    assert figures["cloud_samples_site_a_after_restore"] > 0 and figures["cloud_samples_site_b_during_cut"] > 0
    assert 0 < figures["site_a_telemetry_back_after_restore_s"] < 30
    assert figures["cloud_frames_site_a"] > 0 and figures["cloud_frames_site_b"] > 0  # pictures from both sites
    # and from each edge device's drone, at the Tello's own 192.168.10.1 inside its device only
    assert set(figures["cloud_frames_edge"]) == {"6", "7"} and all(figures["cloud_frames_edge"].values())
    assert 1_000 < figures["cloud_frame_bytes_mean"] < 20_000
    # Torn down: no namespace of the run is left.
    assert not [ns for ns in subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout.split()
                if ns.startswith("ss") and ns.endswith(("cloud", "a", "b", "e6", "e7"))]  # fmt: skip
    # And nothing it started is left running, in any namespace.
    assert not _demo_processes(work) - before


def test_the_netns_demo_killed_midway_leaves_nothing_running(tmp_path):
    """SIGTERM to the script while the drones fly: it ends every process in its namespaces (the
    agents land their drones), deletes the namespaces, and leaves nothing running."""
    import signal
    import time

    work = tmp_path / "netns"
    before = _demo_processes(work)
    script = subprocess.Popen(
        ["bash", str(ROOT / "deploy" / "netns-demo.sh"), str(work)],
        stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True, env={**os.environ, "PYTHON": sys.executable},
    )  # fmt: skip
    try:
        deadline = time.monotonic() + 180
        while time.monotonic() < deadline and not list(work.glob("agents/agent-*/records.jsonl")):
            assert script.poll() is None, script.stdout.read()
            time.sleep(0.1)
        while time.monotonic() < deadline:
            if any(
                '"kind": "takeoff"' in p.read_text(errors="replace") for p in work.glob("agents/agent-*/records.jsonl")
            ):
                break
            time.sleep(0.1)
        script.send_signal(signal.SIGTERM)
        script.wait(60)
        output = script.stdout.read()
    finally:
        if script.poll() is None:
            script.kill()
            script.wait(10)
    assert "torn down" in output, output[-3000:]
    assert not [ns for ns in subprocess.run(["ip", "netns", "list"], capture_output=True, text=True).stdout.split()
                if ns.startswith("ss") and ns.endswith(("cloud", "a", "b", "e6", "e7"))]  # fmt: skip
    assert not _demo_processes(work) - before
