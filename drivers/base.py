"""The async drone interface the flight executor flies through.

Shaped like MAVSDK-Python: coroutines for commands, an async iterator for the state stream.
Every command either completes or raises ``DroneError``/``DroneUnresponsive`` within a bound
that the driver derives from the command (a move's distance and speed), never hangs.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from typing import Any, Protocol

from swarmsense.drivers.frame import Frame
from swarmsense.drivers.state import DroneState

ACCESS_POINT = "192.168.10.1"
"""Where a Tello EDU is, out of the box: its own access point (the computer joins the drone's Wi-Fi)."""
SDK_PORT = 8889
"""The UDP port a Tello takes SDK commands on (an emulated drone may listen on any other)."""
STATE_PORT = 8890
VIDEO_PORT = 11111
"""Where a Tello sends its state packets and its video, on the address it last heard from, until
told ``port <state> <video>`` (SDK 3.0): what a stock djitellopy program binds."""

MIN_GO_CM = 20
"""A ``go`` must exceed this on at least one axis (SDK: x, y, z in -500..500, not all of them in -20..20)."""

AUTOLAND_S = 15.0
"""A Tello lands by itself after this many seconds without a command (SDK 2.0/3.0 guides).

The guides do not say whether the 15 s count from a command's arrival or from its end (see
``docs/tello-facts.md``); everything below is safe under both readings."""

SILENCE_MARGIN_S = 5.0
"""How far below ``AUTOLAND_S`` the longest silence towards a flying drone must stay: room for a
lost reply's timeout, the pause between commands and a host that is busy for a moment."""

LONGEST_SILENCE_S = AUTOLAND_S - SILENCE_MARGIN_S
"""No keepalive interval and no single motion may be longer (drone seconds): with a keepalive
due during a motion sent right after it, two commands are never more than this (plus one
command's round trip) apart, even if the 15 s count from a command's arrival."""


class DroneError(RuntimeError):
    """The drone refused a command (``error ...``, ``out of range``) or it could not be sent."""


class DroneUnresponsive(DroneError):
    """No reply and no fresh state: the drone (or its link) is gone."""


class Drone(Protocol):
    """What the flight, the fleet check and the agent call on a drone (``drivers.tello.TelloDrone``).

    Every coroutine completes or raises ``DroneError`` within a bound; motions are sent once (a
    lost reply is checked with a query and recorded in ``lost_replies``, never resent).
    """

    name: str
    stale_after_s: float
    """Real seconds without a state packet after which ``latest()`` is None (the link is gone)."""
    lost_replies: list[str]
    """Motions whose ``ok`` never came but that the drone was seen to carry out (a query said so)."""
    reply_lost_s: float
    """Drone seconds spent waiting for replies that never came, beyond any motion's own time: the
    drone hovered them, in no plan (a Tello's link loses a reply now and then)."""

    async def connect(self) -> None: ...
    async def set_speed(self, speed_cm_s: int) -> None: ...
    async def takeoff(self) -> None: ...
    async def height_cm(self) -> int: ...
    async def move(self, x_cm: int, y_cm: int, z_cm: int, speed_cm_s: int) -> None: ...
    async def move_by_pad(self, x_cm: int, y_cm: int, z_cm: int, speed_cm_s: int, pad: int) -> None: ...
    async def mission_pads(self, on: bool) -> None: ...
    async def up(self, cm: int, speed_cm_s: float = ...) -> None: ...
    async def down(self, cm: int, speed_cm_s: float = ...) -> None: ...
    async def hover(self, seconds: float) -> None: ...
    async def start_video(self, downward: bool = True) -> object: ...
    async def frame_after(self, since: float, timeout: float) -> Frame | None: ...
    def video(self) -> dict[str, Any] | None: ...
    async def stop_video(self) -> None: ...
    async def land(self) -> None: ...
    async def emergency(self) -> None: ...
    async def land_now(self) -> None: ...
    async def wait_landed(self, timeout: float) -> None: ...
    async def query(self, command: str) -> str: ...
    async def battery(self) -> int: ...
    def latest(self) -> DroneState | None: ...
    def states(self) -> AsyncIterator[DroneState]: ...
    async def close(self) -> None: ...
