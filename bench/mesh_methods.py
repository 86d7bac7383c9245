"""Decentralised methods over the mesh against their in-process runs, over seeds.

For each seed and method (default ``epos,cohda``): ``plan --method M --seed S`` (one process)
and ``launch --plan-only --method M --seed S`` (an agent process per drone over Zenoh on
loopback), then whether every file of ``epos/`` is the same byte for byte, the inefficiency and
planned energy, and the mesh's figures (the phase's seconds, messages, kB). Prints a Markdown
table and the medians; ``--json FILE`` writes the rows.

    python bench/mesh_methods.py [--mission examples/paper.toml] [--seeds 1-10] [--methods epos,cohda]
"""

from __future__ import annotations

import argparse
import json
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

from rich.progress import Progress

ROOT = Path(__file__).resolve().parent.parent
CLI = [sys.executable, "-m", "swarmsense"]


def _seeds(text: str) -> list[int]:
    low, _, high = text.partition("-")
    return list(range(int(low), int(high or low) + 1))


def _run(*args: str) -> None:
    done = subprocess.run([*CLI, *args], capture_output=True, text=True, timeout=600)
    if done.returncode != 0:
        raise SystemExit(f"swarmsense {' '.join(args)}: exit {done.returncode}\n{done.stderr[-2000:]}")


def _row(mission: str, seed: int, method: str, work: Path) -> dict:
    planned, launched = work / f"{method}-{seed}-plan", work / f"{method}-{seed}-mesh"
    _run("plan", mission, "--method", method, "--seed", str(seed), "--out", str(planned))
    _run("launch", mission, "--plan-only", "--method", method, "--seed", str(seed), "--out", str(launched))
    same = all((launched / "epos" / f.name).read_bytes() == f.read_bytes() for f in (planned / "epos").iterdir())
    document = json.loads((launched / "results.json").read_text())
    mesh = document["epos"]["mesh"]
    return {
        "seed": seed, "method": method, "same": same, "inefficiency": document["inefficiency"],
        "energy_j": document["energy_planned_j"], "seconds": document["epos"]["seconds"],
        "messages": mesh["messages"], "kB": mesh["bytes"] / 1000,
    }  # fmt: skip


def _table(rows: list[dict]) -> str:
    lines = ["| seed | method | same as in-process | inefficiency | energy | mesh phase | messages | kB |",
             "|---|---|---|---|---|---|---|---|"]  # fmt: skip
    for r in rows:
        lines.append(
            f"| {r['seed']} | {r['method']} | {'yes' if r['same'] else 'NO'} | {r['inefficiency'] * 100:.2f} % | "
            f"{r['energy_j'] / 1000:.2f} kJ | {r['seconds']:.3f} s | {r['messages']} | {r['kB']:.1f} |"
        )
    for method in dict.fromkeys(r["method"] for r in rows):
        mine = [r for r in rows if r["method"] == method]
        keys = ("inefficiency", "energy_j", "seconds", "messages", "kB")
        med = {k: statistics.median(r[k] for r in mine) for k in keys}
        same = sum(r["same"] for r in mine)
        lines.append(
            f"| **median** | {method} | {same} of {len(mine)} | {med['inefficiency'] * 100:.2f} % "
            f"| {med['energy_j'] / 1000:.2f} kJ | {med['seconds']:.3f} s | {med['messages']:.0f} | {med['kB']:.1f} |"
        )
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mission", default=str(ROOT / "examples" / "paper.toml"))
    parser.add_argument("--seeds", default="1-10", help="a seed or a range (1-10)")
    parser.add_argument("--methods", default="epos,cohda")
    parser.add_argument("--json", help="write every row here")
    args = parser.parse_args()
    methods, seeds = args.methods.split(","), _seeds(args.seeds)
    rows = []
    with tempfile.TemporaryDirectory() as work, Progress() as progress:
        task = progress.add_task("seeds x methods, in-process and over the mesh", total=len(seeds) * len(methods))
        for seed in seeds:
            for method in methods:
                rows.append(_row(args.mission, seed, method, Path(work)))
                progress.advance(task)
    print(_table(rows))
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
