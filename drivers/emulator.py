"""A Tello SDK emulator: each emulated drone is a UDP endpoint ``<host>:8889`` that speaks the
SDK 2.0/3.0 text protocol as a Tello EDU does, so the real djitellopy can fly it.

**One clock for the drone.** Everything the drone does runs on its virtual clock, which runs
``time_factor`` times faster than real time: motions take distance/speed virtual seconds, the
battery drains with the hover and manoeuvre powers given (the emulator does not know the
mission's power model, it is told the figures) times ``1 + deviation``, motor time counts,
the faults fire at virtual times, and a drone left without a command for 15 virtual seconds
lands by itself, as a Tello does after 15 s. At x50 that is 0.3 s of real time: the
accelerated world is exactly as strict as the real one, never fifty times more forgiving.
Only the link keeps real time: state packets go out at 10 Hz of real time at any speed (to the
client's state port, 8890 or the one set by ``port``), because that is what a client's
freshness checks are measured against.

Auto-land: the SDK guides say "15 s without a command" but not whether they count from a
command's arrival or from its end (a motion's ``ok``). ``autoland_from="finished"`` (default)
counts from the later of the last command's arrival and the last motion's end, never during a
motion; ``"received"`` counts from the arrival alone and lands even during a long motion, the
strictest reading, for tests that the driver is safe under both.

Faults for tests: drop the n-th reply (the command still executes), stop answering at a given
virtual time (no replies, no state), and a battery sag at a given virtual time.
"""

from __future__ import annotations

import asyncio
import contextlib
import math
import time
from dataclasses import dataclass, field
from typing import Literal

from swarmsense.drivers.base import AUTOLAND_S
from swarmsense.drivers.state import format_state

SDK_PORT = 8889
DEFAULT_STATE_PORT = 8890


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


@dataclass
class LogEntry:
    real_s: float
    virtual_s: float
    command: str
    reply: str | None
    """None while a motion runs; the reply text once sent (or ``"(dropped)"``)."""


class EmulatedTello(asyncio.DatagramProtocol):
    """One emulated drone. Start with ``await drone.start()``; ``close()`` unbinds it."""

    TICK_S = 0.02

    def __init__(self, config: EmulatorConfig) -> None:
        self.config = config
        self.transport: asyncio.DatagramTransport | None = None
        self.client: tuple[str, int] | None = None
        self.state_port = DEFAULT_STATE_PORT
        self.video_port = 11111
        self.sdk_mode = False
        self.flying = False
        self.height_cm = 0.0
        self.position_cm = [0.0, 0.0, 0.0]
        self.yaw = 0
        self.speed_cm_s = 10.0
        self.moving = False
        self.energy_left_j = config.power.battery_j * config.battery_start / 100.0
        self.energy_used_j = 0.0
        self.motor_time_s = 0.0
        self._epoch = time.monotonic()
        self.replies_sent = 0
        self.first_command_s: float | None = None
        """Virtual time of the first datagram (the ``silent_after_s`` fault counts from it)."""
        self.quiet_since_s = 0.0
        """Virtual time from which the auto-land count runs (see ``autoland_from``)."""
        self.log: list[LogEntry] = []
        self.motion: asyncio.Task | None = None
        self._tasks: list[asyncio.Task] = []
        self._sagged = False
        self.takeoff_at_s: float | None = None

    # ------------------------------------------------------------------ lifecycle
    async def start(self) -> None:
        loop = asyncio.get_running_loop()
        self.transport, _ = await loop.create_datagram_endpoint(
            lambda: self, local_addr=(self.config.host, self.config.port)
        )
        self._tasks = [asyncio.create_task(self._physics()), asyncio.create_task(self._send_state())]

    def close(self) -> None:
        for task in [*self._tasks, self.motion]:
            if task is not None:
                task.cancel()
        if self.transport is not None:
            self.transport.close()

    @property
    def virtual_s(self) -> float:
        """The drone's clock: virtual seconds since it was made."""
        return (time.monotonic() - self._epoch) * self.config.time_factor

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
        self.client = addr
        self.quiet_since_s = virtual
        try:
            command = data.decode("ascii").strip()
        except UnicodeDecodeError:
            self._reply(addr, "error", LogEntry(now, virtual, repr(data[:20]), None))
            return
        entry = LogEntry(now, virtual, command, None)
        self.log.append(entry)
        reply = self._handle(command, addr, entry)
        if reply is not None:
            self._reply(addr, reply, entry)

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
            return "error"
        if verb == "emergency":
            if self.motion is not None:
                self.motion.cancel()
            self.flying, self.moving, self.height_cm = False, False, 0.0
            return "ok"
        queries = {
            "battery?": lambda: str(self.battery),
            "sdk?": lambda: "30",
            "sn?": lambda: self.config.serial,
            "time?": lambda: f"{int(self.motor_time_s)}s",
            "height?": lambda: f"{int(self.height_cm // 10)}dm",
            "tof?": lambda: f"{max(100, int(self.height_cm * 10))}mm",
            "speed?": lambda: f"{self.speed_cm_s:.1f}",
        }
        if verb in queries:
            return queries[verb]()
        if verb == "keepalive":
            return "ok"
        if verb in ("streamon", "streamoff"):
            return "ok"
        if verb == "downvision":
            return "ok" if args in (["0"], ["1"]) else "error"
        if verb == "port":
            ports = _ints(args, 2)
            if ports is None or not all(1025 <= p <= 65535 for p in ports):
                return "error"
            self.state_port, self.video_port = ports
            return "ok"
        if verb == "speed":
            value = _ints(args, 1)
            if value is None or not 10 <= value[0] <= 100:
                return "out of range"
            self.speed_cm_s = float(value[0])
            return "ok"
        if verb == "stop":
            if self.motion is not None:
                self.motion.cancel()
                self.motion = None
            self.moving = False
            return "ok"
        return self._motion(verb, args, addr, entry)

    def _motion(self, verb: str, args: list[str], addr: tuple[str, int], entry: LogEntry) -> str | None:
        if verb not in {"takeoff", "land", "up", "down", "left", "right", "forward", "back", "go", "cw", "ccw"}:
            return f"unknown command: {verb}"
        if self.motion is not None and not self.motion.done():
            return "error busy"
        if verb == "takeoff":
            if self.flying:
                return "error"
            self.takeoff_at_s = self.virtual_s
            return self._run(entry, addr, self.config.takeoff_s, takeoff=True)
        if not self.flying:
            return "error Motor stop"
        if verb == "land":
            return self._run(entry, addr, self.height_cm / self.config.vertical_speed_cm_s, land=True)
        if verb in ("cw", "ccw"):
            value = _ints(args, 1)
            if value is None or not 1 <= value[0] <= 360:
                return "out of range"
            self.yaw = (self.yaw + (value[0] if verb == "cw" else -value[0])) % 360
            return self._run(entry, addr, value[0] / 90.0)
        if verb == "go":
            values = _ints(args, 4)
            if values is None:
                return "error"
            x, y, z, speed = values
            if not (all(-500 <= v <= 500 for v in (x, y, z)) and 10 <= speed <= 100):
                return "out of range"
            if all(abs(v) <= 20 for v in (x, y, z)):
                return "out of range"
            distance = math.sqrt(x * x + y * y + z * z)
            return self._run(entry, addr, distance / speed, delta=(x, y, z))
        value = _ints(args, 1)
        if value is None or not 20 <= value[0] <= 500:
            return "out of range"
        step = value[0]
        delta = {
            "up": (0, 0, step),
            "down": (0, 0, -step),
            "forward": (step, 0, 0),
            "back": (-step, 0, 0),
            "left": (0, step, 0),
            "right": (0, -step, 0),
        }[verb]
        if self.height_cm + delta[2] < 10:
            return "error"
        return self._run(entry, addr, step / self.speed_cm_s, delta=delta)

    def _run(self, entry: LogEntry, addr, duration_s: float, delta=(0, 0, 0), takeoff=False, land=False) -> None:
        """Carry out a motion over ``duration_s`` virtual seconds, then reply ``ok``."""

        async def motion() -> None:
            # On the drone's clock: the motion ends exactly ``duration_s`` after it began, and the
            # sleeps are as long in real time as the virtual time left (no tick longer than that).
            self.moving = True
            if takeoff:
                self.flying = True
            start = list(self.position_cm)
            start_h = self.height_cm
            target_h = self.config.takeoff_height_cm if takeoff else (0.0 if land else start_h + delta[2])
            began = self.virtual_s
            try:
                while (elapsed := self.virtual_s - began) < duration_s:
                    share = elapsed / duration_s
                    self.position_cm = [s + d * share for s, d in zip(start, delta, strict=True)]
                    self.height_cm = start_h + (target_h - start_h) * share
                    await asyncio.sleep(min(self.TICK_S, (duration_s - elapsed) / self.config.time_factor))
                self.position_cm = [s + d for s, d in zip(start, delta, strict=True)]
                self.height_cm = target_h
                if land:
                    self.flying = False
            finally:
                self.moving = False
            if self.config.autoland_from == "finished":
                self.quiet_since_s = max(self.quiet_since_s, self.virtual_s)
            self._reply(addr, "ok", entry)

        self.motion = asyncio.create_task(motion())
        return None

    # ------------------------------------------------------------------ clocks
    async def _physics(self) -> None:
        """Drain the battery, count motor time, fire the battery sag, land on silence: on the drone's clock."""
        last = self.virtual_s
        power = self.config.power
        while True:
            await asyncio.sleep(self.TICK_S)
            now = self.virtual_s
            dt, last = now - last, now
            if self.flying:
                watts = power.maneuver_w if self.moving else power.hover_w
                used = watts * (1 + power.deviation) * self.config.faults.drain_factor * dt
                self.energy_used_j += used
                self.energy_left_j = max(0.0, self.energy_left_j - used)
                self.motor_time_s += dt
            sag = self.config.faults.battery_sag
            if sag is not None and not self._sagged and now >= sag[0]:
                self._sagged = True
                self.energy_left_j = max(0.0, self.energy_left_j - power.battery_j * sag[1] / 100.0)
            if self.flying and self._autoland_due(now):
                self._fall_quiet(f"(auto-land: no command for {self.config.autoland_s:g} s)")
            if self.flying and self.energy_left_j <= 0:
                self._fall_quiet("(battery empty: landing)")

    def _autoland_due(self, now: float) -> bool:
        if now - self.quiet_since_s <= self.config.autoland_s:
            return False
        moving = self.motion is not None and not self.motion.done()
        return self.config.autoland_from == "received" or not moving

    def _fall_quiet(self, why: str) -> None:
        """It lands by itself (a Tello descends slowly; this one at once); a motion in progress ends unanswered."""
        if self.motion is not None and not self.motion.done():
            self.motion.cancel()
        self.log.append(LogEntry(time.monotonic(), self.virtual_s, why, None))
        self.flying, self.moving, self.height_cm = False, False, 0.0

    async def _send_state(self) -> None:
        # Real time, at any speed: state is the link's, and a client's freshness checks are on its
        # real clock. Only after ``command``, as a Tello does.
        period = 1.0 / self.config.state_hz
        while True:
            await asyncio.sleep(period)
            if self.client is None or not self.sdk_mode or self.silent or self.transport is None:
                continue
            packet = format_state(int(self.height_cm), self.battery, int(self.motor_time_s), self.yaw)
            self.transport.sendto(packet.encode("ascii"), (self.client[0], self.state_port))


def _ints(args: list[str], count: int) -> list[int] | None:
    if len(args) != count:
        return None
    try:
        return [int(a) for a in args]
    except ValueError:
        return None


class EmulatedFleet:
    """Several emulated drones in one event loop (``swarmsense emulate``, tests)."""

    def __init__(self, configs: list[EmulatorConfig]) -> None:
        self.drones = {c.host: EmulatedTello(c) for c in configs}

    async def __aenter__(self) -> EmulatedFleet:
        for drone in self.drones.values():
            await drone.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        for drone in self.drones.values():
            with contextlib.suppress(Exception):
                drone.close()
