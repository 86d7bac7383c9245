"""Keep the mission going: agents lost while planning or flying, failed drones, a battery at
its reserve and an operator's new requirements are re-planned around, and the mission finishes.

The paper's mission (10 emulated drones, x100); for faults while planning with 300 EPOS
iterations, so that planning lasts long enough to hit an agent in the middle of it.
"""

from __future__ import annotations

import json
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import EXAMPLES, sigterm_once

from swarmsense.mission.results.records import read_records
from swarmsense.transport.config import DEFAULT_LEASE_MS

pytestmark = [pytest.mark.slow, pytest.mark.heavy]  # whole launches of ten drones

SPEED = "100"  # planning and failure detection run in real time; only the trips are accelerated


@pytest.fixture
def paper_300(tmp_path: Path) -> Path:
    text = (EXAMPLES / "paper.toml").read_text().replace("iterations = 40", "iterations = 300")
    path = tmp_path / "paper300.toml"
    path.write_text(text)
    return path


def _launch(
    mission: Path, out: Path, *inject: str, method: str = "epos", per_process: int = 1
) -> subprocess.CompletedProcess:
    """A launch with ``inject``ed faults; ``per_process``: agents per process (a fault of a drone, not of an
    agent's process, is the same fault in a process of several agents: 2 cost the machine less CPU)."""
    command = [sys.executable, "-m", "swarmsense", "launch", str(mission), "--speed", SPEED, "--out", str(out),
               "--method", method, "--agents-per-process", str(per_process)]  # fmt: skip
    for fault in inject:
        command += ["--inject", fault]
    return subprocess.run(command, capture_output=True, text=True, timeout=300)


def _check_survivors_finished(out: Path, victim: int) -> dict:
    document = json.loads((out / "results.json").read_text())
    assert document["lost_agents"] == [victim]
    first, second = document["rounds"]
    assert not first["completed"] and first["members"] == list(range(1, 11))
    assert second["completed"] and second["members"] == [d for d in range(1, 11) if d != victim]
    assert f"member {victim} left" in second["reason"]
    assert document["failed_drones"] == []
    assert all(d["flight"] == "landed" for d in document["drones"]) and len(document["drones"]) == 9
    assert document["final_inefficiency"] <= 0.10
    # The victim's records are intact up to the fault: every line parses, the last one included.
    lines = (out / "agents" / f"agent-{victim}" / "records.jsonl").read_text().splitlines()
    assert len(read_records(out / "agents" / f"agent-{victim}" / "records.jsonl")) == len(lines) > 3
    assert (out / "report" / "index.html").is_file() and (out / "data" / "visits.csv").is_file()
    return document


def test_an_agent_killed_while_planning_is_re_planned_around_and_the_survivors_finish(paper_300, tmp_path):
    done = _launch(paper_300, tmp_path / "run", "kill-agent:4:planning")
    assert done.returncode == 0, done.stderr[-2000:]
    _check_survivors_finished(tmp_path / "run", victim=4)


def test_an_agent_frozen_while_planning_is_detected_within_5_s_and_re_planned_around(paper_300, tmp_path):
    """Frozen (SIGSTOP): its links close after the 2 s lease, then the 2 s departure confirmation."""
    out = tmp_path / "run"
    done = _launch(paper_300, out, "freeze-agent:7:planning")
    assert done.returncode == 0, done.stderr[-2000:]
    _check_survivors_finished(out, victim=7)
    frozen_at = read_records(out / "logs" / "injections.jsonl")[0]["time"]
    noticed = [
        r["time"]
        for r in read_records(out / "agents" / "agent-1" / "records.jsonl")
        if r["event"] == "failed" and "member 7" in r.get("reason", "")
    ]
    assert noticed and noticed[0] - frozen_at <= 5.0


PAPER = EXAMPLES / "paper.toml"


def _rounds_and_coverage(out: Path) -> dict:
    document = json.loads((out / "results.json").read_text())
    rounds = [(r["run"], r["members"], r.get("reason"), r["completed"]) for r in document["rounds"]]
    assert document["rounds"][0]["completed"] and len(document["rounds"]) == 2, rounds
    assert document["rounds"][1]["completed"] and len(document["rounds"][1]["members"]) == 9
    assert document["final_inefficiency"] <= 0.10
    assert (out / "report" / "index.html").is_file() and (out / "data" / "visits.csv").is_file()
    return document


def _cells_sensed_by(out: Path, drone: int, run: int) -> set[int]:
    records = read_records(out / "agents" / f"agent-{drone}" / "records.jsonl")
    return {r["cell"] for r in records if r["event"] == "flight-event" and r["kind"] == "sensed" and r["run"] == run}


def test_an_agent_killed_while_flying_has_its_unfinished_cells_taken_over(tmp_path):
    out = tmp_path / "run"
    done = _launch(PAPER, out, "kill-agent:1:flying")
    assert done.returncode == 0, done.stderr[-2000:]
    document = _rounds_and_coverage(out)
    assert document["lost_agents"] == [1] and "agent 1 left the mesh" in document["rounds"][1]["reason"]
    plan = json.loads((out / "agents" / "agent-1" / "plans-run1.json").read_text())
    selected = next(
        r
        for r in read_records(out / "agents" / "agent-1" / "records.jsonl")
        if r["event"] == "iteration" and r["t"] == 39
    )["selected"]
    unfinished = set(plan[selected]["route"]) - _cells_sensed_by(out, 1, 1)
    assert unfinished, "the agent was killed after it had sensed everything"
    taken_over = set().union(*(_cells_sensed_by(out, d, 2) for d in range(2, 11)))
    assert unfinished <= taken_over
    # A member left: every survivor let its token's lease run out before reading the membership.
    assert {r["settle_s"] for r in _replan_records(out, range(2, 11))} == {DEFAULT_LEASE_MS / 1000 + 0.5}


def _replan_records(out: Path, drones) -> list[dict]:
    paths = [out / "agents" / f"agent-{d}" / "records.jsonl" for d in drones]
    return [r for path in paths for r in read_records(path) if r["event"] == "replan"]


def test_a_silent_drone_is_marked_failed_and_the_others_re_plan_its_cells(tmp_path):
    out = tmp_path / "run"
    done = _launch(PAPER, out, "drone-silent:2:40", per_process=2)
    assert done.returncode == 4, done.stderr[-2000:]  # a drone failed, the mission still completed
    document = _rounds_and_coverage(out)
    assert document["failed_drones"] == [2] and "drone 2 failed" in document["rounds"][1]["reason"]
    events = [r for r in read_records(out / "agents" / "agent-2" / "records.jsonl") if r["event"] == "flight-event"]
    # Noticed by its state going stale, or (sooner, at x100) by a reply that did not come in drone time.
    reason = events[-1]["reason"]
    assert events[-1]["kind"] == "failure" and ("no state" in reason or "no reply" in reason), reason


def test_a_silent_drone_under_cohda_is_re_planned_around_by_cohda_over_the_mesh(tmp_path):
    out = tmp_path / "run"
    done = _launch(PAPER, out, "drone-silent:2:40", method="cohda", per_process=2)
    assert done.returncode == 4, done.stderr[-2000:]
    document = json.loads((out / "results.json").read_text())
    # COHDA's second-round plans may use a battery's budget to the full: a drone then landing at its
    # reserve starts a third round (seen in a CI rehearsal), as under EPOS in the battery-sag test.
    rounds = document["rounds"]
    assert all(r["completed"] for r in rounds) and len(rounds) >= 2
    assert "drone 2 failed" in rounds[1]["reason"] and 2 not in rounds[1]["members"]
    assert document["choice"]["method"] == "cohda" and 2 in document["failed_drones"]
    assert document["final_inefficiency"] <= 0.10
    for drone in (1, 10):  # (each agent's record of each round it was in: COHDA's one row, and its last step)
        records = read_records(out / "agents" / f"agent-{drone}" / "records.jsonl")
        rows = [r for r in records if r["event"] == "iteration"]
        assert [r["run"] for r in rows] == [r["run"] for r in rounds if drone in r["members"]]
        assert all(r["t"] == 0 and r["steps"] > 1 for r in rows)


def test_a_battery_sag_lands_the_drone_at_its_reserve_and_the_others_cover_the_rest(tmp_path):
    # Drift re-planning off: the fast drain has to be caught by the reserve alone.
    mission = tmp_path / "paper.toml"
    mission.write_text(PAPER.read_text() + "\n[execution]\nenergy_drift_percent = 1000.0\n")
    out = tmp_path / "run"
    done = _launch(mission, out, "battery-sag:3:4", per_process=2)
    assert done.returncode == 0, done.stderr[-2000:]
    events = [r for r in read_records(out / "agents" / "agent-3" / "records.jsonl") if r["event"] == "flight-event"]
    kinds = [r["kind"] for r in events]
    assert "battery-reserve" in kinds and kinds[-1] == "landed", [(r["kind"], r.get("battery")) for r in events]
    document = _rounds_and_coverage(out)
    assert "drone 3" in document["rounds"][1]["reason"] and 3 not in document["rounds"][1]["members"]
    assert "energy-drift" not in kinds


def test_a_battery_draining_fast_is_noticed_as_energy_drift_and_the_drone_still_lands(tmp_path):
    out = tmp_path / "run"
    done = _launch(PAPER, out, "battery-sag:3:4", per_process=2)
    assert done.returncode == 0, done.stderr[-2000:]
    document = json.loads((out / "results.json").read_text())
    rounds = document["rounds"]
    assert all(r["completed"] for r in rounds) and "drone 3's measured energy drifted" in rounds[1]["reason"]
    assert document["failed_drones"] == []  # drone 3 lands: home with a short plan, or at its (drain-aware) reserve
    assert document["final_inefficiency"] <= 0.10
    kinds = [
        r["kind"] for r in read_records(out / "agents" / "agent-3" / "records.jsonl") if r["event"] == "flight-event"
    ]
    assert "energy-drift" in kinds and kinds[-1] == "landed"


def test_an_operator_replan_with_new_requirements_changes_where_the_drones_go(tmp_path):
    out = tmp_path / "run"
    launch = subprocess.Popen(
        # The replan command (a new process, ~2 s) must arrive while most drones still wait for their
        # turn: at x100 the nine trips after drone 1's take ~12 s.
        [sys.executable, "-m", "swarmsense", "launch", str(PAPER), "--speed", SPEED, "--out", str(out)],
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
    )  # fmt: skip
    try:
        endpoint = None
        for _ in range(200):  # bounded: the launcher announces where to connect first
            line = launch.stdout.readline()
            if "--connect" in line:
                endpoint = line.rsplit("--connect", 1)[1].split()[0]
                break
        assert endpoint, "the launcher did not print its endpoint"
        records = out / "agents" / "agent-1" / "records.jsonl"
        for _ in range(1200):  # until drone 1 landed (at most 60 s)
            if records.is_file() and '"kind": "landed"' in records.read_text():
                break
            time.sleep(0.05)
        new = [60, 60, 60, 60, 60, 0, 60, 60, 0, 0, 0, 0, 60, 60, 60, 60]  # cells 1-3 now, 8-11 no more
        sent = subprocess.run(
            [sys.executable, "-m", "swarmsense", "replan", "paper", "--connect", endpoint,
             "--requirements", ",".join(map(str, new))],
            capture_output=True, text=True, timeout=60,
        )  # fmt: skip
        assert sent.returncode == 0, sent.stderr
        _, stderr = launch.communicate(timeout=240)
    finally:
        if launch.poll() is None:
            launch.terminate()  # the launcher stops its agents and emulator on SIGTERM
            try:
                launch.wait(20)
            except subprocess.TimeoutExpired:
                launch.kill()
    assert launch.returncode == 0, stderr[-2000:]
    document = json.loads((out / "results.json").read_text())
    reasons = [r["reason"] for r in document["rounds"]]
    assert reasons[:2] == ["initial", "operator replan with new requirements"]
    # A drone's second trip may end at its battery reserve (drone 1's, in a CI rehearsal: 52 % -> 15 %
    # at one run, 56 % -> 13 % at the next, ~2 kJ of it holding in the air), and a round follows it.
    assert all("landed at its battery reserve" in reason for reason in reasons[2:]), reasons
    # Where the drones went after the replan: its own run, and the reserve's rounds that re-planned what
    # was left of it (a CI run: drone 1 flew run 2 first and landed at its reserve, the nine others
    # were still waiting their turn and flew cells 1-3 in run 3).
    after = range(2, len(reasons) + 1)
    flown = set().union(*(_cells_sensed_by(out, d, run) for d in range(1, 11) for run in after))
    assert flown & {1, 2, 3} and not flown & {8, 9, 10, 11}
    # Nobody left: no lease to wait for, the held drones hover for the EPOS round alone.
    assert {r["settle_s"] for r in _replan_records(out, range(1, 11))} == {0.0}


def test_a_stop_while_a_re_planning_round_plans_begins_none_of_its_trips(paper_300, tmp_path):
    """Chaos seed 4058: SIGTERM while round 2 planned. An agent whose round-1 trip was skipped for
    the re-planning (on the ground, "waiting") went on to land it, planned on and took off 22 s
    after its stop. Now no trip begins after an agent's stop, and every agent ends with it."""
    out = tmp_path / "run"
    command = [sys.executable, "-m", "swarmsense", "launch", str(paper_300), "--speed", SPEED, "--out", str(out),
               "--inject", "kill-agent:1:flying"]  # fmt: skip

    def round_2(rows: list[dict]) -> bool:
        return any(r["event"] == "round" and r["run"] == 2 for r in rows)

    code, stderr = sigterm_once(command, out / "agents" / "agent-2" / "records.jsonl", round_2, 120)
    assert code == 143, stderr[-2000:]
    for drone in range(2, 11):
        rows = read_records(out / "agents" / f"agent-{drone}" / "records.jsonl")
        stopped = next(k for k, r in enumerate(rows) if r["event"] == "stopping")
        late = [r for r in rows[stopped:] if r["event"] == "flight-event" and r["kind"] == "takeoff"]
        assert not late, f"drone {drone} took off after its stop: {late[0]}"
        assert rows[-1]["event"] == "outcome" and rows[-1]["code"] == 143, (drone, rows[-1])
