"""Who was in the air when: the mission's timeline from the agents' flight events.

Each drone's flight events (``takeoff``, ``cell-reached``, ``sensed``, ``holding``,
``continued``, ``landed``, ``failure``) carry the wall-clock time they were recorded; with the
run's time factor (the agents record it when they open the mesh) they become mission seconds
from the swarm's first takeoff command, the same clock for every drone. ``mission_s`` is the
span from that first takeoff to the last landing: what flying several drones at once shortens.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.patches import Patch

STATE_COLOURS = {"flying": "#f2b134", "sensing": "#3a9c4a", "holding": "#b23aa8", "waiting-airspace": "#d9534f"}
_NEXT_STATE = {"takeoff": "flying", "cell-reached": "sensing", "sensed": "flying", "holding": "holding",
               "continued": "flying", "waiting-airspace": "waiting-airspace", "airspace-clear": "flying"}  # fmt: skip
_ENDS = {"landed", "failure"}


def time_factor(records: dict[int, list[dict[str, Any]]]) -> float:
    """The run's time factor, as the agents recorded it (1 for records that do not say)."""
    for recs in records.values():
        for rec in recs:
            if rec["event"] == "mesh-open" and rec.get("time_factor"):
                return float(rec["time_factor"])
    return 1.0


def timeline(records: dict[int, list[dict[str, Any]]]) -> dict[str, Any]:
    """``{"mission_s", "drones": {id: [{"state", "from_s", "to_s"}, ...]}}`` in mission seconds."""
    factor = time_factor(records)
    events = {
        drone: sorted((r for r in recs if r["event"] == "flight-event"), key=lambda r: r["time"])
        for drone, recs in records.items()
    }
    takeoffs = [r["time"] for evs in events.values() for r in evs if r.get("kind") == "takeoff"]
    if not takeoffs:
        return {"mission_s": None, "drones": {}}
    first = min(takeoffs)
    lanes: dict[str, list[dict[str, Any]]] = {}
    last_landing = None
    for drone, evs in sorted(events.items()):
        lane: list[dict[str, Any]] = []
        state, since = None, 0.0
        for rec in evs:
            kind, at = str(rec.get("kind")), (rec["time"] - first) * factor
            if kind not in _NEXT_STATE and kind not in _ENDS:
                continue  # (news within a state: a localisation, an energy drift, a parking climb)
            if state is None and kind != "takeoff":
                continue  # on the ground: only a takeoff starts a lane's next part
            if state is not None and (kind in _NEXT_STATE or kind in _ENDS):
                lane.append({"state": state, "from_s": since, "to_s": at})
            state, since = _NEXT_STATE.get(kind), at
            if kind == "landed":
                last_landing = at if last_landing is None else max(last_landing, at)
        if lane:
            lanes[str(drone)] = lane
    return {"mission_s": last_landing, "drones": lanes}


def timeline_figure(path: Path, document: dict[str, Any]) -> Path:
    """A Gantt-like chart: one row per drone, its flying, sensing and holding over mission time."""
    lanes = (document.get("timeline") or {}).get("drones") or {}
    drones = sorted(lanes, key=int)
    fig, ax = plt.subplots(figsize=(9.5, 0.45 * max(len(drones), 3) + 1.4))
    for row, drone in enumerate(drones):
        for part in lanes[drone]:
            ax.barh(row, part["to_s"] - part["from_s"], left=part["from_s"], height=0.6,
                    color=STATE_COLOURS.get(part["state"], "#999999"))  # fmt: skip
    ax.set_yticks(range(len(drones)), [f"drone {d}" for d in drones])
    ax.invert_yaxis()
    ax.set_xlabel("mission time (s, drone clock, from the first takeoff)")
    mission_s = document.get("mission_s")
    title = "who was in the air when" + (f": {mission_s:.0f} s from the first takeoff to the last landing"
                                         if mission_s else "")  # fmt: skip
    ax.set_title(title)
    handles = [Patch(color=colour, label=state) for state, colour in STATE_COLOURS.items()]
    ax.legend(handles=handles, fontsize=8, loc="lower right", ncols=3)
    ax.grid(True, axis="x", alpha=0.3)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
