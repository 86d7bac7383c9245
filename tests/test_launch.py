"""``swarmsense launch`` over Zenoh on loopback gives exactly what ``swarmsense plan`` gives."""

from __future__ import annotations

import json
import shutil
import socket
import subprocess
import sys
import threading
from pathlib import Path

import pytest
from conftest import EXAMPLES, ROOT
from meshkit import write_mission
from worlds import LOOPBACK, LOOPBACK_ANY

from swarmsense.mission.cli import main
from swarmsense.mission.results.records import read_records

PAPER = EXAMPLES / "paper.toml"
CLI = [sys.executable, "-m", "swarmsense"]


@pytest.fixture(scope="session")  # (once a worker: its tests are grouped on one)
def planned(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("plan") / "run"
    assert main(["plan", str(PAPER), "--out", str(out)]) == 0
    return out


def _launch(out: Path, *extra: str, mission: Path = PAPER) -> subprocess.CompletedProcess:
    return subprocess.run(
        [*CLI, "launch", str(mission), "--plan-only", "--out", str(out), *extra],
        capture_output=True,
        text=True,
        timeout=180,
    )


def _assert_same_run(planned: Path, launched: Path) -> dict:
    for csv in sorted((planned / "epos").iterdir()):
        assert (launched / "epos" / csv.name).read_bytes() == csv.read_bytes(), csv.name
    for plans in sorted((planned / "plans").iterdir()):
        assert (launched / "plans" / plans.name).read_bytes() == plans.read_bytes(), plans.name
    a = json.loads((planned / "results.json").read_text())
    b = json.loads((launched / "results.json").read_text())
    assert [d["plan_index"] for d in b["drones"]] == [d["plan_index"] for d in a["drones"]]
    assert b["epos"]["global_cost"] == a["epos"]["global_cost"]
    assert (b["rss"], b["inefficiency"], b["energy_planned_j"]) == (a["rss"], a["inefficiency"], a["energy_planned_j"])
    return b


@pytest.mark.xdist_group("launch-planned")
@pytest.mark.slow
def test_launch_with_one_process_per_drone_equals_plan(planned, tmp_path):
    done = _launch(tmp_path / "run", "--agents-per-process", "1")
    assert done.returncode == 0, done.stderr
    document = _assert_same_run(planned, tmp_path / "run")
    mesh = document["epos"]["mesh"]
    assert mesh["processes"] == 10 and mesh["dropped"] == {}
    assert mesh["messages_per_iteration"] == 14  # 9 UPs and 5 DOWNs (one per parent)
    assert 0 < document["epos"]["seconds"] < 60
    for drone in range(1, 11):
        folder = tmp_path / "run" / "agents" / f"agent-{drone}"
        selection = json.loads((folder / "selection.json").read_text())
        assert selection["plan_index"] == document["drones"][drone - 1]["plan_index"]
        lines = (folder / "records.jsonl").read_text().splitlines()
        events = [e for e in (json.loads(line)["event"] for line in lines) if e != "telemetry"]
        assert events[:4] == ["planned", "mesh-open", "round", "joined"] and events[-2:] == ["done", "outcome"]
        assert events.count("iteration") == 40
        assert json.loads(lines[-1])["peak_rss_mb"] > 20  # what the process weighed, for the bench
        assert json.loads(lines[-1])["code"] == 0
    exits = json.loads((tmp_path / "run" / "logs" / "exits.json").read_text())  # what a judge holds outcomes to
    assert sorted(d for p in exits for d in p["drones"]) == list(range(1, 11))
    assert {(p["exit"], p["injected"]) for p in exits} == {(0, False)}


@pytest.fixture(scope="session")  # (once a worker: its tests are grouped on one)
def grouped(tmp_path_factory) -> Path:
    """A plan-only launch with four agents per process (three processes)."""
    out = tmp_path_factory.mktemp("grouped") / "run"
    done = _launch(out, "--agents-per-process", "4")
    assert done.returncode == 0, done.stderr
    return out


@pytest.mark.xdist_group("launch-planned")
@pytest.mark.slow
def test_launch_with_several_agents_per_process_equals_plan(planned, grouped):
    assert _assert_same_run(planned, grouped)["epos"]["mesh"]["processes"] == 3


@pytest.mark.slow
@pytest.mark.parametrize(("method", "beta"), [("greedy", 1.0), ("epos-shortfall", 0.0)])
def test_launch_with_an_epos_family_method_equals_plans_and_says_so(tmp_path, method, beta):
    planned = tmp_path / "planned"
    assert main(["plan", str(PAPER), "--method", method, "--out", str(planned)]) == 0
    done = _launch(tmp_path / "run", "--method", method)
    assert done.returncode == 0, done.stderr
    document = _assert_same_run(planned, tmp_path / "run")
    assert document["choice"] == {"method": method, "kind": "decentralised"} and document["beta"] == beta


@pytest.mark.slow
def test_launch_with_cohda_over_the_mesh_equals_plans_in_process_run(tmp_path):
    from swarmsense.mission.model.mission_file import load_mission
    from swarmsense.mission.results.assemble import assemble

    planned = tmp_path / "planned"
    assert main(["plan", str(PAPER), "--method", "cohda", "--out", str(planned)]) == 0
    done = _launch(tmp_path / "run", "--method", "cohda", "--agents-per-process", "3")
    assert done.returncode == 0, done.stderr
    assert "cohda phase" in done.stdout
    document = _assert_same_run(planned, tmp_path / "run")  # (every CSV of epos/ byte for byte)
    assert document["choice"] == {"method": "cohda", "kind": "decentralised"} and document["epos"]["iterations"] == 1
    mesh = document["epos"]["mesh"]
    assert mesh["processes"] == 4 and mesh["dropped"] == {}
    records = [read_records(tmp_path / "run" / "agents" / f"agent-{d}" / "records.jsonl") for d in (1, 10)]
    steps = [r["steps"] for recs in records for r in recs if r["event"] == "iteration"]
    assert len(steps) == 2 and steps[0] == steps[1] > 3  # (every agent stopped at the same step)
    assert [r["method"] for r in records[0] if r["event"] == "planned"] == ["cohda"]
    # A folder assembled from its records alone (as one rebuilt from a recording) names the method they ran.
    again = _without_iterations(tmp_path / "run", tmp_path / "again")
    assert assemble(load_mission(PAPER), again, float("nan"), {"processes": 4})["choice"]["method"] == "cohda"
    selected = "epos/selected-plans.csv"
    assert (again / selected).read_bytes() == (planned / selected).read_bytes()


def _without_iterations(launched: Path, out: Path, *drones: int) -> Path:
    """A copy of ``launched`` whose ``drones`` recorded no iteration: what a recording holds of an
    agent frozen right after its round (chaos seed 5069), with the assembled files removed."""
    shutil.copytree(launched, out)
    for name in ("results.json", "epos", "plans"):
        shutil.rmtree(out / name) if (out / name).is_dir() else (out / name).unlink()
    for drone in drones:
        path = out / "agents" / f"agent-{drone}" / "records.jsonl"
        lines = path.read_text().splitlines(keepends=True)
        path.write_text("".join(line for line in lines if json.loads(line)["event"] != "iteration"))
    return out


@pytest.mark.xdist_group("launch-planned")
@pytest.mark.slow
def test_a_final_round_with_a_members_iterations_missing_is_filled_in_and_said(planned, grouped, tmp_path):
    from swarmsense.mission.model.mission_file import load_mission
    from swarmsense.mission.results.assemble import IncompleteRun, assemble

    mission, layout = load_mission(PAPER), {"processes": 3}
    # A member's: the root's global responses less the others' plans give its selections, exactly.
    out = _without_iterations(grouped, tmp_path / "member", 3)
    document = assemble(mission, out, float("nan"), layout)
    assert document["epos"]["filled_in"] == {
        "members": [{"drone": 3, "missing": 40, "from_global_response": 40, "from_published_selection": 0}],
        "global_responses_summed": 0,
    }
    for csv in ("selected-plans.csv", "local-cost.csv", "global-cost.csv", "global-response.csv"):
        assert (out / "epos" / csv).read_bytes() == (planned / "epos" / csv).read_bytes(), csv
    assert main(["report", str(out)]) == 0  # the report names the hole
    said = "| EPOS records filled in | drone 3: 40 iterations missing, 40 from the root's global response"
    assert said in (out / "report" / "report.md").read_text()
    # The root's (10): no global response left; its published selection stands in, and said so.
    out = _without_iterations(grouped, tmp_path / "root", 10)
    document = assemble(mission, out, float("nan"), layout)
    filled = document["epos"]["filled_in"]
    stood_in = {"drone": 10, "missing": 40, "from_global_response": 0, "from_published_selection": 40}
    assert filled["members"] == [stood_in]
    assert filled["global_responses_summed"] == 40
    reference = json.loads((planned / "results.json").read_text())
    assert [d["plan_index"] for d in document["drones"]] == [d["plan_index"] for d in reference["drones"]]
    assert document["inefficiency"] == pytest.approx(reference["inefficiency"], abs=1e-9)
    # Two members' with the root's, one of them with no selection: a hole nothing fills, named.
    out = _without_iterations(grouped, tmp_path / "hole", 3, 10)
    (out / "agents" / "agent-3" / "selection.json").unlink()
    with pytest.raises(IncompleteRun, match="agent 3 recorded 0 of 40 iterations of run 1, and neither"):
        assemble(mission, out, float("nan"), layout)


@pytest.mark.slow
@pytest.mark.heavy
def test_launch_of_sixty_drones_sizes_itself_and_loses_no_member(tmp_path):
    """The paper's map with a 60-drone fleet and default options. One process per drone lost
    living members here (their links' 1 s leases ran out under the start-up load of 60 processes);
    launch now groups the agents, and the selections are still ``plan``'s bit for bit."""
    from swarmsense.mission.swarm.launcher import auto_agents_per_process

    text = PAPER.read_text(encoding="utf-8")
    start = text.index("drones = [")
    fleet = "drones = [\n" + "".join(f"  {{ id = {k} }},\n" for k in range(1, 61)) + "]"
    mission = tmp_path / "sixty.toml"
    mission.write_text(text[:start] + fleet + text[text.index("]", start) + 1 :], encoding="utf-8")
    planned = tmp_path / "planned"
    assert main(["plan", str(mission), "--out", str(planned)]) == 0
    done = _launch(tmp_path / "run", mission=mission)
    assert done.returncode == 0, done.stderr
    per = auto_agents_per_process(60)
    processes = -(-60 // per)
    assert f"60 agents in {processes} processes" in " ".join(done.stdout.split())
    assert "left the mesh" not in done.stdout + done.stderr
    mesh = _assert_same_run(planned, tmp_path / "run")["epos"]["mesh"]
    assert mesh["processes"] == processes and mesh["agents_per_process"] == per
    for drone in range(1, 61):
        events = [r["event"] for r in read_records(tmp_path / "run" / "agents" / f"agent-{drone}" / "records.jsonl")]
        assert "failed" not in events and events[-2:] == ["done", "outcome"], drone


def _start_router(*extra: str) -> tuple[subprocess.Popen, str]:
    command = [*CLI, "router", "--listen", LOOPBACK_ANY, *extra]
    router = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    line: list[str] = []
    reader = threading.Thread(target=lambda: line.append(router.stdout.readline()), daemon=True)
    reader.start()
    reader.join(30)
    if not line or "listening on" not in line[0]:
        router.kill()
        pytest.fail(f"router did not start: {line} {router.stderr.read() if router.poll() is not None else ''}")
    return router, line[0].split("listening on", 1)[1].split()[0]


@pytest.mark.xdist_group("launch-planned")
@pytest.mark.slow
def test_launch_with_agents_as_clients_of_a_router_equals_plan(planned, tmp_path):
    # The site router's deployment file, with its endpoint overridden to an ephemeral loopback port.
    router, endpoint = _start_router("--config", str(ROOT / "deploy" / "router-site.json5"))
    try:
        assert endpoint.startswith(f"tcp/{LOOPBACK}:")
        done = _launch(tmp_path / "run", "--mode", "client", "--connect", endpoint)
        assert done.returncode == 0, done.stderr
        assert _assert_same_run(planned, tmp_path / "run")["epos"]["mesh"]["mode"] == "client"
    finally:
        router.terminate()
        assert router.wait(10) == 0  # SIGTERM closes the router cleanly


def test_an_agent_for_a_drone_outside_the_fleet_is_a_usage_error(tmp_path, capsys):
    mission = write_mission(tmp_path, drones=3)
    assert main(["agent", str(mission), "--drone", "9", "--out", str(tmp_path / "o")]) == 2
    assert "drone 9 is not in the mission's fleet" in capsys.readouterr().err
    assert not (tmp_path / "o").exists()


def test_launch_as_client_without_a_router_endpoint_is_a_usage_error(tmp_path, capsys):
    assert main(["launch", str(PAPER), "--mode", "client", "--out", str(tmp_path / "o")]) == 2
    assert "--mode client needs --connect" in capsys.readouterr().err


def test_an_operator_command_to_an_endpoint_nobody_listens_on_is_one_line_not_a_traceback(capsys):
    with socket.socket() as probe:  # a loopback port that was free a moment ago: nothing listens there
        probe.bind((LOOPBACK, 0))
        port = probe.getsockname()[1]
    assert main(["land-all", "paper", "--connect", f"tcp/{LOOPBACK}:{port}"]) == 1
    err = capsys.readouterr().err
    assert err.startswith("swarmsense land-all: could not open a Zenoh session") and "Traceback" not in err


def test_a_bad_timeout_is_a_usage_error(tmp_path, capsys):
    assert main(["launch", str(PAPER), "--step-timeout", "0", "--out", str(tmp_path / "o")]) == 2
    assert "--step-timeout must be positive" in capsys.readouterr().err


@pytest.mark.slow
def test_a_lone_agent_reports_the_members_that_never_joined(tmp_path):
    mission = write_mission(tmp_path, drones=3)
    done = subprocess.run(
        [
            *CLI,
            "agent",
            str(mission),
            "--drone",
            "2",
            "--listen",
            LOOPBACK_ANY,
            "--join-timeout",
            "1",
            "--out",
            str(tmp_path / "o"),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert done.returncode == 3
    assert "members 1, 3 did not join within 1 s" in done.stderr
    records = (tmp_path / "o" / "agent-2" / "records.jsonl").read_text().splitlines()
    assert [json.loads(r)["event"] for r in records[-2:]] == ["failed", "outcome"]  # (the process's exit last)


@pytest.mark.slow
def test_two_launches_of_one_mission_at_once_fly_their_own_worlds_into_their_own_folders(tmp_path):
    """Issue "Worlds apart": the same mission launched twice at the same instant, the run folder left
    to its default: each claims a loopback block and a folder of its own, and flies to the end."""
    mission = write_mission(tmp_path, drones=3, iterations=10, driver="emulator", mission_id="twice")
    command = [*CLI, "launch", str(mission), "--speed", "50"]
    both = [subprocess.Popen(command, cwd=tmp_path, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
            for _ in range(2)]  # fmt: skip
    try:
        ended = [p.communicate(timeout=300) for p in both]
    finally:
        for p in both:
            if p.poll() is None:
                p.kill()
                p.wait()
    assert [p.returncode for p in both] == [0, 0], [e[1][-2000:] for e in ended]
    folders = [tmp_path / "runs" / "twice-launch", tmp_path / "runs" / "twice-launch-2"]
    assert any("this one writes" in e[1] and "twice-launch-2" in e[1] for e in ended)  # the second said where
    worlds_of = []
    for folder in folders:
        document = json.loads((folder / "results.json").read_text())
        assert [d["flight"] for d in document["drones"]] == ["landed"] * 3
        addresses = {row["host"] for row in json.loads((folder / "addresses.json").read_text())}
        log = json.loads((folder / "emulator.json").read_text())
        assert set(log) - {"airspace"} == addresses and len(addresses) == 3  # its own three, nobody else's
        assert (folder / "recording.mcap").is_file()
        worlds_of.append(addresses)
    assert not worlds_of[0] & worlds_of[1]
