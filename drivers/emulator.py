"""A Tello SDK emulator: each emulated drone is a UDP endpoint ``<host>:<port>`` (a Tello's port is
8889; an emulated drone's may be any, ``port`` 0 taking a free one, see ``EmulatedTello.address``) that speaks the
SDK 2.0/3.0 text protocol as a Tello EDU does, so the real djitellopy (ours, or a stock program)
can fly it. ``docs/tello-facts.md`` lists what a Tello does; where the guides are silent, the
choice made here is written next to the code (look for "Chosen:").

Three parts: this module is the datagram shell (the sockets, the drone's clock, the state
packets, the camera's stream); ``drivers.tello_sdk`` is the table of SDK commands;
``drivers.tello_body`` is the body (physics, battery, auto-land), advanced by the clock and
nothing else.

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
import socket
import struct
import time
import zlib
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import cast

from swarmsense.drivers.airspace import Airspace, AirspaceLimits
from swarmsense.drivers.base import SDK_PORT, STATE_PORT, VIDEO_PORT
from swarmsense.drivers.camera import StreamSource, VideoStream
from swarmsense.drivers.clock import Clock, FixedClock, SharedClock
from swarmsense.drivers.state import StatePacket
from swarmsense.drivers.stations import ChargingFloor
from swarmsense.drivers.tello_body import EmulatorConfig, Faults, Pose, PowerFigures, TelloBody, signed
from swarmsense.drivers.tello_sdk import FPS, MOTIONS, QUERIES, SETTINGS, motion_of, rc_values

__all__ = ["SDK_PORT", "EmulatedFleet", "EmulatedTello", "EmulatorConfig", "Faults", "LogEntry", "PowerFigures"]


SO_TIMESTAMPNS = getattr(socket, "SO_TIMESTAMPNS", 35)
"""Linux's socket option for a datagram's arrival time in ns (Python names it only on some builds)."""


@dataclass
class LogEntry:
    real_s: float
    virtual_s: float
    command: str
    reply: str | None
    """None while a motion runs or for a command a Tello does not answer; the reply text once
    sent (or ``"(dropped)"``)."""


Reply = tuple[tuple[str, int], LogEntry]
"""Where a command's reply goes, and its log entry: what a motion's ``ok`` needs when it ends."""


class EmulatedTello(asyncio.DatagramProtocol):
    """One emulated drone. Start with ``await drone.start()``; ``close()`` unbinds it."""

    TICK_S = 0.02

    def __init__(self, config: EmulatorConfig, clock: Clock | None = None) -> None:
        self.config: EmulatorConfig = config
        self.body: TelloBody = TelloBody(config)
        self.transport: asyncio.DatagramTransport | None = None
        self.client: tuple[str, int] | None = None
        self.state_port = STATE_PORT
        self.video_port = VIDEO_PORT
        self.sdk_mode = False
        self.downvision = False
        self.fps = FPS["high"]
        self._seen_before: list[tuple[float, int]] = []
        self.station: tuple[str, str] | None = None
        self.clock: Clock = clock if clock is not None else FixedClock(config.time_factor)
        """The drone's clock: its fleet's (``drivers.clock``), which a stalled participant holds."""
        self.replies_sent = 0
        self.replies_lost = 0
        """Replies the link lost (``Profile.reply_loss``)."""
        self._dropped_words: set[str] = set()
        """Command words whose first reply was dropped (``Faults.drop_first_reply_to``)."""
        self._outbox: deque[tuple[str, tuple[str, int]]] = deque()
        self._link_free_at = 0.0
        """Real time the link sends again (``Faults.late_replies``); replies wait behind it in ``_outbox``."""
        self.log: list[LogEntry] = []
        self.stream: VideoStream | None = None
        self.streams_started = 0
        self.bad_datagrams = 0
        self._tasks: list[asyncio.Task] = []
        self.baro_base_m: float = 100.0 + zlib.crc32(config.serial.encode()) % 1000 / 100.0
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
        self._tasks = [asyncio.create_task(self._clock()), asyncio.create_task(self._send_state())]

    def close(self) -> None:
        self.stop_stream()
        for task in self._tasks:
            task.cancel()
        if self.transport is not None:
            self.transport.close()

    # ------------------------------------------------------------------ what it is (the body's, on this clock)
    @property
    def name(self) -> str:
        return str(self.config.drone_id) if self.config.drone_id is not None else self.config.host

    @property
    def address(self) -> tuple[str, int]:
        """Where it takes SDK commands: its host and the port it is bound to (``config.port`` 0: the one
        the kernel gave). Only once started."""
        if self.transport is None:
            raise RuntimeError(f"emulated drone {self.name} is not started")
        host, port = self.transport.get_extra_info("sockname")[:2]
        return host, port

    @property
    def virtual_s(self) -> float:
        """The drone's clock: virtual seconds since its fleet's epoch."""
        return self.clock.now()

    @property
    def pose(self) -> Pose:
        return self.body.pose

    @property
    def height_cm(self) -> float:
        return self.body.pose.z

    @property
    def position_cm(self) -> list[float]:
        """Where it is relative to its pad in the frame it stood in before takeoff: [forward, left, up]."""
        pose, pad = self.body.pose, self.config.pad_cm
        return [pose.y - pad[1], -(pose.x - pad[0]), pose.z]

    @property
    def flying(self) -> bool:
        return self.body.flying

    @property
    def flight_changed_s(self) -> float | None:
        return self.body.flight_changed_s

    @property
    def battery(self) -> int:
        return self.body.battery

    @property
    def energy_used_j(self) -> float:
        return self.body.energy_used_j

    @property
    def silent(self) -> bool:
        return self.body.silent(self.virtual_s)

    def executed(self, prefix: str) -> list[LogEntry]:
        """Log entries of commands starting with ``prefix`` (each entry = one execution)."""
        return [e for e in self.log if e.command.split(" ", 1)[0] == prefix]

    # ------------------------------------------------------------------ UDP
    def datagram_received(self, data: bytes, addr: tuple[str, int]) -> None:
        now = time.monotonic()
        virtual = self.virtual_s
        if self.body.first_command_s is None:
            self.body.first_command_s = virtual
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
        self.body.quiet_since_s = virtual
        entry = LogEntry(now, virtual, command, None)
        self.log.append(entry)
        reply = self._handle(command, (addr, entry))
        if reply is not None:
            self._reply(addr, reply, entry)

    def error_received(self, exc: Exception) -> None:
        """A client that vanished (ICMP port unreachable): nothing to do, the others are served."""

    def _first_to_drop(self, entry: LogEntry) -> bool:
        """Whether this is the first reply to a command word whose first reply is to be lost."""
        word = entry.command.split(" ", 1)[0]
        if word not in self.config.faults.drop_first_reply_to or word in self._dropped_words:
            return False
        self._dropped_words.add(word)
        return True

    def _reply(self, addr: tuple[str, int], text: str, entry: LogEntry) -> None:
        self.replies_sent += 1
        if self.replies_sent in self.config.faults.drop_replies or self.silent or self._first_to_drop(entry):
            entry.reply = "(dropped)"
            return
        if self.body.reply_rng.random() < self.config.profile.reply_loss:
            entry.reply = "(lost)"  # the link's loss, not a fault: the command itself ran
            self.replies_lost += 1
            return
        entry.reply = text
        delay = dict(self.config.faults.late_replies).get(self.replies_sent)
        if delay is not None:
            self._link_free_at = max(self._link_free_at, time.monotonic() + self.clock.real_s(delay))
            entry.reply = f"{text} (late: {delay:g} s)"
        if self._outbox or time.monotonic() < self._link_free_at:
            self._outbox.append((text, addr))  # behind a late one: in order, when the link is free
            asyncio.get_running_loop().call_later(max(0.0, self._link_free_at - time.monotonic()), self._flush)
        elif self.transport is not None:
            self.transport.sendto(text.encode("ascii"), addr)

    def _flush(self) -> None:
        """Send the replies held behind a late one, in order, once the link is free."""
        if time.monotonic() < self._link_free_at:
            return  # (a later late reply moved the time: its own flush comes)
        while self._outbox:
            text, addr = self._outbox.popleft()
            if self.transport is not None and not self.transport.is_closing():
                self.transport.sendto(text.encode("ascii"), addr)

    def _handle(self, command: str, token: Reply) -> str | None:
        """The reply to ``command`` now (None: none now, a motion's ``ok`` comes when it ends)."""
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
            self.body.cut_motors(self.virtual_s)
            return None  # a Tello usually does not answer `emergency`
        if verb == "rc":
            values = rc_values(args)  # Chosen: a malformed or out-of-range `rc` is ignored (a Tello answers nothing)
            if values is not None:
                self.body.sticks(values, self.virtual_s)
            return None  # `rc` is never answered
        if verb in QUERIES:
            return QUERIES[verb](self)
        if verb in SETTINGS:
            return SETTINGS[verb](self, args)
        if verb not in MOTIONS:
            return f"unknown command: {verb}"
        motion = motion_of(self.body, verb, args)
        if isinstance(motion, str):
            return motion
        now = self.virtual_s
        self.body.begin(motion, now, token)
        if motion.takeoff and self.config.traffic is not None:
            self.config.traffic.took_off(now)
        # A tick at the motion's very end: the clock's own may be up to a tick away (a whole drone
        # second at x50), and a short motion's ``ok`` must not wait for it.
        asyncio.get_running_loop().call_later(self.clock.real_s(self.body.until_motion_ends(now)), self._tick)
        return None

    def reboot(self) -> None:
        self.stop_stream()
        self.sdk_mode, self.client = False, None

    # ------------------------------------------------------------------ the camera
    def start_stream(self) -> None:
        if not self.config.video or (self.stream is not None and self.stream.running):
            return  # (in station mode: ``ok``, and no datagram ever comes)
        source = StreamSource(
            destination=lambda: None if self.client is None or self.silent else (self.client[0], self.video_port),
            fps=lambda: self.fps,
            downward=lambda: self.downvision,
            # the picture of where the drone was a moment ago: a Tello's video arrives late
            pose=lambda: self.body.pose_at(self.virtual_s - self.body.video_latency_s, self.virtual_s),
            sending=self.body.video_alive,
            drone_s=lambda: self.virtual_s,
            shown_s=lambda: self.virtual_s - self.body.video_latency_s,
        )
        self.stream = VideoStream(self.config.host, source, self.config.scene, self.config.traffic)
        self.stream.start()
        self.streams_started += 1

    def stop_stream(self) -> None:
        if self.stream is not None:
            self.stream.stop()
            self._seen_before.extend(self.stream.seen)
            self.stream = None

    def vehicles_seen(self) -> list[tuple[float, int]]:
        """How many vehicles the downward camera had in view from which drone instant on, over
        every stream so far (``VideoStream.seen``): the truth beside a drone's counts."""
        return [*self._seen_before, *(self.stream.seen if self.stream is not None else [])]

    # ------------------------------------------------------------------ clocks
    async def _clock(self) -> None:
        """Advance the body on the drone's clock: a tick every ``TICK_S`` of real time, and one at
        the very end of a motion (its ``ok`` goes out then, not up to a tick late)."""
        while True:
            until_end = self.clock.real_s(self.body.until_motion_ends(self.virtual_s))
            await asyncio.sleep(min(self.TICK_S, until_end))
            self._tick()

    def _tick(self) -> None:
        """The body to now; what that brought: a motion's ``ok``, a drone that came down by itself."""
        if self.transport is None or self.transport.is_closing():
            return  # (a motion's end tick due after ``close``: nobody to answer)
        now = self.virtual_s
        tick = self.body.advance(now)
        if tick.fell is not None:
            self._came_down(tick.fell)
        self._land_if_quiet(now)
        if tick.finished is not None:
            addr, entry = cast(Reply, tick.finished)  # the token ``_handle`` gave the body
            self._reply(addr, "ok", entry)

    def _land_if_quiet(self, now: float) -> None:
        """The auto-land: no command heard for ``autoland_s`` (virtual).

        A command waiting unread in the socket counts if it arrived before the deadline (its
        kernel arrival time): then the drone heard it in time, and this process was only late to
        read it (ten drones on one loop, a host short of CPU). One that arrived after the
        deadline does not save the drone, as on a Tello.
        """
        if not self.body.autoland_due(now):
            return
        arrived = self._waiting_since()
        if arrived is not None and arrived - self.body.quiet_since_s <= self.config.autoland_s:
            return  # the loop reads it next, and the count starts again from there
        self.body.fall_quiet(now)
        self._came_down(f"(auto-land: no command for {self.config.autoland_s:g} s)")

    def _came_down(self, why: str) -> None:
        self.log.append(LogEntry(time.monotonic(), self.virtual_s, why, None))
        self.on_event("auto-land", f"drone {self.name}: {why.strip('()')}")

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
                return self.clock.at(time.monotonic() - max(0.0, age))  # (held time is no age)
        return self.virtual_s

    def state_packet(self) -> str:
        body = self.body
        pitch, roll = body.tilt()
        forward, right = body.pose.map_to_body(*body.velocity[:2])
        return StatePacket(
            int(self.height_cm),
            body.battery,
            int(body.motor_time_s),
            round(signed(body.pose.yaw)),
            pads=body.pads_on,
            pad=body.pad_reading(),
            pitch=pitch,
            roll=roll,
            velocity_dm_s=(round(forward / 10), round(right / 10), round(-body.velocity[2] / 10)),
            temperature_c=body.temperatures,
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


class EmulatedFleet:
    """Several emulated drones in one event loop and one airspace (``swarmsense emulate``, tests).

    The drones share the fleet's clock, so that the airspace log and every drone's command log
    speak of the same virtual seconds. A ``SharedClock`` it owns is moved from this loop: a fleet
    whose loop stalls holds time for its agents too.
    """

    def __init__(
        self,
        configs: list[EmulatorConfig],
        limits: AirspaceLimits | None = None,
        on_event: Callable[[str, str], None] | None = None,
        clock: Clock | None = None,
    ) -> None:
        factor = configs[0].time_factor if configs else 1.0
        self.clock: Clock = clock if clock is not None else FixedClock(factor)
        self.drones = {c.host: EmulatedTello(c, self.clock) for c in configs}
        self.floor: ChargingFloor | None = None
        if configs and configs[0].stations:  # (one floor: a station's places are the fleet's)
            self.floor = ChargingFloor(configs[0].stations)
            for drone in self.drones.values():
                drone.body.floor = self.floor
        self.on_event = on_event or (lambda kind, text: None)
        for drone in self.drones.values():
            drone.on_event = self.on_event
        self.airspace = Airspace(list(self.drones.values()), limits or AirspaceLimits(), factor, self.on_event)
        self._watch: asyncio.Task | None = None
        self._ticking: asyncio.Task | None = None

    async def __aenter__(self) -> EmulatedFleet:
        if isinstance(self.clock, SharedClock) and self.clock.owner:
            self._ticking = asyncio.create_task(self.clock.ticking())
        for drone in self.drones.values():
            await drone.start()
        self._watch = asyncio.create_task(self.airspace.watch())
        return self

    async def __aexit__(self, *exc: object) -> None:
        if self._ticking is not None:
            self._ticking.cancel()
        if self._watch is not None:
            self._watch.cancel()
        for drone in self.drones.values():
            with contextlib.suppress(Exception):
                drone.close()
        await asyncio.sleep(0)  # a transport's socket closes on the loop's next turn: the ports are free after this
