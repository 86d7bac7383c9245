"""The Tello SDK's commands as the emulator answers them: a table per kind (read queries, settings,
motions), each verb with its handler.

A query or a setting is answered at once from the emulated drone (``drivers.emulator``); a
motion is checked against the body (``drivers.tello_body``) and becomes a ``Motion`` for it to
fly, or the error a Tello gives. ``docs/tello-facts.md`` lists what a Tello does; where the
guides are silent, the choice made here is written next to the code (look for "Chosen:").
"""

from __future__ import annotations

import math
from collections.abc import Callable
from typing import Protocol

from swarmsense.drivers.mission_pads import NO_MARKER, from_pad
from swarmsense.drivers.tello_body import EmulatorConfig, Motion, Point3, Pose, TelloBody, signed

MIN_TAKEOFF_BATTERY = 10
"""Chosen: takeoff is refused (``error``) below 10 %. The Tello user manual has the aircraft refuse to
take off at a critically low battery without a figure; a Tello at 5 % answered ``error`` to
``takeoff`` (DJITelloPy issue #60); 10 % is the level of the Tello app's critical warning."""
# Chosen: `error Not joystick`, `error No valid imu` and `error Run timeout` are never produced; the
# guides name them without saying when a Tello gives them.
MIN_FLIP_BATTERY = 50
"""A flip needs the battery above 50 % (SDK guides: "flip" fails below)."""
FPS = {"high": 30.0, "middle": 15.0, "low": 5.0}
BODY_MOVES = {
    "up": (0, 0, 1),
    "down": (0, 0, -1),
    "forward": (1, 0, 0),
    "back": (-1, 0, 0),
    "left": (0, 1, 0),
    "right": (0, -1, 0),
}


class DroneView(Protocol):
    """What the tables read and set on the emulated drone (``drivers.emulator.EmulatedTello``): its
    body, and its link's settings (ports, camera, mission pads, station)."""

    config: EmulatorConfig
    body: TelloBody
    baro_base_m: float
    state_port: int
    video_port: int
    downvision: bool
    fps: float
    station: tuple[str, str] | None

    @property
    def virtual_s(self) -> float: ...
    @property
    def pose(self) -> Pose: ...
    @property
    def height_cm(self) -> float: ...
    @property
    def battery(self) -> int: ...
    @property
    def flying(self) -> bool: ...
    def start_stream(self) -> None: ...
    def stop_stream(self) -> None: ...
    def reboot(self) -> None: ...


Query = Callable[[DroneView], str]
Setting = Callable[[DroneView, list[str]], str]
MotionOf = Callable[[TelloBody, list[str]], "Motion | str"]


def _attitude(tello: DroneView) -> str:
    pitch, roll = tello.body.tilt()
    return f"pitch:{pitch};roll:{roll};yaw:{round(signed(tello.pose.yaw))};"


QUERIES: dict[str, Query] = {
    "battery?": lambda t: str(t.battery),
    "sdk?": lambda t: "30",
    "sn?": lambda t: t.config.serial,
    "time?": lambda t: f"{int(t.body.motor_time_s)}s",
    "height?": lambda t: f"{int(t.height_cm // 10)}dm",
    "tof?": lambda t: f"{max(100, int(t.height_cm * 10))}mm",
    "speed?": lambda t: f"{t.body.speed_cm_s:.1f}",
    "wifi?": lambda t: "90",  # Chosen: a strong signal (SNR 90), as a drone a few metres away
    "temp?": lambda t: "{}~{}C".format(*t.body.temperatures),
    "attitude?": _attitude,
    "baro?": lambda t: f"{t.baro_base_m + t.height_cm / 100:.6f}",
    "acceleration?": lambda t: "agx:0.00;agy:0.00;agz:-1000.00;",
    # SDK 3.0 reads. Chosen: the answers of a Tello EDU with the EDU Wi-Fi module.
    "hardware?": lambda t: "TELLO",
    "wifiversion?": lambda t: "1.0.0.0",
    "ap?": lambda t: " ".join(t.station) if t.station else "error",
    "ssid?": lambda t: f"TELLO-{t.config.serial[-6:]}",
    "active?": lambda t: "ok",
}
"""The read commands (SDK 2.0 and 3.0): verb -> its answer."""


def _ok(action: Callable[[], object]) -> str:
    action()
    return "ok"


def _set_downvision(tello: DroneView, args: list[str]) -> str:
    if args not in (["0"], ["1"]):
        return "error"
    tello.downvision = args == ["1"]
    return "ok"


def _set_ports(tello: DroneView, args: list[str]) -> str:
    ports = ints(args, 2)
    if ports is None or not all(1025 <= p <= 65535 for p in ports):
        return "error"
    tello.state_port, tello.video_port = ports
    return "ok"


def _set_speed(tello: DroneView, args: list[str]) -> str:
    value = ints(args, 1)
    if value is None or not 10 <= value[0] <= 100:
        return "out of range"
    tello.body.speed_cm_s = float(value[0])
    return "ok"


def _set_pads(tello: DroneView, on: bool) -> str:
    tello.body.pads_on = on
    return "ok"


def _set_pad_direction(tello: DroneView, args: list[str]) -> str:
    if args not in (["0"], ["1"], ["2"]):
        return "error"
    tello.body.pad_direction = int(args[0])
    return "ok"


def _set_fps(tello: DroneView, args: list[str]) -> str:
    if args not in (["high"], ["middle"], ["low"]):
        return "error"
    tello.fps = FPS[args[0]]
    return "ok"


def _set_station(tello: DroneView, args: list[str]) -> str:
    if len(args) != 2:
        return "error"
    tello.station = (args[0], args[1])  # Chosen: remembered; the emulated drone stays where it is
    return "ok"


def _on_ground(tello: DroneView) -> str:
    """Ground-only commands; accepted, no motion emulated."""
    return "error" if tello.flying else "ok"


SETTINGS: dict[str, Setting] = {
    "keepalive": lambda t, args: "ok",
    "streamon": lambda t, args: _ok(t.start_stream),
    "streamoff": lambda t, args: _ok(t.stop_stream),
    "downvision": _set_downvision,
    "port": _set_ports,
    "speed": _set_speed,
    "stop": lambda t, args: _ok(lambda: t.body.stop(t.virtual_s)),
    "setfps": _set_fps,
    # Accepted; x264 keeps its rate and the picture its size.
    "setbitrate": lambda t, args: "ok" if (v := ints(args, 1)) is not None and 0 <= v[0] <= 5 else "error",
    "setresolution": lambda t, args: "ok" if args in (["high"], ["low"]) else "error",
    "mon": lambda t, args: _set_pads(t, True),
    "moff": lambda t, args: _set_pads(t, False),
    "mdirection": _set_pad_direction,
    "jump": lambda t, args: NO_MARKER,  # (pad to pad: not emulated; ``go ... m<id>`` is)
    "wifi": lambda t, args: "ok" if len(args) == 2 else "error",
    "ap": _set_station,
    "motoron": lambda t, args: _on_ground(t),
    "motoroff": lambda t, args: _on_ground(t),
    "throwfly": lambda t, args: _on_ground(t),
    "reboot": lambda t, args: _ok(t.reboot),
    "EXT": lambda t, args: "ok",  # the RoboMaster TT expansion board's commands: accepted, ignored
}
"""The settings and stream commands (SDK 2.0 and 3.0): verb -> its handler's answer."""


# ---------------------------------------------------------------------- motions
def _takeoff(body: TelloBody, args: list[str]) -> Motion | str:
    if body.flying or body.battery < MIN_TAKEOFF_BATTERY:
        return "error"
    rise = body.takeoff_height_cm - body.pose.z
    return Motion(body.pose.copy(), body.takeoff_s, (0.0, 0.0, rise), takeoff=True)


def _land(body: TelloBody, args: list[str]) -> Motion | str:
    return Motion(body.pose.copy(), body.pose.z / body.land_cm_s, (0.0, 0.0, -body.pose.z), land=True)


def _turn(sign: int) -> MotionOf:
    def turn(body: TelloBody, args: list[str]) -> Motion | str:
        value = ints(args, 1)
        if value is None or not 1 <= value[0] <= 360:
            return "out of range"
        return Motion(body.pose.copy(), value[0] / 90.0, turn=sign * value[0])

    return turn


def _flip(body: TelloBody, args: list[str]) -> Motion | str:
    if args not in (["l"], ["r"], ["f"], ["b"]) or body.battery <= MIN_FLIP_BATTERY:
        return "error"
    return Motion(body.pose.copy(), 1.5)  # Chosen: 1.5 s, back where it started


def _go(body: TelloBody, args: list[str]) -> Motion | str:
    if len(args) == 5:
        return _go_by_pad(body, args)
    values = ints(args, 4)
    if values is None:
        return "error"
    x, y, z, speed = values
    if not (all(-500 <= v <= 500 for v in (x, y, z)) and 10 <= speed <= 100):
        return "out of range"
    if all(abs(v) <= 20 for v in (x, y, z)):
        return "out of range"
    if body.pose.z + z < 10:
        return "error"
    dx, dy = body.pose.body_to_map(x, y)
    return Motion(body.pose.copy(), math.sqrt(x * x + y * y + z * z) / speed, (dx, dy, float(z)))


def _go_by_pad(body: TelloBody, args: list[str]) -> Motion | str:
    """``go x y z speed m<id>``: to (x, y, z) of the frame of pad ``id``, which must be in sight."""
    values, mark = ints(args[:4], 4), args[4]
    if values is None or not (mark.startswith("m") and mark[1:].isdigit()):
        return "error"
    x, y, z, speed = values
    if not (all(-500 <= v <= 500 for v in (x, y, z)) and 10 <= speed <= 100) or all(abs(v) <= 20 for v in (x, y, z)):
        return "out of range"
    pad = body.pad_in_view()
    if pad is None or pad.id != int(mark[1:]):
        return NO_MARKER
    tx, ty = from_pad(pad, x, y)
    delta = (tx - body.pose.x, ty - body.pose.y, z - body.pose.z)
    length = math.sqrt(sum(d * d for d in delta))
    return Motion(body.pose.copy(), length / speed, delta, anchored=True)


def _move(verb: str) -> MotionOf:
    def move(body: TelloBody, args: list[str]) -> Motion | str:
        value = ints(args, 1)
        if value is None or not 20 <= value[0] <= 500:
            return "out of range"
        forward, left, up = (value[0] * axis for axis in BODY_MOVES[verb])
        if body.pose.z + up < 10:
            return "error"
        dx, dy = body.pose.body_to_map(forward, left)
        return Motion(body.pose.copy(), value[0] / body.speed_cm_s, (dx, dy, float(up)))

    return move


def _curve(body: TelloBody, args: list[str]) -> Motion | str:
    """``curve x1 y1 z1 x2 y2 z2 speed``: an arc from here through point 1 to point 2 (body frame)."""
    if len(args) == 8:
        return "error"  # the mission-pad form: no pad in sight
    values = ints(args, 7)
    if values is None:
        return "error"
    *coordinates, speed = values
    p1, p2 = coordinates[:3], coordinates[3:]
    if not (all(-500 <= v <= 500 for v in coordinates) and 10 <= speed <= 60):
        return "out of range"
    if all(abs(v) <= 20 for v in p1) or all(abs(v) <= 20 for v in p2):
        return "out of range"
    arc = arc_through(p1, p2)
    if arc is None:
        return "error"  # the three points make no circle
    radius, angle, point_at = arc
    if not 50 <= radius <= 1000:
        return "error"  # the SDK's radius range: 0.5 m to 10 m
    start = body.pose.copy()

    def where(share: float) -> Point3:
        forward, left, up = point_at(share)
        dx, dy = start.body_to_map(forward, left)
        return start.x + dx, start.y + dy, start.z + up

    if where(1.0)[2] < 10:
        return "error"
    return Motion(start, radius * angle / speed, path=where)


MOTIONS: dict[str, MotionOf] = {
    "takeoff": _takeoff,
    "land": _land,
    "cw": _turn(1),
    "ccw": _turn(-1),
    "flip": _flip,
    "curve": _curve,
    "go": _go,
    **{verb: _move(verb) for verb in BODY_MOVES},
}
"""The motion commands: verb -> the ``Motion`` it makes of the body as it is, or a Tello's refusal."""


def motion_of(body: TelloBody, verb: str, args: list[str]) -> Motion | str:
    """The motion ``verb args`` asks of ``body``, or the reply that refuses it."""
    if body.busy:
        return "error busy"  # Chosen: one motion at a time (a Tello's own wording is not documented)
    if verb != "takeoff":
        if not body.flying:
            return "error Motor stop"
        body.rc = (0, 0, 0, 0)  # a command takes the sticks over
    return MOTIONS[verb](body, args)


def rc_values(args: list[str]) -> tuple[int, int, int, int] | None:
    """``rc a b c d``'s stick values (None: malformed or out of range, ignored as a Tello ignores it)."""
    values = ints(args, 4)
    if values is None or not all(-100 <= v <= 100 for v in values):
        return None
    return values[0], values[1], values[2], values[3]


# ---------------------------------------------------------------------- arithmetic
def arc_through(p1: list[int], p2: list[int]) -> tuple[float, float, Callable[[float], Point3]] | None:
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

    def point_at(share: float) -> Point3:
        theta = swept * share
        x, y, z = (
            c + radius * (math.cos(theta) * uu + math.sin(theta) * vv) for c, uu, vv in zip(centre, u, v, strict=True)
        )
        return x, y, z

    return radius, swept, point_at


def _dot(a: list[float], b: list[float]) -> float:
    return sum(x * y for x, y in zip(a, b, strict=True))


def _cross(a: list[float], b: list[float]) -> list[float]:
    return [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]]


def ints(args: list[str], count: int) -> list[int] | None:
    """``count`` whole numbers, or None (a wrong count or a word that is not one)."""
    if len(args) != count:
        return None
    try:
        return [int(a) for a in args]
    except ValueError:
        return None
