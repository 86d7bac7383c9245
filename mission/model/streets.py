"""The generated city map's layout: its picture's size, and where its blocks and streets are.

``sensing_image.city_map`` draws the map from these cuts; the built-in traffic
(``mission.model.traffic``) drives its straight streets. One seeded sequence for both, so that the
vehicles are on the roads the camera shows. Nothing here knows a mission: plain sizes in, plain
geometry out (the mission file itself asks the traffic for requirements).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PX_PER_CM = 5.0
LONGEST_PX = 2400
SEED = 2022
UNITS = 40
"""The map's longer side is 40 units (~4 cm each on the paper's map): blocks are 4-9 units."""
STREET_UNITS = 0.9


def picture_size(width_cm: float, height_cm: float) -> tuple[int, int]:
    """(width, height) in pixels: 5 px per cm, at most 2400 px along the longer side."""
    scale = min(PX_PER_CM, LONGEST_PX / max(width_cm, height_cm))
    return max(32, round(width_cm * scale)), max(32, round(height_cm * scale))


def street_cuts(rng: np.random.Generator, size: tuple[int, int]) -> tuple[list[float], list[float]]:
    """Where the city's blocks end (pixels, from the picture's left and top edges): the streets run
    along every cut but the first and last. The first draws of ``rng``: ``city_streets`` repeats them."""
    unit = max(size) / UNITS
    return _cuts(rng, size[0], unit * 4, unit * 9), _cuts(rng, size[1], unit * 4, unit * 9)


def _cuts(rng: np.random.Generator, length: int, shortest: float, longest: float) -> list[float]:
    cuts = [0.0]
    while cuts[-1] < length:
        cuts.append(cuts[-1] + rng.uniform(shortest, longest))
    cuts[-1] = float(length)
    return cuts


@dataclass(frozen=True)
class Streets:
    """The generated city's straight streets in the map frame (cm): the vertical ones' x, the
    horizontal ones' y, and how wide a street is (the diagonal avenues are not among them)."""

    xs_cm: tuple[float, ...]
    ys_cm: tuple[float, ...]
    width_cm: float


def city_streets(width_cm: float, height_cm: float) -> Streets:
    """The streets of the generated map of a ``width_cm`` x ``height_cm`` mission."""
    size = picture_size(width_cm, height_cm)
    xs, ys = street_cuts(np.random.default_rng(SEED), size)
    per_x, per_y = size[0] / width_cm, size[1] / height_cm
    street_px = int(max(size) / UNITS * STREET_UNITS)
    return Streets(
        tuple(x / per_x for x in xs[1:-1]),
        tuple(height_cm - y / per_y for y in ys[1:-1]),  # (rows count from the top)
        street_px / min(per_x, per_y),
    )
