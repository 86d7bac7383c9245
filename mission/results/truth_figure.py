"""The report's truth beside belief: each emulated drone's believed route and true track on the map,
and the position error at each sensed cell (``mission.results.truth``)."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt

from swarmsense.mission.model.grid import Grid, pad_cm
from swarmsense.mission.model.mission_file import Mission


def truth_figure(path: Path, run_dir: Path, mission: Mission, document: dict[str, Any]) -> Path | None:
    """The believed routes (dashed, through the cells' centres) and the true tracks (solid) of every
    emulated drone, the true place of each sensed cell's picture marked; None without a track."""
    log = run_dir / "emulator.json"
    errors = document.get("position_error", {}).get("per_cell", [])
    if not log.exists() or not errors:
        return None
    fleet = json.loads(log.read_text(encoding="utf-8"))
    grid = Grid.of(mission.map)
    fig, ax = plt.subplots(figsize=(7, 7 * grid.height_cm / grid.width_cm + 0.6))
    for k in range(grid.cols + 1):
        ax.axvline(k * grid.width_cm / grid.cols, color="#bbb", lw=0.5)
    for k in range(grid.rows + 1):
        ax.axhline(k * grid.height_cm / grid.rows, color="#bbb", lw=0.5)
    colours = plt.get_cmap("tab10")
    for entry in fleet.values():
        if not isinstance(entry, dict) or entry.get("drone") is None or not entry.get("track"):
            continue
        drone = int(entry["drone"])
        colour = colours((drone - 1) % 10)
        xs, ys = [row[1] for row in entry["track"]], [row[2] for row in entry["track"]]
        ax.plot(xs, ys, color=colour, lw=1.0, label=f"drone {drone}")
        mine = [e for e in errors if e["drone"] == drone]
        pad = pad_cm(mission, drone)
        believed = [pad, *(tuple(e["believed_cm"]) for e in mine), pad]
        ax.plot([p[0] for p in believed], [p[1] for p in believed], color=colour, lw=1.0, ls="--", alpha=0.7)
        ax.scatter([e["true_cm"][0] for e in mine], [e["true_cm"][1] for e in mine], color=colour, marker="x", s=25)
    summary = document["position_error"]
    ax.set_title(
        f"believed (dashed) and true (solid) paths; x: where each picture truly was\n"
        f"error at the sensed cells: median {summary['median_cm']:.1f} cm, largest {summary['max_cm']:.1f} cm",
        fontsize=9,
    )
    ax.set_aspect("equal")
    ax.legend(fontsize=7, loc="upper right", ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def truth_rows(document: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """The position error table: one row per sensed cell."""
    header = ["drone", "run", "cell", "believed (cm)", "true (cm)", "error (cm)"]
    rows = [
        [
            str(e["drone"]),
            str(e["run"]),
            str(e["cell"]),
            "{:.1f}, {:.1f}".format(*e["believed_cm"]),
            "{:.1f}, {:.1f}".format(*e["true_cm"]),
            f"{e['error_cm']:.1f}",
        ]
        for e in document.get("position_error", {}).get("per_cell", [])
    ]
    return header, rows
