"""How long an operator re-plan holds the drones in the air: ``launch`` of the paper's mission at
x50, a ``swarmsense replan`` once drone 1 has landed (drone 2 is then in the air), and from the
agents' records the real seconds from each drone's ``holding`` to its ``continued`` event.

Usage: .venv/bin/python bench/replan_hold.py [--runs N]
"""

from __future__ import annotations

import argparse
import socket
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from swarmsense.mission.results.records import read_records

PAPER = Path(__file__).resolve().parents[1] / "examples" / "paper.toml"
CLI = [sys.executable, "-m", "swarmsense"]


def one_run(out: Path) -> list[float]:
    with socket.socket() as probe:  # a free loopback port for the launcher's observer to listen on
        probe.bind(("127.0.0.1", 0))
        endpoint = f"tcp/127.0.0.1:{probe.getsockname()[1]}"
    launch = subprocess.Popen(
        [*CLI, "launch", str(PAPER), "--speed", "50", "--out", str(out), "--listen", endpoint],
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL,
    )  # fmt: skip
    try:
        records = out / "agents" / "agent-1" / "records.jsonl"
        for _ in range(1200):
            if records.is_file() and '"kind": "landed"' in records.read_text():
                break
            time.sleep(0.05)
        time.sleep(0.3)  # drone 2 takes off and flies to its first cell
        subprocess.run([*CLI, "replan", "paper", "--connect", endpoint], capture_output=True, timeout=60, check=True)
        launch.wait(timeout=240)
    finally:
        if launch.poll() is None:
            launch.kill()
            launch.wait(10)
    holds = []
    for path in sorted((out / "agents").glob("agent-*/records.jsonl")):
        events = [r for r in read_records(path) if r["event"] == "flight-event"]
        began = next((r["time"] for r in events if r["kind"] == "holding"), None)
        ended = next((r["time"] for r in events if r["kind"] == "continued" and began and r["time"] > began), None)
        if began is not None and ended is not None:
            holds.append(ended - began)
    return holds


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--runs", type=int, default=3)
    args = parser.parse_args()
    holds: list[float] = []
    for _ in range(args.runs):
        with tempfile.TemporaryDirectory() as folder:
            holds += one_run(Path(folder) / "run")
    if holds:
        print(f"hold of an operator re-plan: median {statistics.median(holds):.2f} s, "
              f"{min(holds):.2f}-{max(holds):.2f} s over {len(holds)} held drones in {args.runs} runs")  # fmt: skip
    else:
        print("no drone was holding when the re-plan came (it came between trips)")


if __name__ == "__main__":
    main()
