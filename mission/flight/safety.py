"""The safety rules of a trip: the geofence every ``go`` is checked against before it is sent,
the named preflight checks, and the stop that ends a trip on purpose (not a drone failure)."""

from __future__ import annotations

import math
from dataclasses import dataclass

from swarmsense.drivers.base import DroneError


class SafetyStop(DroneError):
    """The flight was ended on purpose (land-all, battery reserve): not a drone failure."""


@dataclass(frozen=True)
class Geofence:
    """The map's bounds plus a margin (cm, map frame): no move may end outside them, but near the
    drone's own pad (``home``), which a large fleet's outer ring of pads puts on the margin itself:
    a move home, rounded to whole cm or corrected by a fix, ended half a centimetre beyond it."""

    width_cm: float
    height_cm: float
    margin_cm: float
    home: tuple[float, float] | None = None

    HOME_CM = 5.0
    """How near its pad a move may end outside the bounds."""

    def check(self, x_cm: float, y_cm: float) -> None:
        m = self.margin_cm
        near_home = self.home is not None and math.dist(self.home, (x_cm, y_cm)) <= self.HOME_CM
        if not near_home and not (-m <= x_cm <= self.width_cm + m and -m <= y_cm <= self.height_cm + m):
            raise DroneError(
                f"geofence: a move to ({x_cm:.0f}, {y_cm:.0f}) cm would leave the map "
                f"({self.width_cm:g} x {self.height_cm:g} cm, margin {m:g} cm); not sent"
            )


class PreflightFailed(DroneError):
    """A named preflight check failed (``check`` is its name)."""

    def __init__(self, check: str, detail: str) -> None:
        super().__init__(f"preflight {check}: {detail}")
        self.check = check
