"""The chaos campaign's judge (``bench/chaos.py``): each invariant catches what it names.

The campaign itself flies (minutes per ten runs: ``docs/benchmarks.md``); here its judge reads
run folders written by hand, one defect at a time, so that a campaign with "0 broken" means
the invariants were looked at, not that they cannot fail.
"""

from __future__ import annotations

import importlib.util
import json
import sys
from pathlib import Path

import pytest

pytestmark = pytest.mark.xdist_group("chaos")  # (the tests share a fixture of this module)


ROOT = Path(__file__).resolve().parents[1]


@pytest.fixture(scope="session")  # (once a worker: its tests are grouped on one)
def chaos():
    spec = importlib.util.spec_from_file_location("chaos", ROOT / "bench" / "chaos.py")
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules["chaos"] = module  # (its dataclasses look their module up)
    spec.loader.exec_module(module)
    yield module
    del sys.modules["chaos"]


def _run_folder(out: Path, drones=(1, 2)) -> Path:
    """A run that broke nothing: drones landed, records ending with outcomes, results, a report."""
    emulator = {"airspace": {"conflicts": []}}
    for drone in drones:
        emulator[f"192.0.2.{drone}"] = {"drone": drone, "flying": False}
        records = out / "agents" / f"agent-{drone}" / "records.jsonl"
        records.parent.mkdir(parents=True)
        rows = [{"event": "flight-event", "kind": "sensed", "battery": 60}, {"event": "outcome", "code": 0}]
        records.write_text("".join(json.dumps(r) + "\n" for r in rows))
    (out / "emulator.json").write_text(json.dumps(emulator))
    (out / "results.json").write_text(json.dumps({"failed_drones": [], "final_inefficiency": 0.03}))
    (out / "report").mkdir()
    (out / "report" / "index.html").write_text("<html></html>")
    (out / "logs").mkdir()
    (out / "logs" / "agent-1.log").write_text("agent 1: landed\n")
    return out


def test_a_draw_is_its_seed_alone_with_one_to_four_faults(chaos):
    draws = [chaos.draw(seed) for seed in range(200)]
    assert [chaos.draw(seed) for seed in range(200)] == draws
    counts = [len(d.inject) + len(d.timed) for d in draws]
    assert min(counts) == 1 and max(counts) == 4
    kinds = {spec.split(":")[0] for d in draws for spec in d.inject} | {what for d in draws for _, what in d.timed}
    assert kinds == {"kill-agent", "freeze-agent", "drone-silent", "lose-reply", "battery-sag", "video-loss",
                     "hog", "replan", "land-all", "sigterm"}  # fmt: skip
    assert chaos.draw_cut(7) == chaos.draw_cut(7) and 2 <= chaos.draw_cut(7)[0] <= 15


def test_a_clean_run_breaks_nothing(chaos, tmp_path):
    out = _run_folder(tmp_path / "run")
    assert chaos.judge(chaos.Draw(1, False, False), out, 0, "", False) == []


@pytest.mark.parametrize(
    "defect, expected",
    [
        ("conflict", "airspace conflicts"),
        ("airborne", "still in the air"),
        ("no-outcome", "no outcome"),
        ("torn-line", "does not parse"),
        ("low-battery", "sensed at 9 %"),
        ("traceback", "a traceback"),
        ("no-report", "report missing"),
        ("exit", "exit 1, expected [0]"),
        ("outcome-code", "agent 2: outcome 0, exit 143"),
    ],
)
def test_each_invariant_catches_its_defect(chaos, tmp_path, defect, expected):
    out = _run_folder(tmp_path / "run")
    emulator = json.loads((out / "emulator.json").read_text())
    records = out / "agents" / "agent-2" / "records.jsonl"
    code = 0
    if defect == "conflict":
        emulator["airspace"]["conflicts"] = [{"drones": [1, 2], "at_s": 12.0}]
    elif defect == "airborne":
        emulator["192.0.2.2"]["flying"] = True
    elif defect == "no-outcome":
        records.write_text(records.read_text().splitlines()[0] + "\n")
    elif defect == "torn-line":
        records.write_text(records.read_text() + '{"event": "iter')
    elif defect == "low-battery":
        records.write_text(json.dumps({"event": "flight-event", "kind": "sensed", "battery": 9}) + "\n"
                           + records.read_text())  # fmt: skip
    elif defect == "traceback":
        (out / "logs" / "agent-1.log").write_text("Task exception was never retrieved\n")
    elif defect == "no-report":
        (out / "report" / "index.html").unlink()
    elif defect == "exit":
        code = 1
    elif defect == "outcome-code":  # stopped early: its process exited 143, its records said 0
        exits = [{"drones": [1], "exit": 0, "injected": False}, {"drones": [2], "exit": 143, "injected": False}]
        (out / "logs" / "exits.json").write_text(json.dumps(exits))
    (out / "emulator.json").write_text(json.dumps(emulator))
    broken = chaos.judge(chaos.Draw(1, False, False), out, code, "", False)
    assert len(broken) == 1 and expected in broken[0], broken


def test_a_killed_agent_may_end_without_an_outcome_and_sigterm_means_143(chaos, tmp_path):
    out = _run_folder(tmp_path / "run")
    records = out / "agents" / "agent-2" / "records.jsonl"
    records.write_text(records.read_text().splitlines()[0] + "\n")
    killed = chaos.Draw(1, False, False, inject=["kill-agent:2:flying"])
    assert chaos.judge(killed, out, 0, "", False) == []
    assert chaos.judge(chaos.Draw(1, False, False), out, 143, "", True) == [
        "agent 2: records end with flight-event, no outcome"
    ]
    assert chaos.judge(killed, out, 0, "", True) == []  # (a SIGTERM after the end changes nothing)
    assert chaos.judge(killed, out, 4, "", False) == ["exit 4, expected [0]"]  # no failed drone: 4 is wrong
