"""The sensing map's geometry: cell ids, centres and distances (a pure domain model)."""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass

from swarmsense.mission.model.mission_file import MapSpec, Mission


@dataclass(frozen=True)
class Grid:
    """Cell id = row * cols + col; row 0 holds the base in the paper. Centres in cm."""

    rows: int
    cols: int
    width_cm: float
    height_cm: float

    @classmethod
    def of(cls, spec: MapSpec) -> Grid:
        return cls(spec.rows, spec.cols, spec.width_cm, spec.height_cm)

    @property
    def cells(self) -> int:
        return self.rows * self.cols

    def row_col(self, cell: int) -> tuple[int, int]:
        if not 0 <= cell < self.cells:
            raise ValueError(f"cell {cell} is outside the {self.rows} x {self.cols} grid")
        return divmod(cell, self.cols)

    def centre_cm(self, cell: int) -> tuple[float, float]:
        """(x, y) of the cell centre: x along the columns (width), y along the rows (height)."""
        row, col = self.row_col(cell)
        return ((col + 0.5) * self.width_cm / self.cols, (row + 0.5) * self.height_cm / self.rows)

    def distance_m(self, a: int, b: int) -> float:
        (xa, ya), (xb, yb) = self.centre_cm(a), self.centre_cm(b)
        return math.hypot(xa - xb, ya - yb) / 100.0

    def distances_with(self, pad: tuple[float, float] | None) -> Callable[[int, int], float]:
        """``distance_m`` where the index ``PAD`` is the point ``pad`` (cm); without one, ``distance_m``."""
        if pad is None:
            return self.distance_m

        def distance(a: int, b: int) -> float:
            (xa, ya) = pad if a == PAD else self.centre_cm(a)
            (xb, yb) = pad if b == PAD else self.centre_cm(b)
            return math.hypot(xa - xb, ya - yb) / 100.0

        return distance

    def tour_ends(self, base_cell: int, pad: tuple[float, float] | None) -> tuple[int, Callable[[int, int], float]]:
        """Where a trip's tour starts and ends (the index ``PAD`` for a drone's own pad, else the base
        cell) and the distances it is measured with: the one rule for plans and for the accounting."""
        return (base_cell, self.distance_m) if pad is None else (PAD, self.distances_with(pad))


PAD = -1
"""The index that stands for a drone's own pad in a tour (not a cell)."""


def own_pad(mission: Mission, drone: int) -> tuple[float, float] | None:
    """Drone ``drone``'s pad if it has one of its own (given, or laid out for parallel trips); None
    when it starts from the base cell's centre like the paper's drones (the tours are then the
    paper's, bit for bit)."""
    if drone not in mission.fleet.ids:
        return None
    return mission.fleet.entry(drone).pad_cm


def pad_cm(mission: Mission, drone: int) -> tuple[float, float]:
    """Where drone ``drone`` takes off and lands (map frame): its own pad, or the base cell's centre."""
    pad = own_pad(mission, drone)
    return pad if pad is not None else Grid.of(mission.map).centre_cm(mission.map.base_cell)
