"""One shared airspace for an emulated fleet: where every drone is, and every conflict.

A **conflict** is two airborne drones closer than ``separation_cm`` horizontally while less than
``separation_vertical_cm`` apart vertically: the downwash ellipsoid (swarm stacks model a drone
as taller than it is wide; Crazyswarm uses 0.12 m x 0.3 m radii for a Crazyflie, and a Tello is
about 18 cm across with its guards: 25 cm and 60 cm by default, both settings).

The check runs every tick of the event loop (20 ms of real time) over the interval since the
last one, in steps of 50 ms of *virtual* time with the positions interpolated in between, so
that at x50 (one tick = one virtual second) two drones cannot fly through each other between
two looks. A conflict is logged once when it begins, with the closest approach of the episode
updated until it ends.
"""

from __future__ import annotations

import asyncio
import itertools
import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, Protocol

STEP_S = 0.05
"""Virtual seconds between two looks at every pair (interpolated within a tick)."""


class Flyer(Protocol):
    @property
    def name(self) -> str: ...
    @property
    def flying(self) -> bool: ...
    @property
    def virtual_s(self) -> float: ...

    @property
    def pose(self) -> Any: ...


@dataclass(frozen=True)
class AirspaceLimits:
    separation_cm: float = 25.0
    separation_vertical_cm: float = 60.0


@dataclass
class Conflict:
    t_s: float
    drones: tuple[str, str]
    distance_cm: float
    positions: dict[str, list[float]]
    vertical_cm: float
    ended_s: float | None = None

    def to_json(self) -> dict[str, Any]:
        return {
            "t_s": round(self.t_s, 3),
            "drones": [_id(d) for d in self.drones],
            "distance_cm": round(self.distance_cm, 1),
            "vertical_cm": round(self.vertical_cm, 1),
            "positions": self.positions,
            "ended_s": None if self.ended_s is None else round(self.ended_s, 3),
        }


def _id(name: str) -> int | str:
    return int(name) if name.isdigit() else name


@dataclass
class Airspace:
    drones: list[Flyer]
    limits: AirspaceLimits
    time_factor: float = 1.0
    on_event: Callable[[str, str], None] = field(default=lambda kind, text: None)
    conflicts: list[Conflict] = field(default_factory=list)
    min_separation_cm: float | None = None
    """The smallest horizontal distance between two airborne drones less than the vertical
    separation apart, over the whole run (None: never two such drones in the air at once)."""
    checks: int = 0

    def __post_init__(self) -> None:
        self._open: dict[tuple[str, str], Conflict] = {}
        self._last: tuple[float, dict[str, tuple[float, float, float] | None]] | None = None

    def _positions(self) -> dict[str, tuple[float, float, float] | None]:
        return {d.name: (d.pose.x, d.pose.y, d.pose.z) if d.flying else None for d in self.drones}

    def _changed_at(self) -> dict[str, float | None]:
        return {d.name: getattr(d, "flight_changed_s", None) for d in self.drones}

    async def watch(self, tick_s: float = 0.02) -> None:
        while True:
            self.look()
            await asyncio.sleep(tick_s)

    def look(self, now_s: float | None = None) -> None:
        """Check every pair over the interval since the last look (interpolated in 50 ms virtual steps)."""
        if not self.drones:
            return
        now = self.drones[0].virtual_s if now_s is None else now_s
        current = self._positions()
        changed = self._changed_at()
        if self._last is None:
            self._last = (now, current)
            return
        then, before = self._last
        self._last = (now, current)
        span = max(0.0, now - then)
        steps = max(1, math.ceil(span / STEP_S))
        # Only drones in the air at either end of the interval can meet (a fleet of a hundred has
        # ten in the air: the rest are not walked through every step).
        involved = [name for name, end in current.items() if end is not None or before.get(name) is not None]
        for k in range(1, steps + 1):
            share = k / steps
            t = then + span * share
            at = {}
            for name in involved:
                end, start = current[name], before.get(name)
                moment = changed.get(name)
                if end is None:
                    # Touched down since the last look: in the air (where it was) until the touchdown.
                    at[name] = start if moment is None or t <= moment else None
                elif start is None:
                    # Took off since the last look: it rose from its pad (where it is now) from then on.
                    at[name] = end if moment is None or t >= moment else None
                else:
                    (ax, ay, az), (bx, by, bz) = start, end
                    at[name] = (ax + (bx - ax) * share, ay + (by - ay) * share, az + (bz - az) * share)
            self._check(t, at)

    def _check(self, t: float, at: dict[str, tuple[float, float, float] | None]) -> None:
        self.checks += 1
        airborne = sorted((n, p) for n, p in at.items() if p is not None)
        seen: set[tuple[str, str]] = set()
        for (a, pa), (b, pb) in itertools.combinations(airborne, 2):
            horizontal = math.hypot(pa[0] - pb[0], pa[1] - pb[1])
            vertical = abs(pa[2] - pb[2])
            if vertical < self.limits.separation_vertical_cm and (
                self.min_separation_cm is None or horizontal < self.min_separation_cm
            ):
                self.min_separation_cm = horizontal
            if horizontal < self.limits.separation_cm and vertical < self.limits.separation_vertical_cm:
                pair = (a, b)
                seen.add(pair)
                conflict = self._open.get(pair)
                if conflict is None:
                    conflict = Conflict(t, pair, horizontal, {a: _rounded(pa), b: _rounded(pb)}, vertical)
                    self._open[pair] = conflict
                    self.conflicts.append(conflict)
                    self.on_event(
                        "conflict",
                        f"airspace conflict at {t:.2f} s: drones {a} and {b} {horizontal:.0f} cm apart "
                        f"({vertical:.0f} cm vertically)",
                    )
                elif horizontal < conflict.distance_cm:
                    conflict.distance_cm = horizontal
                    conflict.positions = {a: _rounded(pa), b: _rounded(pb)}
                    conflict.vertical_cm = vertical
        for pair in [p for p in self._open if p not in seen]:
            self._open.pop(pair).ended_s = t

    def to_json(self) -> dict[str, Any]:
        return {
            "separation_cm": self.limits.separation_cm,
            "separation_vertical_cm": self.limits.separation_vertical_cm,
            "conflicts": [c.to_json() for c in self.conflicts],
            "min_separation_cm": None if self.min_separation_cm is None else round(self.min_separation_cm, 1),
            "checks": self.checks,
        }


def _rounded(position: tuple[float, float, float]) -> list[float]:
    return [round(v, 1) for v in position]
