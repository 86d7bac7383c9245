"""The public Java reference runs R1 and R4 (docs/epos-reference.md, section 8), through the CLI."""

from __future__ import annotations

import csv
from pathlib import Path

from conftest import make_r4_dataset, write_conf

from swarmsense.mission.cli import main


def read_csv(path: Path) -> list[dict[str, str]]:
    with open(path, encoding="utf-8", newline="") as handle:
        return list(csv.DictReader(handle))


def run_cli(root: Path, conf: Path, out: Path, *extra: str) -> None:
    assert main(["epos", str(conf), "--datasets", str(root), "--out", str(out), *extra]) == 0


def selections(out: Path, iteration: int) -> list[int]:
    row = read_csv(out / "selected-plans.csv")[iteration]
    return [int(row[f"agent-{a}"]) for a in range(10)]


def test_r1_var_index_reproduces_java_selections_and_global_costs(datasets_root: Path, tmp_path: Path) -> None:
    out = tmp_path / "r1"
    run_cli(datasets_root, write_conf(datasets_root), out)
    costs = [row["Run-0"] for row in read_csv(out / "global-cost.csv")]
    assert len(costs) == 40
    assert costs[0] == "4.665001551093229"
    assert costs[1] == "3.628350935166762"
    assert all(c == "3.322139391662577" for c in costs[2:])
    assert selections(out, 0) == [11, 3, 1, 5, 12, 12, 8, 2, 10, 13]
    assert selections(out, 39) == [1, 3, 1, 7, 12, 8, 8, 2, 10, 1]
    local = [float(row["Run-0"]) for row in read_csv(out / "local-cost.csv")]
    assert local[:3] == [7.7, 5.1, 5.3] and all(v == 5.3 for v in local[2:])
    assert read_csv(out / "termination.csv") == [{"Run": "0", "Terminal Iteration": "3"}]


def test_r4_weighted_objective_reproduces_java_bit_for_bit(datasets_root: Path, tmp_path: Path) -> None:
    make_r4_dataset(datasets_root)
    conf = write_conf(datasets_root, dataset="gaussian-r4", localCostFunction="DISC", weightsString='"0.2,0.3"')
    out = tmp_path / "r4"
    run_cli(datasets_root, conf, out)
    costs = [row["Run-0"] for row in read_csv(out / "global-cost.csv")]
    assert costs[0] == "4.9006193942220335"
    assert all(c == "3.7297726123478827" for c in costs[1:])
    assert selections(out, 0) == [11, 3, 1, 4, 12, 10, 8, 12, 11, 13]
    assert selections(out, 39) == [11, 3, 1, 4, 12, 8, 8, 12, 2, 13]
    assert read_csv(out / "local-cost.csv")[39]["Run-0"] == "0.3560201"
    assert read_csv(out / "unfairness.csv")[39]["Run-0"] == "0.28688520305357335"
    assert read_csv(out / "global-complex-cost.csv")[39]["Run-0"] == "2.0290693767846557"


def test_global_response_is_written_per_iteration_with_every_dimension(datasets_root: Path, tmp_path: Path) -> None:
    out = tmp_path / "r1"
    run_cli(datasets_root, write_conf(datasets_root), out)
    rows = read_csv(out / "global-response.csv")
    assert len(rows) == 40 and list(rows[0])[:3] == ["Run", "Iteration", "dim-0"] and len(rows[0]) == 102


def test_java_compat_switches_rss_to_the_java_defect_and_nothing_else(datasets_root: Path, tmp_path: Path) -> None:
    import shutil

    linear = datasets_root / "datasets" / "linear"
    linear.mkdir()
    for agent in range(10):
        shutil.copy(datasets_root / "datasets" / "gaussian" / f"agent_{agent}.plans", linear)
    shutil.copy(datasets_root / "datasets" / "gaussian" / "linear increase.target", linear)
    conf = write_conf(datasets_root, dataset="linear", globalCostFunction="RSS", scaling="UNIT-LENGTH")
    run_cli(datasets_root, conf, tmp_path / "intended")
    run_cli(datasets_root, conf, tmp_path / "java", "--java-compat")
    intended = [float(r["Run-0"]) for r in read_csv(tmp_path / "intended" / "global-cost.csv")]
    java = [float(r["Run-0"]) for r in read_csv(tmp_path / "java" / "global-cost.csv")]
    assert max(intended) <= 4.0 and intended[-1] < intended[0]  # ||u(x) - u(y)||^2 <= 4
    assert min(java) >= 81.0  # ||u(x) - z(y)||^2 >= (sqrt(100) - 1)^2 = 81 for 100 dims
    # VAR does not use the target: the switch must not change it.
    var = write_conf(datasets_root, dataset="linear")
    run_cli(datasets_root, var, tmp_path / "var")
    run_cli(datasets_root, var, tmp_path / "var-java", "--java-compat")
    assert (tmp_path / "var" / "global-cost.csv").read_text() == (tmp_path / "var-java" / "global-cost.csv").read_text()


def test_too_many_children_is_a_clear_error(datasets_root: Path, tmp_path: Path, capsys) -> None:
    conf = write_conf(datasets_root, numChildren=40)
    assert main(["epos", str(conf), "--datasets", str(datasets_root), "--out", str(tmp_path / "o")]) == 2
    assert "numChildren must be between 1 and 16, got 40" in capsys.readouterr().err
