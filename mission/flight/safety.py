"""The safety rules of a trip: the geofence every ``go`` is checked against before it is sent,
the named preflight checks, and the stop that ends a trip on purpose (not a drone failure)."""

from __future__ import annotations

from dataclasses import dataclass

from swarmsense.drivers.base import DroneError


class SafetyStop(DroneError):
    """The flight was ended on purpose (land-all, battery reserve): not a drone failure."""


@dataclass(frozen=True)
class Geofence:
    """The map's bounds plus a margin (cm, map frame): no move may end outside them."""

    width_cm: float
    height_cm: float
    margin_cm: float

    def check(self, x_cm: float, y_cm: float) -> None:
        m = self.margin_cm
        if not (-m <= x_cm <= self.width_cm + m and -m <= y_cm <= self.height_cm + m):
            raise DroneError(
                f"geofence: a move to ({x_cm:.0f}, {y_cm:.0f}) cm would leave the map "
                f"({self.width_cm:g} x {self.height_cm:g} cm, margin {m:g} cm); not sent"
            )


class PreflightFailed(DroneError):
    """A named preflight check failed (``check`` is its name)."""

    def __init__(self, check: str, detail: str) -> None:
        super().__init__(f"preflight {check}: {detail}")
        self.check = check
