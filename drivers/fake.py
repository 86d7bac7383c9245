"""An in-process drone for tests of decisions: no socket, no SDK, a clock scaled like the emulator's.

``FakeDrone`` answers the ``Drone`` protocol the way a Tello does in the cases a flight decides
on (a motion takes its time, hovering drains the battery, a refused or unanswered command raises),
and records every command with the drone time it was sent at. What it leaves out is the wire: the
SDK's grammar, UDP, state packets, video (it has none: ``start_video`` refuses, as a Tello in
station mode gives nothing; a test may hand ``frame_after`` its frames). Whether the executor
talks to a real Tello correctly is the emulator's job (``drivers.emulator``) and the slow tests';
whether it *decides* correctly (which command next, when to hold, return, land at the reserve) is
tested on this, in milliseconds.

Its battery follows the mission's power model, times ``drain`` (a pack that sags: > 1), in whole
percent as a Tello reports it; the state is fresh while the drone "answers" (``silent`` makes it
stale at once, like a link that is gone).
"""

from __future__ import annotations

import asyncio
import math
import time
from collections.abc import AsyncIterator
from dataclasses import dataclass, field

from swarmsense.drivers.base import DroneError, DroneUnresponsive
from swarmsense.drivers.frame import Frame
from swarmsense.drivers.state import DroneState


@dataclass
class FakePower:
    """The fake's power draw (W) and pack (J): the mission's figures, so that plans fit as they would."""

    hover_w: float
    maneuver_w: float
    battery_j: float
    vertical_speed_cm_s: float = 40.0


@dataclass
class FakeDrone:
    """An in-process Tello for the flight's policy tests (see the module's docstring)."""

    power: FakePower
    time_factor: float = 1000.0
    battery_start: float = 100.0
    drain: float = 1.0
    """How many times the model's power the pack really gives up (a sag: > 1)."""
    height_after_takeoff_cm: int = 80
    refuse: dict[str, str] = field(default_factory=dict)
    """Command prefix -> the error a Tello answers it with (``{"go": "error Motor stop"}``)."""
    silent_after: int | None = None
    """After this many commands the drone answers nothing more (and its state goes stale)."""
    name: str = "fake drone"
    stale_after_s: float = 1.5
    lost_replies: list[str] = field(default_factory=list)
    reply_lost_s: float = 0.0
    commands: list[tuple[float, str]] = field(default_factory=list)
    """(drone seconds since the first command, command) for every command sent, in order."""
    position_cm: list[float] = field(default_factory=lambda: [0.0, 0.0, 0.0])
    """Body-frame displacement since takeoff: forward, left, up (cm)."""
    flying: bool = False
    frames: list[Frame | None] = field(default_factory=list)
    """What ``frame_after`` gives, one per call (None: nothing came in time); none left: no frame."""
    camera: bool = False
    """Whether ``start_video`` starts (then ``frame_after`` gives ``frames``); without: it fails."""

    def __post_init__(self) -> None:
        self._energy_j = self.power.battery_j * self.battery_start / 100.0
        self._began: float | None = None

    # ------------------------------------------------------------------ the fake world
    def _now_s(self) -> float:
        if self._began is None:
            self._began = time.monotonic()
        return (time.monotonic() - self._began) * self.time_factor

    def _percent(self) -> int:
        return max(0, math.floor(100.0 * self._energy_j / self.power.battery_j))

    def _answer(self, command: str) -> None:
        """Log the command; raise as a Tello would answer it (refused) or not at all (silent)."""
        self.commands.append((self._now_s(), command))
        if self.silent_after is not None and len(self.commands) > self.silent_after:
            raise DroneUnresponsive(f"{self.name}: no reply to {command!r}")
        for prefix, error in self.refuse.items():
            if command.startswith(prefix):
                raise DroneError(f"{self.name}: {command!r} refused: {error!r}")

    async def _spend(self, drone_s: float, watts: float) -> None:
        """``drone_s`` of drone time at ``watts`` (times ``drain``), slept on the scaled clock."""
        await asyncio.sleep(max(0.0, drone_s) / self.time_factor)
        self._energy_j = max(0.0, self._energy_j - watts * self.drain * drone_s)

    def sag_to(self, percent: float) -> None:
        """The pack's charge drops to ``percent`` at once (a cell that gave up)."""
        self._energy_j = self.power.battery_j * percent / 100.0

    def sent(self, prefix: str) -> list[str]:
        """The commands sent that start with ``prefix``."""
        return [c for _, c in self.commands if c.startswith(prefix)]

    # ------------------------------------------------------------------ the Drone protocol
    async def connect(self) -> None:
        self._answer("command")

    async def set_speed(self, speed_cm_s: int) -> None:
        self._answer(f"speed {speed_cm_s}")

    async def takeoff(self) -> None:
        self._answer("takeoff")
        await self._spend(self.height_after_takeoff_cm / self.power.vertical_speed_cm_s, self.power.maneuver_w)
        self.flying, self.position_cm = True, [0.0, 0.0, float(self.height_after_takeoff_cm)]

    async def height_cm(self) -> int:
        self._answer("tof?")
        return round(self.position_cm[2]) + 10  # (the ToF sensor sits ~10 cm above the ground it sees)

    async def move(self, x_cm: int, y_cm: int, z_cm: int, speed_cm_s: int) -> None:
        self._answer(f"go {x_cm} {y_cm} {z_cm} {speed_cm_s}")
        await self._spend(math.dist((0, 0, 0), (x_cm, y_cm, z_cm)) / speed_cm_s, self.power.maneuver_w)
        self.position_cm = [self.position_cm[0] + x_cm, self.position_cm[1] + y_cm, self.position_cm[2] + z_cm]

    async def move_by_pad(self, x_cm: int, y_cm: int, z_cm: int, speed_cm_s: int, pad: int) -> None:
        self._answer(f"go {x_cm} {y_cm} {z_cm} {speed_cm_s} m{pad}")
        raise DroneError(f"{self.name}: no mission pad in sight (an in-process fake sees no floor)")

    async def mission_pads(self, on: bool) -> None:
        self._answer("mon" if on else "moff")

    async def up(self, cm: int, speed_cm_s: float = 40.0) -> None:
        self._answer(f"up {cm}")
        await self._spend(cm / speed_cm_s, self.power.maneuver_w)
        self.position_cm[2] += cm

    async def down(self, cm: int, speed_cm_s: float = 40.0) -> None:
        self._answer(f"down {cm}")
        await self._spend(cm / speed_cm_s, self.power.maneuver_w)
        self.position_cm[2] -= cm

    async def hover(self, seconds: float) -> None:
        if self.silent_after is not None and len(self.commands) >= self.silent_after:
            raise DroneUnresponsive(f"{self.name}: no state while hovering")
        await self._spend(seconds, self.power.hover_w)

    async def start_video(self, downward: bool = True) -> object:
        self._answer("streamon")
        if not self.camera:
            raise DroneError(f"{self.name}: no video (an in-process fake has no camera)")
        return self

    async def frame_after(self, since: float, timeout: float) -> Frame | None:
        return self.frames.pop(0) if self.frames else None

    def video(self) -> dict[str, object] | None:
        return None

    async def stop_video(self) -> None:
        return None

    async def land(self) -> None:
        self._answer("land")
        await self._spend(self.position_cm[2] / self.power.vertical_speed_cm_s, self.power.maneuver_w)
        self.flying, self.position_cm[2] = False, 0.0

    async def emergency(self) -> None:
        self.commands.append((self._now_s(), "emergency"))
        self.flying, self.position_cm[2] = False, 0.0

    async def land_now(self) -> None:
        self.commands.append((self._now_s(), "stop"))
        await self.land()

    async def wait_landed(self, timeout: float) -> None:
        """Until the drone is down (a landing under way takes its time), as the Tello driver waits for
        its state to say so; a drone still up after ``timeout`` real seconds raises."""
        deadline = time.monotonic() + timeout
        while self.flying:
            if time.monotonic() > deadline:
                raise DroneUnresponsive(f"{self.name}: still not down after {timeout:g} s")
            await asyncio.sleep(0.001)

    async def query(self, command: str) -> str:
        self._answer(command)
        return {"sdk?": "30", "sn?": "0TQZFAKE00", "battery?": str(self._percent())}.get(command, "ok")

    async def battery(self) -> int:
        self._answer("battery?")
        return self._percent()

    def latest(self) -> DroneState | None:
        if self.silent_after is not None and len(self.commands) >= self.silent_after:
            return None
        height = round(self.position_cm[2])
        values = {"h": float(height), "bat": float(self._percent()), "tof": float(height + 10), "time": 0.0}
        return DroneState(height, self._percent(), height + 10, 0, (60, 62), values)

    async def states(self) -> AsyncIterator[DroneState]:
        while (state := self.latest()) is not None:
            yield state
            await asyncio.sleep(0.1)

    async def close(self) -> None:
        return None
