"""The flight executor: a selected plan -> a route of ``go`` moves -> hover per cell -> land.

The drone takes off at the base cell, descends to the sensing height, visits the plan's
cells in its (shortest-tour) order, hovers each cell's seconds, returns to the base and
lands. Everything it does is reported as it happens (``on_event``) and summarised in a
``FlightResult``; a drone that refuses or stops answering ends its flight as ``failed``,
never as a hang.

Frames: the drone faces the map's +rows direction, so ``go x y z``'s forward axis x is the
map's y (rows) and its left axis y is the map's -x (columns).
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import Any

from drivers.base import Drone, DroneError
from mission.config import Mission
from mission.energy import power_model
from mission.grid import Grid
from mission.plans import Plan

MAX_GO_CM = 500
MIN_GO_CM = 20
VERTICAL_SPEED_CM_S = 40
"""Speed of the climb or descent to the sensing height (the ``speed`` setting; ``go`` moves carry their own)."""

EventSink = Callable[[str, dict[str, Any]], None]


@dataclass
class Visit:
    cell: int
    arrive_s: float
    leave_s: float
    battery_at_arrival: int
    battery_at_leave: int
    sensed_s: float
    frame: str | None = None


@dataclass
class FlightResult:
    """One trip. Times are mission (virtual) seconds from the takeoff command."""

    drone: int
    status: str
    battery_start: int
    battery_end: int | None = None
    time_s: float = 0.0
    energy_planned_j: float = 0.0
    energy_measured_j: float | None = None
    visits: list[Visit] = field(default_factory=list)
    takeoff_to_first_cell_s: float | None = None
    last_cell_to_landed_s: float | None = None
    lost_replies: list[str] = field(default_factory=list)
    error: str | None = None
    started_at: float | None = None
    """Wall-clock time (epoch s) of the takeoff command: orders the trips of different drones."""

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def split_move(dx: float, dy: float) -> list[tuple[int, int]]:
    """A map displacement (cm) as ``go`` steps of at most 500 cm per axis, in whole cm."""
    steps = max(1, math.ceil(max(abs(dx), abs(dy)) / MAX_GO_CM))
    parts = []
    done_x = done_y = 0
    for k in range(1, steps + 1):
        x, y = round(dx * k / steps), round(dy * k / steps)
        parts.append((x - done_x, y - done_y))
        done_x, done_y = x, y
    return parts


def map_summary(mission: Mission) -> dict[str, Any]:
    """The map's shape and requirements, in every telemetry sample (``watch`` needs nothing else)."""
    return {"rows": mission.map.rows, "cols": mission.map.cols, "required": mission.requirements()}


class Flight:
    """Flies ``plan`` on ``drone``; ``snapshot()`` is what telemetry publishes meanwhile."""

    def __init__(
        self,
        drone_id: int,
        drone: Drone,
        mission: Mission,
        plan: Plan,
        time_factor: float = 1.0,
        on_event: EventSink | None = None,
        capture_frames: bool = False,
        save_frame: Callable[[int, bytes], str] | None = None,
    ) -> None:
        self.drone_id = drone_id
        self.drone = drone
        self.mission = mission
        self.plan = plan
        self.time_factor = time_factor
        self.on_event = on_event or (lambda kind, fields: None)
        self.capture_frames = capture_frames
        self.save_frame = save_frame
        self.grid = Grid.of(mission.map)
        self.power = power_model(mission.drone)
        self.speed_cm_s = max(10, min(100, round(mission.drone.ground_speed_mps * 100)))
        self.state = "waiting"
        self.cell: int | None = mission.map.base_cell
        self.sensed: dict[int, float] = {}
        self.energy_planned_j = 0.0
        self.battery_start: int | None = None
        self._started: float | None = None

    # ------------------------------------------------------------------ clock
    def mission_s(self) -> float:
        """Virtual seconds since the takeoff command (0 before it)."""
        return 0.0 if self._started is None else (time.monotonic() - self._started) * self.time_factor

    def snapshot(self) -> dict[str, Any]:
        state = self.drone.latest()
        battery = state.battery if state is not None else None
        measured = None
        if battery is not None and self.battery_start is not None:
            measured = (self.battery_start - battery) * self.mission.drone.battery_energy_j / 100.0
        return {
            "state": self.state,
            "battery": battery,
            "height_cm": state.height_cm if state is not None else None,
            "cell": self.cell,
            "sensed_s": {str(c): s for c, s in self.sensed.items()},
            "energy_planned_j": self.energy_planned_j,
            "energy_measured_j": measured,
            "time_s": self.mission_s(),
            "state_age_s": None if state is None else round(state.age(), 3),
            "plan_s": self.plan.hover_s,
            "map": map_summary(self.mission),
        }

    def _event(self, kind: str, **fields: Any) -> None:
        self.on_event(kind, {"time_s": self.mission_s(), **fields})

    # ------------------------------------------------------------------ flying
    async def _go_to(self, cell: int, position: tuple[float, float]) -> tuple[float, float]:
        target = self.grid.centre_cm(cell)
        dx, dy = target[0] - position[0], target[1] - position[1]
        for step_x, step_y in split_move(dx, dy):
            forward, left = step_y, -step_x
            if max(abs(forward), abs(left)) <= MIN_GO_CM:
                continue  # the same cell (or a rounding remainder): nothing a Tello can fly
            await self.drone.move(forward, left, 0, self.speed_cm_s)
        distance_m = math.hypot(dx, dy) / 100.0
        self.energy_planned_j += self.power.maneuver_w * distance_m / self.power.ground_speed_mps
        self.cell = cell
        return target

    async def fly(self) -> FlightResult:
        """Fly the plan once. Never raises for drone trouble: a failure is in the result."""
        result = FlightResult(self.drone_id, "failed", battery_start=-1)
        try:
            self.battery_start = await self.drone.battery()
            result.battery_start = self.battery_start
            self.state = "flying"
            self._started = time.monotonic()
            result.started_at = time.time()
            self._event("takeoff", battery=self.battery_start)
            await self.drone.takeoff()
            height = (await self.drone.next_state()).height_cm
            descend = height - int(self.mission.map.sensing_height_cm)
            if descend >= MIN_GO_CM:
                await self.drone.down(descend, VERTICAL_SPEED_CM_S)
            elif descend <= -MIN_GO_CM:
                await self.drone.up(-descend, VERTICAL_SPEED_CM_S)
            base = self.mission.map.base_cell
            position = self.grid.centre_cm(base)
            hover = self.plan.hover
            for cell in self.plan.route:
                position = await self._go_to(cell, position)
                arrive = self.mission_s()
                if result.takeoff_to_first_cell_s is None:
                    result.takeoff_to_first_cell_s = arrive
                battery_in = await self.drone.battery()
                self._event("cell-reached", cell=cell, battery=battery_in)
                self.state = "sensing"
                began = time.monotonic()
                await self.drone.hover(float(hover[cell]))
                sensed = (time.monotonic() - began) * self.time_factor
                self.sensed[cell] = self.sensed.get(cell, 0.0) + sensed
                self.energy_planned_j += self.power.hover_w * float(hover[cell])
                frame = None
                if self.capture_frames:
                    image = await self.drone.capture_frame()
                    if image is not None and self.save_frame is not None:
                        frame = self.save_frame(cell, image)
                battery_out = await self.drone.battery()
                result.visits.append(Visit(cell, arrive, self.mission_s(), battery_in, battery_out, sensed, frame))
                self._event("sensed", cell=cell, seconds=sensed, battery=battery_out, frame=frame)
                self.state = "flying"
            last_cell_at = self.mission_s()
            await self._go_to(base, position)
            await self.drone.land()
            result.time_s = self.mission_s()
            result.last_cell_to_landed_s = result.time_s - last_cell_at
            await asyncio.sleep(0.3 / self.time_factor + 0.2)  # let the battery reading settle
            result.battery_end = await self.drone.battery()
            result.energy_measured_j = (
                (result.battery_start - result.battery_end) * self.mission.drone.battery_energy_j / 100.0
            )
            result.status = "landed"
            self.state = "landed"
            self._event("landed", battery=result.battery_end, energy_measured_j=result.energy_measured_j)
        except DroneError as exc:
            result.error = str(exc)
            result.time_s = self.mission_s()
            self.state = "failed"
            self._event("failure", reason=str(exc))
            await self._safe_landing()
        finally:
            result.energy_planned_j = self.energy_planned_j
            result.lost_replies = list(getattr(self.drone, "lost_replies", []))
        return result

    async def _safe_landing(self) -> None:
        """After a failure: ask for a landing once; a drone that does not answer lands by itself (15 s)."""
        with contextlib.suppress(DroneError, TimeoutError):
            await asyncio.wait_for(self.drone.land(), 10.0)


class TripGate:
    """Take-off order: the fleet's sorted ids, at most ``max_airborne`` trips at once.

    Drone ``i`` may take off once every drone at least ``max_airborne`` places ahead of it
    has finished (landed or failed, or its agent left the mesh). With 1, trips run one at a
    time, as in the paper.
    """

    def __init__(self, order: list[int], max_airborne: int = 1) -> None:
        self.order = list(order)
        self.max_airborne = max_airborne
        self.finished: set[int] = set()
        self._changed = asyncio.Event()

    def finish(self, drone: int) -> None:
        if drone in self.order and drone not in self.finished:
            self.finished.add(drone)
            self._changed.set()

    def ahead(self, drone: int) -> list[int]:
        index = self.order.index(drone)
        return self.order[: max(0, index - self.max_airborne + 1)]

    def may_start(self, drone: int) -> bool:
        return all(d in self.finished for d in self.ahead(drone))

    async def wait_turn(self, drone: int, timeout: float) -> None:
        loop = asyncio.get_running_loop()
        deadline = loop.time() + timeout
        while not self.may_start(drone):
            remaining = deadline - loop.time()
            if remaining <= 0:
                waiting = [d for d in self.ahead(drone) if d not in self.finished]
                raise TimeoutError(f"drone {drone} waited {timeout:g} s for drones {waiting} to land")
            self._changed.clear()
            try:
                await asyncio.wait_for(self._changed.wait(), remaining)
            except TimeoutError:
                continue
