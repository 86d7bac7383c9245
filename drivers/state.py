"""The Tello state packet, parsed and stamped with its arrival time.

A Tello sends ``key:value;`` pairs about 10 times a second. The driver never trusts a value
without its age: a drone that stopped sending is noticed by its state going stale.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

STATE_FIELDS = (
    "mid", "x", "y", "z", "pitch", "roll", "yaw", "vgx", "vgy", "vgz",
    "templ", "temph", "tof", "h", "bat", "baro", "time", "agx", "agy", "agz",
)  # fmt: skip


class StateError(ValueError):
    """A datagram that is not a Tello state packet."""


@dataclass(frozen=True)
class DroneState:
    """One state packet: height (cm), battery (%), motor time (s), ... and when it arrived."""

    height_cm: int
    battery: int
    tof_cm: int
    motor_time_s: int
    temperature_c: tuple[int, int]
    values: dict[str, float] = field(repr=False)
    received: float = field(default_factory=time.monotonic)

    def age(self, now: float | None = None) -> float:
        return (time.monotonic() if now is None else now) - self.received

    def pad(self) -> tuple[int, float, float, float] | None:
        """(pad, x, y, z): the mission pad in sight and the drone's position in its frame (cm), or None."""
        mid = int(self.values.get("mid", -2))
        if mid < 1:
            return None
        return mid, self.values.get("x", 0.0), self.values.get("y", 0.0), self.values.get("z", 0.0)


def parse_state(datagram: bytes | str, received: float | None = None) -> DroneState:
    """``mid:-1;x:0;...;bat:87;...\\r\\n`` -> ``DroneState``; ``StateError`` if it is not one."""
    try:
        text = datagram.decode("ascii") if isinstance(datagram, bytes) else datagram
    except UnicodeDecodeError as exc:
        raise StateError(f"not ASCII: {exc}") from None
    values: dict[str, float] = {}
    for pair in text.strip().split(";"):
        if not pair:
            continue
        key, sep, raw = pair.partition(":")
        if not sep:
            raise StateError(f"no ':' in {pair[:20]!r}")
        if key == "mpry":
            continue  # three comma-separated mission-pad angles; not used
        try:
            values[key] = float(raw)
        except ValueError:
            raise StateError(f"{key}: {raw[:20]!r} is not a number") from None
    missing = [k for k in ("h", "bat", "tof", "time") if k not in values]
    if missing:
        raise StateError(f"missing {', '.join(missing)}")
    return DroneState(
        height_cm=int(values["h"]),
        battery=int(values["bat"]),
        tof_cm=int(values["tof"]),
        motor_time_s=int(values["time"]),
        temperature_c=(int(values.get("templ", 0)), int(values.get("temph", 0))),
        values=values,
        received=time.monotonic() if received is None else received,
    )


@dataclass(frozen=True)
class StatePacket:
    """A state packet to send, in the Tello SDK's format (``text``): what the emulator reports.

    Without mission pads (``mon``) a Tello reports ``mid:-2`` and ``x/y/z -200``; with pads on
    and none in sight, ``mid:-1`` and ``-100``; with one in sight (``pad``: its number and the
    drone's x, y, z in its frame) those, and ``mpry`` the yaw to it. ``baro`` is absolute (metres
    above sea level).
    """

    height_cm: int
    battery: int
    motor_time_s: int
    yaw: int = 0
    tof_cm: int | None = None
    pads: bool = False
    pad: tuple[int, int, int, int] | None = None
    pitch: int = 0
    roll: int = 0
    velocity_dm_s: tuple[int, int, int] = (0, 0, 0)
    temperature_c: tuple[int, int] = (60, 62)
    baro_m: float | None = None
    acceleration_mg: tuple[float, float, float] = (0.0, 0.0, -1000.0)

    def text(self) -> str:
        height_cm = self.height_cm
        tof = self.tof_cm if self.tof_cm is not None else max(10, height_cm)
        mid, pad = (-1, -100) if self.pads else (-2, -200)
        x = y = z = pad
        mpry = "0,0,0"
        if self.pads and self.pad is not None:
            mid, x, y, z = self.pad
            mpry = f"0,0,{self.yaw}"
        vgx, vgy, vgz = self.velocity_dm_s
        agx, agy, agz = self.acceleration_mg
        baro = self.baro_m if self.baro_m is not None else height_cm / 100
        templ, temph = self.temperature_c
        return (
            f"mid:{mid};x:{x};y:{y};z:{z};mpry:{mpry};pitch:{self.pitch};roll:{self.roll};yaw:{self.yaw};"
            f"vgx:{vgx};vgy:{vgy};vgz:{vgz};templ:{templ};temph:{temph};"
            f"tof:{tof};h:{height_cm};bat:{self.battery};baro:{baro:.2f};time:{self.motor_time_s};"
            f"agx:{agx:.2f};agy:{agy:.2f};agz:{agz:.2f};\r\n"
        )
