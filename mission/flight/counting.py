"""How many vehicles a downward frame shows: background subtraction against the known empty map.

The method, and why. The camera looks straight down at a map the agent has (the empty map:
``sensing_image``); what differs from it is traffic. So:

1. **Align**: the frame is registered against the map (``localise.register``: the same template
   match and ECC that fixes the drone's position), which gives the pose the picture was taken
   from to a fraction of a pixel; then the height (the picture's scale) is searched around the
   measured one and the frame registered again at it, twice (``align``), and the empty map
   rendered from there.
2. **Subtract**: the absolute difference, smoothed over 3 x 3 pixels (the H.264 stream's block
   noise averages out), above ``DIFF_GREY`` grey levels and half the map's own contrast there is
   foreground (``foreground``: a lane marking a fraction of a pixel off is no vehicle).
3. **Clean**: an opening (a minimum, then a maximum, over ``OPENING_SHARE`` of a vehicle's
   width: 5 x 5 pixels at 40 cm) removes what is thinner than a vehicle: the seams a sub-pixel
   misalignment leaves along the map's sharp edges and its thin lane markings.
4. **Count**: each connected blob of at least ``MIN_SHARE`` of a vehicle's area counts as
   round(area / vehicle area) vehicles, at least one (two cars touching make one blob). A vehicle
   whose centre is in view shows at least half of itself, which is the rule the emulator's true
   count uses (``drivers.vehicles``).

A small learned detector (a YOLO or SSD that a package ships) was the alternative: it needs a
model download and a GPU-less 30-100 ms per frame, and top-down toy cars on a printed map are not
what it learned; with the background known, subtraction is exact where it can be, and fails in
ways one can name (a car the colour of its road; cars overlapping at a crossing).
"""

from __future__ import annotations

import asyncio
import time
from collections.abc import Awaitable, Callable
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np

from swarmsense.drivers.downward import CameraScene, render_downward
from swarmsense.mission.flight.localise import SEARCH_CM, Fix, register

DIFF_GREY = 28
MIN_ALIGNMENT = 0.9
"""The least registration quality (ECC coefficient) a background is subtracted at, after the
height is found: a right match over the paper's map with traffic scores 0.95-0.99; at 0.8 (a
frame registered at the wrong height) the map's edges differ by pixels and make dozens of false
blobs: no count, rather than a wrong one."""
MIN_SHARE = 0.5
EDGE_SHARE = 0.5
OPENING_SHARE = 0.75
"""The opening's side as a share of a vehicle's width in pixels (rounded down to an odd number)."""
TILE_PAD_CM = 4.0
"""How far a corner of the frame is looked for around where it should be: an emulated Tello hovered
at 35.6 cm where the flight read 40 (11 % low), which puts a corner's centre 1.5 cm off, and the
pose has its own error."""
TILE_CONTRAST = 4.0
TILE_SCORE = 0.5
ALIGN_ROUNDS = 3
SETTLED_SHARE = 0.003
"""Height, then pose, up to three times, until the height moves less than 0.3 %: the corners are
found to a pixel (their spread, 136 px, to 0.7 %), and from a better pose each time. A search for
the best-correlating height at a fixed pose was the alternative: a pose 0.2 cm off moved its
answer 0.6 cm (1.5 %) off the true height."""
REFINE_CM = 5.0
"""The registrations after the first look this far from its answer."""
RETRY_BELOW = 0.85
RETRY_HEIGHTS = (0.95, 1.05)
"""A first registration poorer than ``RETRY_BELOW`` is tried again from these shares of the height."""
MAX_BLOBS = 200
"""At most this many blobs are looked at in a frame (a frame that differs everywhere is no count)."""


@dataclass(frozen=True)
class Count:
    """What one frame said of the traffic under the drone, or why it said nothing."""

    vehicles: int | None
    reason: str | None = None
    """Why there is no count ("not aligned: no match", "foreground everywhere")."""
    blobs: int = 0
    ms: float = 0.0

    def to_json(self) -> dict[str, Any]:
        record = asdict(self)
        record["ms"] = round(self.ms, 2)
        return record


def count_vehicles(
    frame: np.ndarray, scene: CameraScene, belief: tuple[float, float], height_cm: float,
    vehicle_cm: tuple[float, float], first: Fix | None = None,
) -> Count:  # fmt: skip
    """The vehicles in ``frame`` (grey 320x240 from ``height_cm``, believed taken at ``belief``).

    ``first``: this frame's registration where the flight made one (its localisation's
    ``frame_fix``): the first alignment is then not done twice, unless it was a poor one."""
    began = time.perf_counter()
    given = first is not None and first.registered and first.quality >= RETRY_BELOW
    fix = first if given and first is not None else first_fix(frame, scene, belief, height_cm)
    if not fix.registered or fix.position is None:
        return Count(None, f"not aligned: {fix.reason}", ms=_ms(began))
    assert fix.yaw_deg is not None
    fix, height_cm = align(frame, scene, fix, height_cm)
    if not fix.registered or fix.position is None or fix.yaw_deg is None or fix.quality < MIN_ALIGNMENT:
        return Count(None, f"not aligned: {fix.reason or f'quality {fix.quality:.2f}'}", ms=_ms(began))
    background = render_downward(scene, fix.position[0], fix.position[1], height_cm, fix.yaw_deg)
    difference = np.abs(frame.astype(np.int16) - background.astype(np.int16)).astype(np.uint8)
    span_x, span_y = scene.cm_per_px(height_cm)
    area = vehicle_cm[0] * vehicle_cm[1] / (span_x * span_y)
    opening = max(3, int(OPENING_SHARE * vehicle_cm[1] / max(span_x, span_y)) // 2 * 2 + 1)
    areas = blob_areas(foreground(difference, background, opening), difference)
    if areas is None:
        return Count(None, "foreground everywhere", ms=_ms(began))
    big = [a for a in areas if a >= MIN_SHARE * area]
    return Count(sum(max(1, round(a / area)) for a in big), blobs=len(big), ms=_ms(began))


def first_fix(frame: np.ndarray, scene: CameraScene, belief: tuple[float, float], height_cm: float) -> Fix:
    """The frame registered from ``belief`` at ``height_cm``; a poor match (below ``RETRY_BELOW``)
    is looked for again from ``RETRY_HEIGHTS`` of it, the best kept: a drone 4 % lower than it read
    matched a wrong place at 0.70, and the corners then measure from the wrong place."""
    best = register(frame, scene, belief, 0.0, height_cm, SEARCH_CM)
    if best.quality >= RETRY_BELOW:
        return best
    for share in RETRY_HEIGHTS:
        again = register(frame, scene, belief, 0.0, height_cm * share, SEARCH_CM)
        if again.registered and again.quality > best.quality:
            best = again
    return best


def align(frame: np.ndarray, scene: CameraScene, fix: Fix, measured_cm: float) -> tuple[Fix, float]:
    """The frame's pose and height, each found with the other ``ALIGN_ROUNDS`` times: the height
    from how far apart the frame's corners lie in the map (``tile_height``), then the frame
    registered at that height (the shift found depends on the scale)."""
    height = measured_cm
    for _ in range(ALIGN_ROUNDS):
        assert fix.position is not None and fix.yaw_deg is not None
        before, height = height, tile_height(frame, scene, (*fix.position, fix.yaw_deg), height) or height
        found = register(frame, scene, fix.position, fix.yaw_deg, height, REFINE_CM)
        if not found.registered:
            return found, height
        fix = found
        if abs(height - before) < SETTLED_SHARE * before:
            break
    return fix, height


def tile_height(
    frame: np.ndarray, scene: CameraScene, pose: tuple[float, float, float], measured_cm: float
) -> float | None:
    """The height the frame was taken from, by its four corners (a third of it each way): each
    found in the empty map rendered (wider by ``TILE_PAD_CM``) from ``measured_cm``, the spread of
    where they were found against the spread of where they are in the frame is the scale (None:
    fewer than two found)."""
    from swarmsense.mission.flight.image_match import best_offset

    span = min(scene.cm_per_px(measured_cm))
    pad = int(np.ceil(TILE_PAD_CM / span))
    view = render_downward(scene, pose[0], pose[1], measured_cm, pose[2], pad).astype(np.float64)
    rows, cols = frame.shape
    high, wide = rows // 3, cols // 3
    found, placed = [], []
    for top in (0, rows - high):
        for left in (0, cols - wide):
            tile = frame[top : top + high, left : left + wide].astype(np.float64)
            if tile.std() < TILE_CONTRAST:
                continue
            col, row, score = best_offset(view, tile)
            if score >= TILE_SCORE:
                found.append((col + wide / 2, row + high / 2))
                placed.append((left + wide / 2 + pad, top + high / 2 + pad))
    if len(found) < 2:
        return None
    seen, where = np.asarray(found), np.asarray(placed)
    spread_seen = np.sqrt(((seen - seen.mean(axis=0)) ** 2).sum(axis=1).mean())
    spread_frame = np.sqrt(((where - where.mean(axis=0)) ** 2).sum(axis=1).mean())
    return measured_cm * float(spread_seen / spread_frame)


def _ms(began: float) -> float:
    return 1000 * (time.perf_counter() - began)


def foreground(difference: np.ndarray, background: np.ndarray, opening: int = 3) -> np.ndarray:
    """Where a frame differs from its ``background`` (``difference``: their absolute grey difference):
    smoothed, over ``DIFF_GREY`` plus ``EDGE_SHARE`` of the background's own contrast around each
    pixel (a tenth of a pixel's misalignment makes a sharp edge differ; a uniform road does not),
    then opened over ``opening`` x ``opening`` pixels (odd)."""
    from PIL import Image, ImageFilter

    smooth = np.asarray(Image.fromarray(difference, mode="L").filter(ImageFilter.BoxBlur(1)), dtype=np.int16)
    ground = background.astype(np.int16)
    edges = spread(ground, 3, np.maximum) - spread(ground, 3, np.minimum)
    mask = smooth > DIFF_GREY + EDGE_SHARE * edges
    return spread(spread(mask, opening, np.minimum), opening, np.maximum)


def spread(image: np.ndarray, size: int, pick: np.ufunc) -> np.ndarray:
    """The minimum (``np.minimum``) or maximum (``np.maximum``) over ``size`` x ``size`` pixels (odd)
    around each pixel, the edges repeated: two passes of shifted copies, a row's then a column's."""
    reach = size // 2
    out = image
    for axis in (0, 1):
        padded = np.pad(out, [(reach, reach) if a == axis else (0, 0) for a in (0, 1)], mode="edge")
        length = out.shape[axis]
        result = padded.take(range(0, length), axis=axis)
        for shift in range(1, size):
            result = pick(result, padded.take(range(shift, shift + length), axis=axis))
        out = result
    return out


def blob_areas(mask: np.ndarray, difference: np.ndarray) -> list[int] | None:
    """The area of each (4-)connected blob of ``mask`` (None: more than ``MAX_BLOBS``), in pixels:
    those around it (grown by 2) that differ by at least half its strongest difference. The blob
    itself is wider than its vehicle (the smoothing spreads a strong edge); half the contrast is
    where a vehicle's edge is, whatever its shade."""
    from PIL import Image, ImageDraw

    labels = Image.fromarray(np.where(mask, 255, 0).astype(np.uint8), mode="L").copy()  # (a copy: drawable)
    areas: list[int] = []
    for _ in range(MAX_BLOBS):
        pixels = np.asarray(labels)
        found = np.flatnonzero(pixels == 255)
        if found.size == 0:
            return areas
        row, col = divmod(int(found[0]), pixels.shape[1])
        ImageDraw.floodfill(labels, (col, row), 128, thresh=0)
        blob = np.asarray(labels) == 128
        rows, cols = np.nonzero(blob)
        top, left = max(0, rows.min() - 2), max(0, cols.min() - 2)
        window = (slice(top, rows.max() + 3), slice(left, cols.max() + 3))
        near = spread(blob[window], 5, np.maximum)
        strongest = float(np.percentile(difference[window][near], 95))
        areas.append(int(np.count_nonzero(near & (difference[window] >= strongest / 2))))
        labels.paste(0, mask=Image.fromarray(np.where(blob, 255, 0).astype(np.uint8), mode="L"))
    return None


class VehicleCounter:
    """A flight's vehicle counts: each sensed cell's frame counted off the event loop (a few tens
    of ms on this project's 2-core host, mostly its registration), against the localiser's map."""

    def __init__(self, vehicle_cm: tuple[float, float], scene: Callable[[], Awaitable[CameraScene]]) -> None:
        self.vehicle_cm = vehicle_cm
        self.scene = scene
        self.counted = 0
        self.failed = 0

    async def count(
        self, frame: np.ndarray, belief: tuple[float, float], height_cm: float, first: Fix | None = None
    ) -> Count:
        scene = await self.scene()
        count = await asyncio.to_thread(count_vehicles, frame, scene, belief, height_cm, self.vehicle_cm, first)
        if count.vehicles is None:
            self.failed += 1
        else:
            self.counted += 1
        return count
