"""Missions larger than the paper's: a fleet of any size on a map that grows with it.

Researchers try an algorithm on many more emulated drones than they own. ``scaled_mission``
writes the TOML of such a mission (``swarmsense init FILE --drones N``, ``bench/scale.py``):
the paper's cell size (42 x 29.5 cm) on a grid of about one cell per drone, the same
requirement on every cell but the base, plans sized so that the fleet's supply brackets the
demand, emulated drones (hosts left out: each gets one when its fleet starts) and, with several
drones in the air, pads on rings around the map (``Mission._lay_out_pads``) inside a geofence wide enough to hold them.
"""

from __future__ import annotations

import math

from swarmsense.mission.model.mission_file import PAD_SPACING, ExecutionSpec, pad_points

CELL_CM = (42.0, 29.5)
"""The paper's cell (168 x 118 cm in 4 x 4)."""
MAX_DRONES = 4000
"""The largest fleet ``init --drones`` writes (a host's processes and loopback blocks hold many more)."""


def grid_for(drones: int) -> tuple[int, int]:
    """About one cell per drone (a larger map would ask more than the fleet can sense), as
    square as the count allows, at least 2 x 2."""
    rows = max(2, round(math.sqrt(drones)))
    cols = max(2, math.ceil(drones / rows))
    return rows, cols


def scaled_mission(
    drones: int,
    grid: tuple[int | None, int | None] = (None, None),
    requirement_s: float = 60.0,
    max_airborne: int = 1,
    mission_id: str | None = None,
    driver: str = "emulator",
) -> str:
    """The TOML text of a mission with ``drones`` drones (ids 1..N) on a ``grid`` of rows x cols
    (either None: the size ``grid_for`` gives the fleet).

    Each cell but the base requires ``requirement_s`` hover seconds. Plans visit 4 to 6 cells
    for ``requirement_s / 5`` s each, so the fleet's least and largest supply (4 and 6 visits per
    drone) bracket a demand of about 5 visits per cell with one cell per drone (from about ten drones:
    a smaller fleet cannot cover even the 2 x 2 map).
    """
    if not 1 <= drones <= MAX_DRONES:
        raise ValueError(f"--drones: {drones} is outside 1..{MAX_DRONES}")
    default_rows, default_cols = grid_for(drones)
    rows, cols = grid[0] or default_rows, grid[1] or default_cols
    if not (1 <= rows <= 64 and 1 <= cols <= 64):
        raise ValueError(f"--grid: {rows} x {cols} is outside 1..64 x 1..64")
    width, height = CELL_CM[0] * cols, CELL_CM[1] * rows
    requirements = [0.0] + [requirement_s] * (rows * cols - 1)
    hover = requirement_s / 5
    margin = ExecutionSpec().geofence_margin_cm
    if max_airborne > 1:
        # Rings of pads every PAD_SPACING separations outward from half the margin: widen the fence
        # until they hold the fleet.
        spacing = PAD_SPACING * ExecutionSpec().separation_cm
        while len(pad_points(width, height, margin, spacing)) < drones:
            margin += spacing
    # The last trips wait for every wave ahead of them: ~400 drone s each, ten in the air at once.
    waves = math.ceil(drones / max_airborne)
    wait_timeout = max(3600, 600 * waves)
    values = ", ".join(f"{r:g}" for r in requirements)
    fleet = "\n".join(f"  {{ id = {k + 1} }}," for k in range(drones))
    name = mission_id or f"scale{drones}"
    return f"""\
# {drones} drones on a {rows} x {cols} map (swarmsense init --drones {drones}): the paper's cells,
# {requirement_s:g} s on every cell but the base, plans of 4-6 cells of {hover:g} s.
[mission]
id = "{name}"

[map]
width_cm = {width:g}
height_cm = {height:g}
rows = {rows}
cols = {cols}
base_cell = 0
requirements = [{values}]

[plans]
count = 16
min_cells = {min(4, rows * cols - 1)}
max_cells = {min(6, rows * cols - 1)}
hover_seconds = {hover:g}
seed = 1

[epos]
iterations = 40
children = 2

[execution]
max_airborne = {max_airborne}
geofence_margin_cm = {margin:g}
wait_timeout_s = {wait_timeout}

[fleet]
driver = "{driver}"
drones = [
{fleet}
]
"""
