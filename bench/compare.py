"""What each process weighs and how fast EPOS runs, against an earlier commit, interleaved.

A machine's speed drifts by 2-3x from one day to the next (``docs/benchmarks.md``), so a figure
is only worth its ratio to another measured beside it. This builds the earlier commit once (its
files from ``git archive`` and its own virtual environment, kept in ``~/.cache/swarmsense/compare``),
then measures both, turn about (base, this checkout, base, ...), ``--repeat`` times:

* ``help``: ``swarmsense --help``, wall time and peak memory of the process;
* ``agent``: one agent process of a one-drone mission with ``--plan-only``: its start-up (spawned
  to its ``mesh-open`` record: imports, plans, the Zenoh session), its peak memory over the
  whole run, and the run start to exit (``run_s``: planning alone, then its end);
* ``epos``: EPOS in one process, 1,000 agents x 16 plans x 100 dims x 40 iterations on the
  in-memory bus (``bench/epos_inprocess.py``'s problem), wall time and peak memory;
* ``mesh``: ``launch examples/paper.toml --plan-only``, the paper's 10 agents in 10 processes
  over Zenoh: the EPOS phase per iteration as the launcher measures it.

Medians, and this checkout's over the base's (under 1 is better).

    python bench/compare.py [--base 90288be] [--repeat 5] [--parts help,agent,epos,mesh] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import re
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from rich.console import Console
from rich.progress import track
from rich.table import Table

ROOT = Path(__file__).resolve().parents[1]
CACHE = Path(os.environ.get("XDG_CACHE_HOME", Path.home() / ".cache")) / "swarmsense" / "compare"
PARTS = ("help", "agent", "epos", "mesh")
EPOS_CODE = """
import json, resource, sys, time
import numpy as np
from {prefix}agents.memory_bus import MemoryBus
from {prefix}agents.params import EposParams
from {prefix}agents.run import build_agents
rng = np.random.default_rng(2026)
plans = [rng.normal(size=(16, 100)) for _ in range(1000)]
scores = [np.zeros(16) for _ in range(1000)]
params = EposParams(num_iterations=40, num_children=2, global_cost="VAR", local_cost="INDEX")
began = time.perf_counter()
agents, _ = build_agents(plans, scores, params)
MemoryBus(agents).run()
print(json.dumps({"s": time.perf_counter() - began, "selected": [a.selected for a in agents]}))
"""


@dataclass(frozen=True)
class Side:
    """One version: its source tree and the Python that has it installed."""

    name: str
    tree: Path
    python: Path

    @property
    def cli(self) -> list[str]:
        """Its console script (older versions have no ``python -m swarmsense``)."""
        return [str(self.python.parent / "swarmsense")]

    @property
    def prefix(self) -> str:
        """Where its modules live: ``swarmsense.agents`` now, top-level ``agents`` before the package."""
        return "swarmsense." if (self.tree / "swarmsense").is_dir() else ""


def prepare_base(commit: str, console: Console) -> Side:
    """The earlier commit's files and a virtual environment with it installed (kept between runs)."""
    sha = subprocess.run(["git", "-C", str(ROOT), "rev-parse", commit], capture_output=True, text=True,
                         check=True, timeout=30).stdout.strip()  # fmt: skip
    tree = CACHE / sha[:12]
    python = tree / ".venv" / "bin" / "python"
    if not (tree / ".ready").is_file():
        console.print(f"building {commit} ({sha[:12]}) in {tree}: its files and a virtual environment")
        shutil.rmtree(tree, ignore_errors=True)
        tree.mkdir(parents=True)
        archive = subprocess.run(["git", "-C", str(ROOT), "archive", sha], capture_output=True, check=True, timeout=60)
        subprocess.run(["tar", "-x", "-C", str(tree)], input=archive.stdout, check=True, timeout=60)
        subprocess.run([sys.executable, "-m", "venv", str(tree / ".venv")], check=True, timeout=120)
        subprocess.run([str(python), "-m", "pip", "install", "--quiet", "-e", str(tree)], check=True, timeout=900)
        (tree / ".ready").write_text(sha + "\n")
    return Side(f"base {commit}", tree, python)


def _run(argv: list[str], cwd: Path, timeout: float = 600) -> tuple[float, float, str]:
    """(wall s, peak RSS MB, stdout) of one process, from its own resource usage (``wait4``)."""
    began = time.perf_counter()
    with tempfile.TemporaryFile() as out:
        proc = subprocess.Popen(argv, cwd=cwd, stdout=out, stderr=subprocess.DEVNULL)
        deadline = began + timeout
        pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
        while pid == 0 and time.perf_counter() < deadline:  # bounded by the timeout
            time.sleep(0.005)
            pid, status, usage = os.wait4(proc.pid, os.WNOHANG)
        if pid == 0:
            proc.kill()
            pid, status, usage = os.wait4(proc.pid, 0)
        proc.returncode = os.waitstatus_to_exitcode(status)  # (reaped here: Popen must not wait again)
        wall = time.perf_counter() - began
        out.seek(0)
        text = out.read().decode("utf-8", "replace")
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(argv[:4])} ...: exit {proc.returncode}")
    return wall, usage.ru_maxrss / 1024, text


def _one_drone(side: Side, folder: Path) -> Path:
    """The side's own paper mission with drone 1 alone (its file format as that version reads it)."""
    text = (side.tree / "examples" / "paper.toml").read_text()
    text = re.sub(r"^\s*\{\s*id\s*=\s*(?!1\s*,)\d+\s*,[^\n]*\n", "", text, flags=re.M)
    path = folder / "one.toml"
    path.write_text(text)
    return path


def measure(side: Side, part: str, work: Path) -> dict[str, float]:
    cli = side.cli
    if part == "help":
        wall, peak, _ = _run([*cli, "--help"], work)
        return {"s": wall, "mb": peak}
    if part == "agent":
        mission = _one_drone(side, work)
        out = work / f"agent-{time.monotonic_ns()}"
        spawned = time.time()
        wall, peak, _ = _run([*cli, "agent", str(mission), "--drone", "1", "--plan-only", "--out", str(out)], work)
        records = [json.loads(line) for line in (out / "agent-1" / "records.jsonl").read_text().splitlines()]
        opened = next(r["time"] for r in records if r["event"] == "mesh-open")
        return {"s": opened - spawned, "mb": peak, "run_s": wall}
    if part == "epos":
        wall, peak, text = _run([str(side.python), "-c", EPOS_CODE.replace("{prefix}", side.prefix)], work)
        result = json.loads(text.strip().splitlines()[-1])
        return {"s": result["s"], "mb": peak, "selected": hash(tuple(result["selected"]))}
    out = work / f"mesh-{time.monotonic_ns()}"
    _run([*cli, "launch", str(side.tree / "examples" / "paper.toml"), "--plan-only", "--out", str(out)], work)
    document = json.loads((out / "results.json").read_text())
    return {"ms_per_iteration": document["epos"]["seconds"] / document["epos"]["iterations"] * 1000}


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--base", default="90288be", help="the earlier commit (default 90288be)")
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--parts", default=",".join(PARTS), help=f"comma-separated, of {', '.join(PARTS)}")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    parts = [p for p in args.parts.split(",") if p]
    unknown = set(parts) - set(PARTS)
    if unknown:
        parser.error(f"unknown parts {sorted(unknown)}; expected some of {', '.join(PARTS)}")
    console = Console()
    sides = [prepare_base(args.base, console), Side("this checkout", ROOT, Path(sys.executable))]
    figures: dict[str, dict[str, list[dict[str, float]]]] = {p: {s.name: [] for s in sides} for p in parts}
    with tempfile.TemporaryDirectory() as tmp:
        turns = [(r, part, side) for r in range(args.repeat) for part in parts for side in sides]
        for _, part, side in track(turns, description="measuring, turn about", console=console):
            figures[part][side.name].append(measure(side, part, Path(tmp)))
    table = Table(title=f"this checkout against {args.base}: medians of {args.repeat}, interleaved")
    for column in ("part", "figure", sides[0].name, "this checkout", "ratio"):
        table.add_column(column)
    summary = {}
    for part in parts:
        keys = [k for k in figures[part][sides[0].name][0] if k != "selected"]
        for key in keys:
            base, head = (statistics.median(m[key] for m in figures[part][s.name]) for s in sides)
            summary[f"{part}.{key}"] = {"base": base, "head": head, "ratio": head / base}
            table.add_row(part, key, f"{base:.3g}", f"{head:.3g}", f"{head / base:.2f}x")
        if part == "epos":  # both must choose the same plans: the comparison is of one algorithm
            same = {m["selected"] for s in sides for m in figures[part][s.name]}
            table.add_row("epos", "same selections", "", "", "yes" if len(same) == 1 else "NO")
            summary["epos.same_selections"] = len(same) == 1
    console.print(table)
    if args.json:
        args.json.write_text(json.dumps({"base": args.base, "repeat": args.repeat, "figures": summary}, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
