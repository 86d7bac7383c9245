"""The live swarm view (``swarmsense watch`` and ``launch``): state fed by mesh samples, drawn with rich.

It needs nothing but what the agents publish: each drone's telemetry carries the map's shape
and requirements, its plan's totals, the age of its newest video frame and, while planning,
the EPOS round and iteration (the root adds the global cost); each sensed cell's picture comes
on ``drone/<id>/frame``. Malformed or foreign samples are counted and ignored.
"""

from __future__ import annotations

import time
from collections import deque
from dataclasses import dataclass, field
from typing import Any

from rich.console import Group
from rich.table import Table
from rich.text import Text

from swarmsense.drivers.frame import MAX_FRAME_BYTES
from swarmsense.transport.envelope import EnvelopeError, decode
from swarmsense.transport.keys import KeySpace, agent_of

EVENTS_KEPT = 50
"""The newest flight events the view keeps (the web view's event log)."""
EVENT_FIELDS = ("cell", "time_s", "battery", "reason", "seconds", "span", "waiting_for", "where", "slot")
"""What of an event the log shows (plain values only)."""
COSTS_KEPT = 500

STATE_STYLE = {
    "planning": "cyan",
    "waiting": "white",
    "flying": "bold yellow",
    "sensing": "bold green",
    "holding": "bold magenta",
    "charging": "bold blue",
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
    position_cm: tuple[float, float] | None = None
    """Where its agent commanded it to be (map frame), from telemetry."""
    heading_deg: float | None = None
    pad_cm: tuple[float, float] | None = None
    route: list[int] = field(default_factory=list)


class Dashboard:
    """What ``watch`` knows about a mission, from its telemetry, events and liveliness."""

    def __init__(self, mission_id: str) -> None:
        self.keys = KeySpace(mission_id)
        self.drones: dict[int, DroneView] = {}
        self.rows = self.cols = 0
        self.required: list[float] = []
        self.epos: dict[str, Any] = {}
        self.costs: list[tuple[int, int, float]] = []
        """(run, iteration, global cost) as the root reported them: the curve of the web view."""
        self.events: deque[dict[str, Any]] = deque(maxlen=EVENTS_KEPT)
        self.width_cm = self.height_cm = 0.0
        self.reserve_percent: float | None = None
        self.slot: tuple[int, int] | None = None
        """A mission over slots: (the slot being flown, of how many), from the telemetry's map."""
        self.time_factor: tuple[float, float | None] | None = None
        """(asked, achieved) from the newest telemetry that says: the drones' world may run slower
        than asked on a busy machine (``drivers.clock``); None before any."""
        self.ignored = 0
        self.samples = 0

    # ------------------------------------------------------------------ input
    def feed(self, key: str, value: bytes | bool, now: float | None = None) -> None:
        now = time.monotonic() if now is None else now
        if isinstance(value, bool):
            agent = agent_of(key)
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
        drone = agent_of(key)
        if envelope.mission != self.keys.mission or drone is None or envelope.sender != drone:
            self.ignored += 1
            return
        view = self.drones.get(drone) or DroneView(drone)
        body = envelope.body
        try:
            if key.endswith("/event"):
                kind = str(body.get("kind", ""))
                detail = {k: v for k, v in body.items() if k in EVENT_FIELDS and isinstance(v, str | int | float)}
                view.last_event = kind
                self.events.append({"drone": drone, "kind": kind, **detail})
            elif key.endswith("/frame"):
                self._frame(view, body)
            else:
                self._telemetry(view, body)
                view.frame_at = now  # (the telemetry's frame age is as of now)
        except (TypeError, ValueError, KeyError, AttributeError, IndexError):
            self.ignored += 1  # (read whole before applied: a malformed sample changed nothing)
            return
        self.drones[drone] = view  # (a drone appears with its first sample that reads)
        view.last_seen = now
        self.samples += 1

    def _frame(self, view: DroneView, body: dict[str, Any]) -> None:
        jpeg = body["jpeg"]
        if not isinstance(jpeg, bytes) or not jpeg.startswith(b"\xff\xd8") or len(jpeg) > MAX_FRAME_BYTES:
            raise ValueError("not a JPEG frame")
        frame = {  # (a map with traffic: its count too; read whole before it is applied)
            "cell": int(body["cell"]),
            "jpeg": jpeg,
            "time_s": _float(body.get("time_s")),
            "vehicles": _int(body.get("vehicles")),
        }
        view.frames += 1
        view.last_frame = frame

    def _telemetry(self, view: DroneView, body: dict[str, Any]) -> None:
        """Read the whole sample first, then apply it: a malformed one changes nothing (it raises)."""
        position, pad, grid, epos = body.get("position_cm"), body.get("pad_cm"), body.get("map"), body.get("epos")
        fields = {
            "state": str(body.get("state", view.state)),
            "battery": _int(body.get("battery")),
            "height_cm": _int(body.get("height_cm")),
            "cell": _int(body.get("cell")),
            "sensed": {int(c): float(s) for c, s in (body.get("sensed_s") or {}).items()},
            "plan_s": _float(body.get("plan_s")),
            "energy_planned_j": _float(body.get("energy_planned_j")),
            "energy_measured_j": _float(body.get("energy_measured_j")),
            "frame_age_s": _float(body.get("frame_age_s")),
            "position_cm": None if position is None else (float(position[0]), float(position[1])),
            "pad_cm": None if pad is None else (float(pad[0]), float(pad[1])),
            "heading_deg": _float(body.get("heading_deg")),
            "route": [int(c) for c in body.get("route") or []],
        }
        if isinstance(grid, dict):
            reserve = grid.get("reserve_percent")
            shape = (int(grid["rows"]), int(grid["cols"]), [float(r) for r in grid["required"]],
                     float(grid.get("width_cm") or 0.0), float(grid.get("height_cm") or 0.0),
                     None if reserve is None else float(reserve))  # fmt: skip
            slot = (int(grid["slot"]), int(grid["slots"])) if grid.get("slots") else None
        factor = body.get("time_factor")
        if factor is not None:
            factor = (float(factor[0]), None if factor[1] is None else float(factor[1]))
        point = None
        if isinstance(epos, dict) and epos.get("global_cost") is not None:
            point = (int(epos.get("run") or 0), int(epos.get("iteration") or 0), float(epos["global_cost"]))
        # (nothing below raises)
        for name, value in fields.items():
            setattr(view, name, value)
        if isinstance(grid, dict):
            self.rows, self.cols, self.required, self.width_cm, self.height_cm, self.reserve_percent = shape
            self.slot = slot
        if factor is not None:
            self.time_factor = factor
        if isinstance(epos, dict):
            merged = {**self.epos, **{k: v for k, v in epos.items() if v is not None}}
            if merged.get("iteration", -1) >= self.epos.get("iteration", -1) or epos.get("run") != self.epos.get("run"):
                self.epos = merged
            if point is not None and (not self.costs or self.costs[-1][:2] != point[:2]):
                self.costs.append(point)
                del self.costs[:-COSTS_KEPT]

    # ------------------------------------------------------------------ output
    def state(self, now: float | None = None) -> dict[str, Any]:
        """The view as JSON (``/state.json`` of the web view): every drone, EPOS, the map."""
        now = time.monotonic() if now is None else now
        drones = []
        for drone in sorted(self.drones):
            view = self.drones[drone]
            drones.append({
                "id": drone, "state": view.state, "battery": view.battery, "cell": view.cell,
                "position_cm": None if view.position_cm is None else list(view.position_cm),
                "heading_deg": view.heading_deg, "pad_cm": None if view.pad_cm is None else list(view.pad_cm),
                "route": view.route, "sensed_s": round(sum(view.sensed.values()), 2), "planned_s": view.plan_s,
                "energy_planned_j": view.energy_planned_j, "energy_measured_j": view.energy_measured_j,
                "age_s": round(now - view.last_seen, 3) if view.last_seen else None,
                "last_event": view.last_event, "frames": view.frames,
                "frame": None if view.last_frame is None else {"cell": view.last_frame["cell"],
                                                                "time_s": view.last_frame["time_s"],
                                                                "vehicles": view.last_frame["vehicles"]},
            })  # fmt: skip
        grid = {"rows": self.rows, "cols": self.cols, "width_cm": self.width_cm, "height_cm": self.height_cm,
                "required": self.required, "sensed": [round(s, 2) for s in self.sensed_total()],
                "reserve_percent": self.reserve_percent,
                **({} if self.slot is None else {"slot": self.slot[0], "slots": self.slot[1]})}  # fmt: skip
        return {
            "mission": self.keys.mission,
            "drones": drones,
            "epos": {**self.epos, "costs": [list(c) for c in self.costs]},
            "map": grid,
            "events": list(self.events),
            "time_factor": None if self.time_factor is None else list(self.time_factor),
            "ignored": self.ignored,
            "samples": self.samples,
        }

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
        if self.time_factor is not None:
            header.append(f"   {factor_text(*self.time_factor)}", style="magenta")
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


def factor_text(asked: float, achieved: float | None) -> str:
    """``time x43 of x50`` (or ``time x50``: real Tellos, or nothing measured yet)."""
    if achieved is None:
        return f"time x{asked:g}"
    return f"time x{achieved:.0f} of x{asked:g}"
