"""The sensing map's geometry: cell ids, centres and distances (a pure domain model)."""

from __future__ import annotations

import math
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


def pad_cm(mission: Mission, drone: int) -> tuple[float, float]:
    """Drone ``drone``'s pad in the map frame: its ``pad_cm``, or the base cell's centre."""
    entry = mission.fleet.entry(drone)
    if entry.pad_cm is not None:
        return entry.pad_cm
    return Grid.of(mission.map).centre_cm(mission.map.base_cell)
