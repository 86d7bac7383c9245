"""How launch grows with the fleet: 10, 30, 100 and 300 drones on maps that grow with them.

For each fleet (``scaled.scaled_mission``: ~1 cell per drone, the paper's cells), ``swarmsense
launch --plan-only`` with the default layout (``launch`` sizes itself), and from the run folder
and the processes:

* launch (s): wall time of the command, start to exit;
* join (s): from the start until the last agent joined the round (its ``joined`` record);
* EPOS (s) and per iteration (ms); messages and kB per iteration (every process's sends);
* processes, and the peak RSS of an agent process (mean and largest; sampled from /proc);

and for the fleets up to ``--fly-max`` (100), the same mission flown at x50 with
``execution.max_airborne = 10``: mission time (virtual s), wall time, CPU seconds of every
process (agents and emulator), airspace conflicts, final inefficiency, and the emulator's peak
RSS and CPU (its share of one core over the wall time).

Writes the table (stdout, ``--json``) and ``bench/scale.png``: each cost against the fleet size.

Usage: .venv/bin/python bench/scale.py [--sizes 10,30,100,300] [--fly-max 100] [--json FILE]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

from rich.console import Console
from rich.table import Table

from swarmsense.mission.model.scaled import scaled_mission
from swarmsense.mission.results.records import read_records

HERE = Path(__file__).resolve().parent
CLI = [sys.executable, "-m", "swarmsense"]
PAGE_KB = os.sysconf("SC_PAGE_SIZE") / 1024
TICKS = os.sysconf("SC_CLK_TCK")


class Sampler:
    """Peak RSS of every descendant of this process, by pid, and what it runs (agent / emulator)."""

    def __init__(self) -> None:
        self.peak_kb: dict[int, float] = {}
        self.cpu_s: dict[int, float] = {}
        self.kind: dict[int, str] = {}
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> Sampler:
        self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        self._thread.join(5)

    def _run(self) -> None:
        me = os.getpid()
        while not self._stop.wait(0.25):
            parents: dict[int, int] = {}
            for entry in os.scandir("/proc"):
                if not entry.name.isdigit():
                    continue
                try:
                    stat = Path(entry.path, "stat").read_text()
                    rss_pages = int(Path(entry.path, "statm").read_text().split()[1])
                except OSError:
                    continue
                pid = int(entry.name)
                parents[pid] = int(stat.rsplit(")", 1)[1].split()[1])
                if pid in self.kind or self._descends(pid, me, parents):
                    if pid not in self.kind:
                        try:
                            argv = Path(entry.path, "cmdline").read_bytes().split(b"\0")
                        except OSError:
                            continue
                        words = [a.decode(errors="replace") for a in argv]
                        self.kind[pid] = next((w for w in ("agent", "emulate", "launch") if w in words), "other")
                    self.peak_kb[pid] = max(self.peak_kb.get(pid, 0.0), rss_pages * PAGE_KB)
                    fields = stat.rsplit(")", 1)[1].split()
                    self.cpu_s[pid] = (int(fields[11]) + int(fields[12])) / TICKS

    @staticmethod
    def _descends(pid: int, ancestor: int, parents: dict[int, int]) -> bool:
        for _ in range(8):
            pid = parents.get(pid, 0)
            if pid == ancestor:
                return True
            if pid <= 1:
                return False
        return False

    def peaks(self, kind: str) -> list[float]:
        return [kb / 1024 for pid, kb in self.peak_kb.items() if self.kind.get(pid) == kind]

    def cpu(self, kind: str) -> float:
        """CPU seconds of the processes of ``kind`` (as last sampled: up to 0.25 s before each exited)."""
        return sum(s for pid, s in self.cpu_s.items() if self.kind.get(pid) == kind)


def cpu_of_children() -> float:
    usage = os.times()
    return usage.children_user + usage.children_system


def plan_case(work: Path, drones: int) -> dict:
    mission = work / f"scale{drones}.toml"
    mission.write_text(scaled_mission(drones), encoding="utf-8")
    out = work / f"plan{drones}"
    started = time.monotonic()
    with Sampler() as sampler:
        done = subprocess.run(
            [*CLI, "launch", str(mission), "--plan-only", "--out", str(out), "--no-record"],
            capture_output=True,
            text=True,
            timeout=1800,
        )
    wall = time.monotonic() - started
    if done.returncode != 0:
        return {"drones": drones, "error": done.stderr.strip().splitlines()[-1:]}
    document = json.loads((out / "results.json").read_text())
    joined = [
        r["monotonic"]
        for d in range(1, drones + 1)
        for r in read_records(out / "agents" / f"agent-{d}" / "records.jsonl")
        if r["event"] == "joined"
    ]
    mesh = document["epos"]["mesh"]
    iterations = document["epos"]["iterations"]
    agents = sampler.peaks("agent")
    return {
        "drones": drones,
        "cells": len(document["required_s"]),
        "processes": mesh["processes"],
        "agents_per_process": mesh["agents_per_process"],
        "launch_s": wall,
        "join_s": max(joined) - started,
        "epos_s": document["epos"]["seconds"],
        "ms_per_iteration": document["epos"]["seconds"] / iterations * 1000,
        "messages_per_iteration": mesh["messages_per_iteration"],
        "kb_per_iteration": mesh["bytes_per_iteration"] / 1000,
        "agent_rss_mb_mean": sum(agents) / len(agents) if agents else None,
        "agent_rss_mb_max": max(agents) if agents else None,
        "inefficiency": document["inefficiency"],
        "returned": _returned(out, drones),
    }


def fly_case(work: Path, drones: int) -> dict:
    mission = work / f"fly{drones}.toml"
    mission.write_text(scaled_mission(drones, max_airborne=10, mission_id=f"fly{drones}"), encoding="utf-8")
    out = work / f"fly{drones}"
    cpu_before = cpu_of_children()
    started = time.monotonic()
    with Sampler() as sampler:
        done = subprocess.run(
            [*CLI, "launch", str(mission), "--speed", "50", "--out", str(out), "--no-record"],
            capture_output=True,
            text=True,
            timeout=3600,
        )
    wall = time.monotonic() - started
    if not (out / "results.json").is_file():
        return {"drones": drones, "fly_error": done.stderr.strip().splitlines()[-1:]}
    document = json.loads((out / "results.json").read_text())
    emulator = json.loads((out / "emulator.json").read_text())
    landed = sum(1 for d in document["drones"] if d.get("status") in ("landed", "skipped", None))
    emulators = sampler.peaks("emulate")
    return {
        "drones": drones,
        "fly_exit": done.returncode,
        "mission_s": document.get("mission_s"),
        "fly_wall_s": wall,
        "fly_cpu_s": cpu_of_children() - cpu_before,
        "conflicts": len(emulator.get("airspace", {}).get("conflicts", [])),
        "final_inefficiency": document.get("final_inefficiency"),
        "failed_drones": document.get("failed_drones", []),
        "down": landed,
        "emulator_rss_mb": max(emulators) if emulators else None,
        "emulator_cpu_s": sampler.cpu("emulate"),
        "emulator_cpu_share": sampler.cpu("emulate") / wall,
    }


def _returned(out: Path, drones: int) -> int:
    """Tokens that vanished and came back during the round (slow members that were not lost)."""
    total = 0
    for d in range(1, drones + 1):
        done = [r for r in read_records(out / "agents" / f"agent-{d}" / "records.jsonl") if r["event"] == "done"]
        total += done[-1].get("returned", 0) if done else 0
    return total


def plot(rows: list[dict], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    planned = [r for r in rows if "epos_s" in r]
    flown = [r for r in rows if r.get("mission_s") is not None]
    fig, axes = plt.subplots(1, 3, figsize=(13, 4))
    n = [r["drones"] for r in planned]
    axes[0].plot(n, [r["launch_s"] for r in planned], "o-", label="launch (wall)")
    axes[0].plot(n, [r["join_s"] for r in planned], "s-", label="join")
    axes[0].plot(n, [r["epos_s"] for r in planned], "^-", label="EPOS")
    axes[0].set_ylabel("seconds")
    axes[0].set_title("planning (--plan-only)")
    axes[1].plot(n, [r["messages_per_iteration"] for r in planned], "o-", label="messages / iteration")
    axes[1].plot(n, [r["kb_per_iteration"] for r in planned], "s-", label="kB / iteration")
    axes[1].plot(n, [r["agent_rss_mb_max"] for r in planned], "^-", label="largest agent process (MB)")
    axes[1].set_title("traffic and memory")
    if flown:
        m = [r["drones"] for r in flown]
        axes[2].plot(m, [r["fly_wall_s"] for r in flown], "o-", label="wall (s)")
        axes[2].plot(m, [r["fly_cpu_s"] for r in flown], "s-", label="CPU of all processes (s)")
        axes[2].plot(m, [r["mission_s"] / 50 for r in flown], "^-", label="mission time / 50")
    axes[2].set_title("flown at x50, 10 in the air")
    for ax in axes:
        ax.set_xscale("log")
        ax.set_xlabel("drones")
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(path, dpi=110)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", default="10,30,100,300")
    parser.add_argument("--fly-max", type=int, default=100, help="fly the fleets up to this size (0: none)")
    parser.add_argument("--json", help="also write the rows here")
    parser.add_argument("--plot", default=str(HERE / "scale.png"))
    args = parser.parse_args()
    sizes = [int(s) for s in args.sizes.split(",")]
    console = Console(width=200)
    rows: list[dict] = []
    with tempfile.TemporaryDirectory(prefix="scale-") as tmp:
        work = Path(tmp)
        for drones in sizes:
            console.print(f"{drones} drones: planning", highlight=False)
            row = plan_case(work, drones)
            if drones <= args.fly_max:
                console.print(f"{drones} drones: flying at x50", highlight=False)
                row.update(fly_case(work, drones))
            rows.append(row)
            console.print(json.dumps(row), highlight=False, soft_wrap=True)
    table = Table(title="launch against the fleet size (2-core host)")
    columns = [
        ("drones", "drones", "{}"), ("cells", "cells", "{}"), ("processes", "proc.", "{}"),
        ("launch_s", "launch s", "{:.1f}"), ("join_s", "join s", "{:.1f}"), ("epos_s", "EPOS s", "{:.2f}"),
        ("ms_per_iteration", "ms/iter", "{:.1f}"), ("messages_per_iteration", "msgs/iter", "{:.0f}"),
        ("kb_per_iteration", "kB/iter", "{:.1f}"), ("agent_rss_mb_max", "agent MB", "{:.0f}"),
        ("mission_s", "mission s", "{:.0f}"), ("fly_wall_s", "flown wall s", "{:.0f}"),
        ("fly_cpu_s", "flown CPU s", "{:.0f}"), ("conflicts", "conflicts", "{}"),
        ("final_inefficiency", "final ineff.", "{:.1%}"),
    ]  # fmt: skip
    for _, title, _ in columns:
        table.add_column(title, justify="right")
    for row in rows:
        table.add_row(*(fmt.format(row[k]) if row.get(k) is not None else "-" for k, _, fmt in columns))
    console.print(table)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2) + "\n", encoding="utf-8")
    plot(rows, Path(args.plot))
    console.print(f"wrote {args.plot}")


if __name__ == "__main__":
    main()
