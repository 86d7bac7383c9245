"""Parallel trips against one at a time: ``launch`` of the paper's mission at x50 with
``execution.max_airborne`` = 1 and = 10 (and, with ``--silent``, 10 with drone 5 going silent
20 s into its trip), and from ``results.json``, ``emulator.json`` and the agents' records:

* ``mission_s`` (virtual seconds, first takeoff to last landing) and its share of the sequential one,
* the airspace conflicts the emulator logged and the closest two airborne drones came,
* the seconds drones hovered waiting for airspace, and waited on their pads,
* the airspace messages per span (every put, republications included; and the changes alone),
* the final inefficiency.

Usage: .venv/bin/python bench/parallel_mission.py [--silent] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import tempfile
from pathlib import Path

from rich.console import Console
from rich.table import Table

from swarmsense.mission.results.records import read_records

PAPER = Path(__file__).resolve().parents[1] / "examples" / "paper.toml"
CLI = [sys.executable, "-m", "swarmsense"]


def one_case(work: Path, name: str, max_airborne: int, inject: list[str]) -> dict:
    mission = work / f"{name}.toml"
    mission.write_text(PAPER.read_text() + f"\n[execution]\nmax_airborne = {max_airborne}\n")
    out = work / name
    command = [*CLI, "launch", str(mission), "--speed", "50", "--out", str(out)]
    for fault in inject:
        command += ["--inject", fault]
    subprocess.run(command, capture_output=True, text=True, timeout=900)
    document = json.loads((out / "results.json").read_text())
    airspace = json.loads((out / "emulator.json").read_text())["airspace"]
    messages = changes = spans = 0
    for agent in sorted((out / "agents").glob("agent-*")):
        for record in read_records(agent / "records.jsonl"):
            if record["event"] == "airspace":
                messages += record["messages"]
                changes += record["changes"]
                spans += record["spans"]
    return {
        "case": name,
        "mission_s": document["mission_s"],
        "conflicts": len(airspace["conflicts"]),
        "min_separation_cm": airspace["min_separation_cm"],
        "waiting_airspace_s": sum(d.get("waiting_airspace_s", 0.0) for d in document["drones"]),
        "takeoff_wait_s": sum(d.get("takeoff_wait_s", 0.0) for d in document["drones"]),
        "messages_per_span": messages / spans if spans else None,
        "changes_per_span": changes / spans if spans else None,
        "final_inefficiency": document["final_inefficiency"],
        "failed": document["failed_drones"],
        "rounds": len(document["rounds"]),
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--silent", action="store_true", help="also the case with drone 5 going silent")
    parser.add_argument("--json", type=Path, help="write the figures here")
    args = parser.parse_args()
    cases = [("one-at-a-time", 1, []), ("ten-at-once", 10, [])]
    if args.silent:
        cases.append(("ten-drone-5-silent", 10, ["drone-silent:5:20"]))
    console = Console(width=150)  # twelve columns
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for name, airborne, inject in cases:
            with console.status(f"flying {name} (x50)"):
                rows.append(one_case(Path(tmp), name, airborne, inject))
    sequential = rows[0]["mission_s"]
    table = Table(title="the paper's mission at x50")
    for column in ("case", "mission s", "of sequential", "conflicts", "closest cm", "hover-wait s",
                   "pad-wait s", "msgs/span", "changes/span", "inefficiency", "failed", "rounds"):  # fmt: skip
        table.add_column(column)
    for row in rows:
        per = row["messages_per_span"]
        table.add_row(
            row["case"], f"{row['mission_s']:.0f}", f"{row['mission_s'] / sequential:.0%}", str(row["conflicts"]),
            str(row["min_separation_cm"]), f"{row['waiting_airspace_s']:.0f}", f"{row['takeoff_wait_s']:.0f}",
            "-" if per is None else f"{per:.1f}", "-" if per is None else f"{row['changes_per_span']:.1f}",
            f"{row['final_inefficiency']:.2%}", str(row["failed"]), str(row["rounds"]),
        )  # fmt: skip
    console.print(table)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=2) + "\n", encoding="utf-8")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
