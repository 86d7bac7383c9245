"""What a flown mission over slots did, per slot, per sortie and per station (``results.json``).

The plan's figures (``run_folder.slot_document``: per slot its required and planned seconds, per
drone its planned sorties) are kept, the planned sorties as ``sorties_planned``; the flown ones
come from the agents' ``sortie`` records (one per sortie flown or tried: its status, its takeoff
and landing on the mission clock, the batteries read then, the station it landed on) and the
seconds sensed per slot and cell from their ``sensed`` events. A station's occupancy is counted
from the flown landings and the next takeoffs: the most drones it held at once, against its
capacity. After a re-plan over slots the planned figures are the final round's (nothing planned
in the slots flown before it), the flown ones every round's.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from swarmsense.mission.model.metrics import inefficiency


def sensed_index(record: dict[str, Any], cells: int) -> int:
    """Where a ``sensed`` event's seconds go in the slots x cells vector (slot 0 without a slot)."""
    slot = record.get("slot")
    return (slot if isinstance(slot, int) else 0) * cells + int(record["cell"])


def add_slot_flights(document: dict[str, Any], records: dict[int, list[dict[str, Any]]]) -> None:
    """Flown figures into ``document``'s ``slots``, ``stations`` and each drone's ``sorties``."""
    slots = document["slots"]
    cells = len(slots[0]["required_s"])
    sensed = np.asarray(document["sensed_s"], dtype=np.float64).reshape(len(slots), cells)
    # Every drone that flew counts (one that flies no more after a re-plan is not in ``drones``,
    # the final round's members: its sorties go to ``earlier_sorties``).
    flown = {d: sorties for d in sorted(records) if (sorties := _flown_sorties(records[d]))}
    members = {d["id"] for d in document["drones"]}
    flown.update({d: [] for d in members - set(flown)})
    for slot in slots:
        k = slot["slot"]
        slot.setdefault("inefficiency_planned", slot["inefficiency"])
        slot["sensed_s"] = sensed[k].tolist()
        slot["inefficiency"] = inefficiency(sensed[k], np.asarray(slot["required_s"], dtype=np.float64))
        slot["energy_measured_j"] = sum(
            s["energy_measured_j"] or 0.0 for f in flown.values() for s in f if s["slot"] == k
        )
    for drone in document["drones"]:
        drone.setdefault("sorties_planned", drone.get("sorties", []))
        drone["sorties"] = flown[drone["id"]]
        drone["on_station_s"] = sum(s["on_station_s"] for s in drone["sorties"])
    earlier = [{"drone": d, **s} for d, sorties in flown.items() if d not in members for s in sorties]
    if earlier:
        document["earlier_sorties"] = earlier
    document["on_station_s"] = sum(s["on_station_s"] for sorties in flown.values() for s in sorties)
    for station in document["stations"]:
        on = [(d, s) for d, f in flown.items() for s in f if s["station"] == station["station"]]
        station["landings"] = [{"slot": s["slot"], "drone": d} for d, s in on]
        station["most_at_once"] = most_at_once([(s["landing_s"], s["left_station_s"]) for _, s in on])


def _flown_sorties(records: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """A drone's ``sortie`` records in order, each with its time on the station it landed on (until
    its next takeoff; to its slot's last record when it flew no more: ``left_station_s`` None)."""
    sorties = [{k: v for k, v in r.items() if k not in ("event", "time", "monotonic")}
               for r in records if r["event"] == "sortie"]  # fmt: skip
    for k, sortie in enumerate(sorties):
        after = sorties[k + 1]["takeoff_s"] if k + 1 < len(sorties) else None
        on = sortie["station"] is not None and sortie["landing_s"] is not None
        sortie["left_station_s"] = after if on else None
        sortie["charged_to"] = sorties[k + 1]["battery_takeoff"] if on and k + 1 < len(sorties) else None
        sortie["on_station_s"] = after - sortie["landing_s"] if on and after is not None else 0.0
    return sorties


def most_at_once(stays: list[tuple[float | None, float | None]]) -> int:
    """The most drones on a station at once, from each stay's (landing, leaving or None: stayed)."""
    landings = [(came, 1) for came, _ in stays if came is not None]
    leavings = [(went, -1) for came, went in stays if came is not None and went is not None]
    events = sorted(landings + leavings)  # (a takeoff before a landing at the same moment)
    most = now = 0
    for _, step in events:
        now += step
        most = max(most, now)
    return most
