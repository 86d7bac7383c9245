"""The paper's mission at x50 in a world as imperfect as a Tello's, against the exact one.

For each case (``--profiles``, ``--seeds``, one at a time and ten at once, localising or not) it
runs ``launch`` and reads what the run folder says: the mission time, the airspace conflicts the
emulator logged and the closest two airborne drones came, the true position error at each sensed
cell (``results.json: position_error``, from the emulator's track), how many saved pictures show
another cell of the map best (each frame against every cell's crop of ``map.png``), how far each
saved picture is from its cell's centre (the frame registered against ``map.png`` from the cell's
centre: ``flight.localise.register``), and what a registration cost the agents (ms per frame).

Usage: .venv/bin/python bench/tello_profile.py [--seeds 5] [--profiles exact,tello] [--json FILE]
"""

from __future__ import annotations

import argparse
import csv
import json
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np
from PIL import Image
from rich.console import Console
from rich.progress import track
from rich.table import Table

from swarmsense.mission.model.mission_file import load_mission
from swarmsense.mission.model.sensing_image import cell_crop
from swarmsense.mission.results.centring import frame_offsets

PAPER = Path(__file__).resolve().parents[1] / "examples" / "paper.toml"
CLI = [sys.executable, "-m", "swarmsense"]


def wrong_pictures(run: Path) -> tuple[int, int]:
    """(pictures that match another cell best, pictures) of a run folder."""
    mission = load_mission(run / "mission.toml")
    with Image.open(run / "map.png") as picture:
        truth = np.asarray(picture.convert("L"))
    crops = [
        np.asarray(Image.fromarray(cell_crop(truth, mission, c)).resize((320, 240)), float).ravel()
        for c in range(mission.map.cells)
    ]
    wrong = total = 0
    with (run / "data" / "visits.csv").open() as handle:
        for visit in csv.DictReader(handle):
            if not visit["frame"] or float(visit["sensed_s"]) <= 0:
                continue
            with Image.open(run / visit["frame"]) as frame:
                image = np.asarray(frame.convert("L"), float).ravel()
            scores = [float(np.corrcoef(image, crop)[0, 1]) for crop in crops]
            total += 1
            wrong += int(np.argmax(scores)) != int(visit["cell"])
    return wrong, total


def centring(run: Path) -> tuple[list[float], list[float]]:
    """(each saved picture's distance from its cell's centre, the agents' registration ms per frame)."""
    mission = load_mission(run / "mission.toml")
    with (run / "data" / "visits.csv").open() as handle:
        visits = [v for v in csv.DictReader(handle) if v["frame"] and float(v["sensed_s"]) > 0]
    costs = []
    for records in (run / "agents").glob("agent-*/records.jsonl"):
        for line in records.read_text().splitlines():
            record = json.loads(line)
            if record.get("kind") == "localised" and record["fix"].get("ms"):
                costs.append(float(record["fix"]["ms"]))
    return frame_offsets(run, mission, visits), costs


def one_case(work: Path, profile: str, seed: int, airborne: int, localise: bool) -> dict:
    name = f"{profile}-seed{seed}-air{airborne}" + ("" if localise else "-blind")
    mission = work / f"{name}.toml"
    extra = f"\n[execution]\nmax_airborne = {airborne}\nlocalise = {'true' if localise else 'false'}\n"
    mission.write_text(PAPER.read_text() + extra + f'\n[fleet.emulator]\nprofile = "{profile}"\nseed = {seed}\n')
    out = work / name
    done = subprocess.run([*CLI, "launch", str(mission), "--speed", "50", "--out", str(out)],
                          capture_output=True, text=True, timeout=900)  # fmt: skip
    document = json.loads((out / "results.json").read_text())
    airspace = json.loads((out / "emulator.json").read_text())["airspace"]
    errors = document.get("position_error", {})
    wrong, pictures = wrong_pictures(out)
    offsets, costs = centring(out)
    return {
        "case": name, "exit": done.returncode, "mission_s": round(document["mission_s"], 1),
        "conflicts": len(airspace["conflicts"]), "closest_cm": airspace["min_separation_cm"],
        "error_median_cm": errors.get("median_cm"), "error_p95_cm": errors.get("p95_cm"),
        "error_max_cm": errors.get("max_cm"), "wrong_pictures": wrong, "pictures": pictures,
        "frame_off_median_cm": round(float(np.median(offsets)), 2) if offsets else None,
        "frame_off_max_cm": round(max(offsets), 2) if offsets else None,
        "register_ms": round(float(np.median(costs)), 1) if costs else None,
        "final_inefficiency": round(document["final_inefficiency"], 4), "failed": document["failed_drones"],
    }  # fmt: skip


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--profiles", default="exact,tello")
    parser.add_argument("--blind-seeds", type=int, default=2, help="Tello cases also run without localising")
    parser.add_argument("--json", type=Path)
    args = parser.parse_args()
    cases = [
        (p, s, a, True)
        for p in args.profiles.split(",")
        for a in (1, 10)
        for s in range(args.seeds)
        if not (p == "exact" and s > 0)
    ]  # fmt: skip  (the exact world is the same for every seed)
    cases += [("tello", s, a, False) for a in (1, 10) for s in range(args.blind_seeds)]
    rows = []
    with tempfile.TemporaryDirectory() as folder:
        for profile, seed, airborne, localise in track(cases, description="launching"):
            rows.append(one_case(Path(folder), profile, seed, airborne, localise))
    table = Table(title="the paper's mission at x50: exact world vs a Tello's")
    for column in rows[0]:
        table.add_column(column)
    for row in rows:
        table.add_row(*(str(v) for v in row.values()))
    Console().print(table)
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1) + "\n")


if __name__ == "__main__":
    main()
