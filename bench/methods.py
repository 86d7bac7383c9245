"""Every installed choice method against the exact optimum, on the same plans, over seeds.

For each seed, the paper's mission's plans (``plan``'s, 16 per drone) and each method's choice
(``plan_mission(..., choice=...)``): inefficiency (the paper's: the share of the requirement not
sensed), planned energy, and each method's gap to the optimum (inefficiency points, energy in %).
Prints a Markdown table, per seed and the medians; ``--json FILE`` writes the figures. A mission
over slots (``examples/charging.toml``) adds each slot's inefficiency and the planned time on stations.

    python bench/methods.py [--mission examples/paper.toml] [--seeds 1-10] [--methods epos,greedy,optimum]
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from rich.progress import Progress

from swarmsense.mission.model.collective_plan import plan_mission
from swarmsense.mission.model.metrics import inefficiency
from swarmsense.mission.model.mission_file import load_mission
from swarmsense.mission.results.run_folder import results_document

ROOT = Path(__file__).resolve().parent.parent


def _seeds(text: str) -> list[int]:
    low, _, high = text.partition("-")
    return list(range(int(low), int(high or low) + 1))


def _figures(mission, seed: int, name: str) -> dict:
    started = time.perf_counter()
    result = plan_mission(mission, seed=seed, choice=name)
    energy = float(sum(p.energy_j for p in result.selection.values()))
    figures = {
        "seed": seed, "method": name, "inefficiency": inefficiency(result.planned, result.required),
        "energy_j": energy, "seconds": time.perf_counter() - started,
        **{k: v for k, v in result.method_info.items() if k.endswith(("status", "gap"))},
    }  # fmt: skip
    if mission.mission.slot_count > 1:  # (a mission over slots: each slot's share, and the stations' time)
        document = results_document(result)
        figures["slots"] = [s["inefficiency"] for s in document["slots"]]
        figures["on_station_s"] = document["on_station_s"]
    return figures


def _table(rows: list[dict], methods: list[str]) -> str:
    best = {r["seed"]: r for r in rows if r["method"] == "optimum"}
    lines = ["| seed | " + " | ".join(methods) + " |", "|---|" + "---|" * len(methods)]
    by = {(r["seed"], r["method"]): r for r in rows}
    cell = "{:.2f} % / {:.2f} kJ"
    for seed in sorted({r["seed"] for r in rows}):
        rows_of = [by[seed, m] for m in methods]
        items = [cell.format(r["inefficiency"] * 100, r["energy_j"] / 1000) + _over_time(r) for r in rows_of]
        lines.append(f"| {seed} | " + " | ".join(items) + " |")
    medians = []
    for m in methods:
        mine = [r for r in rows if r["method"] == m]
        text = cell.format(statistics.median(r["inefficiency"] for r in mine) * 100,
                           statistics.median(r["energy_j"] for r in mine) / 1000)  # fmt: skip
        if best and m != "optimum":
            points = statistics.median((r["inefficiency"] - best[r["seed"]]["inefficiency"]) * 100 for r in mine)
            energy = statistics.median((r["energy_j"] / best[r["seed"]]["energy_j"] - 1) * 100 for r in mine)
            text += f" (gap {points:+.2f} points, energy {energy:+.1f} %)"
        medians.append(text)
    lines.append("| **median** | " + " | ".join(medians) + " |")
    return "\n".join(lines)


def _over_time(row: dict) -> str:
    """Each slot's inefficiency and the time on stations, for a mission over slots ("" otherwise)."""
    if "slots" not in row:
        return ""
    slots = " / ".join(f"{100 * share:.1f}" for share in row["slots"])
    return f" (slots {slots} %; {row['on_station_s']:.0f} s on stations)"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mission", default=str(ROOT / "examples" / "paper.toml"))
    parser.add_argument("--seeds", default="1-10", help="a seed or a range (1-10)")
    parser.add_argument("--methods", default="epos,epos-shortfall,cohda,greedy,random,optimum")
    parser.add_argument("--json", help="write every run's figures here")
    args = parser.parse_args()
    mission = load_mission(args.mission)
    methods = args.methods.split(",")
    rows = []
    with Progress() as progress:
        task = progress.add_task("methods x seeds", total=len(methods) * len(_seeds(args.seeds)))
        for seed in _seeds(args.seeds):
            for name in methods:
                rows.append(_figures(mission, seed, name))
                progress.advance(task)
    print(_table(rows, methods))
    solver = [r["seconds"] for r in rows if r["method"] == "optimum"]
    if solver:
        optimal = all(r.get("energy_status") == "Optimal" for r in rows if r["method"] == "optimum")
        took = f"median {statistics.median(solver):.2f} s per seed (max {max(solver):.2f} s)"
        print(f"\noptimum: {took}, all optimal: {optimal}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2, default=float) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
