"""Tello EDU mission pads on the floor: which one a drone sees, and where it is from it (pure).

A mission pad is a card with a number (1-8) that the EDU's downward camera recognises once
``mon`` is on (``mdirection 0``: the downward camera). The Mission Pad User Guide gives the
detection: from 30 to 120 cm above the pad, over an area of 40 x 40 cm at 30 cm that grows to
100 x 100 cm at 120 cm (so a drone at 40 cm sees a pad within 23 cm on either axis), 20 Hz with
one camera. While it sees one, the state's ``mid`` is its number and ``x``, ``y``, ``z`` the
drone's position in the pad's frame (cm), and ``go x y z speed m<id>`` flies to a point of that
frame: a fix and a correction in one command, for drones that have no video (station mode).

The pad's frame here: ``x`` along the map's +y (the way a drone faces before takeoff), ``y``
along the map's -x (its left), ``z`` up; a pad lies with its rocket pointing along the map's +y.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

PAD_LOWEST_CM = 30.0
PAD_HIGHEST_CM = 120.0
"""Heights between which the downward camera recognises a pad (Mission Pad User Guide)."""
PAD_VIEW_CM = ((30.0, 40.0), (120.0, 100.0))
"""(height, side of the square seen) at the two ends of the range, linear between (the guide)."""
ANCHORED_SD_CM = 1.0
"""How far a ``go ... m<id>`` ends from its point (sd per axis, cut at 2 sd): the drone flies by
the pad it sees, so its error does not grow with the way. Assumed: no measurement was found."""
PAD_REACH_CM = 71.0
"""The farthest a drone that recognises a pad can be from it (the corner of the 100 x 100 cm square
seen from 120 cm): what a ``go ... m<id>``'s way may add to the point's distance from the pad."""
NO_MARKER = "error No valid marker"
"""A pad command without the pad in sight (``go ... m<id>``, ``jump``): tello-asyncio #4."""


@dataclass(frozen=True)
class MissionPad:
    """Pad ``id`` (1-8) lying at (``x_cm``, ``y_cm``) of the map frame."""

    id: int
    x_cm: float
    y_cm: float


def view_half_cm(height_cm: float) -> float | None:
    """Half the side of the square of floor in which a pad is recognised from ``height_cm`` (None: out of range)."""
    if not PAD_LOWEST_CM <= height_cm <= PAD_HIGHEST_CM:
        return None
    (h0, s0), (h1, s1) = PAD_VIEW_CM
    return (s0 + (s1 - s0) * (height_cm - h0) / (h1 - h0)) / 2.0


def to_pad(pad: MissionPad, x_cm: float, y_cm: float) -> tuple[float, float]:
    """A map point in ``pad``'s frame (x along the map's +y, y along its -x)."""
    return y_cm - pad.y_cm, -(x_cm - pad.x_cm)


def from_pad(pad: MissionPad, x: float, y: float) -> tuple[float, float]:
    """A point of ``pad``'s frame on the map."""
    return pad.x_cm - y, pad.y_cm + x


def seen(pads: tuple[MissionPad, ...], x_cm: float, y_cm: float, height_cm: float) -> MissionPad | None:
    """The pad the downward camera recognises from (x, y, height): the nearest one in view, or None."""
    half = view_half_cm(height_cm)
    if half is None:
        return None
    in_view = [p for p in pads if abs(p.x_cm - x_cm) <= half and abs(p.y_cm - y_cm) <= half]
    return min(in_view, key=lambda p: (math.hypot(p.x_cm - x_cm, p.y_cm - y_cm), p.id), default=None)
