"""A mission over time at a glance (``slots.png`` of a ``plan`` run folder over slots, and the
report's figure of a flown one).

Three views of ``results.json``'s ``slots``, ``stations`` and the drones' ``sorties``: each slot's
map (planned, or once flown sensed, over required seconds per cell), each drone's battery over
the mission with its sorties and charges (as planned, or as read), and which drone stands on
which station when. Only ``plan`` and the report import this (and matplotlib with it), and only
for a mission of several slots.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np


def slots_figure(path: Path, document: dict[str, Any], rows: int, cols: int, slot_s: float) -> Path:
    """Write the figure to ``path``: the slots' maps on top, the batteries and the stations below."""
    slots = document["slots"]
    fig = plt.figure(figsize=(max(3.0 * len(slots), 10.0), 7.4))
    outer = fig.add_gridspec(2, 1, height_ratios=(1.0, 1.1))
    top, bottom = outer[0, 0], outer[1, 0]
    for k, slot in enumerate(slots):
        _slot_map(fig.add_subplot(top.subgridspec(1, len(slots))[0, k]), slot, rows, cols)
    halves = bottom.subgridspec(1, 2, width_ratios=(1.0, 1.2))
    colours = {d["id"]: f"C{k % 10}" for k, d in enumerate(document["drones"])}
    _batteries(fig.add_subplot(halves[0, 0]), document, slot_s, colours)
    _stations(fig.add_subplot(halves[0, 1]), document, slot_s, colours)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path


def _slot_map(ax: Any, slot: dict[str, Any], rows: int, cols: int) -> None:
    """Planned over required seconds per cell, cell 0 at the bottom left as on the floor."""
    need = np.array(slot["required_s"], dtype=float).reshape(rows, cols)
    got = np.array(slot.get("sensed_s", slot["planned_s"]), dtype=float).reshape(rows, cols)
    share = np.divide(got, need, out=np.where(got > 0, 2.0, np.nan), where=need > 0)
    ax.imshow(np.clip(share, 0, 2), origin="lower", cmap="RdYlGn", vmin=0, vmax=2)
    for r in range(rows):
        for c in range(cols):
            if need[r, c] > 0 or got[r, c] > 0:
                ax.text(c, r, f"{got[r, c]:.0f}/{need[r, c]:.0f}", ha="center", va="center", fontsize=7)
    verb = "unsensed" if "sensed_s" in slot else "unsensed (planned)"
    ax.set_title(f"slot {slot['slot']}: {100 * slot['inefficiency']:.1f} % {verb}", fontsize=9)
    ax.set_xticks([])
    ax.set_yticks([])


def _batteries(ax: Any, document: dict[str, Any], slot_s: float, colours: dict[int, str]) -> None:
    """Each drone's battery: down through a sortie, up on a station, flat on the ground (planned; as
    read at each takeoff and landing once flown: a sortie that did not land ends its line)."""
    flown = any("sorties_planned" in d for d in document["drones"])
    for drone in document["drones"]:
        times, levels = [0.0], [100.0]
        for sortie in drone["sorties"]:
            if sortie["takeoff_s"] is None or sortie["landing_s"] is None or sortie["battery_landing"] is None:
                break
            times += [sortie["takeoff_s"], sortie["landing_s"]]
            levels += [sortie["battery_takeoff"], sortie["battery_landing"]]
            if sortie["charged_to"] is not None:
                times.append(sortie.get("left_station_s") or (sortie["slot"] + 1) * slot_s)
                levels.append(sortie["charged_to"])
        times.append(len(document["slots"]) * slot_s)
        levels.append(levels[-1])
        ax.plot(times, levels, marker=".", color=colours[drone["id"]], label=f"drone {drone['id']}")
    for k in range(1, len(document["slots"])):
        ax.axvline(k * slot_s, color="#999999", lw=0.8, ls=":")
    ax.set_xlabel("mission time (drone s)")
    ax.set_ylabel("battery (%, read)" if flown else "battery (%, planned)")
    ax.set_ylim(0, 105)
    ax.set_title("batteries: sorties and charges", fontsize=9)
    ax.legend(fontsize=7, ncols=2)


def _stations(ax: Any, document: dict[str, Any], slot_s: float, colours: dict[int, str]) -> None:
    """Who stands on each station, from its landing to the next slot's start."""
    sorties = {(d["id"], s["slot"]): s for d in document["drones"] for s in d["sorties"]}
    for row, station in enumerate(document["stations"]):
        for landing in station["landings"]:
            sortie = sorties[landing["drone"], landing["slot"]]
            start = sortie["landing_s"]
            end = sortie.get("left_station_s") or (landing["slot"] + 1) * slot_s
            ax.barh(row, end - start, left=start, height=0.6, color=colours[landing["drone"]])
            ax.text(start + (end - start) / 2, row, f"drone {landing['drone']}", ha="center", va="center", fontsize=7)
    ax.set_yticks(range(len(document["stations"])), [f"station {s['station']}" for s in document["stations"]])
    ax.set_xlim(0, len(document["slots"]) * slot_s)
    ax.set_xlabel("mission time (drone s)")
    places = ", ".join(str(s["capacity"]) for s in document["stations"])
    ax.set_title(f"stations ({places} place(s)): who stands on which, landing to the next slot", fontsize=9)
