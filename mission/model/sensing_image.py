"""The sensing map as a picture: what the drones' downward cameras see.

The paper's map was A3 printouts of a city map laid on the floor. A mission may give its own
(``[map] image = "file.png"``, any size, stretched over the map); by default a deterministic
city-like picture is drawn (roads, blocks of buildings, parks, fine texture) in which every
cell looks different, so that a frame can be told to belong to its cell.

Orientation (the same everywhere: ``map.png`` in run folders, the emulator's camera): the
picture is the map seen from above with x (the columns) to the right and y (the rows) up, so
its **bottom-left** corner is cell 0's outer corner, the origin of the map frame.
"""

from __future__ import annotations

import itertools
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFilter

from swarmsense.drivers.downward import CameraScene
from swarmsense.drivers.vehicles import corners
from swarmsense.mission.model.mission_file import Mission, MissionError
from swarmsense.mission.model.streets import SEED, STREET_UNITS, UNITS, picture_size, street_cuts


def image_size(mission: Mission) -> tuple[int, int]:
    """(width, height) in pixels: 5 px per cm, at most 2400 px along the longer side."""
    return picture_size(mission.map.width_cm, mission.map.height_cm)


def sensing_image(mission: Mission) -> np.ndarray:
    """The map's picture, grey uint8 (rows x columns), covering exactly ``width_cm`` x ``height_cm``."""
    size = image_size(mission)
    if mission.map.image is not None:
        path = Path(mission.source_dir) / mission.map.image
        try:
            with Image.open(path) as picture:
                return np.asarray(picture.convert("L").resize(size, Image.Resampling.BILINEAR), dtype=np.uint8)
        except (OSError, ValueError) as exc:
            raise MissionError(f"map.image: {path}: cannot read it as an image ({exc})") from None
    return city_map(size, SEED)


def city_map(size: tuple[int, int], seed: int) -> np.ndarray:
    """A city map: irregular roads, blocks of buildings of many greys, a few parks, fine texture."""
    width, height = size
    rng = np.random.default_rng(seed)
    picture = Image.new("L", size, 205)
    draw = ImageDraw.Draw(picture)
    unit = max(width, height) / UNITS  # ~4 cm on the paper's map
    xs, ys = street_cuts(rng, size)
    for x0, x1 in itertools.pairwise(xs):
        for y0, y1 in itertools.pairwise(ys):
            inset = unit * 0.6
            box = (x0 + inset, y0 + inset, x1 - inset, y1 - inset)
            if box[2] - box[0] < 4 or box[3] - box[1] < 4:
                continue
            if rng.random() < 0.18:  # a park: dark, blotchy
                draw.rectangle(box, fill=int(rng.integers(95, 125)))
                for _ in range(int(rng.integers(6, 14))):
                    cx, cy = rng.uniform(box[0], box[2]), rng.uniform(box[1], box[3])
                    r = rng.uniform(unit * 0.3, unit * 1.1)
                    draw.ellipse((cx - r, cy - r, cx + r, cy + r), fill=int(rng.integers(60, 100)))
                continue
            draw.rectangle(box, fill=int(rng.integers(150, 215)))
            for _ in range(int(rng.integers(3, 9))):  # buildings
                bw, bh = rng.uniform(unit * 0.8, unit * 3.0), rng.uniform(unit * 0.8, unit * 3.0)
                bx, by = rng.uniform(box[0], max(box[0], box[2] - bw)), rng.uniform(box[1], max(box[1], box[3] - bh))
                draw.rectangle((bx, by, min(bx + bw, box[2]), min(by + bh, box[3])), fill=int(rng.integers(30, 250)))
    road = int(unit * STREET_UNITS)
    for x in xs[1:-1]:
        draw.line((x, 0, x, height), fill=70, width=road)
    for y in ys[1:-1]:
        draw.line((0, y, width, y), fill=70, width=road)
    for _ in range(2):  # avenues across
        draw.line((0, rng.uniform(0, height), width, rng.uniform(0, height)), fill=55, width=int(road * 1.3))
    for x in xs[1:-1]:  # lane markings
        draw.line((x, 0, x, height), fill=235, width=max(1, road // 8))
    grain = Image.fromarray((rng.random((height, width)) * 255).astype(np.uint8), mode="L")
    grain = grain.filter(ImageFilter.GaussianBlur(radius=max(1.0, unit / 6)))
    texture = np.asarray(grain, dtype=np.float64) - 127.5
    out = np.asarray(picture, dtype=np.float64) + texture * 0.9
    return np.clip(out, 0, 255).astype(np.uint8)


def cell_crop(picture: np.ndarray, mission: Mission, cell: int) -> np.ndarray:
    """The part of the map's picture that is ``cell`` (cell 0 at the bottom-left)."""
    rows, cols = picture.shape
    row, col = divmod(cell, mission.map.cols)
    x0, x1 = round(col * cols / mission.map.cols), round((col + 1) * cols / mission.map.cols)
    y1 = rows - round(row * rows / mission.map.rows)
    y0 = rows - round((row + 1) * rows / mission.map.rows)
    return picture[y0:y1, x0:x1]


def write_map_png(mission: Mission, path: Path) -> Path:
    Image.fromarray(sensing_image(mission), mode="L").save(path)
    return path


def camera_scene(mission: Mission, picture: np.ndarray | None = None) -> CameraScene:
    """The sensing map as the downward cameras see it: at the sensing height, exactly one cell.

    The emulator's cameras render it; a flight registers its frames against it. ``picture``: the
    map's picture as a run folder keeps it (``map.png``); by default the mission's own."""
    spec = mission.map
    return CameraScene(
        sensing_image(mission) if picture is None else picture,
        spec.width_cm,
        spec.height_cm,
        (spec.width_cm / spec.cols, spec.height_cm / spec.rows),
        spec.sensing_height_cm,
    )


STRIP_FRAMES = 6
STRIP_COLUMNS = 3
STRIP_WIDTH_PX = 480


def write_traffic_png(mission: Mission, path: Path) -> Path | None:
    """``traffic.png``: the map with its vehicles at ``STRIP_FRAMES`` instants over the first slot's
    window (one slot: the traffic's first ``WAVE_S``), three to a row, each labelled with its time."""
    from swarmsense.mission.model.traffic import WAVE_S, slot_windows

    vehicles = mission.vehicles()
    if vehicles is None:
        return None
    spec = mission.map
    base = Image.fromarray(sensing_image(mission), mode="L")
    scale = STRIP_WIDTH_PX / base.width
    size = (STRIP_WIDTH_PX, max(1, round(base.height * scale)))
    start, end = slot_windows(mission.mission.slot_count, mission.mission.slot_s, vehicles)[0]
    end = min(end, start + WAVE_S)
    per_row = STRIP_COLUMNS
    rows = -(-STRIP_FRAMES // per_row)
    strip = Image.new("L", (size[0] * per_row, (size[1] + 16) * rows), 255)
    for k in range(STRIP_FRAMES):
        t = start + (end - start) * k / max(1, STRIP_FRAMES - 1)
        picture = base.copy()
        draw = ImageDraw.Draw(picture)
        per_x, per_y = base.width / spec.width_cm, base.height / spec.height_cm
        xy, heading, index = vehicles.at(t)
        for (x, y), angle, i in zip(xy, heading, index, strict=True):
            shape = corners(np.array([x, y]), float(angle), vehicles.size_cm)
            draw.polygon([(cx * per_x, base.height - cy * per_y) for cx, cy in shape], fill=int(vehicles.shade[i]))
        left, top = (k % per_row) * size[0], (k // per_row) * (size[1] + 16)
        strip.paste(picture.resize(size), (left, top + 16))
        ImageDraw.Draw(strip).text((left + 4, top + 2), f"t = {t:.0f} s: {len(xy)} vehicles", fill=0)
    strip.save(path)
    return path
