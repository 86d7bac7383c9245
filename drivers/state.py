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


def format_state(height_cm: int, battery: int, motor_time_s: int, yaw: int = 0, tof_cm: int | None = None) -> str:
    """A state packet in the Tello SDK's format (what the emulator sends)."""
    tof = tof_cm if tof_cm is not None else max(10, height_cm)
    return (
        f"mid:-1;x:0;y:0;z:0;mpry:0,0,0;pitch:0;roll:0;yaw:{yaw};vgx:0;vgy:0;vgz:0;templ:60;temph:62;"
        f"tof:{tof};h:{height_cm};bat:{battery};baro:{height_cm / 100:.2f};time:{motor_time_s};"
        f"agx:0.00;agy:0.00;agz:-1000.00;\r\n"
    )
