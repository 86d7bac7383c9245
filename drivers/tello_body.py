"""The emulated Tello's body: where it is, how it moves, what its battery holds, and when it lands by
itself, advanced by the drone's clock and nothing else.

No sockets, no tasks, no wall clock: ``advance(now_s)`` moves the body to drone time ``now_s``
and says what happened meanwhile (a motion that ended, the battery run empty). The datagram
shell (``drivers.emulator``) owns the clock and the link; the SDK's grammar
(``drivers.tello_sdk``) turns commands into the body's motions. So the physics can be tested,
and made as imperfect as a Tello's, without a socket.
"""

from __future__ import annotations

import bisect
import math
import random
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import TYPE_CHECKING, Literal

from swarmsense.drivers.base import AUTOLAND_S, SDK_PORT
from swarmsense.drivers.mission_pads import MissionPad, seen, to_pad
from swarmsense.drivers.stations import ChargeSpot, ChargingFloor

if TYPE_CHECKING:
    from swarmsense.drivers.downward import CameraScene
    from swarmsense.drivers.vehicles import TrafficClock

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
    late_replies: tuple[tuple[int, float], ...] = ()
    """(1-based reply index, drone seconds): the link holds that reply so long, and every reply
    behind it (a link keeps its order): a host or a link that stalls, seen from the driver."""
    drop_first_reply_to: frozenset[str] = frozenset()
    """Command words (``go``, ``land``) whose first reply is never sent: a lost reply to a given
    command, whatever the commands before it (a keepalive a busy host adds shifts every index)."""


@dataclass(frozen=True)
class Profile:
    """How far the emulated body is from exact, and where each figure comes from.

    ``EXACT`` is the old world (every motion ends where it was told, no drift, no delay); ``TELLO``
    is as imperfect as a Tello EDU, by the sources in docs/tello-facts.md ("Source:" a measurement
    or a claim; "Assumed:" no source was found, chosen on the harsh side: never more forgiving).
    Random draws come from the drone's own seeded stream, in the order of its commands.
    """

    name: str = "exact"
    move_sd: float = 0.0
    """Standard deviation of a move's length, as a share of it (drawn per move, cut at 2 sd).
    Source: "told 90 cm, could move 95 or 85", about +-5 % (a DJITelloPy maintainer, issue #200)."""
    lateral_sd: float = 0.0
    """Sideways error of a move, as a share of its length. Assumed (no source found)."""
    turn_sd_deg: float = 0.0
    """Error of a turn (degrees, sd). Assumed (no source found)."""
    drift_sd_cm_s: float = 0.0
    """A hover's wander: a speed per axis drawn at each hover's start (cm/s, sd). Assumed (no
    source for a Tello over a textured floor; over a plain one, or in low light, it is far larger)."""
    takeoff_s: float | None = None
    """Seconds from ``takeoff`` to its ``ok`` (None: the config's). Source: 3.9 s, dji-sdk/Tello-Python #88."""
    takeoff_height_cm: tuple[float, float] | None = None
    """The height a takeoff ends at, drawn per drone (None: the config's). Source: 74 cm measured
    over a pad (dji-sdk/Tello-Python #88); 50-100 cm claimed elsewhere (robagar/tello-asyncio #4)."""
    land_cm_s: float | None = None
    """Descent speed of a landing, its own or the auto-land's (None: the config's vertical speed, and an
    auto-land that is on the floor at once). Source: 1.66 s from a hover (dji-sdk/Tello-Python #88),
    taken at an 80 cm hover: 48 cm/s."""
    video_latency_s: tuple[float, float] = (0.0, 0.0)
    """How late a frame shows its picture (drone s, drawn per stream): the frame sent now shows where
    the drone was this long ago. Source: 0.3-0.8 s (DJITelloPy #77, #87, #166)."""
    reply_loss: float = 0.0
    """Share of replies that never arrive (the command still runs). Source: "a high probability of
    packet loss ... some commands do not return" (DJI support, Tello-Python #85); the rate is assumed."""
    ground_temp_c: tuple[int, int] | None = None
    """The lower reading on the ground, drawn per drone (None: 55 C). Source: ``templ`` 88-93 C, ``temph``
    90-96 C on healthy drones (state strings in several public repositories)."""
    anchored_sd_cm: float = 0.0
    """How far a ``go ... m<id>`` ends from its point (cm sd per axis, cut at 2 sd): flown by the
    pad in sight, its error does not grow with the way. Assumed (no measurement was found)."""


EXACT = Profile()
TELLO = Profile(
    name="tello", move_sd=0.025, lateral_sd=0.01, turn_sd_deg=1.0, drift_sd_cm_s=0.3, takeoff_s=3.9,
    takeoff_height_cm=(70.0, 100.0), land_cm_s=48.0, video_latency_s=(0.3, 0.8), reply_loss=0.003,
    ground_temp_c=(88, 93), anchored_sd_cm=1.0,
)  # fmt: skip
PROFILES = {"exact": EXACT, "tello": TELLO}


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
    traffic: TrafficClock | None = None
    """The vehicles moving on it (``[map] traffic``), shared by the fleet: their clock starts at its first takeoff."""
    profile: Profile = EXACT
    seed: int = 0
    """The drone's random stream is seeded by this and its name: a run is repeated by its seed."""
    pads: tuple[MissionPad, ...] = ()
    """The mission pads on its floor (``[[map.pads]]``): what its downward camera recognises after ``mon``."""
    stations: tuple[ChargeSpot, ...] = ()
    """The charging stations on the floor (``drivers.stations``): a fleet shares one ``ChargingFloor``."""
    video: bool = True
    """False: the drone is in station mode, and like a Tello EDU joined to a router it answers
    ``streamon`` with ``ok`` and sends nothing (DJI's FAQ; users in Tello-Python #25, #64)."""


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
    anchored: bool = False
    """Flown by a mission pad in sight (``go ... m<id>``): its error is the pad's, not the way's."""

    def at(self, share: float) -> Point3:
        if self.path is not None:
            return self.path(share)
        s, d = self.start, self.delta
        return s.x + d[0] * share, s.y + d[1] * share, s.z + d[2] * share


def _cut(rng: random.Random, sd: float) -> float:
    """A normal draw of standard deviation ``sd``, cut at 2 sd (0 when ``sd`` is 0, with no draw)."""
    return 0.0 if sd <= 0 else max(-2 * sd, min(2 * sd, rng.gauss(0.0, sd)))


def imperfect(motion: Motion, profile: Profile, rng: random.Random) -> Motion:
    """``motion`` as the drone really flies it: its length off by a few per cent, a little sideways,
    its turn off by a degree or so (``Profile``). Takeoffs and landings end where they must."""
    if motion.takeoff or motion.land:
        return motion
    if motion.anchored:
        dx, dy, dz = motion.delta
        off = [_cut(rng, profile.anchored_sd_cm) for _ in range(3)]
        return replace(motion, delta=(dx + off[0], dy + off[1], dz + off[2]))
    turn = motion.turn + _cut(rng, profile.turn_sd_deg) if motion.turn else 0.0
    scale, side = 1.0 + _cut(rng, profile.move_sd), _cut(rng, profile.lateral_sd)
    if motion.path is not None:
        start, path = motion.start, motion.path

        def scaled(share: float) -> Point3:
            x, y, z = path(share)
            return start.x + (x - start.x) * scale, start.y + (y - start.y) * scale, start.z + (z - start.z) * scale

        return replace(motion, path=scaled, turn=turn)
    dx, dy, dz = motion.delta
    across = math.hypot(dx, dy)
    if across > 0:  # sideways: perpendicular to the horizontal path, a share of its length
        dx, dy = dx * scale - dy * side, dy * scale + dx * side
    return replace(motion, delta=(dx, dy, dz * scale), turn=turn)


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
        self.pads_on = False
        """``mon``: the downward camera looks for mission pads (``moff`` stops it)."""
        self.pad_direction = 0
        """``mdirection``: 0 the downward camera, 1 the forward one, 2 both (pads lie on the floor: 0 or 2)."""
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
        profile = config.profile
        name = config.drone_id if config.drone_id is not None else config.host
        self.rng = random.Random(f"{config.seed}:{name}")
        """The drone's own random stream: its imperfections, in the order of its commands."""
        self.reply_rng = random.Random(f"{config.seed}:{name}:replies")
        low, high = profile.takeoff_height_cm or (config.takeoff_height_cm, config.takeoff_height_cm)
        self.takeoff_height_cm = self.rng.uniform(low, high)
        self.takeoff_s = profile.takeoff_s if profile.takeoff_s is not None else config.takeoff_s
        self.land_cm_s = profile.land_cm_s if profile.land_cm_s is not None else config.vertical_speed_cm_s
        self.ground_temp_c = self.rng.randint(*profile.ground_temp_c) if profile.ground_temp_c else 55
        self.video_latency_s = self.rng.uniform(*profile.video_latency_s)
        self._drift = (0.0, 0.0)
        """The hover's wander now (cm/s, map frame), drawn when a hover begins."""
        self._falling = False
        """Coming down by itself (the auto-land, an empty battery): a descent no command ends."""
        self.name = str(name)
        self.floor: ChargingFloor | None = ChargingFloor(config.stations) if config.stations else None
        """The stations and who stands on them (an emulated fleet gives its drones one floor)."""
        self._swapped = False
        """The pack was swapped full during this stay on a station."""
        self.keyframes: list[tuple[float, float, float, float, float]] = []
        """(t, x, y, z, yaw) wherever the pose's course changes: between two, it is linear."""
        self.airborne: list[list[float]] = []
        """[takeoff s, touchdown s] of each flight (the last one open while it flies: one element)."""

    # ------------------------------------------------------------------ what it is
    @property
    def flying(self) -> bool:
        return self._flying

    def set_flying(self, value: bool, now_s: float) -> None:
        if value != self._flying:
            self.flight_changed_s = now_s
            if value:
                self.airborne.append([now_s])
            elif self.airborne:
                self.airborne[-1].append(now_s)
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
        """(templ, temph): the ground reading (``Profile.ground_temp_c``; exact: 55 C), rising with motor
        time (time constant 4 min) to 85 C or 3 C more, whichever is higher. Chosen; temph is 3 C more."""
        ground = self.ground_temp_c
        low = ground + max(3, 85 - ground) * (1 - math.exp(-self.motor_time_s / 240.0))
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
        motion = imperfect(motion, self.config.profile, self.rng)
        self._keyframe(now_s)
        self.moving, self._drift = True, (0.0, 0.0)
        self._running = _Running(motion, now_s, token, motion.at(0.0), now_s)

    def stop(self, now_s: float | None = None) -> None:
        """``stop``: the motion under way ends where the drone is (unanswered); it hovers."""
        if self._falling:
            return  # (a drone coming down by itself goes on down)
        self._running = None
        self.moving, self.rc, self.velocity = False, (0, 0, 0, 0), (0.0, 0.0, 0.0)
        if now_s is not None:
            self._keyframe(now_s)

    def cut_motors(self, now_s: float) -> None:
        """``emergency``: motors off at once, the drone drops to the floor where it is."""
        self._falling = False
        self.stop()
        self.set_flying(False, now_s)
        self.pose.z = 0.0
        self._keyframe(now_s)

    def fall_quiet(self, now_s: float) -> None:
        """It lands by itself; a motion under way ends unanswered. A Tello descends (``Profile.land_cm_s``);
        the exact profile is on the floor at once."""
        if self.config.profile.land_cm_s is None:
            self.cut_motors(now_s)
            return
        if self._falling:
            return
        self.stop(now_s)
        z = self.pose.z
        self.begin(Motion(self.pose.copy(), z / self.land_cm_s, (0.0, 0.0, -z), land=True), now_s, None)
        self._falling = True

    def sticks(self, values: tuple[int, int, int, int], now_s: float) -> None:
        """``rc``: taken only in the air and between motions."""
        if self.flying and self._running is None:
            self._keyframe(now_s)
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
            self._wander(dt)
            self._drain(dt)
        self._charge(now_s, dt)
        sag = self.config.faults.battery_sag
        if sag is not None and not self._sagged and now_s >= sag[0]:
            self._sagged = True
            self.energy_left_j = max(0.0, self.energy_left_j - self.config.power.battery_j * sag[1] / 100.0)
        if self.flying and self.energy_left_j <= 0 and not self._falling:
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
            self.pose.z, self._falling = 0.0, False
        self._running = None
        self.moving, self.velocity = False, (0.0, 0.0, 0.0)
        self._keyframe(now_s)
        if self.flying:  # a hover begins: it wanders at a speed of its own
            sd = self.config.profile.drift_sd_cm_s
            self._drift = (_cut(self.rng, sd), _cut(self.rng, sd))
        if self.config.autoland_from == "finished":
            self.quiet_since_s = max(self.quiet_since_s, now_s)
        return running.token

    def _wander(self, dt: float) -> None:
        """A hover's drift (none while a motion or the sticks move it)."""
        if self._running is None and not any(self.rc) and self._drift != (0.0, 0.0):
            self.pose.x += self._drift[0] * dt
            self.pose.y += self._drift[1] * dt

    # ------------------------------------------------------------------ the true track
    def _keyframe(self, now_s: float) -> None:
        pose = self.pose
        if self.keyframes and self.keyframes[-1][0] > now_s:
            return  # (never back in time)
        self.keyframes.append((now_s, pose.x, pose.y, pose.z, pose.yaw))

    def pose_at(self, t_s: float, now_s: float) -> tuple[float, float, float, float]:
        """Where the drone truly was at drone time ``t_s`` (<= ``now_s``): (x, y, z, yaw), map frame."""
        last = self.keyframes[-1] if self.keyframes else None
        if last is None or t_s >= last[0]:
            return self._now_at(t_s, now_s)
        i = bisect.bisect_right(self.keyframes, t_s, key=lambda k: k[0])
        if i == 0:
            return self.keyframes[0][1:]
        a, b = self.keyframes[i - 1], self.keyframes[i]
        share = 0.0 if b[0] <= a[0] else (t_s - a[0]) / (b[0] - a[0])
        x, y, z, yaw = (a[k] + (b[k] - a[k]) * share for k in range(1, 5))
        return x, y, z, yaw

    def _now_at(self, t_s: float, now_s: float) -> tuple[float, float, float, float]:
        """Since the last keyframe: the motion under way at ``t_s``, or the pose now less the way since
        (the sticks' velocity, or the hover's wander; a yaw turned by the sticks is taken as it is now)."""
        running, pose = self._running, self.pose
        if running is not None:
            motion = running.motion
            share = min(1.0, max(0.0, (t_s - running.began_s) / motion.duration_s)) if motion.duration_s else 1.0
            x, y, z = motion.at(share)
            return x, y, z, motion.start.yaw + motion.turn * share
        back = max(0.0, now_s - t_s)
        vx, vy, vz = self.velocity if any(self.rc) else (*self._drift, 0.0)  # the sticks, or the wander
        return pose.x - vx * back, pose.y - vy * back, pose.z - vz * back, pose.yaw

    # ------------------------------------------------------------------ mission pads
    def pad_in_view(self) -> MissionPad | None:
        """The pad its downward camera recognises now (with ``mon``, 30-120 cm above it), or None."""
        if not self.pads_on or self.pad_direction == 1:
            return None
        return seen(self.config.pads, self.pose.x, self.pose.y, self.pose.z)

    def pad_reading(self) -> tuple[int, int, int, int] | None:
        """(pad, x, y, z) for the state packet: the drone's position in the pad's frame (cm), or None."""
        pad = self.pad_in_view()
        if pad is None:
            return None
        x, y = to_pad(pad, self.pose.x, self.pose.y)
        return pad.id, round(x), round(y), round(self.pose.z)

    def track(self, now_s: float, step_s: float = 0.2) -> list[list[float]]:
        """The true pose while airborne, every ``step_s`` drone seconds and at every keyframe in between."""
        out: list[list[float]] = []
        for flight in self.airborne:
            begin, end = flight[0], flight[1] if len(flight) > 1 else now_s
            times = {begin + k * step_s for k in range(int((end - begin) / step_s) + 1)}
            times |= {k[0] for k in self.keyframes if begin <= k[0] <= end} | {end}
            for t in sorted(times):
                x, y, z, yaw = self.pose_at(t, now_s)
                out.append([round(t, 3), round(x, 2), round(y, 2), round(z, 2), round(signed(yaw), 2)])
        return out

    def _charge(self, now_s: float, dt: float) -> None:
        """On a station's place: the pack charges at its power, or is swapped full once its swap time
        on the place has passed (once a stay). In the air, or waiting for a place: nothing."""
        floor = self.floor
        if floor is None:
            return
        landed = None if self.flying else (self.flight_changed_s or 0.0)
        index = floor.stand(self.name, self.pose.x, self.pose.y, landed, now_s)
        if index is None:
            self._swapped = self._swapped and not self.flying
            return
        spot, full = floor.spots[index], self.config.power.battery_j
        if spot.swap_s is not None:
            if not self._swapped and now_s - floor.started[self.name] >= spot.swap_s:
                self.energy_left_j, self._swapped = full, True
        elif spot.charge_w is not None:
            self.energy_left_j = min(full, self.energy_left_j + spot.charge_w * dt)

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
