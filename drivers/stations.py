"""Charging stations on the emulated floor: who stands on which, who charges and who waits.

A station (``[[stations]]`` of the mission) is a spot on the floor where a landed drone charges,
at a power into its pack or by a battery swap. It holds ``capacity`` drones at once; the others
that land on it wait their turn, first landed first served (ties by name), and begin charging
when a place frees (the drone ahead takes off). All on the drones' clock: the fleet's bodies
ask ``ChargingFloor.stand`` at each of their ticks, and nothing here has a socket or a task.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

STATION_RADIUS_CM = 15.0
"""How far from a station's centre a landed drone stands on it. Assumed: a 30 cm pad, twice a
Tello's 18 cm span with its guards; a drone landing farther off stands beside it, and waits for
nothing and charges nothing."""


@dataclass(frozen=True)
class ChargeSpot:
    """One station as the emulator sees it (map frame, cm)."""

    x_cm: float
    y_cm: float
    capacity: int = 1
    charge_w: float | None = None
    """Power into the pack while it charges (W); None with a swap."""
    swap_s: float | None = None
    """Drone seconds on a place after which the pack is full (a swap); None when it charges."""


@dataclass
class ChargingFloor:
    """The stations of one emulated fleet, and the drones on each (a pure state machine)."""

    spots: tuple[ChargeSpot, ...]
    queues: dict[int, list[tuple[float, str]]] = field(default_factory=dict)
    """Per station, (landing drone time, name) of every drone on it, in landing order."""
    started: dict[str, float] = field(default_factory=dict)
    """Drone time each drone on a place began charging there."""

    def spot_at(self, x_cm: float, y_cm: float) -> int | None:
        """The station a drone standing at (x, y) stands on, or None."""
        for index, spot in enumerate(self.spots):
            if math.hypot(x_cm - spot.x_cm, y_cm - spot.y_cm) <= STATION_RADIUS_CM:
                return index
        return None

    def stand(self, name: str, x_cm: float, y_cm: float, landed_s: float | None, now_s: float) -> int | None:
        """Where drone ``name`` is now (``landed_s``: when it touched down; None while it flies): the
        station it charges on, or None (in the air, beside every station, or waiting for a place)."""
        here = None if landed_s is None else self.spot_at(x_cm, y_cm)
        for index, queue in self.queues.items():
            if index != here and any(n == name for _, n in queue):
                self.queues[index] = [entry for entry in queue if entry[1] != name]
                self.started.pop(name, None)
        if here is None or landed_s is None:
            return None
        queue = self.queues.setdefault(here, [])
        if not any(n == name for _, n in queue):
            queue.append((landed_s, name))
            queue.sort()
        capacity = self.spots[here].capacity
        for _, behind in queue[capacity:]:  # (one that landed earlier but was seen later went ahead)
            self.started.pop(behind, None)
        if name not in [n for _, n in queue[:capacity]]:
            return None
        self.started.setdefault(name, now_s)
        return here

    def waiting(self, index: int) -> list[str]:
        """The drones on station ``index`` that wait for a place."""
        queue = self.queues.get(index, [])
        return [name for _, name in queue[self.spots[index].capacity :]]
