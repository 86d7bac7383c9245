"""Stopping is safe and clean: SIGTERM or a Ctrl-C lands the drones in the air, the run folder is
written, and no process is left running (``conftest.no_process_outlives_its_test`` checks that
for every test).

Real processes: ``swarmsense launch`` of the paper's mission on emulated drones, signalled while
a drone flies; at x20, and once in real time (a Ctrl-C to the terminal's process group).
"""

from __future__ import annotations

import json
import os
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import EXAMPLES, sigterm_once
from worlds import LOOPBACK

from swarmsense.mission.results.records import read_records
from swarmsense.mission.swarm.agent_process import STOPPED
from swarmsense.mission.swarm.stopping import Stop

MOTIONS = ("takeoff", "land", "up", "down", "left", "right", "forward", "back", "go", "cw", "ccw", "stop", "emergency")


def test_only_the_first_stop_acts():
    seen = []
    stop = Stop(on_request=seen.append)
    assert stop.request(signal.SIGINT) and stop.signum == signal.SIGINT
    assert not stop.request(signal.SIGINT) and not stop.request(signal.SIGTERM)
    assert seen == [signal.SIGINT]  # a second Ctrl-C does nothing more (no motors cut)


TERMINAL_JOB = (
    "import os, signal, sys; signal.signal(signal.SIGINT, signal.SIG_DFL); os.execv(sys.argv[1], sys.argv[1:])"
)
"""Exec the command with SIGINT at its default (a test run started in the background of a script
has it ignored, and an ignored SIGINT is inherited: the launcher then rightly keeps ignoring it)."""


def _airborne(out: Path, since: str = "takeoff") -> int | None:
    """The first drone whose agent recorded ``since`` (its takeoff, a cell reached) and no landing yet."""
    for path in sorted((out / "agents").glob("agent-*/records.jsonl")):
        text = path.read_text(encoding="utf-8", errors="replace")
        if f'"kind": "{since}"' in text and '"kind": "landed"' not in text:
            return int(path.parent.name.split("-")[1])
    return None


def _stop_while_flying(
    tmp_path: Path, speed: str, send, ignore_sigint: bool = False
) -> tuple[subprocess.Popen, Path, int, float, float]:
    out = tmp_path / "run"
    command = [sys.executable, "-m", "swarmsense", "launch", str(EXAMPLES / "paper.toml"), "--speed", speed]
    command += ["--out", str(out)]
    if ignore_sigint:  # as a background job of a script starts it (inherited by its children too)
        command = ["bash", "-c", 'trap "" INT; exec "$@"', "bash", *command]
    else:  # as a terminal's shell starts it: SIGINT at its default, even where this test's was ignored
        command = [sys.executable, "-c", TERMINAL_JOB, *command]
    launch = subprocess.Popen(
        command,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        start_new_session=True,  # a terminal's process group of its own
    )
    try:
        deadline = time.monotonic() + 120
        drone = None
        while time.monotonic() < deadline and drone is None:
            assert launch.poll() is None, launch.stderr.read()
            drone = _airborne(out, "cell-reached") if (out / "agents").is_dir() else None
            time.sleep(0.05)
        assert drone is not None, "no drone reached a cell"
        time.sleep(0.2)  # sensing it, or on the way to the next one
        sent = time.monotonic()
        send(launch)
        launch.wait(120)
        ended = time.monotonic() - sent
    finally:
        if launch.poll() is None:
            launch.kill()
            launch.wait(10)
    landed_at = max(
        r["monotonic"]
        for path in (out / "agents").glob("agent-*/records.jsonl")
        for r in read_records(path)
        if r["event"] == "flight-event" and r.get("kind") == "landed"
    )
    return launch, out, drone, landed_at - sent, ended


def _assert_every_drone_down(out: Path, drone: int) -> None:
    log = json.loads((out / "emulator.json").read_text())
    flew = 0
    for host, record in log.items():
        if host == "airspace":
            continue
        motions = [c["command"].split()[0] for c in record["commands"] if c["command"].split()[0] in MOTIONS]
        if "takeoff" not in motions:
            continue
        flew += 1
        assert motions[-1] == "land", (host, motions[-5:])  # no motion after the landing, nothing left in the air
        assert not record["flying"], host
    assert flew >= 1
    records = read_records(out / "agents" / f"agent-{drone}" / "records.jsonl")
    landed = [r for r in records if r["event"] == "flight-event" and r.get("kind") == "landed"]
    assert landed and landed[-1]["reason"] == STOPPED
    assert records[-1]["event"] == "stopped" or any(r["event"] == "stopped" for r in records)


@pytest.mark.slow
def test_sigterm_to_launch_lands_the_drone_in_the_air_and_writes_the_run(tmp_path):
    # Started with SIGINT ignored, as a script's background job: SIGTERM does it all the same.
    launch, out, drone, landed_s, ended_s = _stop_while_flying(
        tmp_path, "20", lambda p: p.send_signal(signal.SIGTERM), ignore_sigint=True
    )
    stderr = launch.stderr.read()
    assert launch.returncode == 143, stderr
    assert "stopped by SIGTERM: every agent landed its drones and ended" in " ".join(stderr.split())
    _assert_every_drone_down(out, drone)
    document = json.loads((out / "results.json").read_text())
    assert document["stopped"] == {"signal": "SIGTERM", "killed": []}
    assert (out / "report" / "index.html").is_file()
    print(f"SIGTERM at x20: the last drone down after {landed_s:.2f} s, the launcher ended after {ended_s:.2f} s")


@pytest.mark.slow
@pytest.mark.light  # (real time)
def test_ctrl_c_in_a_terminal_lands_the_drone_in_real_time(tmp_path):
    # A terminal's Ctrl-C goes to its whole foreground process group; the agents have sessions of
    # their own, so the launcher alone gets it, and stops them in order.
    launch, out, drone, landed_s, ended_s = _stop_while_flying(tmp_path, "1", lambda p: os.killpg(p.pid, signal.SIGINT))
    stderr = launch.stderr.read()
    assert launch.returncode == 130, stderr
    _assert_every_drone_down(out, drone)
    assert json.loads((out / "results.json").read_text())["stopped"]["signal"] == "SIGINT"
    print(f"Ctrl-C at x1: the last drone down after {landed_s:.2f} s, the launcher ended after {ended_s:.2f} s")


@pytest.mark.slow
def test_an_agent_started_by_launch_ends_when_the_launcher_is_killed(tmp_path):
    """However the launcher ends (here SIGKILL, no chance to stop anything), its agents get SIGTERM."""
    out = tmp_path / "run"
    command = [sys.executable, "-m", "swarmsense", "launch", str(EXAMPLES / "paper.toml"), "--speed", "20"]
    launch = subprocess.Popen(
        [*command, "--out", str(out)],
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
    )
    try:
        deadline = time.monotonic() + 120
        while time.monotonic() < deadline and (_airborne(out) if (out / "agents").is_dir() else None) is None:
            assert launch.poll() is None
            time.sleep(0.05)
        drone = _airborne(out)
        assert drone is not None
        launch.kill()
        launch.wait(10)
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            records = read_records(out / "agents" / f"agent-{drone}" / "records.jsonl")
            if any(r["event"] == "stopped" for r in records):
                break
            time.sleep(0.1)
        landed = [r for r in records if r["event"] == "flight-event" and r.get("kind") == "landed"]
        assert landed and landed[-1]["reason"] == STOPPED  # its agent landed it, told by the kernel
    finally:
        if launch.poll() is None:
            launch.kill()
            launch.wait(10)


@pytest.mark.slow
def test_sigterm_while_launch_writes_its_report_finishes_the_report_and_exits_143(tmp_path):
    """After the mission the launcher prints its tables and writes the report (seconds of figures):
    a SIGTERM then killed it half-way (exit -15, found by the chaos campaign). Now it is recorded,
    the report is written whole, and the exit says the stop (143)."""
    mission = tmp_path / "late.toml"  # (a mission id of its own: no other test's agents to meet)
    mission.write_text((EXAMPLES / "paper.toml").read_text().replace('id = "paper"', 'id = "late-stop"'))
    out = tmp_path / "run"
    launch = subprocess.Popen(
        [sys.executable, "-m", "swarmsense", "launch", str(mission), "--plan-only", "--out", str(out)],
        stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        for _ in range(1200):  # bounded (120 s): results.json is written as the mission ends
            if (out / "results.json").is_file() or launch.poll() is not None:
                break
            time.sleep(0.1)
        assert launch.poll() is None, "the launch ended before its report"
        launch.send_signal(signal.SIGTERM)
        _, stderr = launch.communicate(timeout=120)
    finally:
        if launch.poll() is None:
            launch.kill()
            launch.wait()
    assert launch.returncode == 143, stderr
    assert "SIGTERM after the mission: its run folder and report are written" in " ".join(stderr.split())
    page = (out / "report" / "index.html").read_text(encoding="utf-8")
    assert page.rstrip().endswith("</html>")


# An agent that gets its SIGTERM while it loads the mission file: before its loop, and before
# any record (the signal comes from inside, so the moment is the same in every run).
SIGTERM_WHILE_LOADING = """
import os, signal, sys
from swarmsense.mission.model import mission_file
real = mission_file.load_mission
def load(*args, **kwargs):
    os.kill(os.getpid(), signal.SIGTERM)
    return real(*args, **kwargs)
mission_file.load_mission = load
from swarmsense.mission.cli import main
sys.exit(main(sys.argv[1:]))
"""


@pytest.mark.slow
def test_an_agent_stopped_while_it_starts_exits_with_the_stops_code(tmp_path):
    """Its default action killed the process (exit -15) before the agent's own handling began."""
    command = [sys.executable, "-c", SIGTERM_WHILE_LOADING, "agent", str(EXAMPLES / "paper.toml"), "--drone", "1",
               "--plan-only", "--out", str(tmp_path / "out")]  # fmt: skip
    done = subprocess.run(command, capture_output=True, text=True, timeout=60)
    assert done.returncode == 143 and "Traceback" not in done.stderr, done.stderr[-2000:]
    assert not (tmp_path / "out" / "agent-1" / "records.jsonl").exists()  # stopped before any record


def test_main_gives_back_the_sigterm_handler_it_found():
    from swarmsense.mission.cli import main

    before = signal.getsignal(signal.SIGTERM)
    assert main(["plan", "no-such-mission.toml"]) == 2
    assert signal.getsignal(signal.SIGTERM) is before


def _agent_stopped_after(tmp_path: Path, event: str, *flags: str) -> tuple[int, list[dict]]:
    """Agent 1 of a mission of its own, SIGTERM once its records show ``event``: (exit, records)."""
    mission = tmp_path / "early.toml"  # (a mission id of its own: no other test's agents to meet)
    mission.write_text((EXAMPLES / "paper.toml").read_text().replace('id = "paper"', 'id = "early-stop"'))
    records_file = tmp_path / "out" / "agent-1" / "records.jsonl"
    command = [sys.executable, "-m", "swarmsense", "agent", str(mission), "--drone", "1", "--plan-only", *flags]
    code, _ = sigterm_once([*command, "--out", str(tmp_path / "out")], records_file,
                           lambda rows: any(r["event"] == event for r in rows))  # fmt: skip
    return code, read_records(records_file)


@pytest.mark.slow
def test_an_agent_stopped_while_it_waits_for_its_peers_ends_its_records_with_the_stop(tmp_path):
    # (The chaos campaign found agents stopped early whose outcome said 0 while they exited 143.)
    code, records = _agent_stopped_after(tmp_path, "mesh-open")
    assert code == 143
    assert records[-1]["event"] == "outcome" and records[-1]["code"] == 143, records[-1]


@pytest.mark.slow
def test_an_agent_stopped_while_its_mesh_opens_ends_its_records_with_the_stop(tmp_path):
    # A listener that takes the connection and never speaks Zenoh: the session's open waits.
    with socket.socket() as silent:
        silent.bind((LOOPBACK, 0))
        silent.listen()
        port = silent.getsockname()[1]
        code, records = _agent_stopped_after(
            tmp_path, "planned", "--mode", "client", "--connect", f"tcp/{LOOPBACK}:{port}"
        )
    assert code == 143
    assert [r["event"] for r in records][-2:] == ["failed", "outcome"] and records[-1]["code"] == 143, records[-2:]


@pytest.mark.slow
def test_an_agent_whose_mesh_cannot_open_ends_its_records_with_the_outcome(tmp_path):
    with socket.socket() as closed:  # a port nobody listens on
        closed.bind((LOOPBACK, 0))
        port = closed.getsockname()[1]
    mission = tmp_path / "alone.toml"
    mission.write_text((EXAMPLES / "paper.toml").read_text())
    done = subprocess.run([sys.executable, "-m", "swarmsense", "agent", str(mission), "--drone", "1", "--plan-only",
                           "--mode", "client", "--connect", f"tcp/{LOOPBACK}:{port}", "--out", str(tmp_path / "out")],
                          capture_output=True, text=True, timeout=60)  # fmt: skip
    assert done.returncode == 3, done.stderr
    records = read_records(tmp_path / "out" / "agent-1" / "records.jsonl")
    assert records[-1]["event"] == "outcome" and records[-1]["code"] == 3
