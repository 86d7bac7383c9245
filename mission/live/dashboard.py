"""The live swarm view (``swarmsense watch`` and ``launch``): state fed by mesh samples, drawn with rich.

It needs nothing but what the agents publish: each drone's telemetry carries the map's shape
and requirements, its plan's totals, the age of its newest video frame and, while planning,
the EPOS round and iteration (the root adds the global cost); each sensed cell's picture comes
on ``drone/<id>/frame``. Malformed or foreign samples are counted and ignored.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field
from typing import Any

from rich.console import Group
from rich.table import Table
from rich.text import Text

from swarmsense.drivers.frames import MAX_FRAME_BYTES
from swarmsense.transport.envelope import EnvelopeError, decode
from swarmsense.transport.keys import KeySpace, last_id

STATE_STYLE = {
    "planning": "cyan",
    "waiting": "white",
    "flying": "bold yellow",
    "sensing": "bold green",
    "holding": "bold magenta",
    "waiting-airspace": "bold red on yellow",
    "landed": "green",
    "failed": "bold red",
    "left": "red",
}


@dataclass
class DroneView:
    drone: int
    state: str = "?"
    battery: int | None = None
    height_cm: int | None = None
    cell: int | None = None
    sensed: dict[int, float] = field(default_factory=dict)
    plan_s: float | None = None
    energy_planned_j: float | None = None
    energy_measured_j: float | None = None
    last_seen: float = 0.0
    last_event: str = ""
    frame_age_s: float | None = None
    """Age of the newest video frame the drone's agent has (its telemetry says it), at ``frame_at``."""
    frame_at: float = 0.0
    frames: int = 0
    """Cell pictures received on the mesh."""
    last_frame: dict[str, Any] | None = None
    """The latest picture: ``cell``, ``jpeg`` (bytes), ``time_s``."""


class Dashboard:
    """What ``watch`` knows about a mission, from its telemetry, events and liveliness."""

    def __init__(self, mission_id: str) -> None:
        self.keys = KeySpace(mission_id)
        self.drones: dict[int, DroneView] = {}
        self.rows = self.cols = 0
        self.required: list[float] = []
        self.epos: dict[str, Any] = {}
        self.ignored = 0
        self.samples = 0

    # ------------------------------------------------------------------ input
    def feed(self, key: str, value: bytes | bool, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        if isinstance(value, bool):
            agent = last_id(key)
            if agent is not None and key.startswith(self.keys.alive_all[:-1]):
                view = self.drones.setdefault(agent, DroneView(agent))
                if not value and view.state not in ("landed", "failed"):
                    view.state = "left"
            return
        try:
            envelope = decode(value)
        except EnvelopeError:
            self.ignored += 1
            return
        drone = last_id(key.rsplit("/", 1)[0])
        if envelope.mission != self.keys.mission or drone is None or envelope.sender != drone:
            self.ignored += 1
            return
        view = self.drones.setdefault(drone, DroneView(drone))
        view.last_seen = now
        self.samples += 1
        body = envelope.body
        try:
            if key.endswith("/event"):
                view.last_event = str(body.get("kind", ""))
                return
            if key.endswith("/frame"):
                self._frame(view, body)
                return
            self._telemetry(view, body)
        except (TypeError, ValueError, KeyError, AttributeError):
            self.ignored += 1

    def _frame(self, view: DroneView, body: dict[str, Any]) -> None:
        jpeg = body["jpeg"]
        if not isinstance(jpeg, bytes) or not jpeg.startswith(b"\xff\xd8") or len(jpeg) > MAX_FRAME_BYTES:
            raise ValueError("not a JPEG frame")
        view.frames += 1
        view.last_frame = {"cell": int(body["cell"]), "jpeg": jpeg, "time_s": _float(body.get("time_s"))}

    def _telemetry(self, view: DroneView, body: dict[str, Any]) -> None:
        view.state = str(body.get("state", view.state))
        view.battery = _int(body.get("battery"))
        view.height_cm = _int(body.get("height_cm"))
        view.cell = _int(body.get("cell"))
        view.sensed = {int(c): float(s) for c, s in (body.get("sensed_s") or {}).items()}
        view.plan_s = _float(body.get("plan_s"))
        view.energy_planned_j = _float(body.get("energy_planned_j"))
        view.energy_measured_j = _float(body.get("energy_measured_j"))
        view.frame_age_s = _float(body.get("frame_age_s"))
        view.frame_at = view.last_seen
        grid = body.get("map")
        if isinstance(grid, dict):
            self.rows, self.cols = int(grid["rows"]), int(grid["cols"])
            self.required = [float(r) for r in grid["required"]]
        epos = body.get("epos")
        if isinstance(epos, dict):
            merged = {**self.epos, **{k: v for k, v in epos.items() if v is not None}}
            if merged.get("iteration", -1) >= self.epos.get("iteration", -1) or epos.get("run") != self.epos.get("run"):
                self.epos = merged

    # ------------------------------------------------------------------ output
    def sensed_total(self) -> list[float]:
        cells = len(self.required)
        total = [0.0] * cells
        for view in self.drones.values():
            for cell, seconds in view.sensed.items():
                if 0 <= cell < cells:
                    total[cell] += seconds
        return total

    def render(self, now: float | None = None) -> Group:
        now = time.monotonic() if now is None else now
        header = Text(f"swarmsense watch: mission {self.keys.mission}", style="bold")
        if self.epos:
            cost = self.epos.get("global_cost")
            header.append(
                f"   EPOS run {self.epos.get('run', '?')}, iteration {self.epos.get('iteration', -1) + 1}"
                f"/{self.epos.get('iterations', '?')}" + (f", global cost {cost:.5g}" if cost is not None else ""),
                style="cyan",
            )
        table = Table(expand=False)
        for column in ("drone", "state", "battery", "cell", "progress", "planned J", "measured J", "frame", "age"):
            table.add_column(column, justify="right" if column not in ("state", "battery") else "left")
        for drone in sorted(self.drones):
            view = self.drones[drone]
            sensed = sum(view.sensed.values())
            progress = f"{sensed:.0f}/{view.plan_s:.0f} s" if view.plan_s else f"{sensed:.0f} s"
            age = now - view.last_seen if view.last_seen else None
            table.add_row(
                str(drone),
                Text(view.state, style=STATE_STYLE.get(view.state, "")),
                _battery_bar(view.battery),
                "-" if view.cell is None else str(view.cell),
                progress,
                "-" if view.energy_planned_j is None else f"{view.energy_planned_j:.0f}",
                "-" if view.energy_measured_j is None else f"{view.energy_measured_j:.0f}",
                _frame_cell(view, now),
                "-" if age is None else f"{age:.1f} s",
            )
        parts: list[Any] = [header, table]
        if self.rows and self.cols and len(self.required) == self.rows * self.cols:
            parts.append(self._map())
        if self.ignored:
            parts.append(Text(f"{self.ignored} malformed or foreign samples ignored", style="dim"))
        return Group(*parts)

    def _map(self) -> Table:
        """The sensing map, top row first: sensed / required seconds per cell."""
        sensed = self.sensed_total()
        grid = Table(title="sensing map (sensed / required s)", show_header=False, show_lines=True)
        for _ in range(self.cols):
            grid.add_column(justify="center", min_width=9)
        for row in reversed(range(self.rows)):
            cells = []
            for col in range(self.cols):
                cell = row * self.cols + col
                need, got = self.required[cell], sensed[cell]
                if need <= 0:
                    cells.append(Text("-" if got == 0 else f"{got:.0f}!", style="dim" if got == 0 else "red"))
                else:
                    style = "bold green" if got >= need else ("yellow" if got > 0 else "")
                    cells.append(Text(f"{got:.0f}/{need:.0f}", style=style))
            grid.add_row(*cells)
        return grid


def _frame_cell(view: DroneView, now: float) -> Text:
    """The age of the drone's newest video frame (as of now) and the cell pictures seen, e.g. ``0.0 s (4)``."""
    if view.frame_age_s is None:
        return Text("-" if not view.frames else f"- ({view.frames})")
    age = view.frame_age_s + max(0.0, now - view.frame_at)
    style = "green" if age < 1.0 else ("yellow" if age < 5.0 else "red")
    return Text(f"{age:.1f} s ({view.frames})", style=style)


def _battery_bar(battery: int | None, width: int = 10) -> Text:
    if battery is None:
        return Text("-")
    filled = max(0, min(width, round(battery / 100 * width)))
    style = "green" if battery > 50 else ("yellow" if battery > 20 else "red")
    return Text("#" * filled + "." * (width - filled) + f" {battery:3d}%", style=style)


def _int(value: Any) -> int | None:
    return None if value is None else int(value)


def _float(value: Any) -> float | None:
    return None if value is None else float(value)
