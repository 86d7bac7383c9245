"""The sensing map put back together from the swarm's frames: ``report/mosaic.png``.

Each cell shows its latest picture (by the frame's arrival time, over every drone and round),
stretched over the cell: at the sensing height the downward camera sees exactly one cell, and
the drones never turn, so a frame's top is the map's +rows direction. The result is drawn next
to ``map.png`` (what the floor shows), in the same orientation (cell 0 at the bottom-left).
Cells with no picture are marked: "not visited" (no drone sensed them) or "no frame" (sensed,
but the picture did not come: a lost stream), so a reader sees at a glance what is missing.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.patches import Rectangle
from PIL import Image

from swarmsense.mission.model.mission_file import Mission
from swarmsense.mission.model.sensing_image import image_size

DPI = 110


@dataclass
class Mosaic:
    """The assembled picture and what each cell holds."""

    image: np.ndarray
    """Grey, map-sized (the size of ``map.png``); mid-grey where a cell has no picture."""
    frames: dict[int, str] = field(default_factory=dict)
    """Cell -> the frame shown (relative to the run folder)."""
    missing: dict[int, str] = field(default_factory=dict)
    """Cell -> why it has no picture ("no frame", "not visited", "unreadable frame")."""
    path: Path | None = None
    """The figure, once drawn."""


def cell_box(mission: Mission, size: tuple[int, int], cell: int) -> tuple[int, int, int, int]:
    """(left, top, right, bottom) pixels of ``cell`` in a map-sized picture (cell 0 at the bottom-left)."""
    width, height = size
    row, col = divmod(cell, mission.map.cols)
    left, right = round(col * width / mission.map.cols), round((col + 1) * width / mission.map.cols)
    bottom = height - round(row * height / mission.map.rows)
    top = height - round((row + 1) * height / mission.map.rows)
    return left, top, right, bottom


def frame_visits(document: dict[str, Any]) -> list[dict[str, Any]]:
    """Every visit of the run (all drones, all rounds), each with its ``drone``."""
    return [{**visit, "drone": drone["id"]} for drone in document["drones"] for visit in drone.get("visits") or []]


def build_mosaic(run_dir: Path, mission: Mission, document: dict[str, Any]) -> Mosaic:
    size = image_size(mission)
    canvas = Image.new("L", size, 128)
    visits = frame_visits(document)
    latest: dict[int, dict[str, Any]] = {}
    for visit in visits:
        if visit.get("frame"):
            best = latest.get(visit["cell"])
            if best is None or (visit.get("frame_time") or 0.0) >= (best.get("frame_time") or 0.0):
                latest[visit["cell"]] = visit
    shown: dict[int, str] = {}
    missing: dict[int, str] = {}
    for cell in range(mission.map.cells):
        shown_visit = latest.get(cell)
        if shown_visit is None:
            sensed_without = any(v.get("frame_missing") for v in visits if v["cell"] == cell)
            missing[cell] = "no frame" if sensed_without else "not visited"
            continue
        left, top, right, bottom = cell_box(mission, size, cell)
        try:
            with Image.open(run_dir / shown_visit["frame"]) as picture:
                tile = picture.convert("L").resize((right - left, bottom - top), Image.Resampling.BILINEAR)
        except OSError:
            missing[cell] = "unreadable frame"
            continue
        canvas.paste(tile, (left, top))
        shown[cell] = shown_visit["frame"]
    return Mosaic(np.asarray(canvas, dtype=np.uint8), shown, missing)


def has_frames(document: dict[str, Any]) -> bool:
    """Whether the run captured pictures at all (a frame, or a recorded reason for its absence)."""
    return any(v.get("frame") or v.get("frame_missing") for v in frame_visits(document))


def mosaic_figure(path: Path, run_dir: Path, mission: Mission, document: dict[str, Any], title: str = "") -> Mosaic:
    """``map.png`` (where the folder has it) and the mosaic side by side, the gaps marked."""
    mosaic = build_mosaic(run_dir, mission, document)
    truth = run_dir / "map.png"
    panels: list[tuple[str, np.ndarray]] = []
    if truth.is_file():
        with Image.open(truth) as picture:
            floor: np.ndarray = np.asarray(picture.convert("L"))
            panels.append(("map.png: the floor", floor))
    panels.append((f"from the swarm's frames ({len(mosaic.frames)} of {mission.map.cells} cells)", mosaic.image))
    height, width = mosaic.image.shape
    fig, axes = plt.subplots(1, len(panels), figsize=(5.6 * len(panels), 5.6 * height / width + 0.8), squeeze=False)
    for ax, (name, panel) in zip(axes.flat, panels, strict=True):
        ax.imshow(panel, cmap="gray", vmin=0, vmax=255, extent=(0, width, height, 0))
        ax.set_title(name, fontsize=10)
        ax.set_xticks([])
        ax.set_yticks([])
        for cell in range(mission.map.cells):
            left, top, right, bottom = cell_box(mission, (width, height), cell)
            ax.add_patch(Rectangle((left, top), right - left, bottom - top, fill=False, lw=0.6, ec="#ffcc00"))
            ax.text(left + 6, top + 6, str(cell), color="#ffcc00", fontsize=7, va="top")
    ax = axes.flat[-1]
    for cell, reason in mosaic.missing.items():
        left, top, right, bottom = cell_box(mission, (width, height), cell)
        colour = "#d62728" if reason != "not visited" else "#555555"
        ax.add_patch(Rectangle((left, top), right - left, bottom - top, fc="#dddddd", ec=colour, hatch="//", lw=1.2))
        ax.text((left + right) / 2, (top + bottom) / 2, reason, ha="center", va="center", fontsize=8, color=colour)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    mosaic.path = path
    return mosaic
