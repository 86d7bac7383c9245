"""A mission over slots flown on emulated drones: coordinated and greedy, with and without its
stations, at two time factors (issue "Longer missions": its flown Must-shows).

Each case is one ``swarmsense launch`` (a run folder under ``--out``); the table gives per case the
inefficiency of each slot (sensed against required), the measured energy, the time on stations,
the lowest battery at a landing, the stations' most drones at once, the airspace's conflicts and
the mission's drone seconds; then whether the two time factors flew the same sorties (slot, cells,
station) and visits (slot, cell, in order) for every drone. Each launch's emulated world is on
addresses of its own (issue "Worlds apart"): anything else may run beside it.

    python bench/slots_flown.py --mission examples/charging.toml --out /tmp/slots-bench
"""

from __future__ import annotations

import argparse
import json
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

from rich.progress import Progress

CASES = (
    ("coordinated x50", ("--method", "cohda", "--speed", "50"), True),
    ("coordinated x10", ("--method", "cohda", "--speed", "10"), True),
    ("epos x50", ("--method", "epos", "--speed", "50"), True),
    ("greedy x50", ("--method", "greedy", "--speed", "50"), True),
    ("no stations x50", ("--method", "cohda", "--speed", "50"), False),
)


def _without_stations(mission: Path, folder: Path) -> Path:
    text = mission.read_text(encoding="utf-8")
    path = folder / f"{mission.stem}-no-stations.toml"
    path.write_text(text[: text.index("[[stations]]")], encoding="utf-8")
    return path


def _fly(mission: Path, out: Path, extra: tuple[str, ...]) -> tuple[dict[str, Any], float]:
    began = time.monotonic()
    done = subprocess.run(
        [sys.executable, "-m", "swarmsense", "launch", str(mission), "--out", str(out), "--no-record", *extra],
        capture_output=True, text=True, timeout=1800,
    )  # fmt: skip
    if not (out / "results.json").is_file():
        raise SystemExit(f"{out}: no results.json (exit {done.returncode}): {done.stderr[-2000:]}")
    return json.loads((out / "results.json").read_text()), time.monotonic() - began


def summary(document: dict[str, Any], out: Path, wall_s: float) -> dict[str, Any]:
    sorties = [s for d in document["drones"] for s in d.get("sorties", [])]
    landings = [s["battery_landing"] for s in sorties if s.get("battery_landing") is not None]
    emulator = json.loads((out / "emulator.json").read_text())
    return {
        "slots_inefficiency": [round(s["inefficiency"], 4) for s in document["slots"]],
        "inefficiency": round(document["final_inefficiency"], 4),
        "energy_measured_kj": round(document["energy_measured_j"] / 1000.0, 2),
        "on_station_s": round(document.get("on_station_s", 0.0), 1),
        "lowest_landing_battery": min(landings, default=None),
        "sorties": len(sorties),
        "stations_most_at_once": [s.get("most_at_once") for s in document["stations"]],
        "conflicts": len(emulator["airspace"]["conflicts"]),
        "mission_s": round(document["mission_s"], 1),
        "waiting_airspace_s": round(document["waiting_airspace_s"], 1),
        "wall_s": round(wall_s, 1),
    }


def flown_shape(document: dict[str, Any]) -> dict[int, Any]:
    """Per drone: its sorties (slot, cells, station) and its visits (slot, cell), in order."""
    return {
        d["id"]: {
            "sorties": [(s["slot"], tuple(s["cells"]), s["station"], s["status"]) for s in d.get("sorties", [])],
            "visits": [(v.get("slot"), v["cell"]) for v in d.get("visits", [])],
        }
        for d in document["drones"]
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--mission", type=Path, default=Path("examples/charging.toml"))
    parser.add_argument("--out", type=Path, default=Path("/tmp/slots-bench"))
    parser.add_argument("--json", type=Path, default=None)
    args = parser.parse_args()
    args.out.mkdir(parents=True, exist_ok=True)
    rows: dict[str, dict[str, Any]] = {}
    shapes: dict[str, dict[int, Any]] = {}
    with Progress() as progress:
        task = progress.add_task("flights", total=len(CASES))
        for name, extra, stations in CASES:
            mission = args.mission if stations else _without_stations(args.mission, args.out)
            out = args.out / name.replace(" ", "-")
            document, wall = _fly(mission, out, extra)
            rows[name], shapes[name] = summary(document, out, wall), flown_shape(document)
            progress.advance(task)
    same = shapes["coordinated x50"] == shapes["coordinated x10"]
    print("| case | per slot unsensed | in all | measured kJ | on stations s | lowest landing % | sorties |"
          " most at once | conflicts | mission s | waiting in the air s | wall s |")  # fmt: skip
    print("|---|---|---|---|---|---|---|---|---|---|---|---|")
    for name, r in rows.items():
        slots = " / ".join(f"{100 * x:.1f}" for x in r["slots_inefficiency"])
        cells = [f"{slots} %", f"{100 * r['inefficiency']:.1f} %", r["energy_measured_kj"], r["on_station_s"],
                 r["lowest_landing_battery"], r["sorties"], r["stations_most_at_once"], r["conflicts"],
                 r["mission_s"], r["waiting_airspace_s"], r["wall_s"]]  # fmt: skip
        print(f"| {name} | " + " | ".join(str(c) for c in cells) + " |")
    print(f"\nx10 and x50 flew the same sorties and visits: {same}")
    if not same:
        for drone in shapes["coordinated x50"]:
            print(drone, shapes["coordinated x50"][drone], shapes["coordinated x10"].get(drone))
    if args.json is not None:
        args.json.write_text(json.dumps({"rows": rows, "same_at_x10_and_x50": same}, indent=2) + "\n")


if __name__ == "__main__":
    main()
