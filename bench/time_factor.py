"""A time factor the machine can keep: missions on a host that cannot keep the factor asked.

Each case runs ``launch`` and reads the run folder: the exit code, the failed drones and why,
the final inefficiency, the mission time and ``results.json: time_factor`` (the factor achieved,
the real seconds drone time stood still). The cases:

* ``stall``: the paper's mission at x50, the emulator stopped (SIGSTOP) for 2 real seconds once
  the first drone is airborne, with the fleet clock and with ``--fixed-clock`` (the old world);
* ``x200``: the paper's mission at x200;
* ``big``: ``init --drones 100 --grid 10x10 --max-airborne 10`` at x50 beside ``--hogs`` CPU hogs.

Usage: .venv/bin/python bench/time_factor.py [--cases stall,x200,big] [--runs 1] [--hogs 2] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import signal
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from rich.console import Console
from rich.progress import track
from rich.table import Table

PAPER = Path(__file__).resolve().parents[1] / "examples" / "paper.toml"
CLI = [sys.executable, "-m", "swarmsense"]


def _emulator(out: Path) -> int | None:
    """The pid of the run's ``swarmsense emulate`` (its ``--log`` names the run folder)."""
    found = subprocess.run(["pgrep", "-f", f"swarmsense emulate .*{out}"], capture_output=True, text=True)
    pids = [int(p) for p in found.stdout.split()]
    return pids[0] if pids else None


def _airborne(out: Path) -> bool:
    return any('"kind": "takeoff"' in p.read_text(errors="replace") for p in out.glob("agents/agent-*/records.jsonl"))


def launch(mission: Path, out: Path, speed: float, extra: list[str], stall_s: float = 0.0) -> dict:
    """One ``launch``; with ``stall_s``, the emulator is stopped that long once a drone is airborne."""
    began = time.monotonic()
    command = [*CLI, "launch", str(mission), "--speed", f"{speed:g}", "--out", str(out), "--no-record", *extra]
    proc = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    stalled = 0.0
    try:
        if stall_s:
            deadline = time.monotonic() + 300
            while proc.poll() is None and time.monotonic() < deadline and not _airborne(out):
                time.sleep(0.05)
            time.sleep(1.0)
            pid = _emulator(out.resolve())
            if pid is not None and proc.poll() is None:
                os.kill(pid, signal.SIGSTOP)
                time.sleep(stall_s)
                os.kill(pid, signal.SIGCONT)
                stalled = stall_s
        code = proc.wait(3600)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(10)
    row = {"exit": code, "wall_s": round(time.monotonic() - began, 1), "stalled_s": stalled}
    path = out / "results.json"
    if path.is_file():
        document = json.loads(path.read_text())
        errors = [d.get("error") for d in document["drones"] if d["id"] in document.get("failed_drones", [])]
        row.update(
            failed=document.get("failed_drones", []),
            errors=sorted({str(e) for e in errors}),
            inefficiency=document.get("final_inefficiency"),
            mission_s=document.get("mission_s"),
            rounds=len(document.get("rounds", [])),
            cascades=len(document.get("cascades", [])),
            time_factor=document.get("time_factor"),
        )
    else:
        row["stderr"] = (proc.stderr.read() if proc.stderr else "")[-400:]
    return row


def _hogs(count: int) -> list[subprocess.Popen]:
    return [subprocess.Popen([sys.executable, "-c", "while True: pass"]) for _ in range(count)]


def cases(names: list[str], runs: int, hogs: int, work: Path) -> list[dict]:
    todo: list[tuple[str, Path, float, list[str], float, int]] = []
    if "stall" in names:
        todo += [
            ("stall, fleet clock", PAPER, 50.0, [], 2.0, 0),
            ("stall, --fixed-clock", PAPER, 50.0, ["--fixed-clock"], 2.0, 0),
        ]
    if "x200" in names:
        todo.append(("x200", PAPER, 200.0, [], 0.0, 0))
    if "big" in names:
        big = work / "big.toml"
        subprocess.run([*CLI, "init", str(big), "--drones", "100", "--grid", "10x10", "--max-airborne", "10"],
                       check=True, capture_output=True)  # fmt: skip
        todo.append((f"100 drones, {hogs} hogs", big, 50.0, [], 0.0, hogs))
    rows = []
    for k, (name, mission, speed, extra, stall, hog_count) in enumerate(
        track([c for c in todo for _ in range(runs)], description="launches")
    ):
        hogging = _hogs(hog_count)
        try:
            row = launch(mission, work / f"run{k}", speed, extra, stall)
        finally:
            for hog in hogging:
                hog.kill()
                hog.wait(10)
        rows.append({"case": name, "speed": speed, **row})
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--cases", default="stall,x200,big")
    parser.add_argument("--runs", type=int, default=1)
    parser.add_argument("--hogs", type=int, default=2)
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory(prefix="time-factor-") as tmp:
        rows = cases(args.cases.split(","), args.runs, args.hogs, Path(tmp))
    table = Table(title="a time factor the machine can keep")
    for column in (
        "case",
        "exit",
        "failed",
        "inefficiency %",
        "mission s",
        "wall s",
        "achieved (median, min)",
        "held s",
        "cascades",
    ):
        table.add_column(column)
    for r in rows:
        factor = r.get("time_factor") or {}
        achieved = (
            "-"
            if factor.get("achieved_median") is None
            else f"x{factor['achieved_median']:g}, x{factor['achieved_min']:g}"
        )
        table.add_row(
            r["case"], str(r["exit"]), str(len(r.get("failed", []))),
            "-" if r.get("inefficiency") is None else f"{100 * r['inefficiency']:.1f}",
            "-" if r.get("mission_s") is None else f"{r['mission_s']:.0f}", f"{r['wall_s']:.0f}", achieved,
            "-" if factor.get("held_s") is None else f"{factor['held_s']:g}", str(r.get("cascades", "-")),
        )  # fmt: skip
    Console().print(table)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
