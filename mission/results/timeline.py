"""Who was in the air when: the mission's timeline from the agents' flight events.

Each drone's flight events (``takeoff``, ``cell-reached``, ``sensed``, ``holding``,
``continued``, ``landed``, ``failure``) carry the wall-clock time they were recorded; with the
run's time factor (the agents record it when they open the mesh) they become mission seconds
from the swarm's first takeoff command, the same clock for every drone. ``mission_s`` is the
span from that first takeoff to the last landing: what flying several drones at once shortens.
The chart is ``timeline_figure``'s, apart, so that assembling a run never imports matplotlib.
"""

from __future__ import annotations

from typing import Any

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
