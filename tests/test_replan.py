"""Keep the mission going: an agent lost while the swarm plans is re-planned around.

The paper's mission (10 drones, emulated, x50) with 300 EPOS iterations, so that planning
lasts long enough to hit an agent in the middle of it with ``launch --inject``.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest
from conftest import EXAMPLES

from mission.records import read_records


@pytest.fixture
def paper_300(tmp_path: Path) -> Path:
    text = (EXAMPLES / "paper.toml").read_text().replace("iterations = 40", "iterations = 300")
    path = tmp_path / "paper300.toml"
    path.write_text(text)
    return path


def _launch(mission: Path, out: Path, *inject: str) -> subprocess.CompletedProcess:
    command = [sys.executable, "-m", "mission.cli", "launch", str(mission), "--speed", "50", "--out", str(out)]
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


def test_an_agent_frozen_while_planning_is_detected_within_3_s_and_re_planned_around(paper_300, tmp_path):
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
    assert noticed and noticed[0] - frozen_at <= 3.0
