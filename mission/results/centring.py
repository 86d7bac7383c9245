"""How far each saved picture is from its cell's centre: the frame registered against ``map.png``.

What a person checks by eye on the report's mosaic, as a number: each frame is registered
(``mission.flight.localise.register``, the flight's own method) from the cell's centre at the
sensing height; the offset it finds is how far from the centre the picture was taken. A frame
that cannot be registered counts as infinitely far (it shows no part of its cell that it should).
"""

from __future__ import annotations

import math
from pathlib import Path
from typing import Any

import numpy as np
from PIL import Image

from swarmsense.mission.flight.localise import register
from swarmsense.mission.model.grid import Grid
from swarmsense.mission.model.mission_file import Mission
from swarmsense.mission.model.sensing_image import camera_scene


def frame_offsets(run_dir: Path, mission: Mission, visits: list[dict[str, Any]]) -> list[float]:
    """The offset (cm) of each visit's frame (``frame``: a path relative to ``run_dir``) from its cell's centre."""
    with Image.open(run_dir / "map.png") as picture:
        scene = camera_scene(mission, np.asarray(picture.convert("L")))
    grid, height = Grid.of(mission.map), mission.map.sensing_height_cm
    offsets = []
    for visit in visits:
        with Image.open(run_dir / visit["frame"]) as frame:
            image = np.asarray(frame.convert("L"))
        fix = register(image, scene, grid.centre_cm(int(visit["cell"])), 0.0, height)
        offsets.append(fix.offset_cm if fix.registered and fix.offset_cm is not None else math.inf)
    return offsets
