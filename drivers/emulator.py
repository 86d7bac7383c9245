"""A Tello SDK emulator: each emulated drone is a UDP endpoint ``<host>:8889`` that speaks the
SDK 2.0/3.0 text protocol as a Tello EDU does, so the real djitellopy (ours, or a stock program)
can fly it. ``docs/tello-facts.md`` lists what a Tello does; where the guides are silent, the
choice made here is written next to the code (look for "Chosen:").

**One clock for the drone.** Everything the drone does runs on its virtual clock, which runs
``time_factor`` times faster than real time: motions take distance/speed virtual seconds, the
battery drains with the hover and manoeuvre powers given (the emulator does not know the
mission's power model, it is told the figures) times ``1 + deviation``, motor time and the
temperatures follow it, the faults fire at virtual times, and a drone left without a command
for 15 virtual seconds lands by itself, as a Tello does after 15 s. At x50 that is 0.3 s of
real time: the accelerated world is exactly as strict as the real one. Only the link keeps real
time: state packets at 10 Hz of real time at any speed, only after ``command`` (to the client's
state port, 8890 or the one set by ``port``), and the video stream.

Auto-land: the SDK guides say "15 s without a command" but not whether they count from a
command's arrival or from its end (a motion's ``ok``). ``autoland_from="finished"`` (default,
the reading of ``docs/tello-facts.md``) counts from the later of the last command's arrival and
the last motion's end, never during a motion; ``"received"`` counts from the arrival alone and
lands even during a long motion, the strictest reading, for tests that the driver is safe
under both.

Where it is: each drone knows its pose in the map frame (x along the map's columns, y along
its rows, from the outer corner of cell 0; height above the floor; yaw in degrees, clockwise,
0 = facing +y, as every drone stands on its pad before takeoff). Every motion (``go``, the six
moves, ``rc``, ``curve``, ``cw``/``ccw``, ``flip``, takeoff, landing, ``emergency``) moves it
in the body frame (x forward, y left, z up) turned by its yaw. The fleet (``EmulatedFleet``)
shares one airspace and checks every pair of airborne drones for conflicts
(``drivers/airspace.py``). State packets keep the real format: a Tello reports ``x y z`` only
over mission pads, so positions appear only in the log.

Faults for tests: drop the n-th reply (the command still executes), stop answering at a given
virtual time (no replies, no state), a battery sag at a given virtual time, a pack that drains
faster, and a video stream that stops some virtual seconds into the flight.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import socket
import struct
import time
import zlib
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Literal

from swarmsense.drivers.airspace import Airspace, AirspaceLimits
from swarmsense.drivers.base import AUTOLAND_S
from swarmsense.drivers.camera import CameraScene, StreamSource, VideoStream
from swarmsense.drivers.state import StatePacket

SDK_PORT = 8889
DEFAULT_STATE_PORT = 8890
DEFAULT_VIDEO_PORT = 11111
MIN_TAKEOFF_BATTERY = 10
"""Chosen: takeoff is refused (``error``) below 10 %. The Tello user manual has the aircraft refuse to
take off at a critically low battery without a figure; a Tello at 5 % answered ``error`` to
``takeoff`` (DJITelloPy issue #60); 10 % is the level of the Tello app's critical warning."""
# Chosen: `error Not joystick`, `error No valid imu` and `error Run timeout` are never produced; the
# guides name them without saying when a Tello gives them.
MIN_FLIP_BATTERY = 50
"""A flip needs the battery above 50 % (SDK guides: "flip" fails below)."""
FPS = {"high": 30.0, "middle": 15.0, "low": 5.0}
MOTIONS = {"takeoff", "land", "up", "down", "left", "right", "forward", "back", "go", "cw", "ccw", "flip", "curve"}
BODY_MOVES = {
    "up": (0, 0, 1),
    "down": (0, 0, -1),
    "forward": (1, 0, 0),
    "back": (-1, 0, 0),
    "left": (0, 1, 0),
    "right": (0, -1, 0),
}
RC_CM_S_PER_UNIT = 1.0
"""Chosen: a stick value of 100 is 100 cm/s (1 m/s) along its axis; yaw 100 is 100 deg/s. The
guides give the range (-100..100), not the speeds."""


SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
"""Linux's socket option for a datagram's arrival time in ns (Python names it only on some builds)."""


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
class LogEntry:
    real_s: float
    virtual_s: float
    command: str
    reply: str | None
    """None while a motion runs or for a command a Tello does not answer; the reply text once
    sent (or ``"(dropped)"``)."""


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


def _signed(degrees: float) -> float:
    """An angle in (-180, 180], as a Tello reports ``yaw``."""
    wrapped = math.fmod(degrees, 360.0)
    if wrapped > 180:
        wrapped -= 360
    elif wrapped <= -180:
        wrapped += 360
    return wrapped


class EmulatedTello(asyncio.DatagramProtocol):
    """One emulated drone. Start with ``await drone.start()``; ``close()`` unbinds it."""

    TICK_S = 0.02

    def __init__(self, config: EmulatorConfig, epoch: float | None = None) -> None:
        self.config = config
        self.transport: asyncio.DatagramTransport | None = None
        self.client: tuple[str, int] | None = None
        self.state_port = DEFAULT_STATE_PORT
        self.video_port = DEFAULT_VIDEO_PORT
        self.sdk_mode = False
        self._flying = False
        self.flight_changed_s: float | None = None
        """Virtual time of the last takeoff or touchdown: the airspace counts a drone in the air
        from that moment, not from its previous look (at x50 a look is a virtual second apart)."""
        self.pose = Pose(*config.pad_cm)
        self.velocity = (0.0, 0.0, 0.0)
        """Map-frame velocity (cm/s of drone time) of the motion in progress."""
        self.rc = (0, 0, 0, 0)
        self.speed_cm_s = 100.0  # what real drones report for `speed?` before any `speed x`
        self.moving = False
        self.pads = False
        self.downvision = False
        self.fps = FPS["high"]
        self.station: tuple[str, str] | None = None
        self.energy_left_j = config.power.battery_j * config.battery_start / 100.0
        self.energy_used_j = 0.0
        self.motor_time_s = 0.0
        self.flight_s = 0.0
        """Virtual seconds in the air since the first takeoff (the video-loss fault counts them)."""
        self._epoch = time.monotonic() if epoch is None else epoch
        self.replies_sent = 0
        self.first_command_s: float | None = None
        """Virtual time of the first datagram (the ``silent_after_s`` fault counts from it)."""
        self.quiet_since_s = 0.0
        """Virtual time from which the auto-land count runs (see ``autoland_from``)."""
        self.log: list[LogEntry] = []
        self.motion: asyncio.Task | None = None
        self.stream: VideoStream | None = None
        self.streams_started = 0
        self.bad_datagrams = 0
        self._tasks: list[asyncio.Task] = []
        self._sagged = False
        self.takeoff_at_s: float | None = None
        self.baro_base_m = 100.0 + zlib.crc32(config.serial.encode()) % 1000 / 100.0
        """Chosen: an absolute barometric altitude of 100-110 m above sea level at the floor."""
        self.on_event: Callable[[str, str], None] = lambda kind, text: None

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        self.transport, _ = await loop.create_datagram_endpoint(
            lambda: self, local_addr=(self.config.host, self.config.port)
        )
        with contextlib.suppress(OSError):  # arrival stamps for the auto-land's look at unread commands
            self.transport.get_extra_info("socket").setsockopt(socket.SOL_SOCKET, SO_TIMESTAMPNS, 1)
        self._tasks = [asyncio.create_task(self._physics()), asyncio.create_task(self._send_state())]

    def close(self) -> None:
        self._stop_stream()
        for task in [*self._tasks, self.motion]:
            if task is not None:
                task.cancel()
        if self.transport is not None:
            self.transport.close()

    @property
    def name(self) -> str:
        return str(self.config.drone_id) if self.config.drone_id is not None else self.config.host

    @property
    def virtual_s(self) -> float:
        """The drone's clock: virtual seconds since its fleet's epoch."""
        return (time.monotonic() - self._epoch) * self.config.time_factor

    @property
    def height_cm(self) -> float:
        return self.pose.z

    @property
    def position_cm(self) -> list[float]:
        """Where it is relative to its pad in the frame it stood in before takeoff: [forward, left, up]."""
        return [self.pose.y - self.config.pad_cm[1], -(self.pose.x - self.config.pad_cm[0]), self.pose.z]

    @property
    def flying(self) -> bool:
        return self._flying

    @flying.setter
    def flying(self, value: bool) -> None:
        if value != self._flying:
            self.flight_changed_s = self.virtual_s
        self._flying = value

    @property
    def battery(self) -> int:
        """Whole percent, rounded to the nearest (a real pack's reading is as coarse: 1 % ~ 150 J)."""
        return max(0, min(100, round(self.energy_left_j / self.config.power.battery_j * 100)))

    @property
    def silent(self) -> bool:
        faults = self.config.faults
        after = faults.silent_after_s
        if after is not None and self.first_command_s is not None and self.virtual_s - self.first_command_s >= after:
            return True
        trip = faults.silent_after_takeoff_s
        return trip is not None and self.takeoff_at_s is not None and self.virtual_s - self.takeoff_at_s >= trip

    @property
    def temperatures(self) -> tuple[int, int]:
        """Chosen: 55/58 C cold, rising towards 85/88 C with motor time (time constant 4 min)."""
        low = 55 + 30 * (1 - math.exp(-self.motor_time_s / 240.0))
        return int(low), int(low) + 3

    def executed(self, prefix: str) -> list[LogEntry]:
        """Log entries of commands starting with ``prefix`` (each entry = one execution)."""
        return [e for e in self.log if e.command.split(" ", 1)[0] == prefix]

    # ------------------------------------------------------------------ UDP
    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        now = time.monotonic()
        virtual = self.virtual_s
        if self.first_command_s is None:
            self.first_command_s = virtual
        if self.silent:
            return
        try:
            command = data.decode("ascii").strip()
        except UnicodeDecodeError:
            # Chosen: a datagram that is not ASCII text is no command; a Tello answers `error`.
            self.bad_datagrams += 1
            self._reply(addr, "error", LogEntry(now, virtual, repr(data[:20]), None))
            return
        self.client = addr  # replies and state go to whoever spoke last, as on a Tello
        self.quiet_since_s = virtual
        entry = LogEntry(now, virtual, command, None)
        self.log.append(entry)
        reply = self._handle(command, addr, entry)
        if reply is not None:
            self._reply(addr, reply, entry)

    def error_received(self, exc: Exception) -> None:
        """A client that vanished (ICMP port unreachable): nothing to do, the others are served."""

    def _reply(self, addr: tuple[str, int], text: str, entry: LogEntry) -> None:
        self.replies_sent += 1
        if self.replies_sent in self.config.faults.drop_replies or self.silent:
            entry.reply = "(dropped)"
            return
        entry.reply = text
        if self.transport is not None:
            self.transport.sendto(text.encode("ascii"), addr)

    # ------------------------------------------------------------------ the SDK
    def _handle(self, command: str, addr: tuple[str, int], entry: LogEntry) -> str | None:
        words = command.split()
        if not words:
            return "error"
        verb, args = words[0], words[1:]
        if verb == "command":
            self.sdk_mode = True
            return "ok"
        if not self.sdk_mode:
            return "error"  # Chosen: before `command` a Tello is not in SDK mode; everything is refused
        if verb == "emergency":
            self._emergency()
            return None  # a Tello usually does not answer `emergency`
        if verb == "rc":
            self._rc(args)
            return None  # `rc` is never answered
        reply = self._query(verb)
        if reply is not None:
            return reply
        reply = self._setting(verb, args)
        if reply is not None:
            return reply
        return self._motion(verb, args, addr, entry)

    def _query(self, verb: str) -> str | None:
        reply = self._queries().get(verb)
        return None if reply is None else reply()

    def _attitude(self) -> str:
        pitch, roll = self._tilt()
        return f"pitch:{pitch};roll:{roll};yaw:{round(_signed(self.pose.yaw))};"

    def _queries(self) -> dict[str, Callable[[], str]]:
        return {
            "battery?": lambda: str(self.battery),
            "sdk?": lambda: "30",
            "sn?": lambda: self.config.serial,
            "time?": lambda: f"{int(self.motor_time_s)}s",
            "height?": lambda: f"{int(self.height_cm // 10)}dm",
            "tof?": lambda: f"{max(100, int(self.height_cm * 10))}mm",
            "speed?": lambda: f"{self.speed_cm_s:.1f}",
            "wifi?": lambda: "90",  # Chosen: a strong signal (SNR 90), as a drone a few metres away
            "temp?": lambda: "{}~{}C".format(*self.temperatures),
            "attitude?": self._attitude,
            "baro?": lambda: f"{self.baro_base_m + self.height_cm / 100:.6f}",
            "acceleration?": lambda: "agx:0.00;agy:0.00;agz:-1000.00;",
            # SDK 3.0 reads. Chosen: the answers of a Tello EDU with the EDU Wi-Fi module.
            "hardware?": lambda: "TELLO",
            "wifiversion?": lambda: "1.0.0.0",
            "ap?": lambda: " ".join(self.station) if self.station else "error",
            "ssid?": lambda: f"TELLO-{self.config.serial[-6:]}",
            "active?": lambda: "ok",
        }

    def _setting(self, verb: str, args: list[str]) -> str | None:
        """A setting or a stream command, answered from the table ``_settings`` (None: not one)."""
        handler = self._settings().get(verb)
        return None if handler is None else handler(args)

    def _settings(self) -> dict[str, Callable[[list[str]], str]]:
        """The SDK's settings and stream commands (2.0 and 3.0): verb -> its handler's answer."""
        return {
            "keepalive": lambda args: "ok",
            "streamon": lambda args: self._ok(self._start_stream),
            "streamoff": lambda args: self._ok(self._stop_stream),
            "downvision": self._set_downvision,
            "port": self._set_ports,
            "speed": self._set_speed,
            "stop": lambda args: self._ok(self._stop),
            "setfps": self._set_fps,
            # Accepted; x264 keeps its rate and the picture its size.
            "setbitrate": lambda args: "ok" if (v := _ints(args, 1)) is not None and 0 <= v[0] <= 5 else "error",
            "setresolution": lambda args: "ok" if args in (["high"], ["low"]) else "error",
            "mon": lambda args: self._set_pads(True),
            "moff": lambda args: self._set_pads(False),
            "mdirection": lambda args: "ok" if args in (["0"], ["1"], ["2"]) else "error",
            "jump": lambda args: "error",  # needs two mission pads in sight; the emulated floor has none
            "wifi": lambda args: "ok" if len(args) == 2 else "error",
            "ap": self._set_station,
            # Ground-only commands; accepted, no motion emulated.
            "motoron": lambda args: "error" if self.flying else "ok",
            "motoroff": lambda args: "error" if self.flying else "ok",
            "throwfly": lambda args: "error" if self.flying else "ok",
            "reboot": lambda args: self._ok(self._reboot),
            "EXT": lambda args: "ok",  # the RoboMaster TT expansion board's commands: accepted, ignored
        }

    @staticmethod
    def _ok(action: Callable[[], object]) -> str:
        action()
        return "ok"

    def _set_downvision(self, args: list[str]) -> str:
        if args not in (["0"], ["1"]):
            return "error"
        self.downvision = args == ["1"]
        return "ok"

    def _set_ports(self, args: list[str]) -> str:
        ports = _ints(args, 2)
        if ports is None or not all(1025 <= p <= 65535 for p in ports):
            return "error"
        self.state_port, self.video_port = ports
        return "ok"

    def _set_speed(self, args: list[str]) -> str:
        value = _ints(args, 1)
        if value is None or not 10 <= value[0] <= 100:
            return "out of range"
        self.speed_cm_s = float(value[0])
        return "ok"

    def _stop(self) -> None:
        """``stop``: the motion under way ends where the drone is; it hovers."""
        if self.motion is not None:
            self.motion.cancel()
            self.motion = None
        self.moving, self.rc, self.velocity = False, (0, 0, 0, 0), (0.0, 0.0, 0.0)

    def _set_pads(self, on: bool) -> str:
        self.pads = on
        return "ok"

    def _set_fps(self, args: list[str]) -> str:
        if args not in (["high"], ["middle"], ["low"]):
            return "error"
        self.fps = FPS[args[0]]
        return "ok"

    def _set_station(self, args: list[str]) -> str:
        if len(args) != 2:
            return "error"
        self.station = (args[0], args[1])  # Chosen: remembered; the emulated drone stays where it is
        return "ok"

    def _reboot(self) -> None:
        self._stop_stream()
        self.sdk_mode, self.client = False, None

    def _tilt(self) -> tuple[int, int]:
        """Chosen: pitch and roll lean 1 degree per 10 cm/s into the motion (0 while hovering)."""
        forward, right = self.pose.map_to_body(*self.velocity[:2])
        return round(-forward / 10), round(right / 10)

    def _emergency(self) -> None:
        """Motors off at once: the drone drops to the floor where it is."""
        if self.motion is not None:
            self.motion.cancel()
            self.motion = None
        self.flying, self.moving = False, False
        self.rc, self.velocity = (0, 0, 0, 0), (0.0, 0.0, 0.0)
        self.pose.z = 0.0

    def _rc(self, args: list[str]) -> None:
        values = _ints(args, 4)
        if values is None or not all(-100 <= v <= 100 for v in values):
            return  # Chosen: a malformed or out-of-range `rc` is ignored (a Tello answers nothing either way)
        if self.flying and (self.motion is None or self.motion.done()):
            self.rc = (values[0], values[1], values[2], values[3])

    def _motion(self, verb: str, args: list[str], addr: tuple[str, int], entry: LogEntry) -> str | None:
        if verb not in MOTIONS:
            return f"unknown command: {verb}"
        if self.motion is not None and not self.motion.done():
            return "error busy"  # Chosen: one motion at a time (a Tello's own wording is not documented)
        if verb == "takeoff":
            if self.flying:
                return "error"
            if self.battery < MIN_TAKEOFF_BATTERY:
                return "error"
            self.takeoff_at_s = self.virtual_s
            rise = self.config.takeoff_height_cm - self.pose.z
            self._run(entry, addr, self.config.takeoff_s, (0.0, 0.0, rise), takeoff=True)
            return None
        if not self.flying:
            return "error Motor stop"
        self.rc = (0, 0, 0, 0)  # a command takes the sticks over
        if verb == "land":
            self._run(entry, addr, self.pose.z / self.config.vertical_speed_cm_s, (0.0, 0.0, -self.pose.z), land=True)
            return None
        if verb in ("cw", "ccw"):
            value = _ints(args, 1)
            if value is None or not 1 <= value[0] <= 360:
                return "out of range"
            turn = value[0] if verb == "cw" else -value[0]
            self._run(entry, addr, value[0] / 90.0, (0.0, 0.0, 0.0), turn=turn)
            return None
        if verb == "flip":
            if args not in (["l"], ["r"], ["f"], ["b"]):
                return "error"
            if self.battery <= MIN_FLIP_BATTERY:
                return "error"
            self._run(entry, addr, 1.5, (0.0, 0.0, 0.0))
            return None  # Chosen: 1.5 s, back where it started
        if verb == "curve":
            return self._curve(args, addr, entry)
        if verb == "go":
            if len(args) == 5:
                return "error"  # `go x y z speed mid`: no mission pad in sight
            values = _ints(args, 4)
            if values is None:
                return "error"
            x, y, z, speed = values
            if not (all(-500 <= v <= 500 for v in (x, y, z)) and 10 <= speed <= 100):
                return "out of range"
            if all(abs(v) <= 20 for v in (x, y, z)):
                return "out of range"
            if self.pose.z + z < 10:
                return "error"
            dx, dy = self.pose.body_to_map(x, y)
            self._run(entry, addr, math.sqrt(x * x + y * y + z * z) / speed, (dx, dy, float(z)))
            return None
        value = _ints(args, 1)
        if value is None or not 20 <= value[0] <= 500:
            return "out of range"
        forward, left, up = (value[0] * axis for axis in BODY_MOVES[verb])
        if self.pose.z + up < 10:
            return "error"
        dx, dy = self.pose.body_to_map(forward, left)
        self._run(entry, addr, value[0] / self.speed_cm_s, (dx, dy, float(up)))
        return None

    def _curve(self, args: list[str], addr: tuple[str, int], entry: LogEntry) -> str | None:
        """``curve x1 y1 z1 x2 y2 z2 speed``: an arc from here through point 1 to point 2 (body frame)."""
        if len(args) == 8:
            return "error"  # the mission-pad form: no pad in sight
        values = _ints(args, 7)
        if values is None:
            return "error"
        *coordinates, speed = values
        p1, p2 = coordinates[:3], coordinates[3:]
        if not (all(-500 <= v <= 500 for v in coordinates) and 10 <= speed <= 60):
            return "out of range"
        if all(abs(v) <= 20 for v in p1) or all(abs(v) <= 20 for v in p2):
            return "out of range"
        arc = _arc(p1, p2)
        if arc is None:
            return "error"  # the three points make no circle
        radius, angle, point_at = arc
        if not 50 <= radius <= 1000:
            return "error"  # the SDK's radius range: 0.5 m to 10 m
        start = Pose(self.pose.x, self.pose.y, self.pose.z, self.pose.yaw)

        def where(share: float) -> tuple[float, float, float]:
            forward, left, up = point_at(share)
            dx, dy = start.body_to_map(forward, left)
            return start.x + dx, start.y + dy, start.z + up

        end = where(1.0)
        if end[2] < 10:
            return "error"
        self._run(entry, addr, radius * angle / speed, path=where)
        return None

    def _run(
        self,
        entry: LogEntry,
        addr: tuple[str, int],
        duration_s: float,
        delta: tuple[float, float, float] = (0.0, 0.0, 0.0),
        takeoff: bool = False,
        land: bool = False,
        turn: float = 0.0,
        path: Callable[[float], tuple[float, float, float]] | None = None,
    ) -> None:
        """Carry out a motion over ``duration_s`` virtual seconds (map-frame ``delta``, or along
        ``path``), then reply ``ok``."""
        start = Pose(self.pose.x, self.pose.y, self.pose.z, self.pose.yaw)

        def at(share: float) -> tuple[float, float, float]:
            if path is not None:
                return path(share)
            return start.x + delta[0] * share, start.y + delta[1] * share, start.z + delta[2] * share

        async def motion() -> None:
            # On the drone's clock: the motion ends exactly ``duration_s`` after it began, and the
            # sleeps are as long in real time as the virtual time left (no tick longer than that).
            self.moving = True
            if takeoff:
                self.flying = True
            began = self.virtual_s
            last, last_t = at(0.0), began
            try:
                while (elapsed := self.virtual_s - began) < duration_s:
                    share = elapsed / duration_s
                    self.pose.x, self.pose.y, self.pose.z = here = at(share)
                    self.pose.yaw = start.yaw + turn * share
                    dt = max(1e-6, self.virtual_s - last_t)
                    self.velocity = ((here[0] - last[0]) / dt, (here[1] - last[1]) / dt, (here[2] - last[2]) / dt)
                    last, last_t = here, self.virtual_s
                    await asyncio.sleep(min(self.TICK_S, (duration_s - elapsed) / self.config.time_factor))
                self.pose.x, self.pose.y, self.pose.z = at(1.0)
                self.pose.yaw = _signed(start.yaw + turn)
                if land:
                    self.flying = False
                    self.pose.z = 0.0
            finally:
                self.moving = False
                self.velocity = (0.0, 0.0, 0.0)
            if self.config.autoland_from == "finished":
                self.quiet_since_s = max(self.quiet_since_s, self.virtual_s)
            self._reply(addr, "ok", entry)

        self.motion = asyncio.create_task(motion())
        return None

    # ------------------------------------------------------------------ the camera
    def _start_stream(self) -> None:
        if self.stream is not None and self.stream.running:
            return
        source = StreamSource(
            destination=lambda: None if self.client is None or self.silent else (self.client[0], self.video_port),
            fps=lambda: self.fps,
            downward=lambda: self.downvision,
            pose=lambda: (self.pose.x, self.pose.y, self.pose.z, self.pose.yaw),
            sending=self._video_alive,
        )
        self.stream = VideoStream(self.config.host, source, self.config.scene)
        self.stream.start()
        self.streams_started += 1

    def _video_alive(self) -> bool:
        after = self.config.faults.video_loss_after_s
        return after is None or self.flight_s < after

    def _stop_stream(self) -> None:
        if self.stream is not None:
            self.stream.stop()
            self.stream = None

    # ------------------------------------------------------------------ clocks
    async def _physics(self) -> None:
        """Drain the battery, count motor time, follow the sticks, fire the battery sag, land on
        silence: on the drone's clock."""
        last = self.virtual_s
        power = self.config.power
        while True:
            await asyncio.sleep(self.TICK_S)
            now = self.virtual_s
            dt, last = now - last, now
            if self.flying:
                self._follow_sticks(dt)
                moving = self.moving or any(self.rc)
                watts = power.maneuver_w if moving else power.hover_w
                used = watts * (1 + power.deviation) * self.config.faults.drain_factor * dt
                self.energy_used_j += used
                self.energy_left_j = max(0.0, self.energy_left_j - used)
                self.motor_time_s += dt
                self.flight_s += dt
            sag = self.config.faults.battery_sag
            if sag is not None and not self._sagged and now >= sag[0]:
                self._sagged = True
                self.energy_left_j = max(0.0, self.energy_left_j - power.battery_j * sag[1] / 100.0)
            self._land_if_quiet(now)
            if self.flying and self.energy_left_j <= 0:
                self._fall_quiet("(battery empty: landing)")

    def _follow_sticks(self, dt: float) -> None:
        """``rc``: velocity in the body frame (a = right, b = forward, c = up, d = yaw rate) until the next ``rc``.

        Chosen: no decay to a hover after a while (the guides document none); the 15 s auto-land
        still applies, and a motion command, ``stop`` or ``land`` takes the sticks over.
        """
        if not any(self.rc) or (self.motion is not None and not self.motion.done()):
            return
        right, forward, up, yaw_rate = (v * RC_CM_S_PER_UNIT for v in self.rc)
        dx, dy = self.pose.body_to_map(forward, -right)
        self.velocity = (dx, dy, up)
        self.pose.x += dx * dt
        self.pose.y += dy * dt
        self.pose.z = max(10.0, self.pose.z + up * dt)
        self.pose.yaw = _signed(self.pose.yaw + yaw_rate * dt)

    def _land_if_quiet(self, now: float) -> None:
        """The physics tick's auto-land: no command heard for ``autoland_s`` (virtual).

        A command waiting unread in the socket counts if it arrived before the deadline (its
        kernel arrival time): then the drone heard it in time, and this process was only late to
        read it (ten drones on one loop, a host short of CPU). One that arrived after the
        deadline does not save the drone, as on a Tello.
        """
        if not (self.flying and self._autoland_due(now)):
            return
        arrived = self._waiting_since()
        if arrived is not None and arrived - self.quiet_since_s <= self.config.autoland_s:
            return  # the loop reads it next, and the count starts again from there
        self._fall_quiet(f"(auto-land: no command for {self.config.autoland_s:g} s)")

    def _autoland_due(self, now: float) -> bool:
        if now - self.quiet_since_s <= self.config.autoland_s:
            return False
        moving = self.motion is not None and not self.motion.done()
        return self.config.autoland_from == "received" or not moving

    def _waiting_since(self) -> float | None:
        """Virtual time the first datagram waiting unread in the socket arrived (None: none waits).

        Peeked, not read (the transport reads it), with the kernel's arrival stamp
        (``SO_TIMESTAMPNS``, set at start); without a stamp it counts as arriving now.
        """
        sock = self.transport.get_extra_info("socket") if self.transport is not None else None
        if sock is None:
            return None
        peek = socket.socket(fileno=socket.dup(sock.fileno()))
        try:
            _, ancillary, _, _ = peek.recvmsg(1, socket.CMSG_SPACE(16), socket.MSG_PEEK | socket.MSG_DONTWAIT)
        except OSError:
            return None  # nothing waiting (or the socket is closing)
        finally:
            peek.close()
        for level, kind, data in ancillary:
            if level == socket.SOL_SOCKET and kind == SO_TIMESTAMPNS and len(data) >= 16:
                sec, nsec = struct.unpack("qq", data[:16])
                age = time.time() - (sec + nsec / 1e9)  # (the stamp is wall-clock time)
                return self.virtual_s - max(0.0, age) * self.config.time_factor
        return self.virtual_s

    def _fall_quiet(self, why: str) -> None:
        """It lands by itself (a Tello descends slowly; this one at once); a motion in progress ends unanswered."""
        if self.motion is not None and not self.motion.done():
            self.motion.cancel()
        self.log.append(LogEntry(time.monotonic(), self.virtual_s, why, None))
        self.flying, self.moving, self.rc, self.velocity = False, False, (0, 0, 0, 0), (0.0, 0.0, 0.0)
        self.pose.z = 0.0
        self.on_event("auto-land", f"drone {self.name}: {why.strip('()')}")

    def state_packet(self) -> str:
        pitch, roll = self._tilt()
        forward, right = self.pose.map_to_body(*self.velocity[:2])
        vz = self.velocity[2]
        return StatePacket(
            int(self.height_cm),
            self.battery,
            int(self.motor_time_s),
            round(_signed(self.pose.yaw)),
            pads=self.pads,
            pitch=pitch,
            roll=roll,
            velocity_dm_s=(round(forward / 10), round(right / 10), round(-vz / 10)),
            temperature_c=self.temperatures,
            baro_m=self.baro_base_m + self.height_cm / 100,
        ).text()

    async def _send_state(self) -> None:
        # Real time, at any speed: state is the link's, and a client's freshness checks are on its
        # real clock. Only after ``command``, as a Tello does.
        period = 1.0 / self.config.state_hz
        while True:
            await asyncio.sleep(period)
            if self.client is None or not self.sdk_mode or self.silent or self.transport is None:
                continue
            self.transport.sendto(self.state_packet().encode("ascii"), (self.client[0], self.state_port))


def _arc(p1: list[int], p2: list[int]):
    """The circle from the origin through ``p1`` to ``p2``: (radius, swept angle, point at a share of the way).

    None when the three points are on one line (no circle).
    """
    a = [float(v) for v in p1]
    b = [float(v) for v in p2]
    axb = _cross(a, b)
    norm2 = _dot(axb, axb)
    if norm2 < 1e-9:
        return None
    aa, bb = _dot(a, a), _dot(b, b)
    w = [aa * bv - bb * av for av, bv in zip(a, b, strict=True)]
    centre = [v / (2 * norm2) for v in _cross(w, axb)]
    radius = math.sqrt(_dot(centre, centre))
    u = [-c / radius for c in centre]  # from the centre to the start (the origin)
    n = [v / math.sqrt(norm2) for v in axb]
    v = _cross(n, u)

    def angle(p: list[float]) -> float:
        rel = [pv - cv for pv, cv in zip(p, centre, strict=True)]
        return math.atan2(_dot(rel, v), _dot(rel, u)) % (2 * math.pi)

    swept = angle(b)

    def point_at(share: float) -> tuple[float, float, float]:
        theta = swept * share
        x, y, z = (
            c + radius * (math.cos(theta) * uu + math.sin(theta) * vv) for c, uu, vv in zip(centre, u, v, strict=True)
        )
        return x, y, z

    return radius, swept, point_at


def _dot(a, b) -> float:
    return sum(x * y for x, y in zip(a, b, strict=True))


def _cross(a, b) -> list[float]:
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def _ints(args: list[str], count: int) -> list[int] | None:
    if len(args) != count:
        return None
    try:
        return [int(a) for a in args]
    except ValueError:
        return None


class EmulatedFleet:
    """Several emulated drones in one event loop and one airspace (``swarmsense emulate``, tests).

    The drones share the fleet's clock (one epoch), so that the airspace log and every drone's
    command log speak of the same virtual seconds.
    """

    def __init__(
        self,
        configs: list[EmulatorConfig],
        limits: AirspaceLimits | None = None,
        on_event: Callable[[str, str], None] | None = None,
    ) -> None:
        self.epoch = time.monotonic()
        self.drones = {c.host: EmulatedTello(c, self.epoch) for c in configs}
        self.on_event = on_event or (lambda kind, text: None)
        for drone in self.drones.values():
            drone.on_event = self.on_event
        factor = configs[0].time_factor if configs else 1.0
        self.airspace = Airspace(list(self.drones.values()), limits or AirspaceLimits(), factor, self.on_event)
        self._watch: asyncio.Task | None = None

    async def __aenter__(self) -> EmulatedFleet:
        for drone in self.drones.values():
            await drone.start()
        self._watch = asyncio.create_task(self.airspace.watch())
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._watch is not None:
            self._watch.cancel()
        for drone in self.drones.values():
            with contextlib.suppress(Exception):
                drone.close()
        await asyncio.sleep(0)  # a transport's socket closes on the loop's next turn: the ports are free after this
