"""Where a drone really is, from its downward frame and the known sensing map; and how to get back.

A Tello ends a ``go`` a few per cent off, and hovers that wander (``docs/tello-facts.md``,
"Imperfections"). Dead reckoning adds those up leg after leg, until a frame shows the
neighbouring cell. Before it senses a cell the flight therefore registers one frame against the
picture the map should look like from where the drone believes it is (``register``): the offset
and turn that make them match are the drone's error, the estimate is its position and heading.

The method, and why (numpy: ``flight.image_match``, the published methods that OpenCV's
``pyrDown``, ``matchTemplate`` and ``findTransformECC`` implement, without OpenCV's 71 MB in
every flying agent process):

1. The expected view is rendered wider on every side by the drone's position uncertainty
   (``search_window``), at the frame's scale (from the measured height: a Tello's time-of-flight
   sensor), by the same geometry the emulator's camera uses (``drivers.downward``).
2. **Template matching** (normalised cross-correlation, at half resolution) finds the frame in it:
   a global search over the whole window, which a local method would miss from 10 cm off.
3. **ECC** (Evangelidis and Psarakis' enhanced correlation coefficient, a Euclidean warp: turn
   and shift) refines it from there to a fraction of a pixel (at half resolution as well, on every
   second pixel: within 0.04 cm of the full-resolution answer), and its correlation
   coefficient is the registration's quality. Feature matching (ORB) was the alternative: it needs corners that
   a blurred 320x240 frame of a printed map has few of, and gives no sub-pixel shift.

A frame that cannot be registered (plain floor, a blur, a poor match) says why; the flight then
goes on by dead reckoning. The decisions around it (``Correction``) are pure: what to fly, when.
"""

from __future__ import annotations

import math
import time
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from swarmsense.drivers.base import MIN_GO_CM
from swarmsense.drivers.downward import DOWNWARD_SIZE, CameraScene, axes, render_downward

SEARCH_CM = 20.0
"""How far from the believed position a frame is looked for at least: with a fix at every cell the
drone is rarely more than one leg (at most 5 % of ~60 cm, and the hover's drift) off."""
SEARCH_MARGIN_CM = 5.0
"""How much wider than the drone's position uncertainty the window is (``search_window``)."""
MAX_SEARCH_CM = 45.0
"""The widest window: 1.3 times the Tello profile's worst dead reckoning over a trip without fixes
(30 cm over the paper's mission, and the hold that follows). Wider, the rendered view grows past
1,300 pixels a side and a wrong match on a repeating map gets likelier than a right one far off."""
MIN_QUALITY = 0.6
"""The least ECC correlation coefficient taken as a fix (1 is a perfect match; over the paper's
map a right match scores 0.8-0.99, a wrong one rarely 0.5)."""
MIN_CONTRAST = 4.0
"""Frames whose grey levels vary less than this (sd) show plain floor: nothing to register."""
BUMP_CM = MIN_GO_CM + 1
"""A correction smaller than a Tello can fly (every axis of a ``go`` within 20 cm) goes up this
much while it shifts, then comes down: the only motion that stays in the drone's own cell."""
REFIX_S = 5.0
"""A drone that localises and waits for the airspace looks again this many drone seconds after its
last look, and flies back if it drifted: a wait's wander never adds up."""
CORRECTION_SPEED_CM_S = 20
"""The correction's ``go`` speed: twice the paper's 10 cm/s (a short hop, seconds saved per cell)."""


@dataclass(frozen=True)
class Fix:
    """What one frame said of the drone's pose (map frame), or why it said nothing."""

    registered: bool
    x_cm: float | None = None
    y_cm: float | None = None
    yaw_deg: float | None = None
    quality: float = 0.0
    """ECC correlation coefficient of the final match (0 when none was found)."""
    offset_cm: float | None = None
    """Distance from where the drone believed it was."""
    reason: str | None = None
    """Why the frame gave no fix: "plain", "no match", "no frame", "no video: ..."."""
    ms: float = 0.0
    """Milliseconds the registration took (this host's CPU)."""
    by: str = "frame"
    """What gave it: the downward frame, or a mission pad ("pad 3")."""

    @property
    def position(self) -> tuple[float, float] | None:
        return None if self.x_cm is None or self.y_cm is None else (self.x_cm, self.y_cm)

    def to_json(self) -> dict[str, Any]:
        record = asdict(self)
        for key in ("x_cm", "y_cm", "yaw_deg", "offset_cm"):
            if record[key] is not None:
                record[key] = round(record[key], 2)
        record["quality"], record["ms"] = round(self.quality, 4), round(self.ms, 1)
        return record


def missing(reason: str) -> Fix:
    return Fix(False, reason=reason)


def search_window(uncertainty_cm: float, relook: int = 0) -> float:
    """How far from its belief a drone's frame is looked for: its position uncertainty (the bounds
    added up since its last fix) and a margin, within ``SEARCH_CM``..``MAX_SEARCH_CM``; a look
    after ``relook`` failed ones at the same place, half as wide again each time (up to the widest).

    A drone that hovered 30 s at a cell drifted further than the bounds say (the Tello profile's
    wander, 0.3 cm/s sd per axis, reaches 0.85 cm/s at 2 sd; the bounds count 0.5): 31 cm off, its
    three looks in a 25 cm window failed alike, and it landed where it was ("position lost", the
    charging example at x10); the second look in a wider one finds it.

    A fixed window lost drones: one held 40 s while the swarm re-planned drifted 21.6 cm, its right
    match (quality 0.989) fell outside a 20 cm window, every fix after it failed, and it flew on
    40 cm off its claims until another drone came within 22.8 cm of it (a CI run of
    ``test_parallel_flights``; a chaos campaign's 3,851 fixes had 9 such matches, 24-30 cm off).
    """
    return min(MAX_SEARCH_CM, max(SEARCH_CM, uncertainty_cm + SEARCH_MARGIN_CM) * (1.0 + 0.5 * relook))


def register(
    frame: np.ndarray, scene: CameraScene, belief: tuple[float, float], yaw_deg: float, height_cm: float,
    search_cm: float = SEARCH_CM,
) -> Fix:  # fmt: skip
    """Where the drone that took ``frame`` (grey 320x240, from ``height_cm``) is, believing itself at
    ``belief`` heading ``yaw_deg``, looked for within ``search_cm`` of it: a ``Fix``. Pure but for
    the clock; never raises for a bad frame."""
    from swarmsense.mission.flight.image_match import NoConvergence, best_offset, halve, refine

    began = time.perf_counter()
    if frame.shape != DOWNWARD_SIZE[::-1]:
        return missing(f"not a downward frame ({frame.shape[1]}x{frame.shape[0]})")
    if float(frame.std()) < MIN_CONTRAST:
        return missing("plain")
    span_x, span_y = scene.cm_per_px(height_cm)
    pad = math.ceil(search_cm / min(span_x, span_y))
    expected = render_downward(scene, belief[0], belief[1], height_cm, yaw_deg, pad)
    small_expected, small_frame = halve(expected), halve(frame)
    col, row, _ = best_offset(small_expected, small_frame)
    try:  # at half resolution too: a quarter of the work, within 0.03 cm of the full one's answer
        quality, found = refine(small_frame, small_expected, (col, row))
    except NoConvergence:  # a frame that matches nothing well
        return Fix(False, reason="no match", ms=1000 * (time.perf_counter() - began))
    seen_warp = _full_resolution(np.asarray(found, dtype=np.float64))
    centre = np.array([(DOWNWARD_SIZE[0] - 1) / 2, (DOWNWARD_SIZE[1] - 1) / 2, 1.0])
    seen = seen_warp @ centre  # the frame's centre, in the expected view's pixels
    du, dv = seen[0] - (centre[0] + pad), seen[1] - (centre[1] + pad)
    forward, right = axes(yaw_deg)
    x = belief[0] + du * span_x * right[0] - dv * span_y * forward[0]
    y = belief[1] + du * span_x * right[1] - dv * span_y * forward[1]
    turn = math.degrees(math.atan2(float(seen_warp[1, 0]), float(seen_warp[0, 0])))
    offset = math.hypot(x - belief[0], y - belief[1])
    ms = 1000 * (time.perf_counter() - began)
    if quality < MIN_QUALITY or offset > search_cm:
        return Fix(False, x, y, yaw_deg + turn, float(quality), offset, "no match", ms)
    return Fix(True, x, y, yaw_deg + turn, float(quality), offset, None, ms)


def _full_resolution(warp: np.ndarray) -> np.ndarray:
    """A Euclidean warp found between half-resolution images (``pyrDown``) as one between the full
    ones: half-resolution pixel ``h`` is full-resolution ``2 h + 0.5``, so the turn stays and the
    shift becomes ``2 t + 0.5 (1 - R) (1, 1)``."""
    full = warp.copy()
    turn = warp[:, :2]
    full[:, 2] = 2.0 * warp[:, 2] + 0.5 * (np.ones(2) - turn @ np.ones(2))
    return full


@dataclass(frozen=True)
class Correction:
    """The small motion back to the cell: a ``go`` (forward, left, up) in the drone's own frame,
    then ``down`` by the same height (0: none needed)."""

    forward: int
    left: int
    up: int

    @property
    def moves(self) -> bool:
        return bool(self.forward or self.left)


def correction(fix: Fix, target: tuple[float, float], tolerance_cm: float) -> Correction:
    """What takes the drone from the fix to ``target`` when it is off by more than ``tolerance_cm``.

    The displacement is turned into the drone's own frame by the heading the fix measured (a
    ``go`` is flown in it). A displacement a Tello can fly on its own (an axis beyond 20 cm) goes
    without the bump; a smaller one goes ``BUMP_CM`` up while it shifts.
    """
    position = fix.position
    if not fix.registered or position is None or fix.yaw_deg is None:
        return Correction(0, 0, 0)
    dx, dy = target[0] - position[0], target[1] - position[1]
    if math.hypot(dx, dy) <= tolerance_cm:
        return Correction(0, 0, 0)
    forward_axis, right_axis = axes(fix.yaw_deg)
    forward = round(dx * forward_axis[0] + dy * forward_axis[1])
    left = -round(dx * right_axis[0] + dy * right_axis[1])
    if forward == 0 and left == 0:
        return Correction(0, 0, 0)
    up = 0 if max(abs(forward), abs(left)) > MIN_GO_CM else BUMP_CM
    return Correction(forward, left, up)
