"""``swarmsense experiment``: a sweep's cells, its tidy table, its page, resuming, bad sweep files."""

from __future__ import annotations

import csv
import json
from pathlib import Path

import pytest

from swarmsense.mission.cli import main
from swarmsense.mission.model.collective_plan import plan_mission
from swarmsense.mission.model.mission_file import load_mission
from swarmsense.mission.results.sweep import load_sweep, numbers, plan_cell, write_table
from swarmsense.mission.results.sweep_report import median_interval


def _sweep(tmp_path: Path, body: str) -> Path:
    path = tmp_path / "sweep.toml"
    path.write_text("[experiment]\n" + body, encoding="utf-8")
    return path


def test_a_cells_row_holds_its_keys_then_every_number_of_its_results(tmp_path):
    sweep = load_sweep(
        _sweep(tmp_path, 'missions = ["paper"]\nmethods = ["epos"]\nseeds = [3]\ndrones = [6]\n'), tmp_path
    )
    [cell] = sweep.cells
    assert cell.name == "paper-epos-seed3-drones6" and load_mission(cell.path).fleet.ids == [1, 2, 3, 4, 5, 6]
    assert plan_cell(cell, tmp_path / "runs" / cell.name) is None
    [row] = write_table(sweep, tmp_path)
    document = json.loads((tmp_path / "runs" / cell.name / "results.json").read_text())
    assert list(row)[:5] == ["mission", "method", "seed", "beta", "drones"]
    assert (row["mission"], row["method"], row["seed"], row["drones"]) == ("paper", "epos", 3, 6)
    assert row["inefficiency"] == document["inefficiency"] and row["epos.seconds"] == document["epos"]["seconds"]
    assert row["inefficiency"] == reference_inefficiency(plan_mission(load_mission(cell.path), seed=3))
    with open(tmp_path / "results.csv", encoding="utf-8") as handle:
        [written] = list(csv.DictReader(handle))
    assert float(written["rss"]) == document["rss"]
    assert numbers({"a": 1, "b": {"c": 2.5, "d": [1, 2]}, "e": True, "f": "x"}) == {"a": 1, "b.c": 2.5}


def test_a_cell_that_fails_says_why_and_the_others_go_on(tmp_path):
    """A method's own error (here a typo in the mission's [choice.options]) fails its cell only."""
    from swarmsense.mission.cli.common import example_mission

    paper = example_mission("paper.toml").read_text(encoding="utf-8")
    (tmp_path / "typo.toml").write_text(paper + '\n[choice]\nmethod = "optimum"\n[choice.options]\ntime_limit = 5\n')
    body = 'missions = ["typo.toml"]\nmethods = ["optimum", "random"]\nseeds = [1]\n'
    sweep = load_sweep(_sweep(tmp_path, body), tmp_path)
    said = [plan_cell(cell, tmp_path / "runs" / cell.name) for cell in sweep.cells]
    assert said[0] == "MethodError: choice.options.time_limit: not an option of this method (it takes: time_limit_s)"
    assert said[1] is None and [r["method"] for r in write_table(sweep, tmp_path)] == ["random"]


def test_a_median_interval_holds_the_median_and_is_the_same_every_time():
    values = [3.0, 1.0, 2.0, 5.0, 4.0, 9.0, 7.0]
    mid, low, high = median_interval(values)
    assert mid == 4.0 and low <= mid <= high and (low, high) != (mid, mid)
    assert median_interval(values) == (mid, low, high) and median_interval([2.0]) == (2.0, 2.0, 2.0)


@pytest.mark.parametrize(
    ("body", "said"),
    [
        ("", "experiment.missions: is missing"),
        ('missions = ["paper"]\nmethods = ["nope"]\nseeds = [1]\n', "experiment.methods: 'nope' is not installed"),
        ('missions = ["paper"]\nmethods = ["epos"]\nseeds = [-1]\n', "experiment.seeds: -1 is not from 0"),
        ('missions = ["paper"]\nmethods = ["epos"]\nseeds = [1]\nbetas = [2]\n', "experiment.betas: 2.0 is not from"),
        ('missions = ["paper"]\nmethods = ["epos"]\nseeds = [1]\nseed = 1\n', "experiment.seed: is not a known field"),
        ('missions = ["gone"]\nmethods = ["epos"]\nseeds = [1]\n', "experiment.missions: 'gone' is neither"),
        ('missions = ["paper"]\nmethods = ["optimum"]\nseeds = [1]\nfly = true\n', "'optimum' does not run"),
        ('missions = "paper"\nmethods = ["epos"]\nseeds = [1]\n', "experiment.missions: "),
        ('missions = ["paper"]\nmethods = ["random"]\nseeds = [1]\nfly = true\n', "'random' does not run over"),
        ('missions = ["charging"]\nmethods = ["epos"]\nseeds = [1]\nfly = true\n', "fly: mission 'charging'"),
    ],
)
def test_a_bad_sweep_file_is_one_line_naming_the_field(tmp_path, capsys, body, said):
    assert main(["experiment", str(_sweep(tmp_path, body)), "--out", str(tmp_path / "out")]) == 2
    err = capsys.readouterr().err
    assert said in err and "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_a_sweep_file_without_an_experiment_table_or_not_toml_is_named(tmp_path, capsys):
    path = tmp_path / "sweep.toml"
    for text, said in (("[other]\n", "experiment: is missing"), ("[experiment\n", "not valid TOML")):
        path.write_text(text, encoding="utf-8")
        assert main(["experiment", str(path), "--out", str(tmp_path / "out")]) == 2
        assert said in capsys.readouterr().err


@pytest.mark.slow
def test_an_experiment_runs_every_cell_in_workers_once_and_writes_its_table_and_page(tmp_path, capsys):
    body = 'missions = ["paper"]\nmethods = ["epos", "optimum"]\nseeds = [1, 2]\nbetas = [0.0, 0.5]\n'
    path, out = _sweep(tmp_path, body), tmp_path / "out"
    assert main(["experiment", str(path), "--out", str(out)]) == 0
    with open(out / "results.csv", encoding="utf-8") as handle:
        rows = list(csv.DictReader(handle))
    assert len(rows) == 8 and {r["method"] for r in rows} == {"epos", "optimum"}
    assert {(r["seed"], r["beta"]) for r in rows} == {(s, b) for s in ("1", "2") for b in ("0.0", "0.5")}
    mission = load_mission(out / "missions" / "paper.toml")
    for seed in (1, 2):
        reference = plan_mission(mission, beta=0.5, seed=seed)
        [row] = [r for r in rows if (r["method"], r["seed"], r["beta"]) == ("epos", str(seed), "0.5")]
        assert float(row["inefficiency"]) == reference_inefficiency(reference)
    assert all(float(r["inefficiency"]) == 0.0 for r in rows if r["method"] == "optimum")
    page = (out / "report" / "index.html").read_text()
    assert "epos beta 0.5" in page and "optimum" in page and (out / "report" / "methods.png").stat().st_size > 0
    stamps = {p: p.stat().st_mtime_ns for p in out.glob("runs/*/results.json")}
    capsys.readouterr()
    assert main(["experiment", str(path), "--out", str(out)]) == 0  # resumed: nothing left to run
    assert "8 runs, 8 done before" in capsys.readouterr().out
    assert {p: p.stat().st_mtime_ns for p in out.glob("runs/*/results.json")} == stamps


@pytest.mark.slow
def test_a_flown_experiment_launches_its_cells_at_once_and_tables_what_was_measured(tmp_path):
    """Two drones (the fleet resized), COHDA over the mesh, two seeds flown at x50 at once (a cell is
    a ``launch``, each with its own emulated world)."""
    body = 'missions = ["paper"]\nmethods = ["cohda"]\nseeds = [1, 2]\ndrones = [2]\nfly = true\n'
    path, out = _sweep(tmp_path, body), tmp_path / "out"
    assert main(["experiment", str(path), "--out", str(out), "--workers", "2"]) == 0
    with open(out / "results.csv", encoding="utf-8") as handle:
        rows = {(r["method"], r["seed"]): r for r in csv.DictReader(handle)}
    assert set(rows) == {("cohda", "1"), ("cohda", "2")} and {r["drones"] for r in rows.values()} == {"2"}
    spans, hosts = [], []
    for (method, seed), row in rows.items():
        folder = out / "runs" / f"paper-{method}-seed{seed}-drones2"
        log = json.loads((folder / "emulator.json").read_text())
        times = [c["real_s"] for key, drone in log.items() if key != "airspace" for c in drone["commands"]]
        spans.append((min(times), max(times)))
        hosts.append({key for key in log if key != "airspace"})
        document = json.loads((folder / "results.json").read_text())
        assert document["choice"]["method"] == method and [d["flight"] for d in document["drones"]] == ["landed"] * 2
        assert float(row["energy_measured_j"]) == document["energy_measured_j"] > 0
        assert float(row["final_inefficiency"]) == document["final_inefficiency"]
        assert document["time_factor"]["requested"] == 50
    (a, b), (c, d) = spans
    assert a < d and c < b  # flown at the same time
    assert not hosts[0] & hosts[1]  # each on addresses of its own
    page = (out / "report" / "report.md").read_text()
    assert "measured energy" in page.lower() and "cohda" in page


def reference_inefficiency(result) -> float:
    from swarmsense.mission.model.metrics import inefficiency

    return inefficiency(result.planned, result.required)
