"""The emulated Tello's body: where it is, how it moves, what its battery holds, and when it lands by
itself, advanced by the drone's clock and nothing else.

No sockets, no tasks, no wall clock: ``advance(now_s)`` moves the body to drone time ``now_s``
and says what happened meanwhile (a motion that ended, the battery run empty). The datagram
shell (``drivers.emulator``) owns the clock and the link; the SDK's grammar
(``drivers.tello_sdk``) turns commands into the body's motions. So the physics can be tested,
and made as imperfect as a Tello's, without a socket.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Literal

from swarmsense.drivers.base import AUTOLAND_S

if TYPE_CHECKING:
    from swarmsense.drivers.camera import CameraScene

SDK_PORT = 8889
RC_CM_S_PER_UNIT = 1.0
"""Chosen: a stick value of 100 is 100 cm/s (1 m/s) along its axis; yaw 100 is 100 deg/s. The
guides give the range (-100..100), not the speeds."""

Point3 = tuple[float, float, float]


@dataclass(frozen=True)
class PowerFigures:
    """Electric power the emulated drone draws (W), and its pack's energy (J)."""

    hover_w: float
    maneuver_w: float
    battery_j: float
    deviation: float = 0.05
    """Measured power = model power x (1 + deviation)."""


@dataclass(frozen=True)
class Faults:
    drop_replies: frozenset[int] = frozenset()
    """1-based indices of replies that are never sent (the command itself still executes)."""
    silent_after_s: float | None = None
    """Virtual seconds after the first command from which the drone answers nothing (no state either)."""
    battery_sag: tuple[float, int] | None = None
    """(virtual second, percent): the battery drops by that much at that time."""
    silent_after_takeoff_s: float | None = None
    """Virtual seconds into the trip (from the takeoff command) after which the drone answers nothing."""
    drain_factor: float = 1.0
    """The battery drains this many times faster than the power figures say (a worn pack)."""
    video_loss_after_s: float | None = None
    """Virtual seconds of flight (from the first takeoff) after which the video stream sends nothing."""


@dataclass(frozen=True)
class EmulatorConfig:
    host: str
    power: PowerFigures
    port: int = SDK_PORT
    battery_start: int = 100
    time_factor: float = 1.0
    takeoff_height_cm: int = 80
    takeoff_s: float = 3.0
    vertical_speed_cm_s: float = 40.0
    state_hz: float = 10.0
    autoland_s: float = AUTOLAND_S
    """Virtual seconds without a command after which a flying drone lands by itself."""
    autoland_from: Literal["finished", "received"] = "finished"
    """Whether the auto-land count starts when a motion ends or already when its command arrived."""
    serial: str = "0TQZEMU000"
    faults: Faults = field(default_factory=Faults)
    drone_id: int | None = None
    """The mission's id of this drone (names it in the airspace log); None: its host."""
    pad_cm: tuple[float, float] = (0.0, 0.0)
    """Where it stands before takeoff, in the map frame (cm)."""
    scene: CameraScene | None = None
    """The sensing map the downward camera sees (None: a plain grey floor)."""


@dataclass
class Pose:
    """Where the drone is: map frame (cm), height above the floor (cm), heading (deg, clockwise from +y)."""

    x: float
    y: float
    z: float = 0.0
    yaw: float = 0.0

    def body_to_map(self, forward: float, left: float) -> tuple[float, float]:
        yaw = math.radians(self.yaw)
        return (forward * math.sin(yaw) - left * math.cos(yaw), forward * math.cos(yaw) + left * math.sin(yaw))

    def map_to_body(self, dx: float, dy: float) -> tuple[float, float]:
        """A map-frame vector as (forward, right) in the drone's frame."""
        yaw = math.radians(self.yaw)
        return (dx * math.sin(yaw) + dy * math.cos(yaw), dx * math.cos(yaw) - dy * math.sin(yaw))

    def copy(self) -> Pose:
        return Pose(self.x, self.y, self.z, self.yaw)


def signed(degrees: float) -> float:
    """An angle in (-180, 180], as a Tello reports ``yaw``."""
    wrapped = math.fmod(degrees, 360.0)
    if wrapped > 180:
        wrapped -= 360
    elif wrapped <= -180:
        wrapped += 360
    return wrapped


@dataclass(frozen=True)
class Motion:
    """One commanded motion: from ``start`` over ``duration_s`` drone seconds, by the map-frame
    ``delta`` (or along ``path``, a point at each share of the way), turning by ``turn`` degrees."""

    start: Pose
    duration_s: float
    delta: Point3 = (0.0, 0.0, 0.0)
    path: Callable[[float], Point3] | None = None
    turn: float = 0.0
    takeoff: bool = False
    land: bool = False

    def at(self, share: float) -> Point3:
        if self.path is not None:
            return self.path(share)
        s, d = self.start, self.delta
        return s.x + d[0] * share, s.y + d[1] * share, s.z + d[2] * share


@dataclass
class _Running:
    motion: Motion
    began_s: float
    token: object
    """What the shell needs to answer the command once the motion ends (opaque here)."""
    last: Point3
    last_s: float


@dataclass
class Tick:
    """What happened in one ``advance``: the token of a motion that ended (its ``ok`` is due), and why
    the drone came down by itself (the battery ran empty), if it did."""

    finished: object | None = None
    fell: str | None = None


class TelloBody:
    """The drone's state and physics on its own clock (drone seconds, as the shell tells them)."""

    def __init__(self, config: EmulatorConfig) -> None:
        self.config = config
        self.pose = Pose(*config.pad_cm)
        self.velocity: Point3 = (0.0, 0.0, 0.0)
        """Map-frame velocity (cm/s of drone time) of the motion in progress."""
        self.rc = (0, 0, 0, 0)
        self.speed_cm_s = 100.0  # what real drones report for `speed?` before any `speed x`
        self.moving = False
        self._flying = False
        self.flight_changed_s: float | None = None
        """Drone time of the last takeoff or touchdown: the airspace counts a drone in the air from
        that moment, not from its previous look (at x50 a look is a virtual second apart)."""
        self.energy_left_j = config.power.battery_j * config.battery_start / 100.0
        self.energy_used_j = 0.0
        self.motor_time_s = 0.0
        self.flight_s = 0.0
        """Drone seconds in the air since the first takeoff (the video-loss fault counts them)."""
        self.first_command_s: float | None = None
        """Drone time of the first datagram (the ``silent_after_s`` fault counts from it)."""
        self.quiet_since_s = 0.0
        """Drone time from which the auto-land count runs (see ``autoland_from``)."""
        self.takeoff_at_s: float | None = None
        self._running: _Running | None = None
        self._sagged = False
        self._physics_s: float | None = None

    # ------------------------------------------------------------------ what it is
    @property
    def flying(self) -> bool:
        return self._flying

    def set_flying(self, value: bool, now_s: float) -> None:
        if value != self._flying:
            self.flight_changed_s = now_s
        self._flying = value

    @property
    def busy(self) -> bool:
        """A motion is under way (a second one is refused until it ends)."""
        return self._running is not None

    @property
    def battery(self) -> int:
        """Whole percent, rounded to the nearest (a real pack's reading is as coarse: 1 % ~ 150 J)."""
        return max(0, min(100, round(self.energy_left_j / self.config.power.battery_j * 100)))

    @property
    def temperatures(self) -> tuple[int, int]:
        """Chosen: 55/58 C cold, rising towards 85/88 C with motor time (time constant 4 min)."""
        low = 55 + 30 * (1 - math.exp(-self.motor_time_s / 240.0))
        return int(low), int(low) + 3

    def tilt(self) -> tuple[int, int]:
        """Chosen: pitch and roll lean 1 degree per 10 cm/s into the motion (0 while hovering)."""
        forward, right = self.pose.map_to_body(*self.velocity[:2])
        return round(-forward / 10), round(right / 10)

    def silent(self, now_s: float) -> bool:
        """A fault made it stop answering (no replies, no state) by drone time ``now_s``."""
        faults = self.config.faults
        after = faults.silent_after_s
        if after is not None and self.first_command_s is not None and now_s - self.first_command_s >= after:
            return True
        trip = faults.silent_after_takeoff_s
        return trip is not None and self.takeoff_at_s is not None and now_s - self.takeoff_at_s >= trip

    def video_alive(self) -> bool:
        after = self.config.faults.video_loss_after_s
        return after is None or self.flight_s < after

    # ------------------------------------------------------------------ what it is told
    def begin(self, motion: Motion, now_s: float, token: object) -> None:
        """Start ``motion`` at drone time ``now_s``; ``token`` comes back from ``advance`` when it ends."""
        if motion.takeoff:
            self.takeoff_at_s = now_s
            self.set_flying(True, now_s)
        self.moving = True
        self._running = _Running(motion, now_s, token, motion.at(0.0), now_s)

    def stop(self) -> None:
        """``stop``: the motion under way ends where the drone is (unanswered); it hovers."""
        self._running = None
        self.moving, self.rc, self.velocity = False, (0, 0, 0, 0), (0.0, 0.0, 0.0)

    def cut_motors(self, now_s: float) -> None:
        """``emergency``: motors off at once, the drone drops to the floor where it is."""
        self.stop()
        self.set_flying(False, now_s)
        self.pose.z = 0.0

    def fall_quiet(self, now_s: float) -> None:
        """It lands by itself (a Tello descends slowly; this one at once); a motion under way ends unanswered."""
        self.cut_motors(now_s)

    def sticks(self, values: tuple[int, int, int, int]) -> None:
        """``rc``: taken only in the air and between motions."""
        if self.flying and self._running is None:
            self.rc = values

    # ------------------------------------------------------------------ the clock
    def until_motion_ends(self, now_s: float) -> float:
        """Drone seconds until the motion under way ends (infinite without one)."""
        running = self._running
        if running is None:
            return math.inf
        return max(0.0, running.began_s + running.motion.duration_s - now_s)

    def advance(self, now_s: float) -> Tick:
        """Move the body to drone time ``now_s``: the motion, the sticks, the battery, the sag."""
        tick = Tick(finished=self._advance_motion(now_s))
        last = self._physics_s if self._physics_s is not None else now_s
        self._physics_s = now_s
        dt = now_s - last
        if self.flying:
            self._follow_sticks(dt)
            self._drain(dt)
        sag = self.config.faults.battery_sag
        if sag is not None and not self._sagged and now_s >= sag[0]:
            self._sagged = True
            self.energy_left_j = max(0.0, self.energy_left_j - self.config.power.battery_j * sag[1] / 100.0)
        if self.flying and self.energy_left_j <= 0:
            self.fall_quiet(now_s)
            tick.fell = "(battery empty: landing)"
        return tick

    def autoland_due(self, now_s: float) -> bool:
        """No command heard for ``autoland_s`` (and, by the default reading, no motion under way)."""
        if not self.flying or now_s - self.quiet_since_s <= self.config.autoland_s:
            return False
        return self.config.autoland_from == "received" or self._running is None

    def _advance_motion(self, now_s: float) -> object | None:
        running = self._running
        if running is None:
            return None
        motion = running.motion
        elapsed = now_s - running.began_s
        if elapsed < motion.duration_s:
            share = elapsed / motion.duration_s
            self.pose.x, self.pose.y, self.pose.z = here = motion.at(share)
            self.pose.yaw = motion.start.yaw + motion.turn * share
            dt = max(1e-6, now_s - running.last_s)
            last = running.last
            self.velocity = ((here[0] - last[0]) / dt, (here[1] - last[1]) / dt, (here[2] - last[2]) / dt)
            running.last, running.last_s = here, now_s
            return None
        self.pose.x, self.pose.y, self.pose.z = motion.at(1.0)
        self.pose.yaw = signed(motion.start.yaw + motion.turn)
        if motion.land:
            self.set_flying(False, now_s)
            self.pose.z = 0.0
        self._running = None
        self.moving, self.velocity = False, (0.0, 0.0, 0.0)
        if self.config.autoland_from == "finished":
            self.quiet_since_s = max(self.quiet_since_s, now_s)
        return running.token

    def _drain(self, dt: float) -> None:
        power = self.config.power
        watts = power.maneuver_w if self.moving or any(self.rc) else power.hover_w
        used = watts * (1 + power.deviation) * self.config.faults.drain_factor * dt
        self.energy_used_j += used
        self.energy_left_j = max(0.0, self.energy_left_j - used)
        self.motor_time_s += dt
        self.flight_s += dt

    def _follow_sticks(self, dt: float) -> None:
        """``rc``: velocity in the body frame (a = right, b = forward, c = up, d = yaw rate) until the next ``rc``.

        Chosen: no decay to a hover after a while (the guides document none); the 15 s auto-land
        still applies, and a motion command, ``stop`` or ``land`` takes the sticks over.
        """
        if not any(self.rc) or self._running is not None:
            return
        right, forward, up, yaw_rate = (v * RC_CM_S_PER_UNIT for v in self.rc)
        dx, dy = self.pose.body_to_map(forward, -right)
        self.velocity = (dx, dy, up)
        self.pose.x += dx * dt
        self.pose.y += dy * dt
        self.pose.z = max(10.0, self.pose.z + up * dt)
        self.pose.yaw = signed(self.pose.yaw + yaw_rate * dt)
