"""Worlds apart, measured: emulated missions side by side on one machine.

* ``--part twins``: two ``init``-written paper missions launched at the same instant at x50, the
  run folder left to its default (the second becomes ``-2``): both exit codes, the drones landed
  in each, whether each ``emulator.json`` holds only its own ten, and the wall time of the pair
  against one launch alone.
* ``--part sweep``: ``experiment`` of 2 missions x 2 seeds flown at x50, with ``--workers 1`` and
  ``--workers 2``: the wall times, their ratio, and whether the two tables have the same rows (the
  cells and everything planned: the flights themselves vary with the machine's timing).

Usage: .venv/bin/python bench/worlds.py [--part twins|sweep|all] [--json FILE]
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import tempfile
import time
from pathlib import Path

CLI = [sys.executable, "-m", "swarmsense"]
PLANNED = ("mission", "method", "seed", "drones", "rss", "inefficiency", "energy_planned_j", "planned_s")


def _launches(work: Path, count: int) -> tuple[float, list[dict]]:
    """``count`` launches of one init-written mission started together in ``work``: wall s, each one's figures."""
    mission = work / "paper.toml"
    if not mission.exists():
        subprocess.run([*CLI, "init", str(mission)], check=True, capture_output=True)
    began = time.monotonic()
    running = [subprocess.Popen([*CLI, "launch", str(mission), "--speed", "50"], cwd=work,
                                stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
               for _ in range(count)]  # fmt: skip
    errors = [p.communicate(timeout=900)[1] for p in running]
    wall = time.monotonic() - began
    figures = []
    for k, process in enumerate(running):
        folder = work / "runs" / ("paper-launch" if k == 0 else f"paper-launch-{k + 1}")
        document = json.loads((folder / "results.json").read_text()) if (folder / "results.json").is_file() else {}
        log = json.loads((folder / "emulator.json").read_text()) if (folder / "emulator.json").is_file() else {}
        hosts = sorted(key for key in log if key != "airspace")
        figures.append({
            "exit": process.returncode, "folder": folder.name,
            "landed": sum(d.get("flight") == "landed" for d in document.get("drones", [])),
            "emulated_hosts": len(hosts), "block": sorted({h.rsplit(".", 1)[0] for h in hosts}),
            "time_factor": (document.get("time_factor") or {}).get("achieved_median"),
            "error": errors[k].strip().splitlines()[-1:] if process.returncode else [],
        })  # fmt: skip
    return wall, figures


def twins() -> dict:
    with tempfile.TemporaryDirectory() as one, tempfile.TemporaryDirectory() as two:
        alone, _ = _launches(Path(one), 1)
        together, figures = _launches(Path(two), 2)
    blocks = [set(f["block"]) for f in figures]
    return {"alone_s": round(alone, 1), "together_s": round(together, 1), "launches": figures,
            "disjoint": not (blocks[0] & blocks[1])}  # fmt: skip


def _sweep(work: Path, workers: int) -> tuple[float, list[dict]]:
    sweep = work / "sweep.toml"
    sweep.write_text('[experiment]\nmissions = ["paper", "traffic"]\nmethods = ["epos"]\nseeds = [1, 2]\nfly = true\n')
    out = work / f"out-{workers}"
    began = time.monotonic()
    done = subprocess.run([*CLI, "experiment", str(sweep), "--out", str(out), "--workers", str(workers)],
                          capture_output=True, text=True, timeout=3600)  # fmt: skip
    wall = time.monotonic() - began
    if done.returncode != 0:
        raise SystemExit(f"experiment --workers {workers} exited {done.returncode}: {done.stderr[-2000:]}")
    with open(out / "results.csv", encoding="utf-8") as handle:
        rows = sorted(csv.DictReader(handle), key=lambda r: (r["mission"], r["seed"]))
    return wall, rows


def sweep() -> dict:
    with tempfile.TemporaryDirectory() as work:
        one, rows_one = _sweep(Path(work), 1)
        two, rows_two = _sweep(Path(work), 2)
    same = [{k: r[k] for k in PLANNED if k in r} for r in rows_one] == [
        {k: r[k] for k in PLANNED if k in r} for r in rows_two
    ]
    return {"workers_1_s": round(one, 1), "workers_2_s": round(two, 1), "ratio": round(two / one, 2),
            "cells": len(rows_two), "same_rows": same,
            "landed": [r.get("final_inefficiency") for r in rows_two]}  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--part", choices=["twins", "sweep", "all"], default="all")
    parser.add_argument("--json", help="write the figures here too")
    args = parser.parse_args()
    figures = {}
    if args.part in ("twins", "all"):
        figures["twins"] = twins()
        print(json.dumps(figures["twins"], indent=1), flush=True)
    if args.part in ("sweep", "all"):
        figures["sweep"] = sweep()
        print(json.dumps(figures["sweep"], indent=1), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(figures, indent=1) + "\n", encoding="utf-8")


if __name__ == "__main__":
    main()
