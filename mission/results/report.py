"""The run report: ``report/`` in a run folder, with figures (PNG), ``index.html`` and ``report.md``.

Everything is derived from the run folder's own files (``mission.toml``, ``results.json`` and
the agents' records), so ``swarmsense report RUN_DIR`` regenerates it without a mesh or a
drone. The figures are the paper's: the sensing map after each trip with the drone's route
(its Fig. 4), the global cost per EPOS iteration, and planned vs measured energy per drone
with and without calibration (its Fig. 5), the 1 % battery quantisation as error bars.
"""

from __future__ import annotations

import html
import itertools
import json
import math
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np
from matplotlib.colors import LinearSegmentedColormap

from swarmsense.mission.model.grid import Grid, pad_cm
from swarmsense.mission.model.mission_file import Mission, load_mission
from swarmsense.mission.results.assemble import refresh_from_records
from swarmsense.mission.results.mosaic import has_frames, mosaic_figure
from swarmsense.mission.results.slots_figure import slots_figure
from swarmsense.mission.results.timeline_figure import timeline_figure
from swarmsense.mission.results.truth_figure import truth_figure, truth_rows

DPI = 110
COVERAGE = LinearSegmentedColormap.from_list("coverage", ["#f7fbff", "#6baed6", "#08519c"])


class ReportError(ValueError):
    """A folder that is not a run folder (names the missing file)."""


def load_run(run_dir: Path) -> tuple[Mission, dict[str, Any]]:
    for name in ("mission.toml", "results.json"):
        if not (run_dir / name).is_file():
            raise ReportError(f"{run_dir}: no {name} (not a run folder of plan, launch or demo)")
    return load_mission(run_dir / "mission.toml"), json.loads((run_dir / "results.json").read_text(encoding="utf-8"))


# ---------------------------------------------------------------------------------------- figures
def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    fig.savefig(path, dpi=DPI)
    plt.close(fig)
    return path


def _trip_order(document: dict[str, Any]) -> list[dict[str, Any]]:
    """Flown drones in the order they took off (fleet order where the takeoff time is unknown)."""
    flown = [d for d in document["drones"] if d.get("visits")]
    return sorted(flown, key=lambda d: (d.get("started_at") or math.inf, d["id"]))


def _draw_map(
    ax, grid: Grid, required: np.ndarray, sensed: np.ndarray, route: list[int] | None, base: tuple[float, float]
) -> None:
    """The map's coverage; with ``route``, the trip from ``base`` (its pad, cm) through the cells and back."""
    ratio = np.where(required > 0, sensed / np.where(required > 0, required, 1), np.nan)
    image = np.full((grid.rows, grid.cols), np.nan)
    for cell in range(grid.cells):
        row, col = grid.row_col(cell)
        image[row, col] = min(ratio[cell], 1.5) if required[cell] > 0 else np.nan
    ax.imshow(
        image, cmap=COVERAGE, vmin=0, vmax=1.2, origin="lower",
        extent=(0, grid.width_cm, 0, grid.height_cm), aspect="equal",
    )  # fmt: skip
    for cell in range(grid.cells):
        x, y = grid.centre_cm(cell)
        if required[cell] > 0:
            text = f"{sensed[cell]:.0f}/{required[cell]:.0f}"
            colour = "white" if ratio[cell] > 0.6 else "black"
        else:
            text, colour = (f"{sensed[cell]:.0f}!" if sensed[cell] > 0 else "-"), "#b00"
        ax.text(x, y, text, ha="center", va="center", fontsize=7, color=colour)
    for k in range(grid.cols + 1):
        ax.axvline(k * grid.width_cm / grid.cols, color="#999", lw=0.5)
    for k in range(grid.rows + 1):
        ax.axhline(k * grid.height_cm / grid.rows, color="#999", lw=0.5)
    if route:
        points = [base, *(grid.centre_cm(c) for c in route), base]
        xs, ys = zip(*points, strict=True)
        ax.plot(xs, ys, color="#e6550d", lw=1.5, marker="o", ms=3)
        for (x0, y0), (x1, y1) in itertools.pairwise(points):
            ax.annotate("", xy=(x1, y1), xytext=(x0, y0), arrowprops={"arrowstyle": "->", "color": "#e6550d"})
    ax.set_xticks([])
    ax.set_yticks([])


def sensing_map_figure(path: Path, mission: Mission, document: dict[str, Any]) -> Path:
    """The map after each trip: sensed / required seconds per cell, and the trip's route."""
    grid = Grid.of(mission.map)
    required = np.asarray(document["required_s"], dtype=float)
    trips = _trip_order(document)
    panels = max(1, len(trips))
    cols = min(5, panels)
    rows = math.ceil(panels / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(3.2 * cols, 2.6 * rows + 0.6), squeeze=False)
    sensed = np.zeros(grid.cells)
    for k, ax in enumerate(axes.flat):
        if k >= len(trips):
            if k == 0:
                _draw_map(ax, grid, required, np.asarray(document["planned_s"]), None, (0.0, 0.0))
                ax.set_title("planned (not flown)", fontsize=9)
            else:
                ax.axis("off")
            continue
        drone = trips[k]
        for visit in drone["visits"]:
            sensed[visit["cell"]] += visit["sensed_s"]
        _draw_map(ax, grid, required, sensed, [v["cell"] for v in drone["visits"]], pad_cm(mission, drone["id"]))
        ax.set_title(f"after drone {drone['id']} (trip {k + 1})", fontsize=9)
    fig.suptitle("sensed / required seconds per cell after each trip (route in orange)", fontsize=11)
    return _save(fig, path)


def global_cost_figure(path: Path, documents: dict[str, dict[str, Any]]) -> Path:
    fig, ax = plt.subplots(figsize=(7.5, 3.6))
    for label, document in documents.items():
        costs = document["epos"]["global_cost"]
        ax.plot(range(len(costs)), costs, marker=".", label=label)
    name = next(iter(documents.values()))["epos"]["global_cost_function"]
    ax.set_xlabel("EPOS iteration")
    ax.set_ylabel(f"global cost ({name})")
    if any(c > 0 for document in documents.values() for c in document["epos"]["global_cost"]):
        ax.set_yscale("log")  # (a cost of 0 all along, a perfect choice, has no log scale)
    ax.grid(True, alpha=0.3)
    if len(documents) > 1:
        ax.legend()
    ax.set_title("global cost per iteration")
    return _save(fig, path)


def energy_figure(path: Path, document: dict[str, Any]) -> Path:
    """Planned, calibrated and measured energy per drone; measured +-1 % of the pack."""
    drones = [d for d in document["drones"] if d.get("energy_measured_j") is not None]
    fig, ax = plt.subplots(figsize=(max(7.5, 0.8 * len(drones) + 2), 3.8))
    if not drones:
        drones = document["drones"]
        ax.bar([str(d["id"]) for d in drones], [d["energy_planned_j"] for d in drones], color="#9ecae1")
        ax.set_title("planned energy per drone (not flown)")
    else:
        x = np.arange(len(drones))
        width = 0.27
        ax.bar(x - width, [d["energy_planned_j"] for d in drones], width, label="planned", color="#9ecae1")
        ax.bar(
            x,
            [d.get("energy_calibrated_j", d["energy_planned_j"]) for d in drones],
            width,
            label="planned + calibration",
            color="#3182bd",
        )
        ax.bar(
            x + width,
            [d["energy_measured_j"] for d in drones],
            width,
            yerr=[d.get("measurement_quantum_j", 0.0) for d in drones],
            capsize=3,
            label="measured (battery %, +-1 %)",
            color="#e6550d",
        )
        ax.set_xticks(x, [str(d["id"]) for d in drones])
        ax.legend(fontsize=8, loc="lower right")
        ax.set_title("energy per drone: planned, calibrated, measured")
    ax.set_xlabel("drone")
    ax.set_ylabel("energy (J)")
    ax.grid(True, axis="y", alpha=0.3)
    return _save(fig, path)


# ---------------------------------------------------------------------------------------- tables
def drone_rows(document: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """The paper's Table 2 per drone (plan columns when not flown)."""
    power = document["power"]
    flown = any(d.get("battery_end") is not None for d in document["drones"])
    if not flown:
        header = ["drone", "plan", "cells", "distance (m)", "flight (s)", "planned (J)"]
        rows = [
            [str(d["id"]), str(d["plan_index"]), " ".join(map(str, d["cells"])), f"{d['distance_m']:.2f}",
             f"{d['flight_s']:.1f}", f"{d['energy_planned_j']:.0f}"]
            for d in document["drones"]
        ]  # fmt: skip
        return header, rows
    header = ["drone", "battery start %", "end %", "diff %", "visited cells", "time (s)", "measured power (W)",
              "planned hover (W)", "planned manoeuvre (W)", "model (J)", "planned (J)", "calibrated (J)",
              "measured (J)", "error (J)", "flight"]  # fmt: skip
    rows = []
    for d in document["drones"]:
        if d.get("battery_end") is None:
            rows.append([str(d["id"])] + ["-"] * (len(header) - 2) + [str(d.get("flight"))])
            continue
        measured_w = d["energy_measured_j"] / d["time_s"] if d["time_s"] else 0.0
        own = d.get("power", power)  # (a calibrated drone plans with its own fitted figures)
        rows.append(
            [str(d["id"]), str(d["battery_start"]), str(d["battery_end"]), str(d["battery_start"] - d["battery_end"]),
             " ".join(str(v["cell"]) for v in d["visits"]), f"{d['time_s']:.1f}", f"{measured_w:.2f}",
             f"{own['hover_w']:.2f}", f"{own['maneuver_w']:.2f}", f"{d.get('energy_model_j', float('nan')):.0f}",
             f"{d['energy_planned_j']:.0f}",
             f"{d.get('energy_calibrated_j', float('nan')):.0f}", f"{d['energy_measured_j']:.0f}",
             f"{d.get('error_j', float('nan')):+.0f}", d["flight"]]
        )  # fmt: skip
    return header, rows


def totals(document: dict[str, Any]) -> list[tuple[str, str]]:
    items = [
        ("RSS", f"{document['rss']:.4f}"),
        ("inefficiency", f"{document['inefficiency'] * 100:.2f} %"),
        ("planned energy", f"{document['energy_planned_j'] / 1000:.2f} kJ"),
    ]
    if "energy_measured_j" in document:
        items += [
            ("calibrated energy", f"{document.get('energy_calibrated_j', 0) / 1000:.2f} kJ"),
            ("measured energy", f"{document['energy_measured_j'] / 1000:.2f} kJ"),
            ("failed drones", ", ".join(map(str, document.get("failed_drones", []))) or "none"),
        ]
    seen = document.get("detection")
    if seen:
        accuracy = "-" if seen["accuracy"] is None else f"{seen['accuracy'] * 100:.1f} %"
        items += [
            ("vehicles counted (true)", f"{seen['vehicles_counted']} ({seen['vehicles_true']}) over "
             f"{seen['counted_visits']} of {seen['visits']} visits"),
            ("counting accuracy", f"{accuracy}; {seen['misses']} missed, {seen['false_counts']} false"),
        ]  # fmt: skip
    if document.get("mission_s"):
        items += [("mission time", f"{document['mission_s']:.0f} s (first takeoff to last landing, drone clock)")]
    items += [("EPOS", f"{document['epos']['iterations']} iterations, {document['epos']['seconds']:.3f} s")]
    filled = filled_in(document)
    if filled:
        items += [("EPOS records filled in", filled)]
    return items


def detection_rows(detection: dict[str, Any]) -> tuple[list[str], list[list[str]]]:
    """``results.detection`` per cell: visits, vehicles counted and true, accuracy, misses, false counts."""
    header = ["cell", "visits", "counted", "true", "accuracy", "missed", "false"]
    rows = [
        [str(c["cell"]), str(c["visits"]), str(c["vehicles_counted"]), str(c["vehicles_true"]),
         "-" if c["accuracy"] is None else f"{c['accuracy'] * 100:.0f} %", str(c["misses"]), str(c["false_counts"])]
        for c in detection["cells"]
    ]  # fmt: skip
    return header, rows


def filled_in(document: dict[str, Any]) -> str:
    """Which members' EPOS iterations the records lacked (a recording of an agent frozen right after
    its round) and how they were filled (``results.round_holes``); empty where none were."""
    said = document["epos"].get("filled_in") or {}
    parts = [
        f"drone {m['drone']}: {m['missing']} iterations missing, {m['from_global_response']} from the root's "
        f"global response, {m['from_published_selection']} from its published selection"
        for m in said.get("members", [])
    ]
    if said.get("global_responses_summed"):
        parts.append(f"{said['global_responses_summed']} global responses summed from the selected plans")
    return "; ".join(parts)


# ---------------------------------------------------------------------------------------- pages
_STATUS_SCRIPT = """<script>
window.addEventListener("load", () => {
  const images = Array.from(document.images);
  const shown = images.filter(i => i.complete && i.naturalWidth > 0).length;
  document.getElementById("figures-status").textContent = shown + " of " + images.length + " figures shown";
});
</script>"""


def _html_table(header: list[str], rows: list[list[str]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join("<tr>" + "".join(f"<td>{html.escape(c)}</td>" for c in row) + "</tr>" for row in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _md_table(header: list[str], rows: list[list[str]]) -> str:
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(row) + " |" for row in rows]
    return "\n".join(lines)


def _page(title: str, sections: list[str]) -> str:
    style = (
        "body{font-family:sans-serif;max-width:1500px;margin:1em auto;padding:0 1em;color:#222}"
        "table{border-collapse:collapse;font-size:13px;margin:0.5em 0}td,th{border:1px solid #ccc;padding:3px 6px;"
        "text-align:right}th{background:#f0f0f0}img{max-width:100%;border:1px solid #eee;margin:0.3em 0}"
        ".side{display:flex;gap:1em}.side>div{flex:1}#figures-status{color:#555}"
    )
    return (
        f"<!doctype html><html><head><meta charset='utf-8'><title>{html.escape(title)}</title>"
        f"<style>{style}</style></head><body><h1>{html.escape(title)}</h1>"
        f"<p id='figures-status'>figures loading</p>{''.join(sections)}{_STATUS_SCRIPT}</body></html>\n"
    )


def write_report(run_dir: Path) -> Path:
    """Regenerate ``run_dir/report/`` from the folder's files; returns the index page."""
    mission, document = load_run(run_dir)
    document = refresh_from_records(run_dir, mission, document)
    folder = run_dir / "report"
    folder.mkdir(exist_ok=True)
    figures: dict[str, Path] = {}
    if document.get("slots"):  # (the map per slot: the trips' maps of one slot's cells would not add up)
        slot_s = float(mission.mission.slot_s or 0.0)
        slots = slots_figure(folder / "slots.png", document, mission.map.rows, mission.map.cols, slot_s)
        figures["each slot's map, the batteries with their charges, the stations"] = slots
    else:
        figures["sensing map after each trip"] = sensing_map_figure(folder / "sensing_map.png", mission, document)
    figures["global cost per EPOS iteration"] = global_cost_figure(folder / "global_cost.png", {"run": document})
    figures["energy per drone"] = energy_figure(folder / "energy.png", document)
    if document.get("timeline", {}).get("drones"):
        figures["who was in the air when"] = timeline_figure(folder / "timeline.png", document)
    if has_frames(document):
        mosaic_figure(folder / "mosaic.png", run_dir, mission, document)
        figures["the sensing map from the swarm's frames"] = folder / "mosaic.png"
    truth = truth_figure(folder / "truth.png", run_dir, mission, document)
    if truth is not None:
        figures["where the drones believed they were, and where they were (emulated)"] = truth
    header, rows = drone_rows(document)
    summary = totals(document)
    title = f"{document['mission']}: beta {document['beta']:g}, seed {document['seed']}"
    note = document.get("energy_note", "")
    sections = [
        "<h2>totals</h2>" + _html_table(["", ""], [list(t) for t in summary]),
        f"<h2>per drone (the paper's Table 2)</h2>{_html_table(header, rows)}<p>{html.escape(note)}</p>",
    ]
    sections += [
        f"<h2>{html.escape(name)}</h2><img src='{path.name}' alt='{html.escape(name)}'>"
        for name, path in figures.items()
    ]
    gaps = picture_gaps(document)
    if gaps:
        items = "".join(f"<li>{html.escape(g)}</li>" for g in gaps)
        sections.append(f"<h2>cells without a picture</h2><ul>{items}</ul>")
    if document.get("detection"):
        sections.append(
            "<h2>vehicles counted per cell (the emulator's true count beside)</h2>"
            + _html_table(*detection_rows(document["detection"]))
        )
    truth_header, truth_table = truth_rows(document)
    if truth_table:
        sections.append(f"<h2>position error at each sensed cell</h2>{_html_table(truth_header, truth_table)}")
    data = [p for p in ("data/visits.csv", "data/telemetry.csv") if (run_dir / p).is_file()]
    if data:
        sections.append(
            "<h2>open data</h2><ul>" + "".join(f"<li><a href='../{p}'>{p}</a></li>" for p in data) + "</ul>"
        )
    index = folder / "index.html"
    index.write_text(_page(title, sections), encoding="utf-8")
    markdown = [f"# {title}", "", "## totals", "", _md_table(["", ""], [list(t) for t in summary]), "",
                "## per drone (the paper's Table 2)", "", _md_table(header, rows), "", note, ""]  # fmt: skip
    markdown += [f"## {name}\n\n![{name}]({path.name})\n" for name, path in figures.items()]
    if gaps:
        markdown += ["## cells without a picture", "", *(f"* {g}" for g in gaps), ""]
    (folder / "report.md").write_text("\n".join(markdown), encoding="utf-8")
    return index


def picture_gaps(document: dict[str, Any]) -> list[str]:
    """One line per sensed visit without its picture: which drone, round and cell, and why."""
    frames = document.get("frames") or {}
    gaps = frames.get("without_picture", [])
    return [f"drone {g['drone']}, run {g['run']}, cell {g['cell']}: {g['reason']}" for g in gaps]


def write_comparison(demo_dir: Path, cases: list[str]) -> Path:
    """``demo_dir/report/``: the cases side by side (final maps, energy, global cost)."""
    runs = {case: load_run(demo_dir / case) for case in cases}
    folder = demo_dir / "report"
    folder.mkdir(exist_ok=True)
    maps = {}
    for case, (mission, document) in runs.items():
        maps[case] = sensing_map_figure(folder / f"sensing_map_{case}.png", mission, document)
    cost = global_cost_figure(folder / "global_cost.png", {c: d for c, (_, d) in runs.items()})
    energy = _comparison_energy(folder / "energy.png", {c: d for c, (_, d) in runs.items()})
    final = _final_maps(folder / "final_maps.png", runs)
    mosaics = {
        case: _mosaic(folder / f"mosaic_{case}.png", demo_dir / case, mission, document, case)
        for case, (mission, document) in runs.items()
        if has_frames(document)
    }
    side = "".join(
        f"<h3>{html.escape(c)}</h3><img src='{p.name}' alt='sensing map, {html.escape(c)}'>"
        f"<p><a href='../{c}/report/index.html'>the {html.escape(c)} report</a></p>"
        for c, p in maps.items()
    )
    header = ["", *cases]
    labels = [label for label, _ in totals(runs[cases[0]][1])]
    rows = [[label] + [dict(totals(runs[c][1])).get(label, "-") for c in cases] for label in labels]
    sections = [
        "<h2>totals</h2>" + _html_table(header, rows),
        f"<h2>the sensing map at the end, side by side</h2><img src='{final.name}' alt='final sensing maps'>",
        f"<h2>the sensing map after each trip</h2>{side}",
    ]
    if mosaics:
        pictures = "".join(
            f"<div><h3>{html.escape(c)}</h3><img src='{p.name}' alt='mosaic, {html.escape(c)}'></div>"
            for c, p in mosaics.items()
        )
        sections.append(f"<h2>the sensing map from the swarm's frames</h2><div class='side'>{pictures}</div>")
    sections += [
        f"<h2>energy</h2><img src='{energy.name}' alt='energy'>",
        f"<h2>global cost per EPOS iteration</h2><img src='{cost.name}' alt='global cost'>",
    ]
    index = folder / "index.html"
    title = f"{runs[cases[0]][0].mission.id}: " + " vs ".join(cases)
    index.write_text(_page(title, sections), encoding="utf-8")
    markdown = [f"# {title}", "", _md_table(header, rows), ""]
    markdown += [f"![final sensing maps]({final.name})", ""]
    markdown += [f"![{c}]({p.name})" for c, p in maps.items()]
    markdown += [f"![mosaic, {c}]({p.name})" for c, p in mosaics.items()]
    markdown += ["", f"![energy]({energy.name})", "", f"![global cost]({cost.name})", ""]
    (folder / "report.md").write_text("\n".join(markdown), encoding="utf-8")
    return index


def _mosaic(path: Path, run_dir: Path, mission: Mission, document: dict[str, Any], title: str) -> Path:
    mosaic_figure(path, run_dir, mission, document, title=title)
    return path


def _final_maps(path: Path, runs: dict[str, tuple[Mission, dict[str, Any]]]) -> Path:
    fig, axes = plt.subplots(1, len(runs), figsize=(5.2 * len(runs), 3.9), squeeze=False)
    for ax, (case, (mission, document)) in zip(axes.flat, runs.items(), strict=True):
        grid = Grid.of(mission.map)
        sensed = document.get("sensed_s") or document["planned_s"]
        _draw_map(ax, grid, np.asarray(document["required_s"], float), np.asarray(sensed, float), None, (0.0, 0.0))
        ax.set_title(f"{case}: RSS {document['rss']:.4f}, {document['energy_planned_j'] / 1000:.1f} kJ planned")
    fig.suptitle("sensed / required seconds per cell at the end of the mission")
    return _save(fig, path)


def _comparison_energy(path: Path, documents: dict[str, dict[str, Any]]) -> Path:
    fig, ax = plt.subplots(figsize=(7.5, 3.6))
    kinds = [("energy_planned_j", "planned"), ("energy_calibrated_j", "planned + calibration"),
             ("energy_measured_j", "measured")]  # fmt: skip
    x = np.arange(len(documents))
    for k, (key, label) in enumerate(kinds):
        values = [d.get(key, 0.0) / 1000 for d in documents.values()]
        ax.bar(x + (k - 1) * 0.27, values, 0.27, label=label)
    ax.set_xticks(x, list(documents))
    ax.set_ylabel("mission energy (kJ)")
    ax.legend(fontsize=8)
    ax.grid(True, axis="y", alpha=0.3)
    ax.set_title("mission energy")
    return _save(fig, path)
